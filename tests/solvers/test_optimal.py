"""Exact optima: the E-CMDP and C-CMDP LPs, the Lagrangian-dual path, and the best Markov policy.

References used here are independent of the LPs: backward induction for the unconstrained optimum, and
brute-force enumeration of every deterministic policy on tiny MDPs, whose (violation, return) points span
the achievable set (randomised policies are mixtures of deterministic ones), so the constrained optimum is
the upper concave envelope of those points at the constraint level.
"""

from __future__ import annotations

import inspect
import itertools
import subprocess
import sys
import time
import warnings
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from clhf_exact._validation import ROUND_OFF
from clhf_exact.costs import Costs
from clhf_exact.engine.augmented import build_layered_mdp, layered_mdp
from clhf_exact.engine.evaluation import expected_costs, expected_return, state_distribution, violation_probability
from clhf_exact.engine.gradients import expected_return_gradient, violation_probability_gradient
from clhf_exact.envs import frozen_lake, frozen_lake_variant
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import softmax
from clhf_exact.solvers.lagrangian import (
    LESS_VIOLATION,
    MORE_VIOLATION,
    lagrangian_policy,
    mix,
    safest_policy,
    solve_dual,
)
from clhf_exact.solvers.markov_chance import best_markov_policy, natural_gradient_direction
from clhf_exact.solvers.optimal import (
    SOLVER_BYTES_PER_ENTRY,
    chance_lp,
    lp_memory_estimate,
    min_violation_probability,
    optimal_value,
    solve_chance_constrained,
    solve_expected_constrained,
    solve_unconstrained,
)
from clhf_exact.testing import cost_functions, finite_mdps, logit_tables

PROPERTY = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
TINY = settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much]
)

pytestmark = pytest.mark.filterwarnings("ignore:Solution may be inaccurate")


@st.composite
def conflicting_problems(draw, max_states: int = 3, max_horizon: int = 3):
    """``(mdp, costs)`` with A = 2 where return and risk pull together: c(s, a, s') = risk ∈ {0, 1/2, 1},
    r = risk + noise ∈ {-1/2, 0, 1/2}, θ ∈ {0, 1/2, 1}; random problems rarely make the constraint bind."""
    n_states, n_actions = draw(st.integers(2, max_states)), 2
    shape = (n_states, n_actions, n_states)
    weights = draw(hnp.arrays(np.int64, shape, elements=st.integers(0, 3))).astype(np.float64)
    weights[weights.sum(axis=-1) == 0, 0] = 1.0
    initial = np.zeros(n_states)
    initial[: draw(st.integers(1, n_states))] = 1.0
    risk = draw(hnp.arrays(np.int64, shape, elements=st.integers(0, 2))) / 2
    reward = risk + draw(hnp.arrays(np.int64, shape, elements=st.integers(-1, 1))) / 2
    mdp = FiniteMDP(
        initial / initial.sum(),
        weights / weights.sum(axis=-1, keepdims=True),
        reward,
        draw(st.integers(1, max_horizon)),
    )
    return mdp, Costs(risk[None], [draw(st.sampled_from([0.0, 0.5, 1.0]))])


@st.composite
def random_problems(draw, max_states: int = 3, max_actions: int = 2, max_horizon: int = 3, max_constraints: int = 2):
    mdp = draw(finite_mdps(max_states, max_actions, max_horizon))
    return mdp, draw(cost_functions(mdp, max_constraints))


@st.composite
def chance_problems(draw, max_states: int = 3, max_actions: int = 2, max_horizon: int = 3, max_constraints: int = 2):
    """``(mdp, costs, delta)`` with δ just above the smallest achievable violation probability and at most
    the violation of the safest return-optimal policy, so that the constraint binds whenever it can."""
    mdp, costs = draw(
        st.one_of(
            conflicting_problems(max_states, max_horizon),
            random_problems(max_states, max_actions, max_horizon, max_constraints),
        )
    )
    layered = layered_mdp(mdp, costs)
    smallest = min(1.0, safest_policy(layered).violation_probability + 1e-6)
    unconstrained = max(smallest, lagrangian_policy(layered, 0.0).violation_probability)
    return mdp, costs, smallest + draw(st.floats(0.0, 1.0)) * (unconstrained - smallest)


