"""No silent wrong answers in the core types: each case as it was found
gives the right number or a clear error naming the argument."""

from __future__ import annotations

import re
from fractions import Fraction

import numpy as np
import pytest

import clhf_exact as ce
from clhf_exact._validation import as_float_array, check_delta
from clhf_exact.costs import Costs, as_costs, to_fraction
from clhf_exact.engine.trajectories import (
    Trajectories,
    count_trajectories,
    enumerate_trajectories,
    expected_return_by_enumeration,
    violation_probability_by_enumeration,
)
from clhf_exact.envs import FROZEN_LAKE_VARIANTS, FrozenLakeInstance, frozen_lake, frozen_lake_variant
from clhf_exact.learning.decision import (
    ConvexTabularERM,
    TabularDecisionFunction,
    convex_solvers,
    fit_tabular_convex,
    fit_torch,
)
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import as_policy


@pytest.fixture(scope="module")
def small():
    """S = 3, A = 2, H = 2, one cost function with θ = 0.5."""
    rng = np.random.default_rng(5)
    weights = rng.integers(1, 4, size=(3, 2, 3)).astype(float)
    mdp = FiniteMDP(
        np.full(3, 1 / 3),
        weights / weights.sum(axis=-1, keepdims=True),
        rng.choice(np.arange(-2, 3) / 2, size=(3, 2, 3)),
        2,
    )
    costs = Costs(rng.choice(np.arange(-2, 3) / 2, size=(1, 3, 2, 3)), [0.5])
    return mdp, costs


# The threshold trap.


def test_threshold_reaches_violation_probability_through_lake_costs():
    lake = frozen_lake(threshold=-14)
    policy = ce.MarkovPolicy.uniform(lake.mdp)
    assert isinstance(lake.costs, Costs) and lake.costs.thresholds.tolist() == [-14.0]
    assert ce.violation_probability(lake.mdp, policy, lake.costs) == pytest.approx(0.5601203386229605, abs=1e-12)
    # The number the issue reported through the old plain array (θ dropped) is a different one.
    assert ce.violation_probability(lake.mdp, policy, lake.costs.values) < 1e-11
    # Independent check: the same violation probability by the brute-force enumeration on a short horizon.
    short = frozen_lake(horizon=3, threshold=Fraction(-3, 5))
    uniform = ce.MarkovPolicy.uniform(short.mdp)
    assert ce.violation_probability(short.mdp, uniform, short.costs) == pytest.approx(
        violation_probability_by_enumeration(short.mdp, uniform, short.costs), abs=1e-12
    )
    assert 0 < ce.violation_probability(short.mdp, uniform, short.costs) < 1


def test_threshold_reaches_the_optimum_through_lake_costs():
    lake = frozen_lake(threshold=-14)
    best = ce.solve_chance_constrained(lake.mdp, lake.costs, lake.delta, solver="DUAL")
    assert best.value == pytest.approx(26.630060140887156, abs=1e-9)
    assert best.violation_probability <= lake.delta
    assert ce.solve_chance_constrained(lake.mdp, lake.costs.values, lake.delta, solver="DUAL").value == pytest.approx(
        29.43856337108948, abs=1e-9
    )


@pytest.mark.parametrize("name", sorted(FROZEN_LAKE_VARIANTS))
def test_every_variant_carries_exact_costs_only(name):
    lake = frozen_lake_variant(name, threshold=Fraction(1, 10))
    assert isinstance(lake.costs, Costs) and lake.costs.integer_thresholds[0] * 10 == lake.costs.scale
    assert not hasattr(lake, "cost_model") and not hasattr(lake, "thresholds")


def test_frozen_lake_instance_refuses_a_plain_array():
    lake = frozen_lake(horizon=3)
    with pytest.raises(TypeError, match=r"costs: expected a clhf_exact.Costs \(with its thresholds\), got ndarray"):
        FrozenLakeInstance(lake.mdp, lake.costs.values, lake.delta)


# A Gymnasium environment where a FiniteMDP is expected.


@pytest.fixture(scope="module")
def gym_env():
    gymnasium = pytest.importorskip("gymnasium")
    return gymnasium.make("FrozenLake-v1")


GYM_MESSAGE = r"mdp: expected a clhf_exact.FiniteMDP, got gymnasium\..*call FiniteMDP.from_gymnasium\(env\)"


