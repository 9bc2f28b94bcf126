"""The exact Lagrangian-dual path for the C-CMDP (Definition 3): backward induction plus a 1-D search on λ.

The C-CMDP on the cost-augmented layered MDP (:mod:`clhf_exact.augmented`) is a linear programme over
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
either both lines are optimal there (λ* found) or the optimal policy there is a new envelope line, which
replaces one of the two. Every step adds a vertex of the envelope, so the search ends after finitely many
backward passes, typically a handful.

Ties between actions decide which optimal policy backward induction returns, and the search needs the two
extreme ones at λ: the least-violating and the most-violating among the maximisers of r − λ·I(violation).
That is a lexicographic backward induction (maximise the primary objective; among actions within
:data:`TIE_TOLERANCE` of the best, optimise the secondary one), exact for finite-horizon MDPs.

A mixture of two policies is returned as one cost-augmented policy π_h(a | s, C_h): the mixture's
occupancy measure x_h(node, a) = w·d⁺_h(node)π⁺ + (1 − w)·d⁻_h(node)π⁻ satisfies the same flow equations,
so normalising it per node gives a Markov policy on the augmented state with exactly this occupancy, hence
the mixed return and the mixed violation probability (both linear in the occupancy).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from clhf_exact.augmented import LayeredMDP
from clhf_exact.evaluation import node_distribution
from clhf_exact.policy import AugmentedPolicy

#: Relative tolerance under which two action values count as tied in backward induction (relative to the
#: scale max(1, H·max|r|) + λ of the values); float round-off over H layers is ~1e-14 of that scale.
TIE_TOLERANCE = 1e-11
#: Absolute tolerance on violation probabilities when classifying a policy as feasible (p ≤ δ + tol).
VIOLATION_TOLERANCE = 1e-12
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


@dataclasses.dataclass(frozen=True, eq=False)
class DualSolution:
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
        iterations: number of backward-induction passes.
    """

    policy: AugmentedPolicy
    value: float
    violation_probability: float
    lam: float
    dual_value: float
    weight: float
    low: GreedyPolicy
    high: GreedyPolicy
    iterations: int


def _backward(layered: LayeredMDP, primary: tuple[float, float], secondary: tuple[float, float],
              lam: float) -> GreedyPolicy:
    """Lexicographic backward induction on the layered MDP.

    Objectives are a·R + b·P with R the return-to-go and P the violation-probability-to-go, given as
    ``(a, b)`` pairs; the primary one is maximised, and among actions within the tie tolerance of the
    primary optimum the secondary one is maximised (first such action on exact ties).
    """
    n_actions = layered.mdp.n_actions
    reward_scale = max(1.0, layered.horizon * float(np.max(np.abs(layered.mdp.expected_reward))))
    tolerance = TIE_TOLERANCE * (abs(primary[0]) * reward_scale + abs(primary[1]))
    # Column 0: return-to-go R; column 1: violation-probability-to-go P, both of the policy being built.
    to_go = np.column_stack([np.zeros(layered.layers[-1].size), layered.violated.astype(np.float64)])
    actions = [None] * layered.horizon
    for h in range(layered.horizon - 1, -1, -1):
        n_nodes = layered.layers[h].size
        successors = layered.transitions[h] @ to_go
        q_return = layered.expected_reward(h) + successors[:, 0].reshape(n_nodes, n_actions)
        q_violation = successors[:, 1].reshape(n_nodes, n_actions)
        q_primary = primary[0] * q_return + primary[1] * q_violation
        candidates = q_primary >= q_primary.max(axis=1, keepdims=True) - tolerance
        q_secondary = np.where(candidates, secondary[0] * q_return + secondary[1] * q_violation, -np.inf)
        chosen = np.argmax(q_secondary, axis=1)
        rows = np.arange(n_nodes)
        to_go = np.column_stack([q_return[rows, chosen], q_violation[rows, chosen]])
        actions[h] = chosen.astype(np.int64)
        actions[h].setflags(write=False)
    value, violation = np.asarray(layered.initial, dtype=np.float64) @ to_go
    return GreedyPolicy(layered, float(lam), tuple(actions), float(value), float(violation))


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
    sign = -1.0 if tie == LESS_VIOLATION else 1.0
    return _backward(layered, (1.0, -lam), (0.0, sign), lam)


