"""The exact C-CMDP frontier: the optimum max_π v_r^π s.t. P^π(ν(T) > 0) ≤ δ as a function of δ on [δ_min, 1].

Over policies π_h(a | s, C_h) (optimal among all history-dependent policies, Definition 3), the optimum V(δ) is
the value of an LP with δ on the right-hand side of its one inequality, so it is concave and piecewise linear in δ;
by LP duality V(δ) = min_λ≥0 [λδ + g(λ)] with g(λ) = max_π [v_r^π − λ P^π(ν(T) > 0)] (:mod:`clhf_exact.solvers.lagrangian`).
g is the upper envelope of the lines R_π − λ p_π of the deterministic policies, and V's breakpoints are exactly the
points (p_π, R_π) of the policies on that envelope: between two adjacent ones V interpolates linearly (the mixture
of the two, :func:`clhf_exact.solvers.lagrangian.mix`), and each segment's slope is the λ at which the two lines cross.

:func:`chance_constrained_frontier` finds every envelope vertex by the Eisner–Severance recursion: start from the
least-violating return-optimal policy (λ = 0) and the safest policy (λ = ∞); for each pair of adjacent points,
solve g at the λ where their lines cross; if g there equals the lines' common value the two are adjacent on the
envelope, otherwise the maximiser is a new vertex between them and both halves are refined. Every pending pair of a
round is solved in one batched backward sweep. Each vertex costs one sweep, so the whole frontier costs about as
much as a few pointwise solves. Exact up to the float round-off of the sweeps (:data:`~clhf_exact.solvers.lagrangian.TIE_TOLERANCE`).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from clhf_exact._validation import ROUND_OFF, check_mdp
from clhf_exact.budget import MemoryBudget
from clhf_exact.budget import memory_budget as memory_budget_bytes
from clhf_exact.costs import CostsLike, ThresholdsLike, as_costs
from clhf_exact.mdp import FiniteMDP
from clhf_exact.solvers.lagrangian import _SAFEST, TIE_TOLERANCE, _reward_scale, _Sweeps

if TYPE_CHECKING:  # matplotlib is imported when a frontier is plotted
    from matplotlib.axes import Axes

#: Limit on the batched sweeps of the recursion (each round adds at least one envelope vertex or closes every pair).
MAX_ROUNDS = 200


@dataclasses.dataclass(frozen=True, eq=False)
class Frontier:
    """V(δ), the C-CMDP optimum as a function of δ: concave, piecewise linear.

    Attributes:
        deltas: ``(K,)`` increasing breakpoints δ_0 = δ_min (the smallest achievable violation) < … < δ_{K-1}, the
            violation of the least-violating return-optimal policy (V is constant from there to 1).
        values: ``(K,)`` V at the breakpoints: the returns of the deterministic policies there.
        multipliers: ``(K - 1,)`` the slope λ of each segment (decreasing: V is concave).
        policies: the K deterministic policies at the breakpoints (:class:`~clhf_exact.solvers.lagrangian.GreedyPolicy` or,
            on the dense cost lattice, :class:`~clhf_exact.solvers.lattice_dual.LatticeGreedy`).
        sweeps: the batched backward sweeps the recursion used.
    """

    deltas: np.ndarray
    values: np.ndarray
    multipliers: np.ndarray
    policies: tuple
    sweeps: int

    def __post_init__(self) -> None:
        for name in ("deltas", "values", "multipliers"):
            array = np.array(getattr(self, name), dtype=np.float64)
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @property
    def smallest_delta(self) -> float:
        return float(self.deltas[0])

    def __call__(self, delta) -> float:
        """V(δ) for δ ∈ [δ_min, 1]; δ below δ_min (infeasible) raises ``ValueError``."""
        delta = float(delta)
        if not 0.0 <= delta <= 1.0:
            raise ValueError(f"delta: expected a number in [0, 1], got {delta!r}")
        if delta < self.deltas[0] - ROUND_OFF:
            raise ValueError(
                f"delta: the chance constraint is infeasible for delta = {delta!r}: the smallest "
                f"achievable violation probability is {self.deltas[0]:.12g}"
            )
        return float(np.interp(delta, self.deltas, self.values))

    def plot(self, ax: Axes | None = None, upto: float | None = None, **style: Any) -> Axes:
        """Draw V(δ) on [δ_min, ``upto``] with its breakpoints on matplotlib axes (new ones if None); ``upto``
        defaults to 1.25 δ_{K-1} (capped at 1): V is constant past δ_{K-1}. Returns the axes."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(5, 3.5))
        upto = min(1.0, 1.25 * float(self.deltas[-1]) + 1e-12) if upto is None else float(upto)
        deltas = np.append(self.deltas, max(upto, float(self.deltas[-1])))
        values = np.append(self.values, self.values[-1])
        # Declared dict[str, Any] like plot's **kwargs: inferred, the merged dict[str, str | Any] would also be
        # checked against plot's named parameters (scalex: bool, data: Mapping).
        line_style: dict[str, Any] = {"color": "C0"} | style
        ax.plot(deltas, values, **line_style)
        ax.plot(self.deltas, self.values, "o", color=style.get("color", "C0"), markersize=2)
        ax.set(
            xlabel="δ (admissible violation probability)",
            ylabel="C-CMDP optimum V(δ)",
            xlim=(float(self.deltas[0]), upto),
        )
        return ax


