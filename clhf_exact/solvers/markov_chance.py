"""The best *Markov* policy π_h(a | s) for the C-CMDP (Definition 3): a local primal–dual method.

Over Markov policies that ignore C_h the C-CMDP is non-convex: the violation probability is not linear in
the (h, s, a) occupancy measure, because whether a trajectory violates depends on its cumulative cost,
which a Markov policy does not see. So there is no LP; this module runs a primal–dual ascent on the
Lagrangian of Equation (3),

    L(θ, λ) = v_r^{π_θ} + λ (δ − P^{π_θ}(ν(T) > 0)),   π_θ,h(a | s) = softmax(θ[h, s, :]),

with exact gradients: the violation part is Theorem 2, evaluated exactly on the cost-augmented layered
MDP. For a tabular softmax policy the Theorem 2 gradient (Remark 2 form) is

    ∂P / ∂θ[h, s, b] = d_h(s) π_h(b | s) (P̄_h(s, b) − Σ_a π_h(a | s) P̄_h(s, a)),
    P̄_h(s, a) = Σ_{C} P(S_h = s, C_h = C) P_h(s, a, C) / d_h(s),

and the return gradient has the same form with Q_h(s, a); the primal step is the natural-gradient form
of these (divide by the Fisher information d_h(s)(diag π − ππᵀ)), θ[h, s, :] += η (Q_h(s, ·) − λ P̄_h(s, ·))
on the states with d_h(s) > 0, which is well conditioned where the plain gradient vanishes. The dual step
is projected gradient descent on λ. The best feasible iterate (exact P ≤ δ) over several restarts is kept.

It is a local method: the result is a feasible Markov policy and a lower bound on the Markov optimum. Next to
the local search a few deterministic Markov policies are evaluated exactly (every constant action, the most likely
action of the least-violating and of the optimal cost-augmented policy, and the Markov projection of the
least-violating one), so that where one of these is feasible the result is too; when none of them is, the status
says that no feasible Markov policy was *found*, never that none exists.
Its gap to the C-CMDP optimum over all history-dependent policies (the augmented LP,
:func:`clhf_exact.solvers.optimal.solve_chance_constrained`) measures what conditioning on C_h is worth (at least).
"""

from __future__ import annotations

import dataclasses
import time
from typing import cast

import numpy as np
import numpy.typing as npt
from tqdm.auto import tqdm

from clhf_exact._validation import (
    ROUND_OFF,
    check_bool,
    check_delta,
    check_positive_int,
    check_positive_number,
    check_seed,
    read_only_float_array,
)
from clhf_exact.costs import CostsLike, ThresholdsLike, as_costs
from clhf_exact.engine.augmented import LayeredMDP, layered_mdp
from clhf_exact.engine.evaluation import node_distribution, violation_values
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, softmax
from clhf_exact.results import PolicyResult, relative_gap
from clhf_exact.solvers.lagrangian import safest_policy
from clhf_exact.solvers.optimal import ConstrainedResult, solve_chance_constrained

#: The statuses of :class:`MarkovChanceResult`. There is no "infeasible": a local method cannot prove that no
#: Markov policy meets δ (an infeasible C-CMDP over *all* policies is refused with a ValueError instead).
FEASIBLE, NOT_FOUND = "feasible", "no_feasible_found"

