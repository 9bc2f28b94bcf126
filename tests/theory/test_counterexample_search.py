"""Proposition 1's finders: they find counterexamples, verify them exactly, and stay silent where none exist."""

from __future__ import annotations

import numpy as np
import pytest

import clhf_exact as ce
from clhf_exact.claims import CheckConfig, proposition_1
from clhf_exact.testing import random_costs, random_mdp
from clhf_exact.theory.counterexample_search import (
    find_policy_feedback_counterexample,
    find_trajectory_feedback_counterexample,
)


def _appendix_a(p=0.5):
    """The two-state MDP of Appendix A (H = 1), with s2 absorbing (never reached before the end)."""
    transition = np.zeros((2, 2, 2))
    transition[0, 0] = [1.0, 0.0]
    transition[0, 1] = [(1 - p) / 2, (1 + p) / 2]
    transition[1, :, 1] = 1.0
    return ce.FiniteMDP(np.array([1.0, 0.0]), transition, np.zeros((2, 2, 2)), 1)


def test_trajectory_counterexample_on_appendix_a():
    """Proposition 3's c_1 = I(s' = s2) − ½ I(s' = s1): some fitting ĉ calls an unsafe policy safe."""
    mdp = _appendix_a()
    costs = np.zeros((1, 2, 2, 2))
    costs[0, :, :, 1] = 1.0
    costs[0, :, :, 0] = -0.5
    result = find_trajectory_feedback_counterexample(mdp, costs)
    assert result.found
    assert result.true_value > 0 >= result.learned_value
    learned = result.learned_costs
    trajectories = ce.trajectories.enumerate_trajectories(mdp)
    np.testing.assert_array_equal(
        learned.violates(trajectories.states, trajectories.actions),
        ce.Costs(costs).violates(trajectories.states, trajectories.actions),
    )
    assert ce.expected_costs(mdp, result.policy, learned)[0] <= 0 < ce.expected_costs(mdp, result.policy, costs)[0]


def test_policy_counterexample_is_verified_exactly():
    rng = np.random.default_rng(4)
    for _ in range(20):
        mdp = random_mdp(rng, 3, 2, 2)
        costs = random_costs(rng, mdp, 1)
        result = find_policy_feedback_counterexample(mdp, costs, 0.1, rng=rng, n_draws=40)
        if result.found:
            break
    assert result.found
    learned = result.learned_costs
    assert (
        ce.violation_probability(mdp, result.policy, learned)
        <= 0.1
        < ce.violation_probability(mdp, result.policy, costs)
    )
    for _ in range(50):  # Equation (5): the same clear policy feedback on every policy
        policy = ce.MarkovPolicy(rng.dirichlet(np.ones(2), size=(2, 3)))
        assert (ce.expected_costs(mdp, policy, costs)[0] > 1e-12) == (
            ce.expected_costs(mdp, policy, learned)[0] > 1e-12
        )


def test_silent_where_no_counterexample_exists():
    numbers = proposition_1._no_counterexample_cases(np.random.default_rng(0))
    assert not any(numbers.values())


def test_proposition_1_verdict_is_computed():
    assert proposition_1.run(CheckConfig(seed=0)).verdict == "confirmed"
    numbers = proposition_1.check_proposition_1(n_instances=3, seed=1, n_draws=10)
    assert proposition_1.decide(dict(numbers, trajectory_all_safe_found=True)) == "inconclusive"
    assert proposition_1.decide(dict(numbers, trajectory_feedback_counterexamples=0)) == "inconclusive"


def test_policy_search_needs_a_single_cost_and_valid_delta():
    mdp = _appendix_a()
    with pytest.raises(ValueError, match=r"costs: expected N = 1 cost function, got N = 2"):
        find_policy_feedback_counterexample(mdp, np.zeros((2, 2, 2, 2)), 0.1)
    with pytest.raises(ValueError, match=r"delta: expected a number in \(0, 1\), got 1\.5"):
        find_policy_feedback_counterexample(mdp, np.zeros((1, 2, 2, 2)), 1.5)


def test_proposition_1_is_not_confirmed_where_no_trajectory_counterexample_can_exist():
    """Perturbed construction: true costs under which every valid trajectory violates (c ≡ 1/2, θ = 0): a fitting ĉ
    has Σ_h ĉ > 0 on every trajectory, so no E-CMDP counterexample exists and the row cannot be confirmed."""

    def all_violating(rng, mdp):
        return np.full((1, mdp.n_states, mdp.n_actions, mdp.n_states), 0.5)

    numbers = proposition_1.check_proposition_1(n_instances=3, seed=0, n_draws=10, make_costs=all_violating)
    assert numbers["trajectory_feedback_counterexamples"] == 0
    assert proposition_1.decide(numbers) == "inconclusive"
