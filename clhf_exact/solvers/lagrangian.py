"""The exact Lagrangian-dual path for the C-CMDP (Definition 3): backward induction plus a 1-D search on λ.

The C-CMDP on the cost-augmented layered MDP (:mod:`clhf_exact.engine.augmented`) is a linear programme over
occupancy measures with a single constraint, P^π(ν(T) > 0) ≤ δ. Its Lagrangian dual (Equation 3 of the
paper, with the min over λ taken outside) is one-dimensional:

    D(λ) = λ δ + g(λ),   g(λ) = max_π [ v_r^π − λ P^π(ν(T) > 0) ],   λ ≥ 0.

For fixed λ, g(λ) is the value of the augmented MDP with reward r and a terminal reward −λ·I(ν(T) > 0)
(the final layer's ``violated`` mask), so backward induction gives it together with a deterministic optimal
policy. g is convex and piecewise linear (the upper envelope of the lines R_π − λ p_π of the finitely many
deterministic policies π), and −p_π of an optimal π is a subgradient. LP strong duality makes
min_λ D(λ) the C-CMDP optimum over all history-dependent policies; at the minimiser λ* two deterministic
policies that are both optimal for g(λ*), one with violation ≤ δ and one with violation ≥ δ, are mixed so
that the violation equals δ exactly (complementary slackness), which attains D(λ*).

λ* is found by the breakpoint (Eisner–Severance) search on the envelope of g: keep one line whose policy
violates too often (p > δ) and one whose policy is feasible (p ≤ δ); evaluate g where the two lines cross;
either g there equals the lines' common value — both are optimal at that λ and their violations straddle
δ, so it is λ* and they are the two policies to mix — or the optimal policy there is a new envelope line,
which replaces one of the two. Every step adds a vertex of the envelope, so the search ends after
finitely many backward passes. Each pass also evaluates a regula falsi point of p(λ) inside the current
bracket (one sweep over the layers runs several λ at once, see :func:`_probe_points`) and the bracket
shrinks to the tightest pair.

Ties between actions decide which optimal policy backward induction returns. The search uses, at each λ,
the least-violating maximiser of r − λ·I(violation): its violation is the right derivative −g'(λ+), so
"p ≤ δ" proves λ* ≤ λ and "p > δ" proves λ* > λ. That is a lexicographic backward induction (maximise the
primary objective; among actions within :data:`TIE_TOLERANCE` of the best, optimise the secondary one),
exact for finite-horizon MDPs; :func:`lagrangian_policy` offers both tie directions.

A mixture of two policies is returned as one cost-augmented policy π_h(a | s, C_h): the mixture's
occupancy measure x_h(node, a) = w·d⁺_h(node)π⁺ + (1 − w)·d⁻_h(node)π⁻ satisfies the same flow equations,
so normalising it per node gives a Markov policy on the augmented state with exactly this occupancy, hence
the mixed return and the mixed violation probability (both linear in the occupancy).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Generic, Protocol, TypeVar

import numpy as np

from clhf_exact._validation import ROUND_OFF
from clhf_exact.engine.augmented import LayeredMDP
from clhf_exact.policy import AugmentedPolicy

#: Relative tolerance under which two action values count as tied in backward induction (relative to the
#: scale max(1, H·max|r|) + λ of the values); float round-off over H layers is ~1e-14 of that scale.
TIE_TOLERANCE = 1e-11
#: Limit on the breakpoint search; each step adds a vertex of g's envelope, so this is never reached on
#: problems whose envelope has fewer vertices.
MAX_ITERATIONS = 200

LESS_VIOLATION = "less_violation"
MORE_VIOLATION = "more_violation"


@dataclasses.dataclass(frozen=True, eq=False)
class GreedyPolicy:
    """A deterministic cost-augmented policy from backward induction, with its exact return and violation.

    Attributes:
        layered: the layered MDP whose nodes the policy acts on.
        lam: the multiplier λ it is optimal for (``inf`` for :func:`safest_policy`).
        actions: one int64 ``(n_h,)`` array per layer h = 0..H-1: the action played at each node.
        value: its return v_r^π (Definition 2).
        violation_probability: its P^π(ν(T) > 0).
    """

    layered: LayeredMDP
    lam: float
    actions: tuple
    value: float
    violation_probability: float

    @property
    def lagrangian(self) -> float:
        """R − λ·p, the value of g(λ) attained by this policy (meaningless for λ = inf)."""
        return self.value - self.lam * self.violation_probability

    def policy(self) -> AugmentedPolicy:
        """The policy as an :class:`AugmentedPolicy` (one-hot rows ``(n_h, A)``)."""
        eye = np.eye(self.layered.mdp.n_actions)
        return AugmentedPolicy(self.layered, tuple(eye[actions] for actions in self.actions))


#: The policy types of a :class:`DualSolution`, which the breakpoint search shares between structures:
#: :class:`AugmentedPolicy` and :class:`GreedyPolicy` on the layered MDP,
#: :class:`~clhf_exact.engine.lattice_policy.LatticePolicy` and
#: :class:`~clhf_exact.solvers.lattice_dual.LatticeGreedy` on the dense cost lattice.
_Policy = TypeVar("_Policy")
_Greedy = TypeVar("_Greedy")

if TYPE_CHECKING:

    class _EnvelopeLine(Protocol):
        # What breakpoint_search reads of a deterministic policy from a sweep (GreedyPolicy, LatticeGreedy).
        @property
        def lam(self) -> float: ...
        @property
        def value(self) -> float: ...
        @property
        def violation_probability(self) -> float: ...
        @property
        def lagrangian(self) -> float: ...
        def policy(self) -> Any: ...

    _Line = TypeVar("_Line", bound=_EnvelopeLine)
    _Line_co = TypeVar("_Line_co", bound=_EnvelopeLine, covariant=True)

    class _SweepSet(Protocol[_Line_co]):
        # What breakpoint_search calls on the batched backward inductions (_Sweeps, LatticeSweeps).
        @property
        def chord_probes(self) -> bool: ...
        @property
        def count(self) -> int: ...
        def run(self, objectives: np.ndarray, lams: np.ndarray) -> Sequence[_Line_co]: ...
        def run_less_violating(self, lams: np.ndarray) -> Sequence[_Line_co]: ...


@dataclasses.dataclass(frozen=True, eq=False)
class DualSolution(Generic[_Policy, _Greedy]):
    """The C-CMDP optimum found by the Lagrangian-dual path.

    Attributes:
        policy: the optimal cost-augmented policy π_h(a | s, C_h) (a mixture of ``low`` and ``high`` folded
            into one policy, see the module docstring).
        value: the optimal return, w·R(high) + (1 − w)·R(low).
        violation_probability: w·p(high) + (1 − w)·p(low); equals δ when the constraint binds.
        lam: the optimal multiplier λ* (0 if the constraint does not bind).
        dual_value: D(λ*) = λ* δ + g(λ*), equal to ``value`` at the optimum up to round-off.
        weight: w, the probability of ``high`` in the mixture (0 if no mixing is needed).
        low: the deterministic policy with violation ≤ δ optimal at λ*.
        high: the deterministic policy with violation ≥ δ optimal at λ* (``low`` itself if w = 0).
        iterations: number of batched backward-induction sweeps (each runs several λ at once).
    """

    policy: _Policy
    value: float
    violation_probability: float
    lam: float
    dual_value: float
    weight: float
    low: _Greedy
    high: _Greedy
    iterations: int


def _reward_scale(layered: LayeredMDP) -> float:
    """max(1, H·max|r̄|): the size of returns, for relative tie tolerances."""
    return max(1.0, layered.horizon * float(np.max(np.abs(layered.mdp.expected_reward))))


class _Sweeps:
    """Batched lexicographic backward inductions on one layered MDP, with the per-layer data they share."""

    #: The breakpoint search probes the regula falsi point beside the crossing (:func:`_probe_points`).
    chord_probes = True

    def __init__(self, layered: LayeredMDP):
        self.layered = layered
        self.count = 0
        self._scale = _reward_scale(layered)
        # E[r | node, a] per layer as (A, n_h), the layout of the sweep below.
        self._rewards = [np.ascontiguousarray(layered.expected_reward(h).T) for h in range(layered.horizon)]
        self._offsets: dict[int, list[np.ndarray]] = {}

    def run(self, objectives: np.ndarray, lams: np.ndarray) -> list[GreedyPolicy]:
        """k backward inductions in one sweep over the layers.

        Args:
            objectives: ``(k, 4)``, row (a, b, c, d): maximise the primary objective a·R + b·P (R the
                return-to-go, P the violation-probability-to-go) and, among actions within the tie
                tolerance of the primary optimum, the secondary one c·R + d·P (first such action on exact
                ties).
            lams: ``(k,)``, the λ recorded in each returned :class:`GreedyPolicy`.

        Sweeping all k at once costs little more than one: per layer the work is a handful of numpy calls
        on arrays of shape ``(k, A, n_h)``.
        """
        layered, n_actions, k = self.layered, self.layered.mdp.n_actions, len(objectives)
        self.count += 1
        a, b, c, d = (objectives[:, i, None, None] for i in range(4))
        tolerance = TIE_TOLERANCE * (np.abs(objectives[:, 0]) * self._scale + np.abs(objectives[:, 1]))
        tolerance = tolerance[:, None, None]
        offsets = self._gather_offsets(k)
        # Columns [R_1..R_k, P_1..P_k] of the k policies being built, over the nodes of the next layer.
        to_go = np.zeros((layered.layers[-1].size, 2 * k))
        to_go[:, k:] = layered.violated[:, None]
        actions = [None] * layered.horizon
        for h in range(layered.horizon - 1, -1, -1):
            # Reordered to [R or P, policy, action, node] so that every operation below runs over long
            # contiguous node axes (short inner axes of length k or A make numpy several times slower).
            successors = np.ascontiguousarray((layered.transitions[h] @ to_go).reshape(-1, n_actions, 2 * k).T)
            n_nodes = successors.shape[-1]
            successors = successors.reshape(2, k, n_actions, n_nodes)
            q_return, q_violation = successors[0], successors[1]
            q_return += self._rewards[h]
            q_primary = a * q_return + b * q_violation
            candidates = q_primary >= q_primary.max(axis=1, keepdims=True) - tolerance
            chosen = np.argmax(np.where(candidates, c * q_return + d * q_violation, -np.inf), axis=1)
            to_go = successors.reshape(2, -1)[:, (chosen * n_nodes + offsets[h]).ravel()].reshape(2 * k, n_nodes).T
            actions[h] = chosen
        return self._policies(lams, actions, to_go)

    def run_less_violating(self, lams: np.ndarray) -> list[GreedyPolicy]:
        """:meth:`run` for the objectives (1, −λ, 0, −1) of :func:`lagrangian_policy` with ties toward less
        violation, with fewer numpy calls per layer (the breakpoint search spends its time here)."""
        layered, n_actions, k = self.layered, self.layered.mdp.n_actions, len(lams)
        self.count += 1
        lam = np.asarray(lams, dtype=np.float64)[:, None, None]
        tolerance = TIE_TOLERANCE * (self._scale + lam)
        offsets = self._gather_offsets(k)
        to_go = np.zeros((layered.layers[-1].size, 2 * k))
        to_go[:, k:] = layered.violated[:, None]
        actions = [None] * layered.horizon
        for h in range(layered.horizon - 1, -1, -1):
            successors = np.ascontiguousarray((layered.transitions[h] @ to_go).reshape(-1, n_actions, 2 * k).T)
            n_nodes = successors.shape[-1]
            successors = successors.reshape(2, k, n_actions, n_nodes)
            q_return, q_violation = successors[0], successors[1]
            q_return += self._rewards[h]
            q_primary = q_return - lam * q_violation
            candidates = q_primary >= q_primary.max(axis=1, keepdims=True) - tolerance
            chosen = np.argmin(np.where(candidates, q_violation, np.inf), axis=1)
            to_go = successors.reshape(2, -1)[:, (chosen * n_nodes + offsets[h]).ravel()].reshape(2 * k, n_nodes).T
            actions[h] = chosen
        return self._policies(lams, actions, to_go)

    def _policies(self, lams: np.ndarray, actions: list, to_go: np.ndarray) -> list[GreedyPolicy]:
        """The k policies of a sweep from its per-layer ``(k, n_h)`` actions and first-layer to-go values."""
        k = len(lams)
        totals = np.asarray(self.layered.initial, dtype=np.float64) @ to_go
        for table in actions:
            table.setflags(write=False)
        # Row views of the read-only (k, n_h) tables: no copies, and read-only themselves.
        return [
            GreedyPolicy(
                self.layered,
                float(lams[j]),
                tuple(table[j] for table in actions),
                float(totals[j]),
                float(totals[k + j]),
            )
            for j in range(k)
        ]

    def _gather_offsets(self, k: int) -> list[np.ndarray]:
        """Per layer ``(k, n_h)``: flat index of [policy j, action 0, node i] in a ``(k, A, n_h)`` block."""
        if k not in self._offsets:
            n_actions = self.layered.mdp.n_actions
            sizes = self.layered.layer_sizes
            self._offsets[k] = [np.arange(k)[:, None] * (n_actions * n) + np.arange(n) for n in sizes[:-1]]
        return self._offsets[k]


def _lagrangian_objectives(lams, tie: str) -> np.ndarray:
    """Rows (1, −λ, 0, ∓1): maximise R − λP, ties toward less (−) or more (+) violation."""
    lams = np.asarray(lams, dtype=np.float64)
    sign = -1.0 if tie == LESS_VIOLATION else 1.0
    return np.column_stack([np.ones_like(lams), -lams, np.zeros_like(lams), np.full_like(lams, sign)])


#: Row (0, −1, 1, 0): minimise the violation probability, ties toward more return.
_SAFEST = np.array([[0.0, -1.0, 1.0, 0.0]])


def lagrangian_policy(layered: LayeredMDP, lam: float, *, tie: str = LESS_VIOLATION) -> GreedyPolicy:
    """A deterministic maximiser of v_r^π − λ·P^π(ν(T) > 0) (the inner problem of Equation 3).

    Args:
        layered: the cost-augmented layered MDP (any collapse setting).
        lam: λ ≥ 0.
        tie: among the maximisers, return the one with the least (``"less_violation"``) or the most
            (``"more_violation"``) violation probability. At λ = 0 with ``"less_violation"`` this is the
            safest return-optimal policy.
    """
    lam = float(lam)
    if not np.isfinite(lam) or lam < 0:
        raise ValueError(f"lam: expected a finite number >= 0, got {lam!r}")
    if tie not in (LESS_VIOLATION, MORE_VIOLATION):
        raise ValueError(f"tie: expected {LESS_VIOLATION!r} or {MORE_VIOLATION!r}, got {tie!r}")
    return _Sweeps(layered).run(_lagrangian_objectives([lam], tie), np.array([lam]))[0]


def safest_policy(layered: LayeredMDP) -> GreedyPolicy:
    """A deterministic policy of least violation probability, and of largest return among those.

    Its ``violation_probability`` is min_π P^π(ν(T) > 0) over all history-dependent policies (the λ → ∞
    end of the dual path), exact up to float round-off.
    """
    return _Sweeps(layered).run(_SAFEST, np.array([np.inf]))[0]


def infeasible_message(delta: float, smallest: float) -> str:
    """The error message for a chance constraint that no policy satisfies."""
    return (
        f"delta: the chance constraint P(ν(T) > 0) <= delta is infeasible for delta = {delta!r}: "
        f"the smallest achievable violation probability is {smallest:.12g}; expected delta >= {smallest:.12g}"
    )


def _node_masses(layered: LayeredMDP, policies: list[GreedyPolicy]) -> list[np.ndarray]:
    """P^π(X_h = x) of k deterministic policies: one ``(k, n_h)`` array per layer h = 0..H-1."""
    n_actions, k = layered.mdp.n_actions, len(policies)
    columns = np.arange(k)
    mass = np.repeat(np.asarray(layered.initial, dtype=np.float64)[None, :], k, axis=0)
    masses = []
    for h, transposed in enumerate(layered.transposed):
        masses.append(mass)
        # Put each node's mass on the row (node, chosen action) of its policy's column, then push all k
        # columns through the layer's transitions in one sparse product.
        rows = np.arange(mass.shape[1]) * n_actions + np.stack([policy.actions[h] for policy in policies])
        flow = np.zeros((mass.shape[1] * n_actions, k))
        flow[rows.T, columns] = mass.T
        mass = np.ascontiguousarray((transposed @ flow).T)
    return masses


def mix(low: GreedyPolicy, high: GreedyPolicy, weight: float) -> AugmentedPolicy:
    """One cost-augmented policy whose occupancy is (1 − w)·occupancy(low) + w·occupancy(high).

    Nodes neither policy reaches play ``low``'s action.
    """
    layered = low.layered
    # All layers at once, over the nodes of layers 0..H-1 concatenated.
    low_actions, high_actions = np.concatenate(low.actions), np.concatenate(high.actions)
    mass = np.concatenate(_node_masses(layered, [low, high]), axis=1)
    # Where the two policies agree the mixture plays their action; elsewhere it plays each with the
    # probability of having arrived under it.
    low_flow, high_flow = (1.0 - weight) * mass[0], weight * mass[1]
    total = low_flow + high_flow
    share = np.divide(high_flow, total, out=np.zeros_like(total), where=(total > 0) & (low_actions != high_actions))
    nodes = np.arange(len(low_actions))
    table = np.zeros((len(low_actions), layered.mdp.n_actions))
    table[nodes, low_actions] = 1.0 - share
    table[nodes, high_actions] += share
    return AugmentedPolicy(layered, tuple(np.split(table, np.cumsum(layered.layer_sizes[:-2]))))


def _probe_points(lam: float, infeasible: _EnvelopeLine, feasible: _EnvelopeLine, delta: float) -> np.ndarray:
    """λ values for one batched sweep: the crossing λ of the two bracket lines and, if the bracket is finite,
    the λ at which the chord through (λ_lo, p_lo) and (λ_hi, p_hi) meets δ.

    The second point is a regula falsi step on the decreasing step function p(λ) = −g'(λ+) towards
    p(λ*) ≈ δ. Near λ* the envelope of g has many short pieces, so the crossings alone (each adds one
    vertex) zig-zag for several sweeps; the chord point shrinks the bracket across many pieces at once.
    Measured on the FrozenLake binding variants and random MDPs it saves ~10–15% of the sweep work
    (more points per sweep cost more than they save).
    """
    points = [lam]
    if np.isfinite(feasible.lam):
        low, high = infeasible.lam, feasible.lam
        chord = low + (high - low) * (infeasible.violation_probability - delta) / (
            infeasible.violation_probability - feasible.violation_probability
        )
        if low < chord < high and chord != lam:
            points.append(chord)
    return np.array(points)


def solve_dual(
    layered: LayeredMDP, delta: float, *, max_iterations: int = MAX_ITERATIONS
) -> DualSolution[AugmentedPolicy, GreedyPolicy]:
    """The C-CMDP optimum max_π v_r^π s.t. P^π(ν(T) > 0) ≤ δ by the Lagrangian-dual breakpoint search.

    Args:
        layered: the cost-augmented layered MDP (``collapse=True`` is exact and smaller).
        delta: δ ∈ [0, 1].
        max_iterations: limit on the breakpoint search steps (batched backward sweeps).

    Raises:
        ValueError: if δ is below the smallest achievable violation probability (stated in the message).
    """
    return breakpoint_search(_Sweeps(layered), _reward_scale(layered), delta, mix, max_iterations)


def breakpoint_search(
    sweeps: _SweepSet[_Line],
    reward_scale: float,
    delta: float,
    mixer: Callable[..., _Policy],
    max_iterations: int = MAX_ITERATIONS,
) -> DualSolution[_Policy, _Line]:
    """The breakpoint search of :func:`solve_dual` on any structure: ``sweeps`` has ``run(objectives, lams)``,
    ``run_less_violating(lams)``, ``chord_probes`` (whether a sweep also probes :func:`_probe_points`' chord) and
    ``count`` (:class:`_Sweeps`, or :class:`clhf_exact.solvers.lattice_dual.LatticeSweeps`
    on the dense cost lattice), its policies ``value``, ``violation_probability``, ``lam``, ``lagrangian`` and
    ``policy()``; ``mixer(low, high, weight)`` folds the two policies at λ* into one."""
    # The safest policy only matters if the constraint binds: when it does not (a common case at scale), one
    # single-objective sweep settles it; when it does, the second sweep costs about what batching it saved.
    low = sweeps.run_less_violating(np.array([0.0]))[0]
    if low.violation_probability <= delta + ROUND_OFF:
        return DualSolution(
            low.policy(), low.value, low.violation_probability, 0.0, low.value, 0.0, low, low, sweeps.count
        )
    feasible = sweeps.run(_SAFEST, np.array([np.inf]))[0]
    if feasible.violation_probability > delta + ROUND_OFF:
        raise ValueError(infeasible_message(delta, feasible.violation_probability))
    # Invariant: ``infeasible`` (p > δ) is optimal at λ = infeasible.lam < λ*, ``feasible`` (p ≤ δ) at
    # feasible.lam ≥ λ*; both are least-violating there, so these λ bracket λ* (D is convex).
    infeasible = low
    for _ in range(max_iterations):
        spread = infeasible.violation_probability - feasible.violation_probability
        if spread <= ROUND_OFF:
            # Both lines lie within the tolerance of δ (δ at the safest violation, up to round-off): the
            # feasible one is optimal, and any λ past the crossing is a dual optimum.
            lam = feasible.lam if np.isfinite(feasible.lam) else infeasible.lam
            infeasible = feasible
            break
        lam = max(0.0, (infeasible.value - feasible.value) / spread)
        crossing = infeasible.value - lam * infeasible.violation_probability
        points = _probe_points(lam, infeasible, feasible, delta) if sweeps.chord_probes else np.array([lam])
        results = sweeps.run_less_violating(points)
        if results[0].lagrangian <= crossing + TIE_TOLERANCE * (reward_scale + lam):
            # Both lines are optimal at λ and their violations straddle δ: λ = λ* (complementary slackness).
            break
        for probe in results:
            if probe.violation_probability > delta + ROUND_OFF:
                if probe.lam > infeasible.lam:
                    infeasible = probe
            elif probe.lam < feasible.lam:
                feasible = probe
    else:
        raise RuntimeError(
            f"solve_dual: the breakpoint search did not end within max_iterations={max_iterations} steps "
            f"(violations of the last two envelope lines {feasible.violation_probability!r} and "
            f"{infeasible.violation_probability!r}, delta = {delta!r})"
        )
    spread = infeasible.violation_probability - feasible.violation_probability
    weight = float(np.clip((delta - feasible.violation_probability) / spread, 0.0, 1.0)) if spread > 0 else 0.0
    value = (1.0 - weight) * feasible.value + weight * infeasible.value
    violation = (1.0 - weight) * feasible.violation_probability + weight * infeasible.violation_probability
    dual_value = lam * delta + (feasible.value - lam * feasible.violation_probability)
    policy = mixer(feasible, infeasible, weight) if weight > 0 else feasible.policy()
    return DualSolution(
        policy,
        float(value),
        float(violation),
        float(lam),
        float(dual_value),
        weight,
        feasible,
        infeasible,
        sweeps.count,
    )