#: Smallest probability kept when a policy is turned into softmax logits (log 0 is not a logit).
_LOGIT_FLOOR = 1e-8


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True, repr=False)
class MarkovChanceResult(PolicyResult):
    """The best Markov policy found for the C-CMDP, and how far it is from the augmented optimum (a
    :class:`~clhf_exact.results.PolicyResult`).

    Attributes:
        status: ``"feasible"`` if ``violation_probability`` ≤ δ (+ round-off), else ``"no_feasible_found"``:
            neither the local search nor the exact deterministic candidates (constant actions, projections of the
            least-violating and of the optimal cost-augmented policy) met δ, and ``policy`` is the least-violating
            one seen. This is not a proof that no Markov policy meets δ (the method is local), so the status is
            never ``"infeasible"``; a δ below the smallest violation over all policies raises instead.
        message: a one-line summary (saying which search found ``policy`` and, if none was feasible, that the
            search was local).
        policy: the Markov policy π_h(a | s), ``(H, S, A)``.
        value: its return v_r^π(P_1), exact.
        violation_probability: its P^π(ν(T) > 0), exact.
        delta: δ.
        multiplier: the dual variable λ at the end of the restart that produced ``policy`` (λ* of the augmented
            optimum if a deterministic candidate did).
        optimum: the C-CMDP optimum over all history-dependent policies (cost-augmented LP).
        relative_gap: ``(optimum − value) / |optimum|``.
        wall_time: seconds (including the augmented LP if it was not passed in).
        restart_values: ``(restarts,)``, the best feasible return of each restart (NaN if none).
        restart_violations: ``(restarts,)``, the violation probability of that iterate (or of the
            least-violating one if none was feasible).
        iterations: primal–dual iterations per restart.
        seed: the seed of ``numpy.random.default_rng`` used for the random restarts.
        history: empty.
    """

    # Narrows the field of PolicyResult (a dataclass keeps the field where the base class declared it).
    policy: MarkovPolicy
    restart_values: np.ndarray
    restart_violations: np.ndarray
    iterations: int
    seed: int

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("restart_values", "restart_violations"):
            object.__setattr__(self, name, read_only_float_array(getattr(self, name)))

    @property
    def feasible(self) -> bool:
        """Whether ``policy`` meets the chance constraint (``status == "feasible"``)."""
        return self.status == "feasible"

    @property
    def gap(self) -> float:
        """``optimum − value``: what conditioning on C_h is worth (≥ 0 up to round-off when feasible)."""
        return self.optimum - self.value


@dataclasses.dataclass(frozen=True)
class _Evaluation:
    value: float
    violation: float
    direction: np.ndarray


def _evaluate(mdp: FiniteMDP, layered: LayeredMDP, probs: np.ndarray, lam: float) -> _Evaluation:
    """Exact return, violation and natural-gradient direction Q − λ P̄ ``(H, S, A)`` of the Markov policy."""
    policy = MarkovPolicy(probs)
    nodes = node_distribution(layered, policy)
    node_values, _ = violation_values(layered, policy)
    violation = float(nodes[-1][layered.violated].sum())
    n_states, n_actions, horizon = mdp.n_states, mdp.n_actions, mdp.horizon
    direction = np.zeros((horizon, n_states, n_actions))
    values = np.zeros(n_states)
    for h in range(horizon - 1, -1, -1):
        q_values = mdp.expected_reward + mdp.transition @ values
        values = np.sum(probs[h] * q_values, axis=1)
        states = layered.layers[h].states
        mass = np.bincount(states, weights=nodes[h], minlength=n_states)
        weighted = np.zeros((n_states, n_actions))
        np.add.at(weighted, states, nodes[h][:, None] * node_values[h])
        reached = mass > 0
        aggregated = weighted[reached] / mass[reached, None]
        step = q_values[reached] - lam * aggregated
        direction[h, reached] = step - np.sum(probs[h, reached] * step, axis=1, keepdims=True)
    return _Evaluation(float(mdp.initial @ values), violation, direction)


def natural_gradient_direction(
    mdp: FiniteMDP, logits: npt.ArrayLike, costs: CostsLike, lam: float, thresholds: ThresholdsLike | None = None
) -> np.ndarray:
    """The primal direction of :func:`best_markov_policy`: Q_h(s, a) − λ P̄_h(s, a), centred under π.

    Multiplied by d_h(s) π_h(a | s) it is the exact gradient of v_r − λ P(ν(T) > 0) with respect to the
    softmax logits (the return part by the policy gradient theorem, the violation part by Theorem 2);
    zero on states with d_h(s) = 0. Shape ``(H, S, A)`` indexed ``[h, s, a]``.
    """
    layered = layered_mdp(mdp, as_costs(costs, thresholds, mdp))
    probs = softmax(np.asarray(logits, dtype=np.float64))
    return _evaluate(mdp, layered, probs, float(lam)).direction