@pytest.mark.parametrize(
    "call",
    [
        lambda env, mdp, costs: as_policy(ce.MarkovPolicy.uniform(mdp), env),
        lambda env, mdp, costs: as_costs(costs, mdp=env),
        lambda env, mdp, costs: costs.check_compatible(env),
        lambda env, mdp, costs: ce.MarkovPolicy.uniform(env),
        lambda env, mdp, costs: ce.MarkovPolicy.uniform(mdp).check_compatible(env),
        lambda env, mdp, costs: count_trajectories(env),
        lambda env, mdp, costs: enumerate_trajectories(env),
        lambda env, mdp, costs: violation_probability_by_enumeration(env, ce.MarkovPolicy.uniform(mdp), costs),
        lambda env, mdp, costs: expected_return_by_enumeration(env, ce.MarkovPolicy.uniform(mdp)),
        lambda env, mdp, costs: enumerate_trajectories(mdp).probabilities(env, ce.MarkovPolicy.uniform(mdp)),
        lambda env, mdp, costs: ce.violation_probability(env, ce.MarkovPolicy.uniform(mdp), costs),
        lambda env, mdp, costs: ce.expected_return(env, ce.MarkovPolicy.uniform(mdp)),
        lambda env, mdp, costs: ce.solve_chance_constrained(env, costs, 0.5, solver="DUAL"),
        lambda env, mdp, costs: ce.violation_probability_gradient(env, np.zeros((mdp.horizon, 3, 2)), costs),
        lambda env, mdp, costs: ce.violation_probability_gradient_autograd(env, np.zeros((mdp.horizon, 3, 2)), costs),
        lambda env, mdp, costs: ce.expected_return_gradient(env, np.zeros((mdp.horizon, 3, 2))),
        lambda env, mdp, costs: ce.expected_return_gradient_autograd(env, np.zeros((mdp.horizon, 3, 2))),
        lambda env, mdp, costs: ce.optimal_value(env),
        lambda env, mdp, costs: ce.solve_unconstrained(env, costs),
    ],
    ids=[
        "as_policy",
        "as_costs",
        "Costs.check_compatible",
        "MarkovPolicy.uniform",
        "MarkovPolicy.check_compatible",
        "count_trajectories",
        "enumerate_trajectories",
        "violation_probability_by_enumeration",
        "expected_return_by_enumeration",
        "Trajectories.probabilities",
        "violation_probability",
        "expected_return",
        "solve_chance_constrained",
        "violation_probability_gradient",
        "violation_probability_gradient_autograd",
        "expected_return_gradient",
        "expected_return_gradient_autograd",
        "optimal_value",
        "solve_unconstrained",
    ],
)
def test_a_gymnasium_env_is_a_type_error_naming_mdp(gym_env, small, call):
    mdp, costs = small
    with pytest.raises(TypeError, match=GYM_MESSAGE):
        call(gym_env, mdp, costs)


# Indices and dtypes.


def _trajectory():
    return np.array([[0, 1, 2]]), np.array([[1, 0]])


@pytest.mark.parametrize("method", ["nu", "violates", "cumulative_integer_costs"])
def test_costs_indices_are_checked(small, method):
    _, costs = small
    states, actions = _trajectory()
    call = getattr(costs, method)
    reference = call(states, actions)
    negative = states.copy()
    negative[0, 1] = -2  # numpy would read state 1 from the end
    with pytest.raises(ValueError, match=r"states: expected indices in \[0, 3\), got -2 at index \(0, 1\)"):
        call(negative, actions)
    with pytest.raises(ValueError, match=r"actions: expected indices in \[0, 2\), got -1 at index \(0, 0\)"):
        call(states, -actions)
    with pytest.raises(ValueError, match=r"states: expected indices in \[0, 3\), got 3"):
        call(states + 1, actions)
    with pytest.raises(ValueError, match="states: expected integer indices, got dtype float64"):
        call(states.astype(float), actions)
    with pytest.raises(ValueError, match="actions: expected integer indices, got dtype bool"):
        call(states, actions.astype(bool))
    with pytest.raises(ValueError, match=r"states, actions: expected shapes \(K, H\+1\) and \(K, H\)"):
        call(states[:, :2], actions)
    with pytest.raises(ValueError, match="states: expected a 2-dimensional array of indices, got shape"):
        call(states[0], actions)
    np.testing.assert_array_equal(call(states, actions), reference)


def test_trajectory_probabilities_indices_are_checked(small):
    mdp, _ = small
    policy = ce.MarkovPolicy.uniform(mdp)
    states, actions = _trajectory()
    assert Trajectories(states, actions).probabilities(mdp, policy)[0] > 0
    with pytest.raises(ValueError, match=r"states: expected indices >= 0, got -1 at index \(0, 2\)"):
        Trajectories(np.array([[0, 1, -1]]), actions)
    with pytest.raises(ValueError, match=r"actions: expected indices in \[0, 2\), got 2"):
        Trajectories(states, actions + 1).probabilities(mdp, policy)
    with pytest.raises(ValueError, match="states: expected integer indices, got dtype float64"):
        Trajectories(states.astype(float), actions)
    with pytest.raises(
        ValueError, match=r"expected shapes \(K, H\+1\) and \(K, H\) with H = 2, got \(1, 4\) and \(1, 3\)"
    ):
        Trajectories(np.array([[0, 1, 2, 0]]), np.array([[1, 0, 0]])).probabilities(mdp, policy)