def _upper_envelope(points: np.ndarray, level: float) -> float:
    """max{ y : (x, y) in the convex hull of ``points`` (K, 2), x ≤ level }, or -inf if no point has x ≤ level."""
    points = np.unique(np.round(points, 12), axis=0)
    below, above = points[points[:, 0] <= level], points[points[:, 0] > level]
    if len(below) == 0:
        return -np.inf
    best = below[:, 1].max()
    if len(above):
        x0, y0 = below[:, None, 0], below[:, None, 1]
        x1, y1 = above[None, :, 0], above[None, :, 1]
        best = max(best, float(np.max(y0 + (y1 - y0) * (level - x0) / (x1 - x0))))
    return float(best)


def _all_deterministic_augmented(layered) -> tuple[np.ndarray, np.ndarray]:
    """(violation, return) of every deterministic policy on the nodes of ``layered``; each ``(K,)``."""
    n_actions = layered.mdp.n_actions
    sizes = layered.layer_sizes[:-1]
    choices = np.array(list(itertools.product(range(n_actions), repeat=sum(sizes))), dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    mass = np.repeat(np.asarray(layered.initial)[None, :], len(choices), axis=0)
    returns = np.zeros(len(choices))
    for h in range(layered.horizon):
        actions = choices[:, offsets[h] : offsets[h + 1]]
        returns += np.sum(mass * layered.expected_reward(h)[np.arange(sizes[h]), actions], axis=1)
        flow = np.zeros((len(choices), sizes[h] * n_actions))
        np.put_along_axis(flow, np.arange(sizes[h]) * n_actions + actions, mass, axis=1)
        mass = flow @ layered.transitions[h].toarray()
    return mass[:, layered.violated].sum(axis=1), returns


def _all_deterministic_markov(mdp: FiniteMDP, costs: Costs) -> tuple[np.ndarray, np.ndarray]:
    """(v_{c_1}, return) of every deterministic Markov policy; each ``(K,)``."""
    tables = itertools.product(range(mdp.n_actions), repeat=mdp.horizon * mdp.n_states)
    points = []
    for table in tables:
        probs = np.eye(mdp.n_actions)[np.array(table).reshape(mdp.horizon, mdp.n_states)]
        points.append((expected_costs(mdp, probs, costs)[0], expected_return(mdp, probs)))
    return np.array(points).T


# --------------------------------------------------------------------------------------------------------
# Constraints that cannot bind: every path equals backward induction


@PROPERTY
@given(finite_mdps(max_states=4, max_actions=3, max_horizon=4), st.data())
def test_delta_one_and_nonpositive_costs_give_the_unconstrained_optimum(mdp, data):
    costs = data.draw(cost_functions(mdp))
    reference = optimal_value(mdp)
    assert solve_unconstrained(mdp, costs).value == pytest.approx(reference, abs=1e-12)
    for solver in ("CLARABEL", "HIGHS", "DUAL"):
        result = solve_chance_constrained(mdp, costs, 1.0, solver=solver)
        assert result.value == pytest.approx(reference, abs=1e-7)
        assert result.lp_value == pytest.approx(reference, abs=1e-7)
    harmless = Costs(-np.abs(costs.values))
    for solver in ("CLARABEL", "HIGHS"):
        result = solve_expected_constrained(mdp, harmless, solver=solver)
        assert result.value == pytest.approx(reference, abs=1e-7)
        assert result.constraint_gap >= -1e-9


# --------------------------------------------------------------------------------------------------------
# Enumeration on tiny MDPs


@TINY
@given(chance_problems(max_constraints=1))
def test_chance_optimum_is_the_envelope_of_deterministic_augmented_policies(problem):
    mdp, costs, delta = problem
    full = build_layered_mdp(mdp, costs, collapse=False)
    assume(sum(full.layer_sizes[:-1]) <= 12)
    violations, returns = _all_deterministic_augmented(full)
    best_deterministic = returns[violations <= delta + 1e-12].max()
    envelope = _upper_envelope(np.column_stack([violations, returns]), delta)
    for solver, tolerance in (("DUAL", 1e-9), ("HIGHS", 1e-9), ("CLARABEL", 1e-6)):
        result = solve_chance_constrained(mdp, costs, delta, solver=solver)
        assert result.value >= best_deterministic - tolerance
        assert result.value == pytest.approx(envelope, abs=tolerance)
        assert violation_probability(mdp, result.policy, costs) <= delta + 1e-7
        assert result.violation_probability <= delta + 1e-7


@TINY
@given(finite_mdps(max_states=2, max_actions=2, max_horizon=3), st.data())
def test_expected_optimum_is_the_envelope_of_deterministic_markov_policies(mdp, data):
    costs = data.draw(cost_functions(mdp, max_constraints=1))
    assume(mdp.n_actions ** (mdp.horizon * mdp.n_states) <= 256)
    cost_values, returns = _all_deterministic_markov(mdp, costs)
    assume(cost_values.min() < -1e-6)
    envelope = _upper_envelope(np.column_stack([cost_values, returns]), 0.0)
    for solver in ("CLARABEL", "HIGHS", "SCIPY"):
        result = solve_expected_constrained(mdp, costs, solver=solver)
        assert result.value == pytest.approx(envelope, abs=1e-6)
        assert result.expected_costs[0] <= 1e-6


# --------------------------------------------------------------------------------------------------------
# Solvers agree, and the reported numbers are the engine's


@PROPERTY
@given(chance_problems())
def test_solvers_agree_and_results_are_reevaluated(problem):
    mdp, costs, delta = problem
    results = {
        solver: solve_chance_constrained(mdp, costs, delta, solver=solver)
        for solver in ("CLARABEL", "HIGHS", "SCIPY", "DUAL")
    }
    uncollapsed = solve_chance_constrained(mdp, costs, delta, solver="HIGHS", collapse=False)
    reference = results["DUAL"].value
    assert results["CLARABEL"].value == pytest.approx(results["HIGHS"].value, abs=1e-6)
    for result in [*results.values(), uncollapsed]:
        assert result.value == pytest.approx(reference, abs=1e-6)
        assert result.discrepancy <= 1e-6
        assert result.constraint_gap >= -1e-7
        assert result.value == pytest.approx(expected_return(mdp, result.policy), abs=1e-12)
        assert result.violation_probability == pytest.approx(
            violation_probability(mdp, result.policy, costs), abs=1e-12
        )
        np.testing.assert_allclose(result.expected_costs, expected_costs(mdp, result.policy, costs), atol=1e-12)
    assert results["DUAL"].discrepancy <= 1e-9


@PROPERTY
@given(chance_problems())
def test_min_violation_lp_equals_backward_induction(problem):
    mdp, costs, _ = problem
    exact = min_violation_probability(mdp, costs)
    assert min_violation_probability(mdp, costs, solver="CLARABEL") == pytest.approx(exact, abs=1e-7)
    assert min_violation_probability(mdp, costs, solver="HIGHS") == pytest.approx(exact, abs=1e-9)
    assert violation_probability(mdp, safest_policy(layered_mdp(mdp, costs)).policy(), costs) == pytest.approx(
        exact, abs=1e-12
    )


def _plain_occupancy_lp(layered, delta: float) -> float:
    """The C-CMDP LP over every (node, action) of ``layered``, written out independently with linprog."""
    from scipy.optimize import linprog

    n_actions, sizes = layered.mdp.n_actions, layered.layer_sizes
    offsets = np.concatenate([[0], np.cumsum(np.asarray(sizes[:-1]) * n_actions)])
    rows = []
    for h in range(layered.horizon):
        row = np.zeros((sizes[h], offsets[-1]))
        for node, action in itertools.product(range(sizes[h]), range(n_actions)):
            row[node, offsets[h] + node * n_actions + action] = 1.0
        if h > 0:
            row[:, offsets[h - 1] : offsets[h]] -= layered.transitions[h - 1].toarray().T
        rows.append(row)
    violation = np.zeros(offsets[-1])
    violation[offsets[-2] :] = layered.transitions[-1] @ layered.violated
    objective = np.concatenate([layered.expected_reward(h).ravel() for h in range(layered.horizon)])
    rhs = np.concatenate([layered.initial, np.zeros(sum(sizes[1:-1]))])
    result = linprog(-objective, A_ub=violation[None], b_ub=[delta], A_eq=np.vstack(rows), b_eq=rhs, method="highs")
    return -result.fun


@PROPERTY
@given(chance_problems())
def test_lp_over_open_nodes_matches_the_plain_lp_over_all_nodes(problem):
    mdp, costs, delta = problem
    full = build_layered_mdp(mdp, costs, collapse=False)
    collapsed, uncollapsed = chance_lp(layered_mdp(mdp, costs)), chance_lp(full)
    assert collapsed.n_variables <= uncollapsed.n_variables <= full.n_state_actions
    reference = _plain_occupancy_lp(full, delta)
    for collapse in (True, False):
        result = solve_chance_constrained(mdp, costs, delta, solver="SCIPY", collapse=collapse)
        assert result.lp_value == pytest.approx(reference, abs=1e-9)
        assert result.value == pytest.approx(reference, abs=1e-9)


# --------------------------------------------------------------------------------------------------------
# The Lagrangian-dual path


@PROPERTY
@given(chance_problems(), st.floats(0.0, 20.0))
def test_lagrangian_policies_tie_break_toward_less_and_more_violation(problem, lam):
    mdp, costs, _ = problem
    layered = layered_mdp(mdp, costs)
    less = lagrangian_policy(layered, lam, tie=LESS_VIOLATION)
    more = lagrangian_policy(layered, lam, tie=MORE_VIOLATION)
    assert less.lagrangian == pytest.approx(more.lagrangian, abs=1e-9)
    assert less.violation_probability <= more.violation_probability + 1e-12
    for greedy in (less, more):
        assert expected_return(mdp, greedy.policy()) == pytest.approx(greedy.value, abs=1e-12)
        assert violation_probability(mdp, greedy.policy(), costs) == pytest.approx(
            greedy.violation_probability, abs=1e-12
        )


@PROPERTY
@given(chance_problems(), st.floats(0.0, 1.0))
def test_a_mixture_of_two_policies_is_one_augmented_policy_with_the_mixed_value(problem, weight):
    mdp, costs, _ = problem
    layered = layered_mdp(mdp, costs)
    low, high = lagrangian_policy(layered, 0.0), safest_policy(layered)
    mixed = mix(low, high, weight)
    assert expected_return(mdp, mixed) == pytest.approx((1 - weight) * low.value + weight * high.value, abs=1e-12)
    assert violation_probability(mdp, mixed, costs) == pytest.approx(
        (1 - weight) * low.violation_probability + weight * high.violation_probability, abs=1e-12
    )


def _binding_problem() -> tuple[FiniteMDP, Costs]:
    """Two steps of a coin whose cost the second choice cannot see unless it conditions on C_h.

    s0 → s1 (cost 0) or s2 (cost 0.5) with probability 1/2 each, both → s3 (cost 0); at s3 action 1 pays
    reward 1 at cost 0.5, action 0 pays nothing; θ = 0.5. Violation iff s2 then action 1.
    """
    n_states, n_actions = 5, 2
    transition = np.zeros((n_states, n_actions, n_states))
    transition[0, :, 1] = transition[0, :, 2] = 0.5
    transition[1, :, 3] = transition[2, :, 3] = 1.0
    transition[3, :, 4] = 1.0
    transition[4, :, 4] = 1.0
    reward = np.zeros((n_states, n_actions, n_states))
    reward[3, 1, 4] = 1.0
    cost = np.zeros((1, n_states, n_actions, n_states))
    cost[0, 0, :, 2] = 0.5
    cost[0, 3, 1, 4] = 0.5
    return FiniteMDP(np.eye(n_states)[0], transition, reward, 3), Costs(cost, [0.5])


@pytest.mark.parametrize("delta", [0.0, 0.1, 0.25, 0.5])
def test_dual_path_mixes_two_policies_to_spend_exactly_delta(delta):
    mdp, costs = _binding_problem()
    # Conditioning on C_3: play action 1 after s1 always; after s2 with probability 2δ.
    expected = 0.5 + min(1.0, 2 * delta) * 0.5
    for solver in ("DUAL", "CLARABEL", "HIGHS", "SCIPY"):
        result = solve_chance_constrained(mdp, costs, delta, solver=solver)
        assert result.value == pytest.approx(expected, abs=1e-7)
        assert result.violation_probability == pytest.approx(min(delta, 0.5), abs=1e-7)
        if 0 < delta < 0.5:
            # D(λ) = λδ + 1/2 + max(1 − λ, 0)/2 has its unique minimum at λ* = 1.
            assert result.multiplier == pytest.approx(1.0, abs=1e-5)
    dual = solve_dual(layered_mdp(mdp, costs), delta)
    assert dual.dual_value == pytest.approx(dual.value, abs=1e-12)
    if 0 < delta < 0.5:
        assert 0 < dual.weight < 1 and dual.lam == pytest.approx(1.0)


def test_markov_policies_lose_what_conditioning_on_the_cost_is_worth():
    mdp, costs = _binding_problem()
    result = best_markov_policy(mdp, costs, 0.1, restarts=3, iterations=300, seed=0)
    # Markov: action 1 at s3 with probability q violates with probability q/2 ≤ 0.1, so q ≤ 0.2.
    assert result.feasible and result.violation_probability <= 0.1 + 1e-12
    assert result.value == pytest.approx(0.2, abs=1e-3)
    assert result.optimum == pytest.approx(0.6, abs=1e-9)
    assert result.gap == pytest.approx(0.4, abs=1e-3)
    again = best_markov_policy(mdp, costs, 0.1, restarts=3, iterations=300, seed=0)
    np.testing.assert_array_equal(again.policy.probs, result.policy.probs)


@PROPERTY
@given(chance_problems(max_constraints=1))
def test_best_markov_policy_is_feasible_and_below_the_augmented_optimum(problem):
    mdp, costs, delta = problem
    result = best_markov_policy(mdp, costs, delta, restarts=2, iterations=40, seed=1)
    assert result.value == pytest.approx(expected_return(mdp, result.policy), abs=1e-12)
    assert result.violation_probability == pytest.approx(violation_probability(mdp, result.policy, costs), abs=1e-12)
    if result.feasible:
        assert result.violation_probability <= delta + 1e-12
        assert result.gap >= -1e-9


@PROPERTY
@given(chance_problems(), st.floats(0.0, 5.0), st.data())
def test_natural_gradient_direction_is_the_preconditioned_theorem2_gradient(problem, lam, data):
    mdp, costs, _ = problem
    logits = data.draw(logit_tables((mdp.horizon, mdp.n_states, mdp.n_actions)))
    probs = softmax(logits)
    mass = state_distribution(mdp, probs)[:-1, :, None]
    exact = expected_return_gradient(mdp, logits) - lam * violation_probability_gradient(mdp, logits, costs)
    direction = natural_gradient_direction(mdp, logits, costs, lam)
    np.testing.assert_allclose(mass * probs * direction, exact, atol=1e-12)


# --------------------------------------------------------------------------------------------------------
# Errors


def _certain_half() -> tuple[FiniteMDP, Costs]:
    """Start in s0 or s1 with probability 1/2; from s1 every step costs 1, so P(violation) = 1/2 always."""
    transition = np.zeros((2, 2, 2))
    transition[0, :, 0] = transition[1, :, 1] = 1.0
    cost = np.zeros((1, 2, 2, 2))
    cost[0, 1] = 1.0
    return FiniteMDP([0.5, 0.5], transition, np.zeros((2, 2, 2)), 3), Costs(cost)


@pytest.mark.parametrize("solver", ["CLARABEL", "HIGHS", "SCIPY", "DUAL"])
def test_infeasible_delta_states_the_smallest_violation_probability(solver):
    mdp, costs = _certain_half()
    with pytest.raises(
        ValueError,
        match=r"delta: the chance constraint .* is infeasible for delta = 0\.25: "
        r"the smallest achievable violation probability is 0\.5; "
        r"expected delta >= 0\.5",
    ):
        solve_chance_constrained(mdp, costs, 0.25, solver=solver)
    assert solve_chance_constrained(mdp, costs, 0.5, solver=solver).violation_probability == pytest.approx(0.5)


@pytest.mark.parametrize("solver", ["CLARABEL", "HIGHS", "SCIPY"])
def test_infeasible_expected_constraints_state_the_smallest_expected_cost(solver):
    mdp, costs = _certain_half()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(
            ValueError,
            match=r"costs: the expected constraints max_n v_c_n <= 0 are infeasible .*"
            r"the smallest achievable max_n v_c_n is 1\.5; expected it <= 0",
        ):
            solve_expected_constrained(mdp, costs, solver=solver)


@pytest.mark.parametrize("delta", [-0.1, 1.5, float("nan"), "half"])
def test_bad_delta_is_rejected(delta):
    mdp, costs = _certain_half()
    with pytest.raises(ValueError, match=r"delta: expected a number in \[0, 1\]"):
        solve_chance_constrained(mdp, costs, delta)


def test_bad_solver_and_arguments_are_rejected():
    mdp, costs = _certain_half()
    with pytest.raises(ValueError, match=r"solver: expected one of 'CLARABEL', 'HIGHS', 'SCIPY', 'DUAL', got 'GUROBI'"):
        solve_chance_constrained(mdp, costs, 0.5, solver="GUROBI")
    with pytest.raises(ValueError, match=r"solver: expected one of 'CLARABEL', 'HIGHS', 'SCIPY', got 'DUAL'"):
        solve_expected_constrained(mdp, costs, solver="DUAL")
    with pytest.raises(ValueError, match=r"lam: expected a finite number >= 0, got -1\.0"):
        lagrangian_policy(layered_mdp(mdp, costs), -1.0)
    with pytest.raises(ValueError, match=r"restarts: expected an integer >= 1, got 0"):
        best_markov_policy(mdp, costs, 0.5, restarts=0)
    with pytest.raises(ValueError, match=r"seed: expected an integer, got 1\.5"):
        best_markov_policy(mdp, costs, 0.5, seed=1.5)


# --------------------------------------------------------------------------------------------------------
# Safe defaults: DUAL, no "optimal" while violating, solver failures and memory named


def test_the_default_solver_is_the_exact_dual_path():
    for function in (solve_chance_constrained, min_violation_probability):
        assert inspect.signature(function).parameters["solver"].default == "DUAL"
    lake = frozen_lake_variant("binding")
    result = solve_chance_constrained(lake.mdp, lake.costs, 0.1)
    assert result.solver == "DUAL" and result.status == "optimal" and result.solver_status == "optimal"
    assert result.violation_probability <= 0.1 + ROUND_OFF
    assert result.value == pytest.approx(29.0517612531, abs=1e-9)


_LOOSE = {"tol_feas": 1e-3, "tol_gap_abs": 1e-3, "tol_gap_rel": 1e-3}


def test_an_lp_policy_that_violates_delta_is_not_called_optimal():
    mdp, costs = _binding_problem()
    result = solve_chance_constrained(mdp, costs, 0.1, solver="CLARABEL", solver_options=_LOOSE)
    excess = result.violation_probability - 0.1
    assert excess > 1e-9
    assert result.solver_status == "optimal" and result.status == "optimal_violating"
    assert result.constraint_gap == pytest.approx(-excess)
    assert f"delta exceeded by {excess:.3e}" in result.message and "solver='DUAL'" in result.message
    for solver in ("HIGHS", "SCIPY", "DUAL"):
        exact = solve_chance_constrained(mdp, costs, 0.1, solver=solver)
        assert exact.status == "optimal" and exact.violation_probability <= 0.1 + ROUND_OFF


def test_an_expected_constraint_policy_that_violates_is_not_called_optimal():
    # A FrozenLake whose E-CMDP constraint binds; Clarabel stops at its tolerance on the wrong side (~3e-8).
    lake = frozen_lake(danger_cost=1.0, safe_cost=Fraction(-1, 200))
    result = solve_expected_constrained(lake.mdp, lake.costs, solver="CLARABEL")
    excess = float(np.max(result.expected_costs))
    assert excess > 1e-9 and result.status == "optimal_violating" and result.solver_status == "optimal"
    assert f"max_n v_c_n <= 0 exceeded by {excess:.3e}" in result.message
    assert result.constraint_gap == pytest.approx(-excess)


def test_a_cvxpy_solver_error_names_the_solver_and_suggests_dual(monkeypatch):
    import cvxpy as cp

    def failing(self, *args, **kwargs):
        raise cp.error.SolverError("Solver 'HIGHS' failed. Try another solver.")

    monkeypatch.setattr(cp.Problem, "solve", failing)
    mdp, costs = _binding_problem()
    with pytest.raises(
        RuntimeError,
        match=r"solver: HIGHS \(through cvxpy\) failed on the C-CMDP LP .*"
        r"Try another solver\.; use solver='DUAL'",
    ):
        solve_chance_constrained(mdp, costs, 0.1, solver="HIGHS")
    with pytest.raises(RuntimeError, match=r"solver: CLARABEL \(through cvxpy\) failed on the E-CMDP LP"):
        solve_expected_constrained(mdp, costs, solver="CLARABEL")
    with pytest.raises(RuntimeError, match=r"solver: HIGHS \(through cvxpy\) failed on the smallest-violation LP"):
        min_violation_probability(mdp, costs, solver="HIGHS")


@pytest.mark.slow
def test_highs_through_cvxpy_on_the_long_lake_fails_clearly_or_succeeds():
    lake = frozen_lake(horizon=100)
    try:
        result = solve_chance_constrained(lake.mdp, lake.costs, 0.1, solver="HIGHS")
    except RuntimeError as error:
        assert "HIGHS" in str(error) and "solver='DUAL'" in str(error)
    else:
        assert result.status in ("optimal", "optimal_inaccurate", "optimal_violating")


_UNDER_RLIMIT = """
import resource, sys, time
limit = {limit}
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
start = time.perf_counter()
from clhf_exact.envs import frozen_lake
from clhf_exact.solvers.optimal import min_violation_probability, solve_chance_constrained, solve_expected_constrained
lake = frozen_lake(horizon={horizon})
calls = [
    lambda: solve_chance_constrained(lake.mdp, lake.costs, 0.1, solver="CLARABEL", memory_budget="{budget}"),
    lambda: min_violation_probability(lake.mdp, lake.costs, solver="HIGHS", memory_budget="{budget}"),
    lambda: solve_expected_constrained(lake.mdp.with_horizon(10**6), lake.costs, memory_budget="{budget}"),
]
for call in calls:
    try:
        call()
    except ValueError as error:
        print("REFUSED", round(time.perf_counter() - start, 2), error)
    else:
        print("SOLVED")
"""


@pytest.mark.integration
def test_an_lp_too_large_for_the_budget_is_refused_quickly_under_an_address_space_limit():
    # FrozenLake at H = 200: the C-CMDP LP has 1.1M variables and 5M nonzeros, ~4 GiB for Clarabel; the
    # process may map only 2 GiB, so without the check the solver would die of an allocation failure.
    code = _UNDER_RLIMIT.format(limit=2 * 2**30, horizon=200, budget="1GB")
    start = time.perf_counter()
    completed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    elapsed = time.perf_counter() - start
    assert completed.returncode == 0, completed.stderr
    lines = completed.stdout.strip().splitlines()
    assert len(lines) == 3 and all(line.startswith("REFUSED") for line in lines), completed.stdout
    assert elapsed < 30
    for line, what in zip(
        lines, ("C-CMDP LP for CLARABEL", "smallest-violation LP for HIGHS", "E-CMDP LP for CLARABEL")
    ):
        assert f"memory_budget: the {what}" in line and "more than the memory budget of 953.67 MiB" in line
    assert "use solver='DUAL'" in lines[0] and "use solver='DUAL'" in lines[1]


def test_lp_memory_estimate_is_checked_before_building():
    mdp, costs = _binding_problem()
    with pytest.raises(ValueError, match=r"memory_budget: the C-CMDP LP for SCIPY \(\d+ variables"):
        solve_chance_constrained(mdp, costs, 0.1, solver="SCIPY", memory_budget=1000)
    assert solve_chance_constrained(mdp, costs, 0.1, memory_budget=10**6).status == "optimal"
    assert lp_memory_estimate(10, 5, 20, "CLARABEL") == SOLVER_BYTES_PER_ENTRY["CLARABEL"] * (20 + 2 * 10 + 5)
