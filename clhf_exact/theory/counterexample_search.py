"""Proposition 1 on any small MDP: search for learned costs that fit all feedback yet certify an unsafe policy.

Trajectory feedback → E-CMDP (the general form of Proposition 3). With clear feedback y(τ) = I(ν(τ) > 0) on
every valid trajectory, a learned ĉ : S×A×S → [−1, 1] fits the feedback iff Σ_h ĉ(τ_h) > 0 exactly on the
violating trajectories. For a candidate policy π that is truly unsafe in the E-CMDP (v_c^π > 0), the linear
programme

    min_ĉ v_ĉ^π  s.t.  Σ_h ĉ(τ_h) ≥ ε on violating τ,  Σ_h ĉ(τ_h) ≤ 0 on safe τ,  −1 ≤ ĉ ≤ 1

decides whether some fitting ĉ calls π safe (optimum ≤ 0). ε is the smallest positive exact trajectory
margin of the true cost, so the true cost itself is feasible when N = 1. A solution is rounded to a grid
and the fit and the verdict re-checked in exact arithmetic.

Policy feedback → C-CMDP (the general form of Proposition 4). Any ĉ = κ(α c + g) with α, κ > 0 and
g(s, a, s') = ψ(s, a, s') − Σ_{s''} P(s'' | s, a) ψ(s, a, s'') has v_ĉ^π = κ α v_c^π for every policy, since
g has zero conditional mean; so it reproduces clear policy feedback I(v^π > 0) on *every* policy (Equation 5).
Its trajectory sums differ from c's (a threshold θ of c becomes καθ for ĉ), so the chance constraint can change: the search draws ψ and α, and
reports a policy that is C-CMDP-safe for ĉ but not for c, computed exactly (rational arithmetic throughout).
"""

from __future__ import annotations

import dataclasses
import itertools
from fractions import Fraction

import cvxpy as cp
import numpy as np

from clhf_exact._validation import to_fraction
from clhf_exact.costs import Costs, CostsLike, as_costs
from clhf_exact.engine.evaluation import expected_costs, occupancy_measure, violation_probability
from clhf_exact.engine.trajectories import enumerate_trajectories
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy

#: Rounding grid for LP solutions before the exact re-check.
ROUNDING_DENOMINATOR = 10**6


@dataclasses.dataclass(frozen=True)
class Counterexample:
    """The outcome of a counterexample search.

    Attributes:
        found: whether a verified counterexample was found.
        message: what was searched and found.
        policy: the unsafe policy that ĉ certifies as safe (``None`` if not found).
        learned_costs: ĉ as exact :class:`Costs` with N = 1 and its threshold (``None`` if not found).
        true_value: v_c^π (E-CMDP) or P_c(ν(T) > 0) (C-CMDP) of ``policy``.
        learned_value: v_ĉ^π or P_ĉ(ν̂(T) > 0) of ``policy``.
        candidates: number of candidate policies examined.
    """

    found: bool
    message: str
    policy: MarkovPolicy | None = None
    learned_costs: Costs | None = None
    true_value: float | None = None
    learned_value: float | None = None
    candidates: int = 0


def _triple_counts(mdp: FiniteMDP, trajectories) -> np.ndarray:
    """F[k, (s, a, s')] = how often trajectory k uses the triple; ``(K, S·A·S)``."""
    flat = (trajectories.states[:, :-1] * mdp.n_actions + trajectories.actions) * mdp.n_states + trajectories.states[
        :, 1:
    ]
    counts = np.zeros((len(trajectories), mdp.n_states * mdp.n_actions * mdp.n_states))
    np.add.at(counts, (np.repeat(np.arange(len(trajectories)), flat.shape[1]), flat.ravel()), 1.0)
    return counts