def test_deterministic_policy_actions_are_checked():
    with pytest.raises(ValueError, match=r"actions: expected indices in \[0, 3\), got -1 at index \(1, 0\)"):
        ce.MarkovPolicy.deterministic(np.array([[0, 1], [-1, 2]]), 3)
    with pytest.raises(ValueError, match=r"actions: expected indices in \[0, 3\), got 3"):
        ce.MarkovPolicy.deterministic(np.array([[0, 3]]), 3)
    with pytest.raises(ValueError, match="actions: expected integer indices, got dtype float64"):
        ce.MarkovPolicy.deterministic(np.array([[0.0, 1.0]]), 3)
    with pytest.raises(ValueError, match="n_actions: expected an integer >= 1, got True"):
        ce.MarkovPolicy.deterministic(np.array([[0, 0]]), True)
    assert ce.MarkovPolicy.deterministic(np.array([[0, 2]]), 3).probs[0, 1, 2] == 1.0


def test_decision_function_indices_are_checked():
    decision = TabularDecisionFunction(np.zeros((1, 3, 2, 3)))
    states, actions = _trajectory()
    with pytest.raises(ValueError, match=r"states: expected indices in \[0, 3\), got -1"):
        decision(np.array([[0, -1, 2]]), actions)
    with pytest.raises(ValueError, match="actions: expected integer indices, got dtype float64"):
        decision(states, actions.astype(float))


@pytest.mark.parametrize("kind", ["complex", "bool", "string", "object-of-string"])
def test_core_types_refuse_non_real_arrays(small, kind):
    mdp, costs = small

    def spoil(array):
        array = np.asarray(array)
        if kind == "complex":
            return array + 1e-3j
        if kind == "bool":
            return array > 0
        if kind == "string":
            return array.astype(str)
        return array.astype(str).astype(object)

    description = {"complex": "complex", "bool": "boolean", "string": "string", "object-of-string": "string"}[kind]
    message = f"expected real numbers, got {description} values"
    with pytest.raises(ValueError, match=f"transition: {message}"):
        FiniteMDP(mdp.initial, spoil(mdp.transition), mdp.reward, mdp.horizon)
    with pytest.raises(ValueError, match=f"reward: {message}"):
        FiniteMDP(mdp.initial, mdp.transition, spoil(mdp.reward), mdp.horizon)
    with pytest.raises(ValueError, match=f"costs: {message}"):
        Costs(spoil(costs.values))
    with pytest.raises(ValueError, match=f"thresholds: {message}"):
        Costs(costs.values, spoil([0.5]))
    with pytest.raises(ValueError, match=f"costs: {message}"):
        as_costs(spoil(costs.values[0]), mdp=mdp)
    with pytest.raises(ValueError, match=f"policy: {message}"):
        ce.MarkovPolicy(spoil(ce.MarkovPolicy.uniform(mdp).probs))
    logits = np.zeros((mdp.horizon, mdp.n_states, mdp.n_actions))
    with pytest.raises(ValueError, match=f"logits: {message}"):
        ce.MarkovPolicy.from_logits(spoil(logits + 1))
    with pytest.raises(ValueError, match=f"costs: {message}"):
        TabularDecisionFunction(spoil(costs.values))


def test_complex_logits_of_every_gradient_function(small):
    # The gradient functions (gradients.py) read their logits through the shared as_float_array.
    mdp, costs = small
    logits = np.zeros((mdp.horizon, mdp.n_states, mdp.n_actions)) + 0.5j
    for gradient in (ce.violation_probability_gradient, ce.violation_probability_gradient_autograd):
        with pytest.raises(ValueError, match="logits: expected real numbers, got complex values"):
            gradient(mdp, logits, costs)
    for gradient in (ce.expected_return_gradient, ce.expected_return_gradient_autograd):
        with pytest.raises(ValueError, match="logits: expected real numbers, got complex values"):
            gradient(mdp, logits)
    layered = ce.layered_mdp(mdp, costs)
    augmented = [np.zeros((layer.size, mdp.n_actions)) + 0.5j for layer in layered.layers[:-1]]
    for gradient in (
        ce.augmented_violation_probability_gradient,
        ce.augmented_violation_probability_gradient_autograd,
        ce.augmented_expected_return_gradient,
    ):
        with pytest.raises(ValueError, match=r"logits\[0\]: expected real numbers, got complex values"):
            gradient(layered, augmented)


