"""The exact C-CMDP frontier V(δ), against pointwise DUAL and LP solves and Storm."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import clhf_exact as ce
from clhf_exact.envs import frozen_lake_variant
from clhf_exact.solvers import lagrangian as lg
from clhf_exact.solvers.frontier import Frontier, chance_constrained_frontier
from clhf_exact.testing import cost_functions, finite_mdps

SMALL = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _is_concave_with_true_kinks(frontier: Frontier) -> bool:
    """Increasing breakpoints, decreasing slopes, and every interior breakpoint strictly above the chord of its
    neighbours (a vertex of the envelope, not a point on a segment)."""
    deltas, values = frontier.deltas, frontier.values
    if np.any(np.diff(deltas) <= 0) or np.any(np.diff(frontier.multipliers) >= 0):
        return False
    for i in range(1, len(deltas) - 1):
        chord = np.interp(deltas[i], [deltas[i - 1], deltas[i + 1]], [values[i - 1], values[i + 1]])
        if values[i] <= chord + 1e-12:
            return False
    return True


@SMALL
@given(st.data())
def test_frontier_matches_pointwise_dual_solves(data):
    mdp = data.draw(finite_mdps(max_states=4, max_actions=3, max_horizon=5))
    costs = data.draw(cost_functions(mdp))
    frontier = chance_constrained_frontier(mdp, costs)
    layered = ce.build_layered_mdp(mdp, costs)
    assert frontier.smallest_delta == pytest.approx(lg.safest_policy(layered).violation_probability, abs=1e-12)
    assert _is_concave_with_true_kinks(frontier)
    for delta in [
        frontier.smallest_delta,
        # δ_min of a surely violating problem may be 1 + 2e-16 (a float sum of probabilities).
        *data.draw(st.lists(st.floats(min(frontier.smallest_delta, 1.0), 1.0), min_size=1, max_size=3)),
    ]:
        assert frontier(delta) == pytest.approx(lg.solve_dual(layered, delta).value, abs=1e-9)
    # Each breakpoint's policy attains its point exactly.
    for delta, value, policy in zip(frontier.deltas, frontier.values, frontier.policies):
        assert (policy.violation_probability, policy.value) == (delta, value)
    if frontier.smallest_delta > 1e-9:
        with pytest.raises(ValueError, match="delta: the chance constraint is infeasible"):
            frontier(frontier.smallest_delta / 2)


def test_frontier_of_the_binding_lake_matches_the_lp_and_has_many_kinks():
    lake = frozen_lake_variant("binding", horizon=10)
    frontier = chance_constrained_frontier(lake.mdp, lake.costs)
    assert len(frontier.deltas) > 10 and _is_concave_with_true_kinks(frontier)
    for delta in (0.01, 0.05, 0.1):
        lp = ce.solve_chance_constrained(lake.mdp, lake.costs, delta, solver="SCIPY")
        assert frontier(delta) == pytest.approx(lp.lp_value, abs=1e-6)
    # Perturbed evidence: dropping a breakpoint makes the interpolation disagree with the pointwise optimum there.
    middle = len(frontier.deltas) // 2
    dropped = Frontier(
        np.delete(frontier.deltas, middle),
        np.delete(frontier.values, middle),
        np.delete(frontier.multipliers, middle),
        frontier.policies,
        frontier.sweeps,
    )
    pointwise = ce.solve_chance_constrained(lake.mdp, lake.costs, float(frontier.deltas[middle])).value
    assert frontier(frontier.deltas[middle]) == pytest.approx(pointwise, abs=1e-9)
    assert abs(dropped(frontier.deltas[middle]) - pointwise) > 1e-9


def test_frontier_on_the_lattice_equals_the_layered_one():
    from clhf_exact.engine import lattice as lt
    from clhf_exact.envs import lake

    instance = lake(12, horizon=60, danger_cost=Fraction(1, 5), safe_cost=Fraction(-1, 50))
    assert lt.lattice_for(instance.mdp, instance.costs) is not None
    on_lattice = chance_constrained_frontier(instance.mdp, instance.costs)
    layered = ce.build_layered_mdp(instance.mdp, instance.costs)
    for delta in np.linspace(on_lattice.smallest_delta, on_lattice.deltas[-1], 5):
        assert on_lattice(delta) == pytest.approx(lg.solve_dual(layered, float(delta)).value, abs=1e-9)


@pytest.mark.integration
def test_frontier_matches_storm_multi_objective_points(tmp_path):
    stormpy = pytest.importorskip("stormpy")
    from clhf_exact.io.export import to_prism

    lake = frozen_lake_variant("binding", horizon=6)
    frontier = chance_constrained_frontier(lake.mdp, lake.costs)
    path = tmp_path / "model.prism"
    path.write_text(to_prism(lake.mdp, lake.costs), encoding="utf-8")
    program = stormpy.parse_prism_program(str(path))
    deltas = [Fraction(1, 50), Fraction(1, 10)]
    formulas = [f'multi(R{{"r"}}max=? [C], P<={d.numerator}/{d.denominator} [F "violated"])' for d in deltas]
    properties = stormpy.parse_properties(";".join(formulas), program)
    model = stormpy.build_model[stormpy.Rational](program, properties)
    environment = stormpy.environments.exact()
    environment.modelchecker().multi().precision = stormpy.Rational(0)
    for delta, prop in zip(deltas, properties):
        result = stormpy.model_checking(model, prop, only_initial_states=True, environment=environment)
        assert frontier(float(delta)) == pytest.approx(
            float(Fraction(str(result.get_value(model.initial_states[0])))), abs=1e-9
        )


def test_a_constraint_that_never_binds_gives_one_point():
    lake = frozen_lake_variant("binding", horizon=3)  # three steps cannot reach five danger visits
    frontier = chance_constrained_frontier(lake.mdp, lake.costs)
    assert len(frontier.deltas) == 1 and frontier.smallest_delta == 0.0
    assert frontier(0.5) == pytest.approx(ce.optimal_value(lake.mdp), abs=1e-12)