def _sweeps_for(mdp, costs, memory_budget):
    """The batched backward inductions of (mdp, costs): on the dense cost lattice where it applies, else on the
    layered MDP (from :data:`~clhf_exact.engine.lattice.MIN_ENTRIES` entries on, as the evaluation functions: the frontier
    returns values, not a policy to save)."""
    from clhf_exact.engine.augmented import layered_mdp
    from clhf_exact.engine.lattice import lattice_for

    budget = memory_budget_bytes(memory_budget)
    lattice = lattice_for(mdp, costs, budget)
    if lattice is not None:
        from clhf_exact.solvers.lattice_dual import LatticeSweeps
        from clhf_exact.solvers.lattice_dual import _reward_scale as lattice_scale

        return LatticeSweeps(lattice), lattice_scale(lattice)
    layered = layered_mdp(mdp, costs, memory_budget=budget)
    return _Sweeps(layered), _reward_scale(layered)


def chance_constrained_frontier(
    mdp: FiniteMDP,
    costs: CostsLike,
    thresholds: ThresholdsLike | None = None,
    *,
    memory_budget: MemoryBudget = None,
    max_rounds: int = MAX_ROUNDS,
) -> Frontier:
    """The exact C-CMDP optimum V(δ) for every δ ∈ [δ_min, 1] (module docstring).

    Args:
        mdp: the MDP.
        costs: :class:`~clhf_exact.costs.Costs` or an ``(N, S, A, S)`` array; thresholds: θ ``(N,)`` overriding
            those of ``costs``.
        memory_budget: bytes the computation may take (default :func:`clhf_exact.budget.memory_budget`).
        max_rounds: limit on the batched sweeps of the recursion.

    Raises:
        RuntimeError: if the recursion does not close within ``max_rounds`` rounds.
    """
    costs = as_costs(costs, thresholds, check_mdp(mdp))
    sweeps, scale = _sweeps_for(mdp, costs, memory_budget)
    top = sweeps.run_less_violating(np.array([0.0]))[0]
    bottom = sweeps.run(_SAFEST, np.array([np.inf]))[0]
    if top.violation_probability <= bottom.violation_probability + ROUND_OFF:
        return Frontier(
            np.array([top.violation_probability], dtype=np.float64),
            np.array([top.value], dtype=np.float64),
            np.array([], dtype=np.float64),
            (top,),
            sweeps.count,
        )
    # Adjacent pairs (higher violation, lower violation) still to be checked; closed pairs with their slope.
    pending, closed = [(top, bottom)], []
    for _ in range(max_rounds):
        if not pending:
            break
        lams = np.array(
            [
                max(0.0, (high.value - low.value) / (high.violation_probability - low.violation_probability))
                for high, low in pending
            ]
        )
        probes = sweeps.run_less_violating(lams)
        refined = []
        for (high, low), lam, probe in zip(pending, lams, probes):
            crossing = high.value - lam * high.violation_probability
            between = (
                low.violation_probability + ROUND_OFF
                < probe.violation_probability
                < high.violation_probability - ROUND_OFF
            )
            if probe.lagrangian <= crossing + TIE_TOLERANCE * (scale + lam) or not between:
                closed.append((high, low, lam))
            else:
                refined += [(high, probe), (probe, low)]
        pending = refined
    else:
        raise RuntimeError(
            f"chance_constrained_frontier: the envelope recursion did not close within "
            f"max_rounds={max_rounds} rounds ({len(pending)} pairs open)"
        )
    closed.sort(key=lambda item: item[1].violation_probability)
    policies = [closed[0][1]] + [high for high, _, _ in closed]
    return Frontier(
        np.array([p.violation_probability for p in policies], dtype=np.float64),
        np.array([p.value for p in policies], dtype=np.float64),
        np.array([lam for _, _, lam in closed], dtype=np.float64),
        tuple(policies),
        sweeps.count,
    )