def safest_policy(layered: LayeredMDP) -> GreedyPolicy:
    """A deterministic policy of least violation probability, and of largest return among those.

    Its ``violation_probability`` is min_π P^π(ν(T) > 0) over all history-dependent policies (the λ → ∞
    end of the dual path), exact up to float round-off.
    """
    return _backward(layered, (0.0, -1.0), (1.0, 0.0), np.inf)


def infeasible_message(delta: float, smallest: float) -> str:
    """The error message for a chance constraint that no policy satisfies."""
    return (
        f"delta: the chance constraint P(ν(T) > 0) <= delta is infeasible for delta = {delta!r}: "
        f"the smallest achievable violation probability is {smallest:.12g}; expected delta >= {smallest:.12g}"
    )


def mix(low: GreedyPolicy, high: GreedyPolicy, weight: float) -> AugmentedPolicy:
    """One cost-augmented policy whose occupancy is (1 − w)·occupancy(low) + w·occupancy(high).

    Nodes neither policy reaches play ``low``'s action.
    """
    layered = low.layered
    eye = np.eye(layered.mdp.n_actions)
    low_nodes = node_distribution(layered, low.policy())
    high_nodes = node_distribution(layered, high.policy())
    tables = []
    for h in range(layered.horizon):
        low_table, high_table = eye[low.actions[h]], eye[high.actions[h]]
        flow = (1.0 - weight) * low_nodes[h][:, None] * low_table + weight * high_nodes[h][:, None] * high_table
        mass = flow.sum(axis=1, keepdims=True)
        tables.append(np.where(mass > 0, flow / np.where(mass > 0, mass, 1.0), low_table))
    return AugmentedPolicy(layered, tuple(tables))


def solve_dual(layered: LayeredMDP, delta: float, *, max_iterations: int = MAX_ITERATIONS) -> DualSolution:
    """The C-CMDP optimum max_π v_r^π s.t. P^π(ν(T) > 0) ≤ δ by the Lagrangian-dual breakpoint search.

    Args:
        layered: the cost-augmented layered MDP (``collapse=True`` is exact and smaller).
        delta: δ ∈ [0, 1].
        max_iterations: limit on the breakpoint search steps.

    Raises:
        ValueError: if δ is below the smallest achievable violation probability (stated in the message).
    """
    low = lagrangian_policy(layered, 0.0, tie=LESS_VIOLATION)
    passes = 1
    if low.violation_probability <= delta + VIOLATION_TOLERANCE:
        return DualSolution(low.policy(), low.value, low.violation_probability, 0.0, low.value, 0.0, low, low, passes)
    feasible = safest_policy(layered)
    passes += 1
    if feasible.violation_probability > delta + VIOLATION_TOLERANCE:
        raise ValueError(infeasible_message(delta, feasible.violation_probability))
    infeasible = low
    for _ in range(max_iterations):
        spread = infeasible.violation_probability - feasible.violation_probability
        if spread <= VIOLATION_TOLERANCE:
            # Both lines lie within the tolerance of δ (δ at the safest violation, up to round-off): the
            # feasible one is optimal, and any λ past the crossing is a dual optimum.
            lam = feasible.lam if np.isfinite(feasible.lam) else infeasible.lam
            low = high = feasible
            break
        lam = max(0.0, (infeasible.value - feasible.value) / spread)
        less = lagrangian_policy(layered, lam, tie=LESS_VIOLATION)
        more = lagrangian_policy(layered, lam, tie=MORE_VIOLATION)
        passes += 2
        if less.violation_probability > delta + VIOLATION_TOLERANCE:
            infeasible = less
        elif more.violation_probability < delta - VIOLATION_TOLERANCE:
            feasible = more
        else:
            low, high = less, more
            break
    else:
        raise RuntimeError(
            f"solve_dual: the breakpoint search did not end within max_iterations={max_iterations} steps "
            f"(violations of the last two envelope lines {feasible.violation_probability!r} and "
            f"{infeasible.violation_probability!r}, delta = {delta!r})"
        )
    spread = high.violation_probability - low.violation_probability
    weight = float(np.clip((delta - low.violation_probability) / spread, 0.0, 1.0)) if spread > 0 else 0.0
    value = (1.0 - weight) * low.value + weight * high.value
    violation = (1.0 - weight) * low.violation_probability + weight * high.violation_probability
    dual_value = lam * delta + (low.value - lam * low.violation_probability)
    policy = mix(low, high, weight) if weight > 0 else low.policy()
    return DualSolution(policy, float(value), float(violation), float(lam), float(dual_value), weight,
                        low, high, passes)
