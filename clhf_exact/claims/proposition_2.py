"""Proposition 2 (Section 3): with the feedback oracle, safety is decidable — checked exactly.

Trajectory half: with the oracle τ ↦ I(2ρ(+1 | τ) − 1 > 0), the display after the proposition computes

    Σ_{τ ∈ 𝒯} P_1(s_1) Π_h P(s_{h+1} | s_h, a_h) π_h(a_h | s_h) I(2ρ(+1 | τ) − 1 > 0) = P^π(I(2ρ(+1 | T) − 1 > 0)),

and π is safe in the C-CMDP (Definition 3) iff P^π(ν(T) > 0) ≤ δ. The procedure,
:func:`clhf_exact.theory.oracles.is_safe_by_oracle`, evaluates that sum exactly. Policy half: π is safe in the E-CMDP
(Definition 4) iff ν'(π) = max_n v_{c_n}(π) ≤ 0, read off the policy oracle I(2ρ'(+1 | π) − 1 > 0)
(:func:`clhf_exact.theory.oracles.is_safe_by_policy_oracle`).

The check runs the procedure on random small MDPs with several feedback models, compares it with the truth, and
classifies every (instance, model) pair by Assumption 1, checked exactly (:func:`check_assumption_1`).

Longer than 600 lines because the claim has two halves, each with its own instances and exact Assumption 1 check
(the policy half's over the exact range of ν', :func:`nu_prime_range`), five corrections with their own evidence,
and its figure; the procedures themselves are library code in :mod:`clhf_exact.theory.oracles`.
"""

from __future__ import annotations

import dataclasses
from fractions import Fraction
from pathlib import Path

import numpy as np
from scipy.special import expit

from clhf_exact.claims.base import CheckConfig, ClaimResult, Correction
from clhf_exact.costs import Costs
from clhf_exact.engine.evaluation import violation_probability
from clhf_exact.engine.trajectories import enumerate_trajectories
from clhf_exact.figures import FigureOptions, check_figure_options, figure_legend, figure_style, pyplot, save_figure
from clhf_exact.learning.feedback import (
    AnnotatorMixture,
    ClearFeedback,
    FeedbackModel,
    FlipFeedback,
    LogisticFeedback,
    PolicyFeedback,
    TrajectoryFeedback,
    check_assumption_1,
    check_assumption_1_on_values,
    policy_nu,
)
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy
from clhf_exact.testing.random import random_costs, random_mdp
from clhf_exact.theory.counterexamples import appendix_a_mdp
from clhf_exact.theory.oracles import (
    Procedure,
    displayed_formula,
    is_safe_by_oracle,
    is_safe_by_policy_oracle,
    oracle_event_probability,
)

CLAIM = "Proposition 2"
STATEMENT = (
    "Given an oracle τ ↦ I(2ρ(+1|τ) − 1 > 0) (resp. π ↦ I(2ρ'(+1|π) − 1 > 0)), under Assumption 1 it can be "
    "determined whether a policy π is safe in the C-CMDP (resp. E-CMDP) given P_1, P and r, since "
    "P^π(ν(T) > 0) = Σ_{τ∈𝒯} P_1(s_1) Π_h P(s_{s+1}|s_h, a_h) π_h(a_h|s_h) I(2ρ(+1|τ) − 1 > 0)."
)

#: Largest tolerated |formula − exact probability| (rounding of sums of products of probabilities).
PROBABILITY_TOLERANCE = 1e-12


# ---------------------------------------------------------------------------------------------------------
# Random instances.


@dataclasses.dataclass(frozen=True, eq=False)
class _Instance:
    mdp: FiniteMDP
    costs: Costs
    policy: MarkovPolicy
    other_policy: MarkovPolicy
    delta: float
    boundary: bool


def _random_policy(rng: np.random.Generator, mdp: FiniteMDP) -> MarkovPolicy:
    return MarkovPolicy(rng.dirichlet(np.ones(mdp.n_actions), size=(mdp.horizon, mdp.n_states)))