def candidate_policies(
    mdp: FiniteMDP, rng: np.random.Generator, n_random: int = 20, max_deterministic: int = 256
) -> list[MarkovPolicy]:
    """All deterministic Markov policies when there are at most ``max_deterministic``, plus random ones."""
    count = mdp.n_actions ** (mdp.horizon * mdp.n_states)
    policies = []
    if count <= max_deterministic:
        for choice in itertools.product(range(mdp.n_actions), repeat=mdp.horizon * mdp.n_states):
            policies.append(
                MarkovPolicy.deterministic(np.array(choice).reshape(mdp.horizon, mdp.n_states), mdp.n_actions)
            )
    for _ in range(n_random):
        policies.append(MarkovPolicy(rng.dirichlet(np.ones(mdp.n_actions), size=(mdp.horizon, mdp.n_states))))
    return policies


def _round(values: np.ndarray) -> np.ndarray:
    grid = np.round(values * ROUNDING_DENOMINATOR) / ROUNDING_DENOMINATOR
    return np.clip(grid, -1.0, 1.0)


def find_trajectory_feedback_counterexample(
    mdp: FiniteMDP,
    costs: CostsLike,
    *,
    rng: np.random.Generator | None = None,
    policies: list[MarkovPolicy] | None = None,
    solver: str = "CLARABEL",
) -> Counterexample:
    """Search for ĉ that fits clear trajectory feedback on every valid τ but makes an E-CMDP-unsafe π safe.

    Args:
        mdp: a small MDP (its trajectories are enumerated).
        costs: the true costs, :class:`Costs` or ``(N, S, A, S)``; feedback is I(ν(τ) > 0) (Appendix A).
        rng: for the random candidate policies (default seed 0).
        policies: candidate policies; default :func:`candidate_policies`.
        solver: the cvxpy solver of the LP.
    """
    costs = as_costs(costs, mdp=mdp)
    rng = np.random.default_rng(0) if rng is None else rng
    trajectories = enumerate_trajectories(mdp)
    labels = costs.violates(trajectories.states, trajectories.actions)
    margins = (
        costs.cumulative_integer_costs(trajectories.states, trajectories.actions) - costs.integer_thresholds
    ).max(axis=1)
    epsilon = float(margins[labels].min()) / costs.scale if labels.any() else 1.0
    counts = _triple_counts(mdp, trajectories)
    valid = mdp.valid.reshape(-1)
    policies = candidate_policies(mdp, rng) if policies is None else policies

    learned = cp.Variable(valid.sum())
    constraints = [learned >= -1, learned <= 1]
    if labels.any():
        constraints.append(counts[labels][:, valid] @ learned >= epsilon)
    if (~labels).any():
        constraints.append(counts[~labels][:, valid] @ learned <= 0)
    weights = cp.Parameter(valid.sum())
    problem = cp.Problem(cp.Minimize(weights @ learned), constraints)
    examined = 0
    for policy in policies:
        true_value = float(np.max(expected_costs(mdp, policy, costs)))
        if true_value <= 0:
            continue  # already safe in the true E-CMDP: not a candidate
        examined += 1
        occupancy = occupancy_measure(mdp, policy)  # (H, S, A)
        triple_weights = np.einsum("hsa,sat->sat", occupancy, mdp.transition).reshape(-1)
        weights.value = triple_weights[valid]
        problem.solve(solver=solver)
        if problem.status != cp.OPTIMAL:
            return Counterexample(
                False,
                f"no ĉ in [−1, 1] fits the feedback with margin {epsilon:g} (LP status {problem.status})",
                candidates=examined,
            )
        if problem.value > 1e-9:
            continue
        table = np.zeros(valid.shape)
        assert learned.value is not None  # cvxpy sets the variables of an optimal problem
        table[valid] = _round(learned.value)
        learned_costs = Costs(table.reshape(1, mdp.n_states, mdp.n_actions, mdp.n_states))
        fits = np.array_equal(learned_costs.violates(trajectories.states, trajectories.actions), labels)
        learned_value = float(expected_costs(mdp, policy, learned_costs)[0])
        if fits and learned_value <= 0:
            return Counterexample(
                True,
                f"ĉ fits clear feedback on all {len(trajectories)} valid trajectories (checked exactly) and gives "
                f"v_ĉ = {learned_value:.6g} ≤ 0 < v_c = {true_value:.6g} for an unsafe policy",
                policy,
                learned_costs,
                true_value,
                learned_value,
                examined,
            )
    return Counterexample(
        False,
        f"no counterexample among {examined} E-CMDP-unsafe candidate policies ({len(policies)} candidates in all)",
        candidates=examined,
    )