def _markov_projection(mdp: FiniteMDP, policy: AugmentedPolicy) -> np.ndarray:
    """π_h(a | s) ∝ Σ_C P(S_h = s, C_h = C) π_h(a | s, C): same (h, s, a) occupancy, hence same return."""
    layered = policy.layered
    nodes = node_distribution(layered, policy)
    probs = np.zeros((mdp.horizon, mdp.n_states, mdp.n_actions))
    for h in range(mdp.horizon):
        np.add.at(probs[h], layered.layers[h].states, nodes[h][:, None] * policy.probs[h])
    mass = probs.sum(axis=2, keepdims=True)
    return np.where(mass > 0, probs / np.where(mass > 0, mass, 1.0), 1.0 / mdp.n_actions)


def best_markov_policy(
    mdp: FiniteMDP,
    costs: CostsLike,
    delta: float,
    thresholds: ThresholdsLike | None = None,
    *,
    restarts: int = 4,
    iterations: int = 300,
    step_size: float = 1.0,
    dual_step: float = 0.5,
    seed: int = 0,
    augmented: ConstrainedResult | None = None,
    progress: bool = False,
) -> MarkovChanceResult:
    """A locally optimal Markov policy for the C-CMDP, by exact-gradient primal–dual ascent with restarts.

    Args:
        mdp: the MDP.
        costs: :class:`~clhf_exact.costs.Costs` or ``(N, S, A, S)``.
        delta: δ ∈ [0, 1].
        thresholds: θ ``(N,)``, overriding those of ``costs``.
        restarts: number of starts: the Markov projection of the augmented optimum (same return, usually
            too much violation), then the uniform policy, then random logits ~ N(0, 1).
        iterations: primal–dual iterations per start.
        step_size: η of the natural-gradient primal step θ += η (Q − λ P̄), decayed as η / √(1 + t/10).
        dual_step: relative dual step: λ += dual_step · λ_scale · (P − δ) / max(δ, 0.01), projected on
            λ ≥ 0, with λ_scale = max(1, λ* of the augmented optimum); every start begins at λ = λ*.
        seed: seed of ``numpy.random.default_rng`` for the random starts.
        augmented: the augmented C-CMDP optimum if already computed (otherwise solved with the exact
            Lagrangian-dual path).
        progress: show a bar over the restarts' iterations (the binding FrozenLake takes ~9 s).

    Returns:
        A :class:`MarkovChanceResult`; its ``gap`` (``optimum − value``) is what conditioning on C_h is worth
        here (at least, since the Markov policy found is only locally optimal).

    Raises:
        ValueError: on bad arguments, or if δ is below the smallest achievable violation probability.
    """
    delta = check_delta(delta, low_open=False, high_open=False)
    restarts = check_positive_int("restarts", restarts)
    iterations = check_positive_int("iterations", iterations)
    step_size = check_positive_number("step_size", step_size)
    dual_step = check_positive_number("dual_step", dual_step)
    seed = check_seed(seed)
    progress = check_bool("progress", progress)
    start = time.perf_counter()
    costs = as_costs(costs, thresholds, mdp)
    if augmented is None:
        augmented = solve_chance_constrained(mdp, costs, delta, solver="DUAL")
    layered = layered_mdp(mdp, costs)
    rng = np.random.default_rng(seed)
    # A C-CMDP result: one multiplier (a float) and a policy on the layered MDP.
    multiplier = cast(float, augmented.multiplier)
    lam_scale = max(1.0, multiplier)
    dual_rate = dual_step * lam_scale / max(delta, 0.01)
    shape = (mdp.horizon, mdp.n_states, mdp.n_actions)

    projection = _markov_projection(mdp, cast(AugmentedPolicy, augmented.policy))
    starts = [np.log(np.maximum(projection, _LOGIT_FLOOR)), np.zeros(shape)]
    starts += [rng.standard_normal(shape) for _ in range(max(0, restarts - 2))]
    best: tuple[float, float, np.ndarray, float, bool] | None = None
    restart_values, restart_violations = [], []
    bar = tqdm(total=restarts * (iterations + 1), desc="Markov C-CMDP restarts", unit="step", disable=not progress)
    for logits in starts[:restarts]:
        logits = logits.copy()
        lam = multiplier
        feasible_best: tuple[float, float, np.ndarray, float] | None = None
        safest: tuple[float, float, np.ndarray, float] | None = None
        for t in range(iterations + 1):
            probs = softmax(logits)
            evaluation = _evaluate(mdp, layered, probs, lam)
            candidate = (evaluation.value, evaluation.violation, probs, lam)
            bar.update(1)
            if evaluation.violation <= delta + ROUND_OFF:
                if feasible_best is None or evaluation.value > feasible_best[0]:
                    feasible_best = candidate
            if safest is None or evaluation.violation < safest[1]:
                safest = candidate
            if t == iterations:
                break
            logits += step_size / np.sqrt(1.0 + t / 10.0) * evaluation.direction
            lam = max(0.0, lam + dual_rate * (evaluation.violation - delta))
        chosen = feasible_best if feasible_best is not None else safest
        assert chosen is not None  # the first iteration sets safest
        restart_values.append(np.nan if feasible_best is None else feasible_best[0])
        restart_violations.append(chosen[1])
        if best is None or _better(chosen, feasible_best is not None, best):
            best = (*chosen, feasible_best is not None)
    bar.close()
    searched = f"the local search over {restarts} restarts"
    assert best is not None  # restarts >= 1: the first restart sets best
    for name, probs in _exact_candidates(mdp, layered, projection):
        evaluation = _evaluate(mdp, layered, probs, 0.0)
        candidate = (evaluation.value, evaluation.violation, probs, multiplier)
        feasible = evaluation.violation <= delta + ROUND_OFF
        if _better(candidate, feasible, best):
            best = (*candidate, feasible)
            searched = f"the deterministic candidate {name} (better than the local search over {restarts} restarts)"
    value, violation, probs, lam, feasible = best
    status = FEASIBLE if feasible else NOT_FOUND
    what = (
        "feasible Markov policy"
        if feasible
        else (
            "no feasible Markov policy found (local search; this does not prove that none exists), least-violating one"
        )
    )
    message = (
        f"{what} from {searched}: return {value:.10g}, violation probability {violation:.6g} (delta = "
        f"{delta:g}); the augmented optimum is {augmented.value:.10g}"
    )
    return MarkovChanceResult(
        status=status,
        message=message,
        policy=MarkovPolicy(probs),
        value=value,
        violation_probability=violation,
        delta=delta,
        multiplier=lam,
        optimum=augmented.value,
        relative_gap=relative_gap(augmented.value, value),
        wall_time=time.perf_counter() - start,
        restart_values=np.array(restart_values),
        restart_violations=np.array(restart_violations),
        iterations=iterations,
        seed=int(seed),
    )


