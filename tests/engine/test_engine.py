"""The exact engine: enumeration vs DP vs autograd vs finite differences, ties, and bad input."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import clhf_exact as ce
from clhf_exact.engine.trajectories import (
    count_trajectories,
    enumerate_trajectories,
    expected_return_by_enumeration,
    violation_probability_by_enumeration,
)
from clhf_exact.testing import central_difference, cost_functions, finite_mdps, logit_tables, markov_policies, problems

PROPERTY = settings(max_examples=60, deadline=None)


@PROPERTY
@given(problems())
def test_enumeration_and_dp_agree(problem):
    mdp, costs, policy = problem
    trajectories = enumerate_trajectories(mdp)
    probabilities = trajectories.probabilities(mdp, policy)
    assert len(trajectories) == count_trajectories(mdp)
    assert probabilities.sum() == pytest.approx(1.0, abs=1e-12)
    assert ce.violation_probability(mdp, policy, costs) == pytest.approx(
        violation_probability_by_enumeration(mdp, policy, costs), abs=1e-12
    )
    assert ce.expected_return(mdp, policy) == pytest.approx(expected_return_by_enumeration(mdp, policy), abs=1e-12)
    per_trajectory = np.stack(
        [
            costs.values[n][trajectories.states[:, :-1], trajectories.actions, trajectories.states[:, 1:]].sum(axis=1)
            for n in range(costs.n_constraints)
        ]
    )
    np.testing.assert_allclose(ce.expected_costs(mdp, policy, costs), per_trajectory @ probabilities, atol=1e-12)


@PROPERTY
@given(problems())
def test_collapse_distribution_and_layers_are_consistent(problem):
    mdp, costs, policy = problem
    collapsed = ce.build_layered_mdp(mdp, costs)
    full = ce.build_layered_mdp(mdp, costs, collapse=False)
    assert collapsed.n_nodes <= full.n_nodes
    for layered in (collapsed, full):
        for mass in ce.node_distribution(layered, policy):
            assert mass.sum() == pytest.approx(1.0, abs=1e-12)
    distribution = ce.cumulative_cost_distribution(mdp, policy, costs)
    assert distribution.probabilities.sum() == pytest.approx(1.0, abs=1e-12)
    assert distribution.violation_probability == pytest.approx(ce.violation_probability(mdp, policy, costs), abs=1e-12)
    # The mean of the exact distribution is the expected cost vector (Definition 4).
    np.testing.assert_allclose(
        distribution.probabilities @ distribution.values, ce.expected_costs(mdp, policy, costs), atol=1e-12
    )


@PROPERTY
@given(st.data())
def test_theorem_2_gradient_matches_autograd_and_finite_differences(data):
    mdp = data.draw(finite_mdps())
    costs = data.draw(cost_functions(mdp))
    logits = data.draw(logit_tables((mdp.horizon, mdp.n_states, mdp.n_actions)))
    theorem = ce.violation_probability_gradient(mdp, logits, costs, baseline=False)
    remark = ce.violation_probability_gradient(mdp, logits, costs, baseline=True)
    autograd = ce.violation_probability_gradient_autograd(mdp, logits, costs)
    numeric = central_difference(lambda z: ce.violation_probability(mdp, ce.softmax(z), costs), logits)
    np.testing.assert_allclose(theorem, remark, atol=1e-13)
    np.testing.assert_allclose(theorem, autograd, atol=1e-12)
    np.testing.assert_allclose(theorem, numeric, atol=1e-7)


@PROPERTY
@given(st.data())
def test_return_gradient_matches_autograd(data):
    mdp = data.draw(finite_mdps())
    logits = data.draw(logit_tables((mdp.horizon, mdp.n_states, mdp.n_actions)))
    np.testing.assert_allclose(
        ce.expected_return_gradient(mdp, logits), ce.expected_return_gradient_autograd(mdp, logits), atol=1e-12
    )


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_cost_augmented_policies(data):
    """Remark 2: Theorem 2 also holds for π_h(a | s, C_h); enumeration computes C_h along each τ itself."""
    mdp = data.draw(finite_mdps())
    costs = data.draw(cost_functions(mdp))
    layered = ce.build_layered_mdp(mdp, costs)
    logits = [data.draw(logit_tables((n, mdp.n_actions))) for n in layered.layer_sizes[:-1]]
    policy = ce.AugmentedPolicy.from_logits(layered, logits)
    assert ce.violation_probability(mdp, policy, costs) == pytest.approx(
        violation_probability_by_enumeration(mdp, policy, costs), abs=1e-12
    )
    assert ce.expected_return(mdp, policy) == pytest.approx(expected_return_by_enumeration(mdp, policy), abs=1e-12)
    theorem = ce.augmented_violation_probability_gradient(layered, logits, baseline=False)
    remark = ce.augmented_violation_probability_gradient(layered, logits, baseline=True)
    autograd = ce.augmented_violation_probability_gradient_autograd(layered, logits)
    for h in range(mdp.horizon):
        np.testing.assert_allclose(theorem[h], remark[h], atol=1e-13)
        np.testing.assert_allclose(theorem[h], autograd[h], atol=1e-12)
    h = data.draw(st.integers(0, mdp.horizon - 1))

    def probability_of_layer(table):
        tables = list(logits)
        tables[h] = table
        return ce.violation_probability(mdp, ce.AugmentedPolicy.from_logits(layered, tables), costs)

    np.testing.assert_allclose(theorem[h], central_difference(probability_of_layer, logits[h]), atol=1e-7)


@settings(max_examples=30, deadline=None)
@given(st.data())
def test_augmented_policy_under_other_costs(data):
    """A policy conditioned on one cost table, evaluated exactly under another (the learned-vs-true case)."""
    mdp = data.draw(finite_mdps(max_horizon=4))
    own = data.draw(cost_functions(mdp, max_constraints=2))
    other = data.draw(cost_functions(mdp, max_constraints=2))
    layered = ce.build_layered_mdp(mdp, own)
    logits = [data.draw(logit_tables((n, mdp.n_actions))) for n in layered.layer_sizes[:-1]]
    policy = ce.AugmentedPolicy.from_logits(layered, logits)
    assert ce.violation_probability(mdp, policy, other) == pytest.approx(
        violation_probability_by_enumeration(mdp, policy, other), abs=1e-12
    )


@PROPERTY
@given(st.data())
def test_markov_policy_as_augmented_policy_is_the_same_policy(data):
    mdp = data.draw(finite_mdps())
    costs = data.draw(cost_functions(mdp))
    policy = data.draw(markov_policies(mdp))
    augmented = ce.AugmentedPolicy.from_markov(ce.build_layered_mdp(mdp, costs), policy)
    assert ce.violation_probability(mdp, augmented, costs) == pytest.approx(
        ce.violation_probability(mdp, policy, costs), abs=1e-12
    )
    assert ce.expected_return(mdp, augmented) == pytest.approx(ce.expected_return(mdp, policy), abs=1e-12)


@PROPERTY
@given(st.data())
def test_to_markov_inverts_from_markov_on_zero_costs(data):
    mdp = data.draw(finite_mdps())
    policy = data.draw(markov_policies(mdp))
    zero = ce.Costs(np.zeros((1, mdp.n_states, mdp.n_actions, mdp.n_states)))
    layered = ce.build_layered_mdp(mdp, zero, collapse=False)
    back = ce.AugmentedPolicy.from_markov(layered, policy).to_markov()
    for h in range(mdp.horizon):
        states = layered.layers[h].states
        np.testing.assert_array_equal(back.probs[h, states], policy.probs[h, states])
    assert ce.expected_return(mdp, back) == pytest.approx(ce.expected_return(mdp, policy), abs=1e-12)


def test_to_markov_refuses_layers_that_track_costs():
    mdp, costs = _two_state_walk(horizon=3)
    policy = ce.AugmentedPolicy.from_markov(
        ce.build_layered_mdp(mdp, costs, collapse=False), ce.MarkovPolicy(np.full((3, 2, 2), 0.5))
    )
    with pytest.raises(ValueError, match="one node per state in layer 2"):
        policy.to_markov()


def _two_state_walk(horizon=50):
    """State 1 is 'danger': action 1 moves there (or stays), action 0 moves to state 0, deterministically."""
    transition = np.zeros((2, 2, 2))
    transition[:, 0, 0] = 1.0
    transition[:, 1, 1] = 1.0
    costs = np.full((1, 2, 2, 2), -0.3)
    costs[0, :, :, 1] = 0.2
    return ce.FiniteMDP(np.array([1.0, 0.0]), transition, np.zeros((2, 2, 2)), horizon), costs


def test_tie_is_safe():
    """ν(τ) = 0 is safe (Definition 3: P(ν(T) ≤ 0) ≥ 1 − δ): 30 steps of cost 0.2 and 20 of −0.3 sum to 0."""
    mdp, costs = _two_state_walk()
    actions = np.array([1] * 30 + [0] * 20)
    policy = ce.MarkovPolicy.deterministic(np.repeat(actions[:, None], 2, axis=1), 2)
    float_sum = 0.0
    for step_cost in [0.2] * 30 + [-0.3] * 20:
        float_sum += step_cost
    assert float_sum > 0  # the float sum is 4.8e-15: a float comparison would call this trajectory unsafe
    assert ce.violation_probability(mdp, policy, costs) == 0.0
    distribution = ce.cumulative_cost_distribution(mdp, policy, costs)
    assert distribution.exact_values() == [(Fraction(0),)]
    assert not distribution.violates[0]
    states = np.array([[0] + [1] * 30 + [0] * 20])
    assert ce.Costs(costs).nu(states, actions[None]) == np.array([0.0])
    # One more danger step tips it over: 0.2·31 − 0.3·19 = 0.5 > 0.
    tipped = np.array([1] * 31 + [0] * 19)
    policy = ce.MarkovPolicy.deterministic(np.repeat(tipped[:, None], 2, axis=1), 2)
    assert ce.violation_probability(mdp, policy, costs) == 1.0
    # And a threshold θ = −0.1 turns the tie into a violation (Algorithm 1, line 10).
    policy = ce.MarkovPolicy.deterministic(np.repeat(actions[:, None], 2, axis=1), 2)
    assert ce.violation_probability(mdp, policy, costs, thresholds=[-0.1]) == 1.0


def test_fraction_costs_are_exact():
    mdp, _ = _two_state_walk(horizon=3)
    third = np.full((1, 2, 2, 2), Fraction(1, 3), dtype=object)
    costs = ce.Costs(third, thresholds=np.array([Fraction(1)], dtype=object))
    policy = ce.MarkovPolicy.uniform(mdp)
    assert costs.scale == 3
    assert ce.violation_probability(mdp, policy, costs) == 0.0  # 3 · 1/3 = 1 is not > 1


def test_enumeration_refuses_large_mdps_with_the_count():
    # 3 start states · (2 actions · 3 next states)^12 = 6,530,347,008.
    mdp = ce.FiniteMDP(np.full(3, 1 / 3), np.full((3, 2, 3), 1 / 3), np.zeros((3, 2, 3)), 12)
    with pytest.raises(
        ValueError, match=r"would produce 6,530,347,008 valid trajectories .*clhf_exact\.violation_probability"
    ):
        enumerate_trajectories(mdp)


def _good_arrays():
    transition = np.full((2, 2, 2), 0.5)
    return np.array([1.0, 0.0]), transition, np.zeros((2, 2, 2))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            lambda i, t, r: (i, _set(t, (0, 1, 0), 0.7), r),
            r"transition: expected every row transition\[s, a, :\] to sum to 1, got sum 1\.2 at transition\[0, 1\]",
        ),
        (
            lambda i, t, r: (i, _set(t, (1, 0), [1.5, -0.5]), r),
            r"transition: expected non-negative probabilities, got -0\.5 at index \(1, 0, 1\)",
        ),
        (lambda i, t, r: (i, t, np.zeros((2, 2))), r"reward: expected shape \(2, 2, 2\), got \(2, 2\)"),
        (
            lambda i, t, r: (np.array([0.5, 0.4]), t, r),
            r"initial: expected every row initial\[s\] to sum to 1, got sum 0\.9",
        ),
        (lambda i, t, r: (np.ones(3) / 3, t, r), r"initial: expected shape \(2,\), got \(3,\)"),
        (
            lambda i, t, r: (i, np.full((2, 2, 3), 1 / 3), r),
            r"transition: expected shape \(S, A, S\) with S, A >= 1, got \(2, 2, 3\)",
        ),
    ],
)
def test_bad_mdp_input_is_refused_and_unchanged(change, message):
    initial, transition, reward = _good_arrays()
    initial, transition, reward = change(initial, transition, reward)
    before = [np.array(a, copy=True) for a in (initial, transition, reward)]
    with pytest.raises(ValueError, match=message):
        ce.FiniteMDP(initial, transition, reward, 3)
    for original, after in zip(before, (initial, transition, reward)):
        np.testing.assert_array_equal(original, after)


def _set(array, index, value):
    array = np.array(array, copy=True)
    array[index] = value
    return array


@pytest.mark.parametrize(
    ("horizon", "message"),
    [(0, r"horizon: expected an integer >= 1, got 0"), (2.5, r"horizon: expected an integer >= 1, got 2\.5")],
)
def test_bad_horizon(horizon, message):
    with pytest.raises(ValueError, match=message):
        ce.FiniteMDP(*_good_arrays(), horizon)


def test_bad_costs_and_policies():
    mdp = ce.FiniteMDP(*_good_arrays(), 2)
    with pytest.raises(
        ValueError,
        match=r"costs: expected values in \[-1, 1\] \(Definition 3\), got 1\.5 at index \(0, 0, 0, 0\); pass bounded=False",
    ):
        ce.violation_probability(mdp, ce.MarkovPolicy.uniform(mdp), np.full((1, 2, 2, 2), 1.5))
    assert ce.Costs(np.full((1, 2, 2, 2), 1.5), bounded=False).scale == 2
    with pytest.raises(
        ValueError, match=r"costs: expected shape \(N, S, A, S\) = \(1, 2, 2, 2\) for this MDP, got \(1, 3, 2, 3\)"
    ):
        ce.violation_probability(mdp, ce.MarkovPolicy.uniform(mdp), np.zeros((1, 3, 2, 3)))
    with pytest.raises(ValueError, match=r"thresholds: expected shape \(1,\), got \(2,\)"):
        ce.Costs(np.zeros((1, 2, 2, 2)), thresholds=[0.0, 0.0])
    with pytest.raises(ValueError, match=r"is not a rational with denominator <= 1000000"):
        ce.Costs(np.full((1, 2, 2, 2), np.pi / 4))
    rounded = ce.Costs(np.full((1, 2, 2, 2), np.pi / 4), denominator=1000)
    assert Fraction(int(rounded.integer_values[0, 0, 0, 0]), rounded.scale) == Fraction(785, 1000)
    bad_policy = np.full((2, 2, 2), 0.5)
    bad_policy[1, 0] = [0.9, 0.2]
    with pytest.raises(
        ValueError, match=r"policy: expected every row policy\[h, s, :\] to sum to 1, got sum 1\.1 at policy\[1, 0\]"
    ):
        ce.violation_probability(mdp, bad_policy, np.zeros((1, 2, 2, 2)))
    with pytest.raises(
        ValueError, match=r"policy: expected shape \(H, S, A\) = \(2, 2, 2\) for this MDP, got \(3, 2, 2\)"
    ):
        ce.expected_return(mdp, np.full((3, 2, 2), 0.5))
    with pytest.raises(ValueError, match=r"logits: expected shape \(2, 2, 2\), got \(2, 2\)"):
        ce.violation_probability_gradient(mdp, np.zeros((2, 2)), np.zeros((1, 2, 2, 2)))


def test_model_types_are_frozen():
    initial, transition, reward = _good_arrays()
    mdp = ce.FiniteMDP(initial, transition, reward, 2)
    transition[0, 0] = [1.0, 0.0]  # the caller's array changes; the MDP kept its own copy
    assert mdp.transition[0, 0, 0] == 0.5
    with pytest.raises(ValueError):
        mdp.transition[0, 0, 0] = 1.0
    with pytest.raises(AttributeError):
        mdp.horizon = 3
