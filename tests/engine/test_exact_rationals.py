"""``exact=True`` returns rationals equal to Storm's exact-mode values, and the floats are within their
documented rounding bound of them."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import clhf_exact as ce
from clhf_exact.engine import exact_rational
from clhf_exact.engine.evaluation import FLOAT_ERROR_BOUND
from clhf_exact.envs import frozen_lake
from clhf_exact.io.export import to_prism
from clhf_exact.testing import cost_functions, finite_mdps, markov_policies
from clhf_exact.testing.storm import storm_values

SMALL = settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much]
)


@st.composite
def small_problems(draw):
    mdp = draw(finite_mdps(max_states=3, max_actions=2, max_horizon=4))
    return mdp, draw(cost_functions(mdp, max_constraints=2)), draw(markov_policies(mdp))


def _storm(tmp_path, text: str, formulas: list[str]) -> list[Fraction]:
    pytest.importorskip("stormpy")
    return storm_values(text, formulas, tmp_path)


@pytest.mark.integration
@SMALL
@given(small_problems())
def test_exact_violation_and_return_equal_storm_exact_rationals(tmp_path_factory, problem):
    mdp, costs, policy = problem
    violation = ce.violation_probability(mdp, policy, costs, exact=True)
    value = ce.expected_return(mdp, policy, exact=True)
    assert isinstance(violation, Fraction) and isinstance(value, Fraction)
    storm = _storm(
        tmp_path_factory.mktemp("storm"), to_prism(mdp, costs, policy), ['P=? [F "violated"]', 'R{"r"}=? [C]']
    )
    assert violation == storm[0]
    assert value == storm[1]
    # The float engine is within its documented bound (relative: nonnegative sums) of the rational.
    floating = ce.violation_probability(mdp, policy, costs)
    assert abs(Fraction(floating) - violation) <= Fraction(1e-15) * violation + Fraction(FLOAT_ERROR_BOUND) * 1e-300
    scale = max(1.0, mdp.horizon * float(np.max(np.abs(mdp.expected_reward))))
    assert abs(Fraction(ce.expected_return(mdp, policy)) - value) <= Fraction(1e-15) * Fraction(scale)


@SMALL
@given(small_problems())
def test_exact_expected_costs_and_gradient_agree_with_the_float_engine(problem):
    mdp, costs, policy = problem
    exact_costs = ce.expected_costs(mdp, policy, costs, exact=True)
    assert exact_costs.dtype == object and all(isinstance(v, Fraction) for v in exact_costs)
    scale = max(1.0, mdp.horizon)
    np.testing.assert_allclose(
        exact_costs.astype(float), ce.expected_costs(mdp, policy, costs), rtol=0, atol=1e-15 * scale
    )
    probs = np.clip(policy.probs, 1e-3, None)
    probs = probs / probs.sum(axis=-1, keepdims=True)
    logits = np.log(probs)
    gradient = ce.violation_probability_gradient(mdp, logits, costs, exact=True)
    assert gradient.shape == probs.shape and all(isinstance(v, Fraction) for v in gradient.ravel())
    # A softmax gradient sums to zero over the actions of each (h, s): exactly here.
    assert all(sum(gradient[h, s]) == 0 for h in range(mdp.horizon) for s in range(mdp.n_states))
    np.testing.assert_allclose(
        gradient.astype(float), ce.violation_probability_gradient(mdp, logits, costs), rtol=0, atol=1e-15
    )


def test_exact_ties_stay_safe_and_exact_is_checked():
    # 0.1 + 0.2 − 0.3 = 0 exactly: the tie is safe; in floats the sum is 5.6e-17 > 0.
    transition = np.zeros((3, 1, 3))
    transition[0, 0, 1] = transition[1, 0, 2] = transition[2, 0, 2] = 1.0
    cost = np.zeros((1, 3, 1, 3))
    cost[0, 0, 0, 1], cost[0, 1, 0, 2], cost[0, 2, 0, 2] = 0.1, 0.2, -0.3
    mdp = ce.FiniteMDP([1.0, 0.0, 0.0], transition, np.zeros((3, 1, 3)), 3)
    policy = np.ones((3, 3, 1))
    assert ce.violation_probability(mdp, policy, cost, exact=True) == 0
    assert ce.violation_probability(mdp, policy, cost, thresholds=[-0.1], exact=True) == 1
    with pytest.raises(ValueError, match="exact: expected True or False, got 'yes'"):
        ce.violation_probability(mdp, policy, cost, exact="yes")


@pytest.mark.integration
def test_exact_binding_frozen_lake_equals_storm(tmp_path):
    """The binding lake at H = 6 under a policy with thirds and quarters: many distinct rationals, one exact value."""
    from clhf_exact.envs import frozen_lake_variant

    lake = frozen_lake_variant("binding", horizon=6)
    weights = np.random.default_rng(5).integers(1, 5, size=(1, 25, 5))
    policy = ce.MarkovPolicy(np.repeat(weights / weights.sum(axis=-1, keepdims=True), 6, axis=0))
    exact = ce.violation_probability(lake.mdp, policy, lake.costs, exact=True)
    assert 0 < exact < 1 and exact.denominator > 10**6
    assert [exact] == _storm(tmp_path, to_prism(lake.mdp, lake.costs, policy), ['P=? [F "violated"]'])
    assert exact_rational.backend() in ("flint", "fractions")


def test_exact_refuses_problems_too_large_for_rationals(monkeypatch):
    lake = frozen_lake(horizon=6)
    monkeypatch.setattr(exact_rational, "MAX_EXACT_ENTRIES", 10)
    with pytest.raises(ValueError, match="exact: the layered MDP has .* transition entries, more than the 10"):
        ce.violation_probability(lake.mdp, ce.MarkovPolicy.uniform(lake.mdp), lake.costs, exact=True)