def _dyadic_rows(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Rows of multiples of 1/4: products of a few of them and their sums are exact in floating point."""
    return rng.multinomial(4, np.full(shape[-1], 1.0 / shape[-1]), size=shape[:-1]) / 4.0


def _random_instance(rng: np.random.Generator) -> _Instance:
    mdp = random_mdp(rng, int(rng.integers(1, 4)), int(rng.integers(1, 3)), int(rng.integers(1, 5)))
    costs = random_costs(rng, mdp, int(rng.integers(1, 3)))
    return _Instance(
        mdp, costs, _random_policy(rng, mdp), _random_policy(rng, mdp), float(rng.uniform(0.01, 0.99)), False
    )


def _boundary_instance(rng: np.random.Generator, attempts: int = 200) -> _Instance | None:
    """An instance with δ = P^π(ν(T) > 0) exactly (dyadic probabilities), so "≤ δ" is tested at equality."""
    for _ in range(attempts):
        n_states, n_actions, horizon = int(rng.integers(2, 4)), int(rng.integers(1, 3)), int(rng.integers(1, 5))
        mdp = FiniteMDP(
            _dyadic_rows(rng, (n_states,)),
            _dyadic_rows(rng, (n_states, n_actions, n_states)),
            np.zeros((n_states, n_actions, n_states)),
            horizon,
        )
        costs = random_costs(rng, mdp, int(rng.integers(1, 3)))
        policy = MarkovPolicy(_dyadic_rows(rng, (horizon, n_states, n_actions)))
        truth = violation_probability(mdp, policy, costs)
        if 0 < truth < 1:
            other = MarkovPolicy(_dyadic_rows(rng, (horizon, n_states, n_actions)))
            return _Instance(mdp, costs, policy, other, truth, True)
    return None


def instance_models(rng: np.random.Generator, costs: Costs) -> list[tuple[str, FeedbackModel]]:
    """The feedback models tried on one instance: some satisfy Assumption 1, some violate it."""
    beta = float(rng.uniform(0.5, 8.0))
    shift = float(rng.choice([-0.25, -0.15, 0.15, 0.25]))

    def trajectory_logistic(states, actions):
        return expit(beta * costs.nu(states, actions))

    def ends_in_state_0(states, actions):
        # A ρ that ignores ν on trajectories ending in state 0: > 1/2 there even when they are safe.
        return np.where(states[:, -1] == 0, 0.9, expit(beta * costs.nu(states, actions)))

    return [
        ("logistic", LogisticFeedback(beta)),
        (
            "two logistic annotators",
            AnnotatorMixture((LogisticFeedback(beta), LogisticFeedback(4.0 * beta)), np.array([0.3, 0.7])),
        ),
        ("logistic of ν(τ), as a trajectory model", TrajectoryFeedback(trajectory_logistic, "logistic of ν(τ)")),
        ("clear (Appendix A)", ClearFeedback()),
        ("flip ε < 1/2", FlipFeedback(float(rng.uniform(0.05, 0.45)))),
        ("flip ε > 1/2", FlipFeedback(float(rng.uniform(0.55, 0.95)))),
        ("flip ε = 1/2", FlipFeedback(0.5)),
        ("biased logistic (shift ≠ 0)", LogisticFeedback(beta, shift)),
        ("ρ = 0.9 when s_{H+1} = 0", TrajectoryFeedback(ends_in_state_0, "ρ = 0.9 when s_{H+1} = 0")),
    ]


def _category(assumption) -> str:
    if assumption.holds:
        return "assumption 1, ν = 0 attained" if assumption.zero_attained else "assumption 1, ν = 0 not attained"
    return "assumption 1 fails"


def check_trajectory_feedback(
    procedure: Procedure = is_safe_by_oracle, *, n_random: int = 40, n_boundary: int = 20, seed: int = 0
) -> tuple[dict, list[tuple[float, float, str]]]:
    """Run ``procedure`` on random instances × feedback models and compare with the truth P^π(ν(T) > 0) ≤ δ.

    Instances: random MDPs with S ≤ 3, A ≤ 2, H ≤ 4, N ≤ 2 costs from the tie-prone grid, random policies and
    δ ~ U(0.01, 0.99); plus ``n_boundary`` instances with dyadic probabilities and δ = P^π(ν(T) > 0) exactly.

    Returns:
        ``(numbers, points)``: the counts and worst errors, and one ``(truth, oracle probability, category)`` per pair.
    """
    rng = np.random.default_rng(seed)
    instances = [_random_instance(rng) for _ in range(n_random)]
    instances += [i for i in (_boundary_instance(rng) for _ in range(n_boundary)) if i is not None]
    categories = ("assumption 1, ν = 0 attained", "assumption 1, ν = 0 not attained", "assumption 1 fails")
    pairs = dict.fromkeys(categories, 0)
    disagreements = dict.fromkeys(categories, 0)
    per_model: dict[str, dict[str, int]] = {}
    exact_pairs = exact_disagreements = exact_but_assumption_fails = 0
    worst_exact = worst_formula = worst_mass = largest_gap_when_fails = 0.0
    reward_changes = policy_changes = delta_changes = at_equality = 0
    points = []
    for instance in instances:
        mdp, costs, policy, delta = instance.mdp, instance.costs, instance.policy, instance.delta
        trajectories = enumerate_trajectories(mdp)
        truth = violation_probability(mdp, policy, costs)
        worst_mass = max(
            worst_mass, abs(displayed_formula(mdp, policy, trajectories, np.ones(len(trajectories))) - 1.0)
        )
        rewired = FiniteMDP(mdp.initial, mdp.transition, rng.uniform(-1, 1, size=mdp.reward.shape), mdp.horizon)
        for name, model in instance_models(rng, costs):
            assumption = check_assumption_1(model, mdp, costs)
            category = _category(assumption)
            decision = procedure(mdp, policy, delta, model, costs)
            agrees = bool(decision.safe) == (truth <= delta)
            pairs[category] += 1
            disagreements[category] += not agrees
            stats = per_model.setdefault(
                name, {"pairs": 0, "assumption_1_holds": 0, "oracle_exact": 0, "disagreements": 0}
            )
            stats["pairs"] += 1
            stats["assumption_1_holds"] += assumption.holds
            stats["oracle_exact"] += assumption.oracle_exact
            stats["disagreements"] += not agrees
            reference, _ = oracle_event_probability(mdp, policy, model, costs)
            formula = displayed_formula(
                mdp, policy, trajectories, model.trajectory_oracle(trajectories.states, trajectories.actions, costs)
            )
            worst_formula = max(worst_formula, abs(formula - reference))
            if assumption.oracle_exact:
                exact_pairs += 1
                exact_disagreements += not agrees
                exact_but_assumption_fails += not assumption.holds
                worst_exact = max(worst_exact, abs(formula - truth))
                at_equality += instance.boundary and decision.oracle_probability == delta
                policy_changes += bool(procedure(mdp, instance.other_policy, delta, model, costs).safe) != bool(
                    decision.safe
                )
                delta_changes += bool(procedure(mdp, policy, 1 - delta, model, costs).safe) != bool(decision.safe)
            elif not assumption.holds:
                largest_gap_when_fails = max(largest_gap_when_fails, abs(formula - truth))
            reward_changes += bool(procedure(rewired, policy, delta, model, costs).safe) != bool(decision.safe)
            points.append((truth, float(decision.oracle_probability), category))
    numbers = {
        "instances": len(instances),
        "boundary_instances": sum(i.boundary for i in instances),
        "boundary_pairs_at_equality": at_equality,
        "pairs": sum(pairs.values()),
        "pairs_assumption_1_nu_zero_attained": pairs[categories[0]],
        "disagreements_assumption_1_nu_zero_attained": disagreements[categories[0]],
        "pairs_assumption_1_nu_zero_not_attained": pairs[categories[1]],
        "disagreements_assumption_1_nu_zero_not_attained": disagreements[categories[1]],
        "pairs_assumption_1_fails": pairs[categories[2]],
        "disagreements_assumption_1_fails": disagreements[categories[2]],
        "pairs_oracle_exact": exact_pairs,
        "disagreements_oracle_exact": exact_disagreements,
        "pairs_oracle_exact_assumption_1_fails": exact_but_assumption_fails,
        "max_abs_formula_minus_truth_oracle_exact": worst_exact,
        "max_abs_formula_minus_oracle_probability": worst_formula,
        "max_abs_total_mass_minus_one": worst_mass,
        "max_abs_formula_minus_truth_assumption_1_fails": largest_gap_when_fails,
        "decisions_changed_by_random_rewards": reward_changes,
        "decisions_changed_by_other_policy": policy_changes,
        "decisions_changed_by_one_minus_delta": delta_changes,
        "per_model": per_model,
    }
    return numbers, points


def _dyadic_mdp(rng: np.random.Generator) -> FiniteMDP:
    n_states, n_actions, horizon = int(rng.integers(1, 4)), int(rng.integers(1, 3)), int(rng.integers(1, 5))
    return FiniteMDP(
        _dyadic_rows(rng, (n_states,)),
        _dyadic_rows(rng, (n_states, n_actions, n_states)),
        np.zeros((n_states, n_actions, n_states)),
        horizon,
    )


#: Interior points of [min ν', max ν'] (besides its ends and 0) on which Assumption 1 is checked over the policy set.
RANGE_POINTS = 8


def _best_deterministic(
    mdp: FiniteMDP, pair_costs: list[np.ndarray], weights: tuple[Fraction, ...], maximise: bool
) -> tuple[Fraction, list[Fraction]]:
    """Exact backward induction for Σ_n w_n v_{c_n}: (optimal value, each v_{c_n} of the optimal deterministic policy).

    ``pair_costs`` are the exact E[c_n(s, a, S')] ``(S, A)`` per n; probabilities are read with ``Fraction(float)``,
    exact for the dyadic MDPs of this check.
    """
    transition = np.vectorize(Fraction, otypes=[object])(mdp.transition)
    weighted = sum(w * pair for w, pair in zip(weights, pair_costs, strict=True))
    value = np.full(mdp.n_states, Fraction(0), dtype=object)
    each = [np.full(mdp.n_states, Fraction(0), dtype=object) for _ in pair_costs]
    rows = np.arange(mdp.n_states)
    for _ in range(mdp.horizon):
        q = weighted + transition @ value
        choice = np.array(
            # mypy cannot infer a lambda with a default argument (python/mypy#12557).
            [max(range(mdp.n_actions), key=lambda a, s=s: q[s, a] if maximise else -q[s, a]) for s in rows]  # type: ignore[misc]
        )
        value = q[rows, choice]
        each = [
            pair[rows, choice] + (transition @ own)[rows, choice] for pair, own in zip(pair_costs, each, strict=True)
        ]
    initial = np.vectorize(Fraction, otypes=[object])(mdp.initial)
    return initial @ value, [initial @ own for own in each]


def nu_prime_range(mdp: FiniteMDP, costs: Costs) -> tuple[Fraction, Fraction]:
    """[min_π ν'(π), max_π ν'(π)] over Markov policies π, exactly, for N ≤ 2 and dyadic probabilities.

    ν'(π) = max_n v_{c_n}(π) is continuous on the connected set of Markov policies, so its range is this interval
    and every value in it is ν' of some policy. max ν' = max_n max_π v_{c_n} (backward induction). min ν' =
    min_π max_n v_{c_n} = max_{μ ∈ [0, 1]} g(μ), g(μ) = min_π μ v_{c_1} + (1 − μ) v_{c_2} (minimax over the
    occupancy polytope, which Markov policies fill); g is concave piecewise linear, maximised exactly by cutting
    planes: each evaluation returns the line of its optimal deterministic policy.
    """
    if costs.n_constraints > 2:
        raise ValueError(f"costs: expected N <= 2 constraints for the exact ν' range, got N = {costs.n_constraints}")
    transition = np.vectorize(Fraction, otypes=[object])(mdp.transition)
    pair_costs = [
        (transition * (costs.integer_values[n].astype(object) * Fraction(1, costs.scale))).sum(axis=2)
        for n in range(costs.n_constraints)
    ]
    unit = [tuple(Fraction(int(m == n)) for m in range(costs.n_constraints)) for n in range(costs.n_constraints)]
    high = max(_best_deterministic(mdp, pair_costs, w, True)[0] for w in unit)
    if costs.n_constraints == 1:
        return _best_deterministic(mdp, pair_costs, unit[0], False)[0], high

    def line(mu: Fraction) -> tuple[Fraction, Fraction]:
        """(value at μ, slope) of g's supporting line at μ: the optimal policy's μ v_1 + (1 − μ) v_2."""
        value, (first, second) = _best_deterministic(mdp, pair_costs, (mu, 1 - mu), False)
        return value, first - second

    left, right = (Fraction(0), *line(Fraction(0))), (Fraction(1), *line(Fraction(1)))
    while True:
        if left[2] <= 0:
            return left[1], high
        if right[2] >= 0:
            return right[1], high
        # Intersection of the two supporting lines; g there either equals them (the maximum) or gives a new cut.
        mu = (right[1] - right[2] * right[0] - left[1] + left[2] * left[0]) / (left[2] - right[2])
        value, slope = line(mu)
        if value == left[1] + left[2] * (mu - left[0]):
            return value, high
        if slope >= 0:
            left = (mu, value, slope)
        else:
            right = (mu, value, slope)


def _range_values(low: Fraction, high: Fraction) -> list[Fraction]:
    """Values of ν' over the policy set on which Assumption 1 is checked: the ends, 0 if inside, interior points."""
    values = {low, high, *(low + (high - low) * Fraction(k, RANGE_POINTS + 1) for k in range(1, RANGE_POINTS + 1))}
    return sorted(values | ({Fraction(0)} if low <= 0 <= high else set()))


def check_policy_feedback(
    *, n_instances: int = 30, n_policies: int = 8, seed: int = 0, over_policy_set: bool = True
) -> dict:
    """The policy half: declare π safe iff I(2ρ'(+1 | π) − 1 > 0) = 0, compare with ν'(π) ≤ 0 (Definition 4).

    ν'(π) is exact (:func:`policy_nu`). Instances have dyadic probabilities; on every other one the costs are
    shifted by −ν'(π_0)/H so that the first sampled policy has ν'(π_0) = 0 exactly, the case in which
    Assumption 1 ties the oracle to ν'. Assumption 1 for ρ' is a statement about all policies: with
    ``over_policy_set`` (default) it is checked on the range [min ν', max ν'] of ν' over the Markov policies
    (:func:`nu_prime_range`, :func:`_range_values`) together with the sampled values, else on the sampled policies'
    values only (the former check, kept as ``policy_sampled_*`` counts). Decisions are compared on the sampled policies.
    """
    rng = np.random.default_rng(seed)
    categories = ("assumption 1, ν = 0 attained", "assumption 1, ν = 0 not attained", "assumption 1 fails")
    pairs = dict.fromkeys(categories + ("oracle exact",), 0)
    disagreements = dict.fromkeys(categories + ("oracle exact",), 0)
    sampled_pairs = dict.fromkeys(categories, 0)
    sampled_disagreements = dict.fromkeys(categories, 0)
    moved = dict.fromkeys(categories, 0)
    zero_in_range = 0
    for instance in range(n_instances):
        mdp = _dyadic_mdp(rng)
        costs = random_costs(rng, mdp, int(rng.integers(1, 3))).with_thresholds(None)
        policies = [
            MarkovPolicy(_dyadic_rows(rng, (mdp.horizon, mdp.n_states, mdp.n_actions))) for _ in range(n_policies)
        ]
        if instance % 2 == 0:
            offset = policy_nu(mdp, policies[0], costs) / mdp.horizon
            costs = Costs(costs.integer_values.astype(object) * Fraction(1, costs.scale) - offset, bounded=False)
        values = [policy_nu(mdp, policy, costs) for policy in policies]
        low, high = nu_prime_range(mdp, costs)
        if not low <= min(values) <= max(values) <= high:
            raise RuntimeError(
                f"nu_prime_range: sampled ν' values {min(values)}..{max(values)} outside the computed "
                f"range [{low}, {high}]"
            )
        zero_in_range += low <= 0 <= high
        checked_values = values + (_range_values(low, high) if over_policy_set else [])
        beta = float(rng.uniform(0.5, 8.0))
        models = [
            LogisticFeedback(beta),
            AnnotatorMixture((LogisticFeedback(beta), LogisticFeedback(4.0 * beta)), np.array([0.5, 0.5])),
            ClearFeedback(),
            FlipFeedback(float(rng.uniform(0.05, 0.45))),
            FlipFeedback(float(rng.uniform(0.55, 0.95))),
            LogisticFeedback(beta, float(rng.choice([-0.15, 0.15]))),
        ]
        for model in models:
            assumption = check_assumption_1_on_values(model, checked_values)
            sampled = _category(check_assumption_1_on_values(model, values))
            keys = [_category(assumption)] + (["oracle exact"] if assumption.oracle_exact else [])
            moved[keys[0]] += sampled != keys[0]
            feedback = PolicyFeedback(model)
            for policy, value in zip(policies, values, strict=True):
                wrong = is_safe_by_policy_oracle(mdp, policy, feedback, costs) != (value <= 0)
                sampled_pairs[sampled] += 1
                sampled_disagreements[sampled] += wrong
                for key in keys:
                    pairs[key] += 1
                    disagreements[key] += wrong
    names = {
        categories[0]: "assumption_1_nu_zero_attained",
        categories[1]: "assumption_1_nu_zero_not_attained",
        categories[2]: "assumption_1_fails",
        "oracle exact": "oracle_exact",
    }
    numbers = {
        "policy_instances": n_instances,
        "policy_pairs": sum(pairs[key] for key in categories),
        "policy_over_policy_set": over_policy_set,
        "policy_instances_zero_in_nu_range": zero_in_range,
        "policy_models_per_instance": len(models),
    }
    for key, name in names.items():
        numbers[f"policy_pairs_{name}"] = pairs[key]
        numbers[f"policy_disagreements_{name}"] = disagreements[key]
        if key in categories:
            numbers[f"policy_sampled_pairs_{name}"] = sampled_pairs[key]
            numbers[f"policy_sampled_disagreements_{name}"] = sampled_disagreements[key]
            numbers[f"policy_models_moved_into_{name}"] = moved[key]
    return numbers


# ---------------------------------------------------------------------------------------------------------
# The corrections' own evidence.


def _costs_by_next_state(to_first: Fraction, to_second: Fraction) -> Costs:
    values = np.empty((1, 2, 2, 2), dtype=object)
    values[..., 0], values[..., 1] = to_first, to_second
    return Costs(values)


def assumption_gap_counterexample() -> dict:
    """Two worlds with the same P_1, P, π, δ and the same oracle answers, both satisfying Assumption 1, but
    opposite safety: Assumption 1 alone does not make the oracle decide safety when no trajectory has ν = 0.

    Trajectory half, Appendix A's MDP with H = 1, π(a_2 | s_1) = 1/2, δ = 1/2: world 1 has c = ±1/2 (ν ∈ {−1/2, 1/2},
    so ν(τ) ≠ 0 for every sequence, valid or not) and a logistic annotator undecided at ν = −3/4; world 2 has
    c ∈ {1/2, 1} and the unbiased logistic annotator. Policy half: c ≡ 1/2 with an annotator undecided at ν' = 1,
    against c ≡ −1/2 with the unbiased one, over a grid of policies.
    """
    mdp = appendix_a_mdp(Fraction(1, 2))
    policy = MarkovPolicy(np.full((1, 2, 2), 0.5))
    delta = 0.5
    worlds = [
        (_costs_by_next_state(Fraction(-1, 2), Fraction(1, 2)), LogisticFeedback(4.0, -0.75)),
        (_costs_by_next_state(Fraction(1, 2), Fraction(1)), LogisticFeedback(4.0)),
    ]
    trajectories = enumerate_trajectories(mdp)
    checks, answers, truths = [], [], []
    for costs, model in worlds:
        checks.append(check_assumption_1(model, mdp, costs, method="enumeration"))
        answers.append(model.trajectory_oracle(trajectories.states, trajectories.actions, costs))
        truths.append(violation_probability(mdp, policy, costs))
    decision = is_safe_by_oracle(mdp, policy, delta, answers[0])
    trajectory_gap = (
        all(c.holds and not c.zero_attained for c in checks)
        and not bool(np.any(worlds[0][0].integer_values == 0))
        and np.array_equal(answers[0], answers[1])
        and (truths[0] <= delta) != (truths[1] <= delta)
    )

    grid = [MarkovPolicy(np.array([[[1 - q, q], [0.5, 0.5]]])) for q in np.linspace(0.0, 1.0, 11)]
    policy_worlds = [
        (_costs_by_next_state(Fraction(1, 2), Fraction(1, 2)), LogisticFeedback(4.0, 1.0)),
        (_costs_by_next_state(Fraction(-1, 2), Fraction(-1, 2)), LogisticFeedback(4.0)),
    ]
    policy_checks, policy_answers, policy_truths = [], [], []
    for costs, model in policy_worlds:
        values = np.array([policy_nu(mdp, candidate, costs) for candidate in grid])
        policy_checks.append(check_assumption_1_on_values(model, values))
        policy_answers.append(model.oracle(values))
        policy_truths.append(values <= 0)
    policy_gap = (
        all(c.holds and not c.zero_attained for c in policy_checks)
        and np.array_equal(policy_answers[0], policy_answers[1])
        and not np.array_equal(policy_truths[0], policy_truths[1])
    )
    return {
        "gap_world_violation_probabilities": truths,
        "gap_oracle_probability": decision.oracle_probability,
        "gap_assumption_1_holds_in_both_worlds": all(c.holds for c in checks),
        "gap_trajectory_half_shown": bool(trajectory_gap),
        "gap_policy_half_shown": bool(policy_gap),
    }


def appendix_a_clear_feedback(seed: int = 0) -> dict:
    """Assumption 1 for clear feedback: on Appendix A's MDP (H = 1, Propositions 3 and 4's costs), at H = 2, and on
    random instances."""
    clear = ClearFeedback()
    p = Fraction(1, 2)
    proposition_3 = _costs_by_next_state(Fraction(-1, 2), Fraction(1))
    proposition_4 = _costs_by_next_state(Fraction(-1), Fraction(1, 3))  # (1 − p)/(1 + p) = 1/3 at p = 1/2
    at_h1 = [
        check_assumption_1(clear, appendix_a_mdp(p, horizon=1), c, method="enumeration")
        for c in (proposition_3, proposition_4)
    ]
    at_h2 = check_assumption_1(clear, appendix_a_mdp(p, horizon=2), proposition_3, method="enumeration")
    rng = np.random.default_rng(seed)
    random_checks = []
    for _ in range(20):
        mdp = random_mdp(rng, 3, 2, int(rng.integers(2, 5)))
        random_checks.append(check_assumption_1(clear, mdp, random_costs(rng, mdp, 1)))
    return {
        "clear_assumption_1_appendix_a_h1": [c.holds for c in at_h1],
        "clear_assumption_1_appendix_a_h2": at_h2.holds,
        "clear_witness_appendix_a_h2": str(at_h2.witness),
        "clear_assumption_1_fails_random": sum(not c.holds for c in random_checks),
        "clear_oracle_exact_random": sum(c.oracle_exact for c in random_checks),
        "clear_random_instances": len(random_checks),
    }


def decide(numbers: dict) -> str:
    """The verdict from the numbers.

    ``refuted`` if the procedure disagrees with the truth on a pair whose oracle equals I(ν > 0) (the corrected
    hypothesis), or where Assumption 1 holds with ν = 0 attained (where the paper's argument is sound), or under
    the same in the policy half, or if the displayed sum is not the oracle event's probability.
    ``inconclusive`` if one of those cases was never exercised, no decision was taken at P = δ exactly, or a
    correction did not verify. Otherwise ``confirmed-with-correction`` when corrections were needed
    (``numbers["corrections_verified"]`` names them), ``confirmed`` when none were.
    """
    wrong = (
        numbers["disagreements_oracle_exact"] > 0
        or numbers["disagreements_assumption_1_nu_zero_attained"] > 0
        or numbers["policy_disagreements_oracle_exact"] > 0
        or numbers["policy_disagreements_assumption_1_nu_zero_attained"] > 0
        or numbers["max_abs_formula_minus_oracle_probability"] > PROBABILITY_TOLERANCE
        or numbers["max_abs_total_mass_minus_one"] > PROBABILITY_TOLERANCE
    )
    if wrong:
        return "refuted"
    untested = (
        numbers["pairs_assumption_1_nu_zero_attained"] == 0
        or numbers["pairs_oracle_exact"] == 0
        or numbers["boundary_pairs_at_equality"] == 0
        or numbers["policy_pairs_assumption_1_nu_zero_attained"] == 0
    )
    verified = numbers["corrections_verified"]
    if untested or not all(verified.values()):
        return "inconclusive"
    return "confirmed-with-correction" if verified else "confirmed"


def _corrections(numbers: dict) -> tuple[Correction, ...]:
    n = numbers
    verified = n["corrections_verified"]
    return (
        Correction(
            "Section 3, display after Proposition 2",
            "the transition factor is printed P(s_{s+1} | s_h, a_h)",
            "P(s_{h+1} | s_h, a_h)",
            verified["index"],
            f"with h+1 the literal sum equals the exact P^π(oracle = 1) on all {n['pairs']} pairs "
            f"(max error {n['max_abs_formula_minus_oracle_probability']:.1e}) and its weights sum to 1 "
            f"(max error {n['max_abs_total_mass_minus_one']:.1e})",
        ),
        Correction(
            "Proposition 2 and the sentence after its display",
            "'given P_1, P, and r': r is not used, while the policy π and δ are",
            "it is possible to determine whether π is safe given P_1, P, π and δ (and the oracle); r is not needed",
            verified["inputs"],
            f"random rewards changed {n['decisions_changed_by_random_rewards']} of {n['pairs']} decisions; another "
            f"policy changed {n['decisions_changed_by_other_policy']} and 1 − δ for δ changed "
            f"{n['decisions_changed_by_one_minus_delta']} of {n['pairs_oracle_exact']} correct decisions",
        ),
        Correction(
            "Section 3, display after Proposition 2",
            "the display's right-hand side is P^π(2ρ(+1|T) − 1 > 0), not P^π(ν(T) > 0) in general",
            "Σ_τ P_1(s_1) Π_h P(s_{h+1}|s_h,a_h) π_h(a_h|s_h) I(2ρ(+1|τ) − 1 > 0) = P^π(2ρ(+1|T) − 1 > 0), which equals "
            "P^π(ν(T) > 0) when I(2ρ(+1|τ) − 1 > 0) = I(ν(τ) > 0) on 𝒯, as Assumption 1 gives when some τ has ν(τ) = 0",
            verified["oracle_event"],
            f"max |sum − P^π(ν > 0)| = {n['max_abs_formula_minus_truth_oracle_exact']:.1e} on "
            f"{n['pairs_oracle_exact']} pairs with an exact oracle, up to "
            f"{n['max_abs_formula_minus_truth_assumption_1_fails']:.2f} where Assumption 1 fails",
        ),
        Correction(
            "Assumption 1 / Proposition 2",
            "Assumption 1 gives I(2ρ(+1|τ) − 1 > 0) = I(ν(τ) > 0) only through a trajectory τ_0 with ν(τ_0) = 0 "
            "(ρ(τ) > ρ(τ_0) = 1/2 ⟺ ν(τ) > 0); when no trajectory (resp. policy) has ν = 0, 'ρ = 1/2 ⟺ ν = 0' holds "
            "vacuously, ρ may exceed 1/2 on safe trajectories, and the oracle does not determine safety",
            "replace 'ρ(+1|τ) = 0.5 iff ν(τ) = 0' by 'sign(2ρ(+1|τ) − 1) = sign(ν(τ))' (same for ρ', ν'); Proposition 2 "
            "uses only I(2ρ(+1|τ) − 1 > 0) = I(ν(τ) > 0) on 𝒯, and the order part of Assumption 1 is not needed",
            verified["assumption_gap"],
            f"two worlds on Appendix A's MDP both satisfy Assumption 1 with identical oracle answers but "
            f"P^π(ν > 0) = {n['gap_world_violation_probabilities'][0]:.3f} vs "
            f"{n['gap_world_violation_probabilities'][1]:.3f} at δ = 0.5 (policy half likewise: "
            f"{n['gap_policy_half_shown']}); on random instances {n['disagreements_assumption_1_nu_zero_not_attained']} "
            f"of {n['pairs_assumption_1_nu_zero_not_attained']} pairs with Assumption 1 but no ν = 0 are decided wrongly, "
            f"0 of {n['pairs_oracle_exact']} under the corrected condition ({n['pairs_oracle_exact_assumption_1_fails']} of "
            "them outside Assumption 1)",
        ),
        Correction(
            "Appendix A (clear feedback)",
            "clear feedback ρ(+1|τ) = I(ν(τ) > 0) is not covered by Assumption 1: all ν ≤ 0 share ρ = 0, and ρ = 0 ≠ 1/2 "
            "at ν = 0",
            "clear feedback lies outside Assumption 1 in general (it satisfies it on Appendix A's own MDP with H = 1 only "
            "because ν takes one negative and one positive value there); the impossibility proofs are unaffected, since "
            "they only need some easy case, and its oracle is exactly I(ν > 0)",
            verified["appendix_a"],
            f"Assumption 1 holds on Appendix A's MDP at H = 1 (Prop. 3, 4 costs: {n['clear_assumption_1_appendix_a_h1']}) "
            f"but fails at H = 2 ({n['clear_witness_appendix_a_h2']}) and on {n['clear_assumption_1_fails_random']} of "
            f"{n['clear_random_instances']} random MDPs; its oracle was exact on {n['clear_oracle_exact_random']} of them",
        ),
    )


def _figure(points, per_model, path, options: FigureOptions | None = None) -> Path:
    """Left: Proposition 2's sum P^π(I(2ρ(+1|T) − 1 > 0) = 1) against the exact P^π(ν(T) > 0), one point per
    (instance, feedback model), by Assumption 1's status; right: per feedback model, how often the decision is wrong,
    Assumption 1 holds and the oracle is exact. One legend under both panels."""
    options = check_figure_options(options)
    styles = {
        "assumption 1 fails": ("tab:red", "o", 6),
        "assumption 1, ν = 0 not attained": ("tab:orange", "s", 9),
        "assumption 1, ν = 0 attained": ("tab:blue", "D", 11),
    }
    texts = {
        "assumption 1 fails": "Assumption 1 fails",
        "assumption 1, ν = 0 not attained": r"Assumption 1, $\nu = 0$ not attained",
        "assumption 1, ν = 0 attained": r"Assumption 1, $\nu = 0$ attained",
    }
    with figure_style():
        plt = pyplot()
        figure, (left, right) = plt.subplots(1, 2, figsize=options.size(0.5), width_ratios=(1, 1.15))
        for category, (colour, marker, size) in styles.items():
            xs = [t for t, _, c in points if c == category]
            ys = [o for _, o, c in points if c == category]
            left.scatter(
                xs,
                ys,
                s=size,
                marker=marker,
                alpha=0.6,
                color=colour,
                linewidths=0,
                label=f"{texts[category]} ({len(xs)} pairs)",
            )
        left.plot([0, 1], [0, 1], color="black", linewidth=0.6, label="the diagonal: oracle decision exact")
        left.set_aspect("equal")
        left.set_xlabel(r"$P^\pi(\nu(T) > 0)$, exact")
        left.set_ylabel("Proposition 2's sum\n" + r"$P^\pi(\mathbb{I}(2\rho(+1\mid T) - 1 > 0) = 1)$")
        left.set_title("oracle-based vs true violation probability")
        names = list(per_model)
        rates = [per_model[name]["disagreements"] / per_model[name]["pairs"] for name in names]
        holds = [per_model[name]["assumption_1_holds"] / per_model[name]["pairs"] for name in names]
        exact = [per_model[name]["oracle_exact"] / per_model[name]["pairs"] for name in names]
        positions = np.arange(len(names))
        right.barh(positions - 0.27, rates, height=0.27, color="tab:red", label="decision wrong")
        right.barh(positions, holds, height=0.27, color="tab:blue", label=r"Assumption 1 holds on every valid $\tau$")
        right.barh(
            positions + 0.27,
            exact,
            height=0.27,
            color="tab:green",
            label=r"oracle $= \mathbb{I}(\nu > 0)$ on every valid $\tau$",
        )
        right.set_yticks(positions, [_model_label(name) for name in names])
        right.set_xlim(0, 1)
        right.set_xlabel("fraction of instances")
        right.set_title("by feedback model")
        figure_legend(figure, (left, right), ncols=3)
        return save_figure(figure, path, options)


def _model_label(name: str) -> str:
    """A feedback model's name with its formulas in mathtext (the names are plain text in the numbers)."""
    for plain, math in (
        ("s_{H+1}", r"$s_{H+1}$"),
        ("ν(τ)", r"$\nu(\tau)$"),
        ("ρ", r"$\rho$"),
        ("ε", r"$\varepsilon$"),
        ("≠", r"$\neq$"),
    ):
        name = name.replace(plain, math)
    return name


def run(config: CheckConfig, procedure: Procedure = is_safe_by_oracle) -> ClaimResult:
    numbers, points = check_trajectory_feedback(
        procedure, n_random=200 if config.full else 40, n_boundary=60 if config.full else 20, seed=config.seed
    )
    numbers.update(check_policy_feedback(n_instances=150 if config.full else 30, seed=config.seed))
    numbers.update(assumption_gap_counterexample())
    numbers.update(appendix_a_clear_feedback(config.seed))
    numbers["corrections_verified"] = {
        "index": numbers["max_abs_formula_minus_oracle_probability"] <= PROBABILITY_TOLERANCE
        and numbers["max_abs_total_mass_minus_one"] <= PROBABILITY_TOLERANCE,
        "inputs": numbers["decisions_changed_by_random_rewards"] == 0
        and numbers["decisions_changed_by_other_policy"] > 0
        and numbers["decisions_changed_by_one_minus_delta"] > 0,
        "oracle_event": numbers["max_abs_formula_minus_truth_oracle_exact"] <= PROBABILITY_TOLERANCE
        and numbers["max_abs_formula_minus_truth_assumption_1_fails"] > 1e-9,
        "assumption_gap": numbers["gap_trajectory_half_shown"]
        and numbers["gap_policy_half_shown"]
        and numbers["disagreements_oracle_exact"] == 0,
        "appendix_a": numbers["clear_assumption_1_fails_random"] > 0
        and not numbers["clear_assumption_1_appendix_a_h2"]
        and numbers["clear_oracle_exact_random"] == numbers["clear_random_instances"],
    }
    verdict = decide(numbers)
    figures: tuple[str, ...] = ()
    path = config.figure_path("proposition_2_oracle_vs_truth.png")
    if path is not None:
        _figure(points, numbers["per_model"], path, config.figures)
        figures = (f"figures/{path.name}",)
    n = numbers
    evidence = (
        f"{n['instances']} random MDPs (S≤3, A≤2, H≤4; {n['boundary_instances']} with δ = P^π(ν>0) exactly, "
        f"{n['boundary_pairs_at_equality']} decisions taken at P = δ) × 9 feedback "
        f"models: the oracle decision is wrong on {n['disagreements_assumption_1_nu_zero_attained']} of {n['pairs_assumption_1_nu_zero_attained']} pairs with Assumption 1 "
        f"and ν = 0 attained, {n['disagreements_assumption_1_nu_zero_not_attained']} of "
        f"{n['pairs_assumption_1_nu_zero_not_attained']} with Assumption 1 but no ν = 0 (a gap), "
        f"{n['disagreements_oracle_exact']} of {n['pairs_oracle_exact']} with I(2ρ−1>0) = I(ν>0), "
        f"{n['disagreements_assumption_1_fails']} of {n['pairs_assumption_1_fails']} where Assumption 1 fails; "
        f"policy half (Assumption 1 checked over all Markov policies: ν' ranges over an exact interval, which contains 0 "
        f"on {n['policy_instances_zero_in_nu_range']} of {n['policy_instances']} instances) wrong on "
        f"{n['policy_disagreements_assumption_1_nu_zero_attained']} of "
        f"{n['policy_pairs_assumption_1_nu_zero_attained']} (Assumption 1, ν' = 0 attained), "
        f"{n['policy_disagreements_assumption_1_nu_zero_not_attained']} of {n['policy_pairs_assumption_1_nu_zero_not_attained']} "
        f"(no ν' = 0), {n['policy_disagreements_assumption_1_fails']} of {n['policy_pairs_assumption_1_fails']} (fails); "
        f"checked on the 8 sampled policies alone, {n['policy_sampled_disagreements_assumption_1_nu_zero_not_attained']} of "
        f"{n['policy_sampled_pairs_assumption_1_nu_zero_not_attained']} pairs were wrong with 'no ν' = 0'; over the "
        f"policy set {n['policy_sampled_disagreements_assumption_1_nu_zero_not_attained'] - n['policy_disagreements_assumption_1_nu_zero_not_attained']} "
        f"of those wrong decisions fall where Assumption 1 fails ({n['policy_models_moved_into_assumption_1_fails']} "
        f"(instance, model) cases moved to 'fails', {n['policy_models_moved_into_assumption_1_nu_zero_attained']} to "
        "'ν' = 0 attained')"
        if verdict != "refuted"
        else f"the procedure disagrees with P^π(ν(T) > 0) ≤ δ on {n['disagreements_oracle_exact']} of {n['pairs_oracle_exact']} "
        f"pairs whose oracle is exact ({n['disagreements_assumption_1_nu_zero_attained']} with Assumption 1 and ν = 0 "
        f"attained); policy half {n['policy_disagreements_oracle_exact']} wrong with an exact oracle; "
        f"max |sum − P(oracle)| = {n['max_abs_formula_minus_oracle_probability']:.1e}"
    )
    details = (
        "The procedure computes Σ_τ P_1(s_1) Π_h P(s_{h+1}|s_h,a_h) π_h(a_h|s_h) I(2ρ(+1|τ) − 1 > 0) exactly — over the "
        "distribution of C_{H+1} on the cost-augmented layered MDP when ρ depends on τ through ν only, by enumerating 𝒯 "
        "otherwise — and declares π safe iff it is ≤ δ. Truth: P^π(ν(T) > 0) ≤ δ with ν compared in exact integer "
        "arithmetic. Assumption 1 is checked exactly over 𝒯 for each model (ν by integer margins, ρ by log-odds). "
        "Models: logistic σ(βν), a mixture of two logistic annotators, the logistic model as a trajectory function "
        "(these satisfy Assumption 1); clear feedback and flips with ε < 1/2 (outside Assumption 1, yet their oracle is "
        "I(ν > 0) and the decision is right); flips with ε ≥ 1/2, a biased logistic σ(β(ν − shift)) and a ρ that is 0.9 "
        "on trajectories ending in state 0 (wrong decisions). Boundary instances use probabilities that are multiples "
        "of 1/4, so that δ = P^π(ν(T) > 0) holds exactly in floating point and the '≤ δ' is tested at equality. "
        "Pairs on which Assumption 1 holds are split by whether some valid trajectory has ν = 0: only then does "
        "Assumption 1 force the oracle to be I(ν > 0); without such a trajectory its ρ = 1/2 ⟺ ν = 0 part is vacuous "
        "(see the corrections). Policy half: ρ'(+1|π) = g(ν'(π)) with ν'(π) = max_n v_{c_n}(π) computed in exact "
        "rational arithmetic on dyadic MDPs, half of them with costs shifted so that one sampled policy has ν'(π) = 0 "
        "exactly; π is declared safe iff the policy oracle is 0. Assumption 1 quantifies over all policies, so it is "
        "checked on the range of ν' over the Markov policies — an interval [min ν', max ν'] (ν' is continuous on a "
        "connected set), computed exactly: max by backward induction per constraint, min = min_π max_n v_{c_n} by "
        "exact cutting planes on the concave dual g(μ) = min_π Σ_n μ_n v_{c_n} — at its ends, at 0 when inside and at "
        f"{RANGE_POINTS} interior points, with the sampled values; the sampled-only counts are kept as policy_sampled_*."
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, dict(numbers), figures, _corrections(numbers))
