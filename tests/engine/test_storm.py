"""Storm, an independent probabilistic model checker, in exact arithmetic, against this package's numbers.

Each instance is exported by :func:`clhf_exact.io.export.to_prism`, parsed and built by Storm
(``stormpy.build_model[stormpy.Rational]``, exact environment) and checked for (a) P^π(ν(T) > 0) of Markov
policies (the DTMC), (b) min_π P^π(ν(T) > 0) (``Pmin``) and (c) the C-CMDP optimum over all history-dependent
policies (Storm's multi-objective query), on the paper's FrozenLake, its binding variant, a lake with θ ≠ 0 and
small hypothesis-drawn MDPs whose costs tie exactly (:mod:`clhf_exact.testing`). Storm's values are exact
rationals; ours are floats from the exact integer cost arithmetic, so they agree to round-off.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from clhf_exact.engine.augmented import layered_mdp
from clhf_exact.engine.evaluation import expected_return, violation_probability
from clhf_exact.envs import frozen_lake, frozen_lake_variant
from clhf_exact.io.export import to_prism, write_prism
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy
from clhf_exact.solvers.lagrangian import lagrangian_policy
from clhf_exact.solvers.optimal import min_violation_probability, optimal_value, solve_chance_constrained
from clhf_exact.testing import cost_functions, finite_mdps, markov_policies
from clhf_exact.testing.storm import storm_values

pytestmark = pytest.mark.integration

try:
    import stormpy  # noqa: F401  (the module skips without it)
except ImportError as error:  # stormpy==2.0.0 is in the test extra; a plain install may lack it
    pytest.skip(
        f"stormpy is not importable ({error}); install the test extra: pip install -e '.[test]'",
        allow_module_level=True,
    )

SMALL = settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much]
)


def _storm(tmp_path, text: str, formulas: list[str]) -> list[Fraction]:
    return storm_values(text, formulas, tmp_path)


def _multi(delta: Fraction) -> str:
    return f'multi(R{{"r"}}max=? [C], P<={delta.numerator}/{delta.denominator} [F "violated"])'


LAKES = {
    "paper": frozen_lake(),
    "binding": frozen_lake_variant("binding"),
    "threshold -14": frozen_lake(threshold=-14),  # θ ≠ 0: the threshold must reach the exported model
}


def _random_policy(mdp: FiniteMDP, seed: int) -> MarkovPolicy:
    """π(a | s) ∝ integer weights 1..4, the same at every h: short exact rationals keep Storm's build at ~2 s
    (h-dependent policies are exercised on the small MDPs below; on H = 50 Storm takes ~15 s to build them)."""
    weights = np.random.default_rng(seed).integers(1, 5, size=(1, mdp.n_states, mdp.n_actions))
    return MarkovPolicy(np.repeat(weights / weights.sum(axis=-1, keepdims=True), mdp.horizon, axis=0))


@pytest.mark.parametrize(("name", "which"), [("paper", "uniform"), ("binding", "random"), ("threshold -14", "random")])
def test_frozen_lake_violation_of_markov_policies_matches_storm(tmp_path, name, which):
    lake = LAKES[name]
    mdp = lake.mdp
    policy = MarkovPolicy.uniform(mdp) if which == "uniform" else _random_policy(mdp, 12)
    ours = violation_probability(mdp, policy, lake.costs)
    assert ours > 1e-12 or name == "paper"
    storm, value = _storm(tmp_path, to_prism(mdp, lake.costs, policy), ['P=? [F "violated"]', 'R{"r"}=? [C]'])
    assert abs(float(storm) - ours) <= 1e-12
    assert abs(float(value) - expected_return(mdp, policy)) <= 1e-12


@pytest.mark.parametrize("name", list(LAKES))
def test_frozen_lake_smallest_violation_and_chance_optimum_match_storm(tmp_path, name):
    lake = LAKES[name]
    delta = Fraction(1, 10)
    smallest = min_violation_probability(lake.mdp, lake.costs)
    formulas = ['Pmin=? [F "violated"]', 'R{"r"}max=? [C]']
    # The multi-objective query costs Storm ~5 s per lake: the paper's lake and the binding variant only.
    feasible = smallest <= float(delta) and name != "threshold -14"
    storm = _storm(tmp_path, to_prism(lake.mdp, lake.costs), formulas + ([_multi(delta)] if feasible else []))
    assert abs(float(storm[0]) - smallest) <= 1e-12
    assert abs(float(storm[1]) - optimal_value(lake.mdp)) <= 1e-9
    if feasible:
        optimum = solve_chance_constrained(lake.mdp, lake.costs, float(delta), solver="DUAL")
        assert optimum.status == "optimal"
        assert abs(float(storm[2]) - optimum.value) <= 1e-9
    if name == "binding":
        assert storm[2] < storm[1]  # the constraint binds


def test_collapsed_and_full_products_agree_and_write_prism_writes_the_text(tmp_path):
    lake = frozen_lake_variant("binding", horizon=20)
    policy = _random_policy(lake.mdp, 3)
    collapsed = _storm(tmp_path, to_prism(lake.mdp, lake.costs, policy), ['P=? [F "violated"]'])
    full = _storm(tmp_path, to_prism(lake.mdp, lake.costs, policy, collapse=False), ['P=? [F "violated"]'])
    assert collapsed == full
    path = write_prism(tmp_path / "lake.prism", lake.mdp, lake.costs)
    assert path.read_text(encoding="utf-8") == to_prism(lake.mdp, lake.costs)


@st.composite
def small_problems(draw):
    mdp = draw(finite_mdps(max_states=3, max_actions=2, max_horizon=4))
    return mdp, draw(cost_functions(mdp, max_constraints=2)), draw(markov_policies(mdp))


@SMALL
@given(small_problems(), st.integers(0, 16), st.booleans())
def test_small_mdps_with_exact_ties_match_storm(tmp_path_factory, problem, sixteenths, collapse):
    mdp, costs, policy = problem
    tmp_path = tmp_path_factory.mktemp("storm")
    (storm_violation,) = _storm(tmp_path, to_prism(mdp, costs, policy, collapse=collapse), ['P=? [F "violated"]'])
    assert abs(float(storm_violation) - violation_probability(mdp, policy, costs)) <= 1e-12

    smallest = min_violation_probability(mdp, costs)
    delta = Fraction(sixteenths, 16)
    feasible = float(delta) >= smallest + 1e-9
    formulas = ['Pmin=? [F "violated"]'] + ([_multi(delta)] if feasible else [])
    storm = _storm(tmp_path, to_prism(mdp, costs, collapse=collapse), formulas)
    assert abs(float(storm[0]) - smallest) <= 1e-12
    if feasible:
        optimum = solve_chance_constrained(mdp, costs, float(delta))
        assert optimum.status == "optimal"
        assert abs(float(storm[1]) - optimum.value) <= 1e-9


def test_ties_are_safe_in_the_exported_model(tmp_path):
    # One step of cost 0.1 + 0.2 + ... : three steps 0.1, 0.2, -0.3 sum to 0 exactly (4e-17 > 0 in floats).
    transition = np.zeros((3, 1, 3))
    transition[0, 0, 1] = transition[1, 0, 2] = transition[2, 0, 2] = 1.0
    cost = np.zeros((1, 3, 1, 3))
    cost[0, 0, 0, 1], cost[0, 1, 0, 2], cost[0, 2, 0, 2] = 0.1, 0.2, -0.3
    mdp = FiniteMDP([1.0, 0.0, 0.0], transition, np.zeros((3, 1, 3)), 3)
    policy = np.ones((3, 3, 1))
    assert violation_probability(mdp, policy, cost) == 0.0
    for collapse in (True, False):
        assert _storm(tmp_path, to_prism(mdp, cost, policy, collapse=collapse), ['P=? [F "violated"]']) == [0]
    assert _storm(tmp_path, to_prism(mdp, cost, policy, thresholds=[-0.1]), ['P=? [F "violated"]']) == [1]


def test_bad_arguments_are_rejected():
    lake = LAKES["paper"]
    with pytest.raises(TypeError, match=r"mdp: expected a clhf_exact.FiniteMDP, got numpy.ndarray"):
        to_prism(lake.mdp.transition, lake.costs)
    with pytest.raises(ValueError, match=r"policy: expected shape \(H, S, A\) = \(50, 25, 5\)"):
        to_prism(lake.mdp, lake.costs, np.full((49, 25, 5), 0.2))
    augmented = lagrangian_policy(layered_mdp(lake.mdp, lake.costs), 0.0).policy()
    with pytest.raises(TypeError, match=r"policy: expected a MarkovPolicy or an \(H, S, A\) array"):
        to_prism(lake.mdp, lake.costs, augmented)
    with pytest.raises(ValueError, match=r"collapse: expected True or False, got 'no'"):
        to_prism(lake.mdp, lake.costs, collapse="no")