def test_mixed_lists_and_fractions():
    # A list mixing booleans with numbers becomes a float array in numpy; it is refused before that.
    with pytest.raises(ValueError, match="initial: expected real numbers, got boolean values"):
        FiniteMDP([True, 0.0], np.full((2, 1, 2), 0.5), np.zeros((2, 1, 2)), 1)
    with pytest.raises(ValueError, match="expected real numbers, got NoneType values"):
        as_float_array("x", np.array([1.0, None], dtype=object))
    # Exact fractions stay valid for Costs (and object arrays of them for floats).
    exact = Costs(np.full((1, 2, 1, 2), Fraction(1, 3), dtype=object), [Fraction(2, 3)])
    assert exact.scale == 3 and exact.integer_thresholds.tolist() == [2]
    np.testing.assert_array_equal(as_float_array("x", np.array([Fraction(1, 4)], dtype=object)), [0.25])


@pytest.mark.parametrize("value", [True, np.True_, "0.1", b"0.1", None, [0.1]])
def test_delta_must_be_a_real_number(value):
    with pytest.raises(ValueError, match="delta: expected a number in"):
        check_delta(value)
    with pytest.raises(ValueError, match="delta: expected a number in"):
        frozen_lake(horizon=2, delta=value)


def test_delta_accepts_real_numbers(small):
    assert check_delta(np.float32(0.25)) == 0.25 and check_delta(Fraction(1, 4)) == 0.25
    assert check_delta(np.array(0.25)) == 0.25
    mdp, costs = small
    with pytest.raises(ValueError, match="delta: expected a number in"):
        ce.solve_chance_constrained(mdp, costs, True, solver="DUAL")
    with pytest.raises(ValueError, match="delta: expected a number in"):
        ce.solve_chance_constrained(mdp, costs, "0.1", solver="DUAL")


@pytest.mark.parametrize("flag", ["no", "False", 0, 1, None, np.array(True)])
def test_bool_flags_must_be_booleans(small, flag):
    _, costs = small
    with pytest.raises(ValueError, match=re.escape(f"bounded: expected True or False, got {flag!r}")):
        Costs(costs.values, bounded=flag)
    with pytest.raises(ValueError, match="progress: expected True or False"):
        fit_torch(*_trajectory(), np.array([1]), lambda seed: None, progress=flag)


def test_bounded_no_does_not_act_as_true():
    # The case: bounded="no" used to act as True (a non-empty string), rejecting costs outside [-1, 1].
    with pytest.raises(ValueError, match="bounded: expected True or False, got 'no'"):
        Costs(np.full((1, 1, 1, 1), 2.0), bounded="no")
    assert Costs(np.full((1, 1, 1, 1), 2.0), bounded=False).integer_values.item() == 2


@pytest.mark.parametrize("value", [True, "0.1", 1 + 0j, None])
def test_exact_values_must_be_real_numbers(value):
    with pytest.raises(ValueError, match=r"x: expected a real number \(int, float or fractions.Fraction\)"):
        to_fraction("x", value, None)
    with pytest.raises(ValueError, match="denominator: expected a positive integer, got True"):
        Costs(np.zeros((1, 1, 1, 1)), denominator=True)


# An unknown ERM solver.


def test_unknown_erm_solver_raises_naming_the_choices():
    states, actions = _trajectory()
    labels = np.array([1])
    choices = list(convex_solvers("logistic"))
    assert "CLARABEL" in choices
    with pytest.raises(ValueError, match=r"solver: expected one of \['CLARABEL'.*\] .*logistic loss.*got 'bogus'"):
        fit_tabular_convex(states, actions, labels, 3, 2, solver="bogus")
    with pytest.raises(ValueError, match="solver: expected one of"):
        ConvexTabularERM(states, actions, 3, 2, solver="bogus")
    # A solver that cannot handle the logistic loss's exponential cones is refused up front, not a "solver_error".
    if "HIGHS" in convex_solvers("squared"):
        assert "HIGHS" not in choices
        with pytest.raises(ValueError, match="solver: expected one of"):
            fit_tabular_convex(states, actions, labels, 3, 2, solver="HIGHS")
        assert fit_tabular_convex(states, actions, labels, 3, 2, loss="squared", solver="HIGHS").decision is not None
    assert fit_tabular_convex(states, actions, labels, 3, 2, solver="clarabel").status == "optimal"