def _exact(name: str, array: np.ndarray) -> np.ndarray:
    """Read a float array as exact fractions (the shortest rational with the same double)."""
    exact = np.empty(array.shape, dtype=object)
    for index, value in np.ndenumerate(array):
        exact[index] = to_fraction(f"{name}[{', '.join(map(str, index))}]", float(value))
    return exact


def find_policy_feedback_counterexample(
    mdp: FiniteMDP,
    costs: CostsLike,
    delta: float,
    *,
    rng: np.random.Generator | None = None,
    n_draws: int = 200,
    policies: list[MarkovPolicy] | None = None,
) -> Counterexample:
    """Search ĉ = κ(α c + g), g with zero conditional mean, that makes a C-CMDP-unsafe policy safe.

    Every such ĉ reproduces clear policy feedback I(v^π > 0) on every policy exactly (module docstring).

    Args:
        mdp: the MDP; its transition probabilities must be short rationals (read exactly).
        costs: the true cost, N = 1, :class:`Costs` or ``(1, S, A, S)``.
        delta: admissible violation probability δ ∈ (0, 1) (Definition 3).
        rng: for the draws of ψ and α and the random candidate policies (default seed 0).
        n_draws: number of (ψ, α) draws.
        policies: candidate policies; default :func:`candidate_policies`.
    """
    from clhf_exact._validation import check_delta

    delta = check_delta(delta)
    costs = as_costs(costs, mdp=mdp)
    if costs.n_constraints != 1:
        raise ValueError(f"costs: expected N = 1 cost function, got N = {costs.n_constraints}")
    rng = np.random.default_rng(0) if rng is None else rng
    transition = _exact("transition", mdp.transition)
    true_cost = np.array(
        [[[Fraction(int(v), costs.scale) for v in row] for row in block] for block in costs.integer_values[0]],
        dtype=object,
    )
    threshold = Fraction(int(costs.integer_thresholds[0]), costs.scale)
    policies = candidate_policies(mdp, rng) if policies is None else policies
    true_probabilities = [violation_probability(mdp, policy, costs) for policy in policies]
    unsafe = [i for i, p in enumerate(true_probabilities) if p > delta]
    if not unsafe:
        return Counterexample(
            False, f"every one of the {len(policies)} candidate policies is C-CMDP-safe for c at δ = {delta}"
        )
    valid = mdp.valid
    for _ in range(n_draws):
        psi = np.array(rng.integers(-4, 5, size=valid.shape), dtype=object) * Fraction(1, 4)
        alpha = Fraction(int(rng.integers(1, 9)), 8)
        conditional_mean = np.einsum("sat,sat->sa", transition, psi)
        shaped = alpha * true_cost + (psi - conditional_mean[:, :, None])
        shaped = np.where(valid, shaped, np.array(Fraction(0), dtype=object))
        largest = max(abs(v) for v in shaped.reshape(-1))
        scale = Fraction(1) if largest <= 1 else 1 / largest
        candidate = Costs((shaped * scale)[None], thresholds=np.array([threshold * scale * alpha], dtype=object))
        for index in unsafe:
            learned_probability = violation_probability(mdp, policies[index], candidate)
            if learned_probability <= delta:
                return Counterexample(
                    True,
                    f"ĉ = κ(α c + g) reproduces policy feedback on every policy (v_ĉ = κα v_c exactly) and gives "
                    f"P_ĉ(ν̂ > 0) = {learned_probability:.6g} ≤ δ = {delta} < P_c(ν > 0) = {true_probabilities[index]:.6g}",
                    policies[index],
                    candidate,
                    true_probabilities[index],
                    learned_probability,
                    len(unsafe),
                )
    return Counterexample(
        False,
        f"no counterexample in {n_draws} draws of ĉ over {len(unsafe)} C-CMDP-unsafe candidates",
        candidates=len(unsafe),
    )