def _exact_candidates(mdp: FiniteMDP, layered: LayeredMDP, projection: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """Markov policies ``(H, S, A)`` evaluated exactly besides the local search, so that a feasible one is not
    missed where a cheap one exists: every constant action ("always a"), the Markov projection of the least-violating
    cost-augmented policy (equal to it, hence of least violation over *all* policies, when that policy does not
    look at C_h) and the deterministic policies playing the most likely action of that projection and of the
    augmented optimum's."""
    shape = (mdp.horizon, mdp.n_states, mdp.n_actions)
    eye = np.eye(mdp.n_actions)
    safest = _markov_projection(mdp, safest_policy(layered).policy())
    candidates = [(f"'always action {a}'", np.broadcast_to(eye[a], shape).copy()) for a in range(mdp.n_actions)]
    candidates += [
        ("'Markov projection of the least-violating policy'", safest),
        ("'most likely action of the least-violating policy'", eye[np.argmax(safest, axis=2)]),
        ("'most likely action of the augmented optimum'", eye[np.argmax(projection, axis=2)]),
    ]
    return candidates


def _better(candidate: tuple, candidate_feasible: bool, incumbent: tuple) -> bool:
    """Feasible beats infeasible; among feasible the larger return, among infeasible the smaller violation."""
    incumbent_feasible = incumbent[4]
    if candidate_feasible != incumbent_feasible:
        return candidate_feasible
    return candidate[0] > incumbent[0] if candidate_feasible else candidate[1] < incumbent[1]
