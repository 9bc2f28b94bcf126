"""The L×L lakes and the dense cost-lattice engine, against the node engine and enumeration."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import clhf_exact as ce
from clhf_exact.engine import lattice as lt
from clhf_exact.engine.trajectories import violation_probability_by_enumeration
from clhf_exact.envs import frozen_lake, lake
from clhf_exact.testing import central_difference, cost_functions, finite_mdps, logit_tables, problems

PROPERTY = settings(max_examples=60, deadline=None)


def _node_engine_probability(mdp, policy, costs):
    layered = ce.build_layered_mdp(mdp, costs)
    return float(ce.node_distribution(layered, policy)[-1][layered.violated].sum())


def _node_engine_gradient(mdp, policy, costs):
    """Remark 2 on the nodes of the layered MDP, summed per (h, s): the node engine's softmax gradient."""
    layered = ce.build_layered_mdp(mdp, costs)
    occupancy = ce.node_distribution(layered, policy)
    action_values, values = ce.violation_values(layered, policy)
    gradient = np.zeros(policy.probs.shape)
    for h in range(mdp.horizon):
        probs = policy.layer_probs(layered, h)
        advantage = action_values[h] - values[h][:, None]
        weights = occupancy[h][:, None] * probs * (advantage - np.sum(probs * advantage, axis=1, keepdims=True))
        np.add.at(gradient[h], layered.layers[h].states, weights)
    return gradient


@PROPERTY
@given(problems())
def test_lattice_probability_matches_the_node_engine_and_enumeration(problem):
    mdp, costs, policy = problem
    lattice = lt.build_cost_lattice(mdp, costs)
    exact = lt.violation_probability(lattice, policy.probs)
    assert exact == pytest.approx(violation_probability_by_enumeration(mdp, policy, costs), abs=1e-12)
    assert exact == pytest.approx(_node_engine_probability(mdp, policy, costs), abs=1e-12)


@PROPERTY
@given(st.data())
def test_lattice_gradient_matches_theorem_2_autograd_and_finite_differences(data):
    mdp = data.draw(finite_mdps())
    costs = data.draw(cost_functions(mdp))
    logits = data.draw(logit_tables((mdp.horizon, mdp.n_states, mdp.n_actions)))
    lattice = lt.build_cost_lattice(mdp, costs)
    probs = ce.softmax(logits)
    remark = lt.violation_gradient(lattice, probs, True)
    theorem = lt.violation_gradient(lattice, probs, False)
    autograd = ce.violation_probability_gradient_autograd(mdp, logits, costs)
    h = data.draw(st.integers(0, mdp.horizon - 1))

    def probability_of_layer(table):
        changed = logits.copy()
        changed[h] = table
        return lt.violation_probability(lattice, ce.softmax(changed))

    np.testing.assert_allclose(theorem, remark, atol=1e-13)
    np.testing.assert_allclose(theorem, autograd, atol=1e-12)
    np.testing.assert_allclose(theorem[h], central_difference(probability_of_layer, logits[h]), atol=1e-7)


def _walk(horizon):
    """State 1 is 'danger' (cost 0.2), state 0 costs −0.3; action 1 goes to 1, action 0 to 0."""
    transition = np.zeros((2, 2, 2))
    transition[:, 0, 0] = 1.0
    transition[:, 1, 1] = 1.0
    costs = np.full((1, 2, 2, 2), -0.3)
    costs[0, :, :, 1] = 0.2
    return ce.FiniteMDP(np.array([1.0, 0.0]), transition, np.zeros((2, 2, 2)), horizon), ce.Costs(costs)


def test_lattice_tie_is_safe():
    """30 steps of 0.2 and 20 of −0.3 sum to exactly 0: safe; one more danger step violates (as the node engine)."""
    mdp, costs = _walk(50)
    lattice = lt.build_cost_lattice(mdp, costs)
    for danger_steps, expected in ((30, 0.0), (31, 1.0)):
        actions = np.array([1] * danger_steps + [0] * (50 - danger_steps))
        policy = ce.MarkovPolicy.deterministic(np.repeat(actions[:, None], 2, axis=1), 2)
        assert lt.violation_probability(lattice, policy.probs) == expected
    # θ = −0.1 turns the tie into a violation.
    actions = np.array([1] * 30 + [0] * 20)
    policy = ce.MarkovPolicy.deterministic(np.repeat(actions[:, None], 2, axis=1), 2)
    assert lt.violation_probability(lt.build_cost_lattice(mdp, costs.with_thresholds([-0.1])), policy.probs) == 1.0


def test_two_constraints_forget_the_one_that_can_no_longer_violate():
    """N = 2 on a lake: the per-constraint sentinel gives the node engine's numbers on fewer entries."""
    instance = lake(7, constraints="two_holes", horizon=30, danger_cost=0.2, safe_cost=-0.02)
    rng = np.random.default_rng(3)
    logits = rng.normal(size=(30, instance.n_states, 5))
    policy = ce.MarkovPolicy.from_logits(logits)
    lattice = lt.build_cost_lattice(instance.mdp, instance.costs)
    exact = _node_engine_probability(instance.mdp, policy, instance.costs)
    assert 0.05 < exact < 0.95
    assert lt.violation_probability(lattice, policy.probs) == pytest.approx(exact, abs=1e-13)
    np.testing.assert_allclose(
        lt.violation_gradient(lattice, policy.probs, True),
        _node_engine_gradient(instance.mdp, policy, instance.costs),
        atol=1e-13,
    )


def test_public_functions_use_the_lattice_on_large_problems_with_the_same_numbers(monkeypatch):
    large = lake(10, horizon=60)
    assert lt.lattice_for(large.mdp, large.costs) is not None  # 94,900 entries ≥ MIN_ENTRIES
    assert lt.lattice_for(*_walk(5)) is None  # tiny: the node engine
    called = []
    original = lt.violation_gradient
    monkeypatch.setattr(
        "clhf_exact.engine.gradients.violation_gradient", lambda *args: called.append(1) or original(*args)
    )
    monkeypatch.setattr(lt, "MIN_ENTRIES", 0)  # route the binding FrozenLake (p ≈ 0.3) through the lattice too
    instance = frozen_lake(safe_cost=-0.02, horizon=40)
    mdp, costs = instance.mdp, instance.costs
    rng = np.random.default_rng(7)
    logits = rng.normal(size=(40, 25, 5))
    policy = ce.MarkovPolicy.from_logits(logits)
    probability = ce.violation_probability(mdp, policy, costs)
    assert 0.01 < probability < 0.99
    assert probability == pytest.approx(_node_engine_probability(mdp, policy, costs), abs=1e-13)
    gradient = ce.violation_probability_gradient(mdp, logits, costs)
    assert called
    np.testing.assert_allclose(gradient, _node_engine_gradient(mdp, policy, costs), atol=1e-13)


def test_lattice_arrays_are_read_only():
    instance = lake(6, horizon=8)
    lattice = lt.cost_lattice(instance.mdp, instance.costs)
    arrays = [lattice.low, lattice.steps, lattice.top, lattice.windows, lattice.increments, *lattice.all_triples]
    for group in (*lattice.triples, *lattice.patterns):
        arrays.extend(group)
    for array in arrays:
        with pytest.raises(ValueError, match="read-only"):
            array.reshape(-1)[:1] = 0


def test_lake_of_size_5_is_the_papers_frozen_lake():
    paper, generalised = frozen_lake(), lake(5)
    assert generalised.mdp.fingerprint == paper.mdp.fingerprint
    assert generalised.costs.fingerprint == paper.costs.fingerprint
    assert generalised.holes == (paper.hole,) and generalised.danger == (paper.danger,)
    assert generalised.goal == paper.goal and generalised.chairs == paper.chairs
    binding = lake(5, safe_cost=-0.02)
    assert binding.costs.fingerprint == ce.envs.frozen_lake_variant("binding").costs.fingerprint


def test_lake_family_layouts_and_costs():
    two = lake(20, constraints="two_holes", horizon=200, danger_cost=0.2, safe_cost=-0.02)
    assert two.mdp.n_states == 400 and two.costs.n_constraints == 2 and two.costs.scale == 50
    assert two.holes == (6 * 20 + 13, 13 * 20 + 6)
    for hole, zone in zip(two.holes, two.danger):
        assert len(zone) == 4 and all(two.mdp.transition[hole, a, hole] == 1.0 for a in range(5))
        for n, other in enumerate(two.danger):
            assert two.costs.values[n, 0, 0, zone[0]] == (0.2 if other == zone else -0.02)
    moving = lake(8, constraints="moving")
    assert moving.costs.values[1, 3, 4, 3] == -0.1 and moving.costs.values[1, 3, 0, 3] == 0.1
    with pytest.raises(ValueError, match="constraints: expected one of"):
        lake(8, constraints="three")
    with pytest.raises(ValueError, match=r"size: expected an integer >= 5, got 4"):
        lake(4)
    with pytest.raises(ValueError, match="danger_cost: expected a number in"):
        lake(8, danger_cost=2.0)


@pytest.mark.parametrize("constraints", ["one", "two_holes", "moving"])
def test_a_lakes_repeated_tables_are_views_with_the_numbers_of_dense_tables(constraints, tmp_path):
    from clhf_exact import Costs, FiniteMDP

    instance = lake(7, constraints=constraints, horizon=12, safe_cost=-0.02)
    mdp, costs = instance.mdp, instance.costs
    # r and c depend on (a, s') only: stride 0 along s, one (1, A, S) table underneath, nothing writable.
    for table, axis in ((mdp.reward, 0), (costs.values, 1), (costs.integer_values, 1)):
        assert table.strides[axis] == 0 and not table.flags.writeable and not table.base.flags.writeable
    dense_mdp = FiniteMDP(mdp.initial, np.array(mdp.transition), np.array(mdp.reward), mdp.horizon)
    dense_costs = Costs(np.array(costs.values), costs.thresholds)
    assert dense_mdp.reward.strides[0] != 0 and dense_costs.values.strides[1] != 0
    assert (mdp.fingerprint, costs.fingerprint) == (dense_mdp.fingerprint, dense_costs.fingerprint)
    np.testing.assert_array_equal(costs.integer_values, dense_costs.integer_values)
    assert costs.scale == dense_costs.scale
    logits = np.random.default_rng(4).normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions))
    policy = ce.MarkovPolicy.from_logits(logits)
    for engine in ("lattice", "layered"):
        assert ce.violation_probability(mdp, policy, costs, engine=engine) == ce.violation_probability(
            dense_mdp, policy, dense_costs, engine=engine
        )
    np.testing.assert_array_equal(
        ce.violation_probability_gradient(mdp, logits, costs),
        ce.violation_probability_gradient(dense_mdp, logits, dense_costs),
    )
    assert ce.expected_return(mdp, policy) == ce.expected_return(dense_mdp, policy)
    moved, dense_moved = (
        costs.with_thresholds([1] * costs.n_constraints),
        dense_costs.with_thresholds([1] * costs.n_constraints),
    )
    assert moved.integer_values.strides[1] == 0 and moved.fingerprint == dense_moved.fingerprint
    # Saved and loaded: dense arrays on disk, the same contents.
    ce.save(tmp_path / "mdp.npz", mdp)
    ce.save(tmp_path / "costs.npz", costs)
    assert ce.load(tmp_path / "mdp.npz", "FiniteMDP").fingerprint == mdp.fingerprint
    assert ce.load(tmp_path / "costs.npz", "Costs").fingerprint == costs.fingerprint


def test_tiny_probabilities_keep_their_relative_precision():
    """P ~ 1e-25 (paper costs, H = 120): the lattice sums VIOLATED mass directly, never as a difference of totals."""
    instance = lake(5, horizon=120)
    logits = np.random.default_rng(11).normal(size=(120, 25, 5))
    policy = ce.MarkovPolicy.from_logits(logits)
    lattice = lt.build_cost_lattice(instance.mdp, instance.costs)
    exact = _node_engine_probability(instance.mdp, policy, instance.costs)
    assert 0 < exact < 1e-15
    assert lt.violation_probability(lattice, policy.probs) == pytest.approx(exact, rel=1e-12)
    gradient = lt.violation_gradient(lattice, policy.probs, True)
    reference = _node_engine_gradient(instance.mdp, policy, instance.costs)
    np.testing.assert_allclose(gradient, reference, rtol=0, atol=1e-12 * np.abs(reference).max())


def _node_rows(layer) -> np.ndarray:
    return np.column_stack([layer.states, layer.status, layer.cumulative])


def _assert_same_structure(first, second) -> None:
    """Identical node sets per layer and identical transitions and start masses up to the order of the nodes."""
    assert first.layer_sizes == second.layer_sizes
    orders = []
    for one, other in zip(first.layers, second.layers):
        rows, other_rows = _node_rows(one), _node_rows(other)
        order, other_order = np.lexsort(rows.T[::-1]), np.lexsort(other_rows.T[::-1])
        np.testing.assert_array_equal(rows[order], other_rows[other_order])
        position = np.empty(len(order), dtype=np.int64)
        position[order] = other_order  # node i of ``first`` is node position[i] of ``second``
        orders.append(position)
    np.testing.assert_array_equal(first.initial, second.initial[orders[0]])
    n_actions = first.mdp.n_actions
    for h, (matrix, other) in enumerate(zip(first.transitions, second.transitions)):
        rows = (orders[h][:, None] * n_actions + np.arange(n_actions)).ravel()
        assert (matrix != other[rows][:, orders[h + 1]]).nnz == 0
        assert matrix.has_sorted_indices


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_lattice_build_equals_the_key_build(data):
    """The lattice-indexed build and the byte-key build give the same nodes and transitions (random MDPs, N ≤ 3,
    exact ties from the cost grid), and the lattice build's arrays are read-only too."""
    mdp = data.draw(finite_mdps(max_states=5, max_actions=3, max_horizon=6))
    costs = data.draw(cost_functions(mdp))
    on_lattice = ce.build_layered_mdp(mdp, costs, method="lattice")
    _assert_same_structure(on_lattice, ce.build_layered_mdp(mdp, costs, method="keys"))
    layer, matrix = on_lattice.layers[-1], on_lattice.transitions[-1]
    for array in (layer.states, layer.cumulative, layer.status, matrix.data, matrix.indices, matrix.indptr):
        assert not array.flags.writeable


@pytest.mark.parametrize(
    ("size", "constraints", "safe"), [(7, "one", -0.3), (7, "one", -0.02), (7, "two_holes", -0.02), (6, "moving", -0.3)]
)
def test_lattice_build_on_lakes_equals_the_key_build(size, constraints, safe):
    instance = lake(size, constraints=constraints, horizon=25, danger_cost=0.2, safe_cost=safe)
    _assert_same_structure(
        ce.build_layered_mdp(instance.mdp, instance.costs, method="lattice"),
        ce.build_layered_mdp(instance.mdp, instance.costs, method="keys"),
    )


def test_build_method_is_checked():
    instance = lake(5, horizon=5)
    with pytest.raises(ValueError, match=r"method: expected one of 'auto', 'lattice', 'keys', got 'dense'"):
        ce.build_layered_mdp(instance.mdp, instance.costs, method="dense")
    with pytest.raises(ValueError, match="method: 'lattice' needs collapse=True"):
        ce.build_layered_mdp(instance.mdp, instance.costs, collapse=False, method="lattice")
    # collapse=False (every C kept) is built by the keys under "auto".
    assert (
        ce.build_layered_mdp(instance.mdp, instance.costs, collapse=False).layer_sizes
        == ce.build_layered_mdp(instance.mdp, instance.costs, collapse=False, method="keys").layer_sizes
    )


def test_layered_outcomes_are_the_three_evaluations():
    from clhf_exact.engine.evaluation import layered_outcomes

    instance = frozen_lake(safe_cost=-0.02, horizon=30)
    layered = ce.layered_mdp(instance.mdp, instance.costs)
    rng = np.random.default_rng(5)
    policy = ce.AugmentedPolicy.from_logits(layered, [rng.normal(size=(n, 5)) for n in layered.layer_sizes[:-1]])
    value, violation, costs = layered_outcomes(layered, policy)
    assert 0.01 < violation < 0.99
    assert value == pytest.approx(ce.expected_return(instance.mdp, policy), abs=1e-12)
    assert violation == pytest.approx(ce.violation_probability(instance.mdp, policy, instance.costs), abs=1e-13)
    np.testing.assert_allclose(costs, ce.expected_costs(instance.mdp, policy, instance.costs), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(problems(max_horizon=6))
def test_reachable_outcomes_match_float_reachability(problem):
    """The bitwise reachability of the C-CMDP LP's open nodes equals sums of positive probabilities > 0."""
    from clhf_exact.solvers.optimal import _reachable_outcomes

    mdp, costs, _ = problem
    layered = ce.build_layered_mdp(mdp, costs)
    can_violate, can_be_safe = _reachable_outcomes(layered)
    violate, safe = layered.violated, ~layered.violated
    for h in range(mdp.horizon - 1, -1, -1):
        reach = layered.transitions[h] @ np.column_stack([violate, safe]).astype(np.float64)
        reach = (reach > 0).reshape(-1, mdp.n_actions, 2).any(axis=1)
        violate, safe = reach[:, 0], reach[:, 1]
        np.testing.assert_array_equal(can_violate[h], violate)
        np.testing.assert_array_equal(can_be_safe[h], safe)


@pytest.mark.parametrize(
    "instance",
    [frozen_lake(safe_cost=-0.02), lake(8, horizon=40, safe_cost=-0.02)],
    ids=["binding FrozenLake", "binding 8x8 lake"],
)
def test_dual_path_on_either_build_gives_the_same_optimum(instance):
    from clhf_exact.solvers.lagrangian import safest_policy, solve_dual

    keys = ce.build_layered_mdp(instance.mdp, instance.costs, method="keys")
    on_lattice = ce.build_layered_mdp(instance.mdp, instance.costs, method="lattice")
    first, second = solve_dual(keys, instance.delta), solve_dual(on_lattice, instance.delta)
    assert first.weight > 0  # the constraint binds: two policies are mixed
    assert second.value == pytest.approx(first.value, abs=1e-11)
    assert second.violation_probability == pytest.approx(first.violation_probability, abs=1e-13)
    assert second.lam == pytest.approx(first.lam, rel=1e-9)
    assert safest_policy(on_lattice).violation_probability == pytest.approx(
        safest_policy(keys).violation_probability, abs=1e-14
    )
    result = ce.solve_chance_constrained(instance.mdp, instance.costs, instance.delta)
    assert result.status == "optimal" and result.value == pytest.approx(first.value, abs=1e-11)
    assert result.discrepancy < 1e-11


@pytest.mark.slow
def test_dual_and_smallest_violation_at_20x20():
    """The DUAL scale case: the 20×20, H = 200 lake (danger 1/5, safe −1/50) solves in seconds, and the smallest
    violation probability (the λ → ∞ end) is below the optimum's."""
    from fractions import Fraction

    instance = lake(20, horizon=200, danger_cost=Fraction(1, 5), safe_cost=Fraction(-1, 50))
    result = ce.solve_chance_constrained(instance.mdp, instance.costs, instance.delta)
    assert result.status == "optimal" and result.build_time + result.solve_time < 30
    smallest = ce.min_violation_probability(instance.mdp, instance.costs)
    assert 0 <= smallest <= result.violation_probability <= instance.delta


# The dual path, the smallest violation and cost-augmented policies streamed on the lattice.

from clhf_exact.engine import lattice_policy as lp  # noqa: E402
from clhf_exact.solvers import lagrangian as lg  # noqa: E402
from clhf_exact.solvers import lattice_dual as ld  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_lattice_dual_matches_the_layered_dual_path(data):
    mdp = data.draw(finite_mdps())
    costs = data.draw(cost_functions(mdp))
    lattice = lt.build_cost_lattice(mdp, costs)
    layered = ce.build_layered_mdp(mdp, costs)
    smallest = lg.safest_policy(layered).violation_probability
    assert ld.safest_policy(lattice).violation_probability == pytest.approx(smallest, abs=1e-12)
    delta = data.draw(st.floats(min(1.0, smallest + 1e-6), 1.0))
    expected = lg.solve_dual(layered, delta)
    found = ld.solve_dual(lattice, delta)
    assert found.value == pytest.approx(expected.value, abs=1e-9)
    assert found.violation_probability <= delta + 1e-12
    value, violation, cost_values = lp.policy_outcomes(lattice, found.policy)
    assert value == pytest.approx(expected.value, abs=1e-9)
    assert violation <= delta + 1e-12
    assert violation == pytest.approx(found.violation_probability, abs=1e-12)
    # The re-evaluation is independent of the search: enumeration of the folded policy's trajectories agrees.
    np.testing.assert_allclose(cost_values, ce.expected_costs(mdp, found.policy, costs), atol=1e-12)


@pytest.mark.parametrize(
    ("constraints", "safe", "horizon", "delta"),
    [("one", "-1/50", 60, 0.05), ("two_holes", "-1/50", 40, 0.02), ("moving", "-3/10", 20, 0.3)],
)
def test_solve_chance_constrained_streams_large_lakes_on_the_lattice(constraints, safe, horizon, delta, monkeypatch):
    from fractions import Fraction

    monkeypatch.setattr(lt, "SOLVER_MIN_ENTRIES", lt.MIN_ENTRIES)  # these lakes are below the solvers' threshold
    instance = lake(12, constraints=constraints, horizon=horizon, danger_cost=Fraction(1, 5), safe_cost=Fraction(safe))
    mdp, costs = instance.mdp, instance.costs
    assert lt.lattice_for(mdp, costs) is not None
    result = ce.solve_chance_constrained(mdp, costs, delta)
    assert isinstance(result.policy, lp.LatticePolicy)
    layered = ce.build_layered_mdp(mdp, costs)
    reference = lg.solve_dual(layered, delta)
    assert result.value == pytest.approx(reference.value, abs=1e-9)
    assert result.status == "optimal" and result.violation_probability <= delta + 1e-12
    assert ce.violation_probability(mdp, result.policy, costs) == pytest.approx(result.violation_probability, abs=1e-15)
    assert ce.expected_return(mdp, result.policy) == pytest.approx(result.value, abs=1e-12)
    assert ce.min_violation_probability(mdp, costs) == pytest.approx(
        lg.safest_policy(layered).violation_probability, abs=1e-12
    )
    # The lattice policy answers for a node (h, s, C) like the layered one where both are deterministic.
    probs = result.policy.action_probabilities(0, instance.chairs[0], 0 if costs.n_constraints == 1 else [0, 0])
    assert probs.shape == (mdp.n_actions,) and probs.sum() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="C: "):
        result.policy.action_probabilities(0, instance.chairs[0], 1 if costs.n_constraints == 1 else [1, 1])


def test_lattice_dual_binds_and_mixes_two_policies():
    from fractions import Fraction

    instance = lake(6, horizon=30, danger_cost=Fraction(1, 5), safe_cost=Fraction(-1, 50))
    lattice = lt.build_cost_lattice(instance.mdp, instance.costs)
    free = ld.solve_dual(lattice, 1.0)
    delta = free.violation_probability / 2
    bound = ld.solve_dual(lattice, delta)
    assert bound.lam > 0 and 0 < bound.weight < 1
    assert bound.violation_probability == pytest.approx(delta, abs=1e-12)
    assert bound.value < free.value
    assert lp.policy_outcomes(lattice, bound.policy)[1] == pytest.approx(delta, abs=1e-12)
    # Dropping the mixture (playing ``low`` alone) leaves the constraint slack: the shares carry the binding.
    assert lp.policy_outcomes(lattice, bound.low.policy())[1] < delta - 1e-6


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 4), st.integers(1, 3), st.integers(1, 3), st.integers(0, 2**32 - 1))
def test_the_fast_choices_equal_the_general_lexicographic_choice(n_actions, k, size, seed):
    # Values on a coarse grid, so that exact ties (and ties within the tolerance) are common.
    rng = np.random.default_rng(seed)
    q_return = rng.integers(0, 4, size=(n_actions, 3, k, size)) / 4
    q_violation = rng.integers(0, 4, size=(n_actions, 3, k, size)) / 4
    tolerance = np.full((k, 1), 1e-11)
    lams = rng.integers(0, 3, size=k).astype(float)
    for fast, (a, b, c, d) in (
        (lambda: ld._choose_less_violating(q_return, q_violation, -lams[:, None], tolerance), (1, -lams, 0, -1)),
        (lambda: ld._choose_safest(q_return, q_violation, tolerance), (0, -1, 1, 0)),
    ):
        a, b, c, d = (np.broadcast_to(np.asarray(x, dtype=float), (k,))[:, None] for x in (a, b, c, d))
        expected = ld._choose(a * q_return + b * q_violation, c * q_return + d * q_violation, tolerance)
        chosen, returns, violations = fast()
        np.testing.assert_array_equal(chosen, expected)
        np.testing.assert_array_equal(returns, np.take_along_axis(q_return, expected[None], axis=0)[0])
        np.testing.assert_array_equal(violations, np.take_along_axis(q_violation, expected[None], axis=0)[0])


def test_both_engines_share_one_cost_geometry_per_pair(monkeypatch):
    from fractions import Fraction

    from clhf_exact.engine import augmented
    from clhf_exact.engine import geometry as gm
    from clhf_exact.engine.geometry import cost_geometry

    def pair():
        return lake(8, horizon=30, danger_cost=Fraction(1, 5), safe_cost=Fraction(-1, 50))

    instance = pair()
    mdp, costs = instance.mdp, instance.costs
    geometry = cost_geometry(mdp, costs)
    assert cost_geometry(mdp, costs) is geometry
    # Small tables are compared by content: an equal pair built again finds the same geometry.
    again = pair()
    assert cost_geometry(again.mdp, again.costs) is geometry
    # Past CONTENT_KEY_BYTES a pair is found by identity, and no table is hashed just to look (half a second at
    # S = 2,500), unless both pairs' fingerprints are known already (a loaded file's are).
    monkeypatch.setattr(gm, "CONTENT_KEY_BYTES", 0)
    large, other = pair(), pair()
    assert cost_geometry(large.mdp, large.costs) is not geometry
    assert "fingerprint" not in large.mdp.__dict__ and "fingerprint" not in large.costs.__dict__
    assert cost_geometry(large.mdp, large.costs) is cost_geometry(large.mdp, large.costs)
    other.mdp.fingerprint, other.costs.fingerprint, large.mdp.fingerprint, large.costs.fingerprint  # noqa: B018
    assert cost_geometry(other.mdp, other.costs) in (geometry, cost_geometry(large.mdp, large.costs))
    longer = lake(8, horizon=31, danger_cost=Fraction(1, 5), safe_cost=Fraction(-1, 50))
    longer.mdp.fingerprint, longer.costs.fingerprint  # noqa: B018
    assert cost_geometry(longer.mdp, longer.costs) not in (geometry, cost_geometry(large.mdp, large.costs))
    lattice = lt.build_cost_lattice(mdp, costs)
    assert lattice.windows is geometry.windows and lattice.top is geometry.top
    low, high = augmented._cost_bounds(mdp, costs)
    assert low is geometry.low and high is geometry.high
    np.testing.assert_array_equal(geometry.values, costs.integer_values[:, mdp.valid])
    assert lt._entry_count(mdp, costs) == lattice.n_entries
    for array in (geometry.values, geometry.low, geometry.windows, *geometry.triples):
        assert not array.flags.writeable


def test_the_engine_can_be_chosen_and_gives_the_same_exact_numbers():
    from fractions import Fraction

    instance = lake(8, horizon=30, danger_cost=Fraction(1, 5), safe_cost=Fraction(-1, 50))
    mdp, costs = instance.mdp, instance.costs
    logits = np.random.default_rng(3).normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions))
    policy = ce.MarkovPolicy.from_logits(logits)
    values = {engine: ce.violation_probability(mdp, policy, costs, engine=engine) for engine in lt.ENGINES}
    assert values["lattice"] == pytest.approx(values["layered"], rel=1e-13, abs=1e-300)
    assert values["auto"] in (values["lattice"], values["layered"])
    gradients = {e: ce.violation_probability_gradient(mdp, logits, costs, engine=e) for e in ("lattice", "layered")}
    # Round-off is relative to the gradient's scale (the Remark 2 form subtracts a baseline in every entry).
    scale = np.abs(gradients["layered"]).max()
    np.testing.assert_allclose(gradients["lattice"], gradients["layered"], rtol=0, atol=1e-12 * scale)
    with pytest.raises(ValueError, match=r"^engine: expected one of \['auto', 'lattice', 'layered'\], got 'dense'"):
        ce.violation_probability(mdp, policy, costs, engine="dense")
    with pytest.raises(ValueError, match="^engine: expected one of"):
        ce.violation_probability_gradient(mdp, logits, costs, engine=None)
    with pytest.raises(ValueError, match="use engine='layered' or engine='auto'"):
        ce.violation_probability(mdp, policy, costs, engine="lattice", memory_budget="1KB")
    augmented = ce.solve_chance_constrained(mdp, costs, 0.5).policy
    with pytest.raises(ValueError, match="^engine: expected 'auto' for a"):
        ce.violation_probability(mdp, augmented, costs, engine="layered")


def test_the_solvers_engine_can_be_chosen_and_gives_the_same_exact_optimum():
    from fractions import Fraction

    from clhf_exact.engine.lattice_policy import LatticePolicy

    instance = lake(8, horizon=30, danger_cost=Fraction(1, 5), safe_cost=Fraction(-1, 50))
    mdp, costs = instance.mdp, instance.costs
    smallest = {e: ce.min_violation_probability(mdp, costs, engine=e) for e in lt.ENGINES}
    assert smallest["lattice"] == pytest.approx(smallest["layered"], rel=1e-12, abs=1e-15)
    delta = smallest["layered"] + 0.5 * (1 - smallest["layered"]) * 0.1
    results = {e: ce.solve_chance_constrained(mdp, costs, delta, engine=e) for e in lt.ENGINES}
    assert isinstance(results["lattice"].policy, LatticePolicy)
    assert isinstance(results["layered"].policy, ce.AugmentedPolicy)
    for result in results.values():
        assert result.status == "optimal"
        assert result.value == pytest.approx(results["layered"].value, rel=1e-12)
        assert result.violation_probability <= delta + 1e-12
    # Independently of both engines' forward passes: the lattice policy's sampled violation frequency.
    from clhf_exact.learning.feedback import sample_trajectories

    sample = sample_trajectories(mdp, results["lattice"].policy, 20_000, np.random.default_rng(5))
    frequency = float(np.mean(costs.nu(sample.states, sample.actions) > 0))
    exact = results["lattice"].violation_probability
    assert 0 < exact and abs(frequency - exact) <= 4 * np.sqrt(exact * (1 - exact) / 20_000)
    with pytest.raises(
        ValueError, match=r"^engine: 'lattice' runs the DUAL path only, with collapse=True; got solver='SCIPY'"
    ):
        ce.solve_chance_constrained(mdp, costs, delta, solver="SCIPY", engine="lattice")
    with pytest.raises(
        ValueError,
        match=r"^engine: 'lattice' runs the DUAL path only, with collapse=True; got solver='DUAL', collapse=False",
    ):
        ce.solve_chance_constrained(mdp, costs, delta, collapse=False, engine="lattice")
    with pytest.raises(ValueError, match=r"^engine: expected one of \['auto', 'lattice', 'layered'\], got 'dense'"):
        ce.min_violation_probability(mdp, costs, engine="dense")


def _block_kinds(lattice):
    return {
        "restricted" if b.rows is not None else "banded" if b.bands is not None else "gathered" for b in lattice.blocks
    }


@pytest.mark.parametrize("constraints", ["one", "two_holes", "moving"])
def test_every_kind_of_increment_block_matches_the_node_engine(constraints):
    # A lake has banded blocks (its moves lie on five diagonals) and restricted ones (the steps into a hole); a
    # random MDP's pairs are scattered, so its blocks gather. All three against the node engine.
    from clhf_exact.testing.random import random_costs, random_mdp

    rng = np.random.default_rng(7)
    instance = lake(7, constraints=constraints, horizon=12)
    scattered = random_mdp(rng, 12, 3, 6, zero_fraction=0.6)
    kinds = set()
    for mdp, costs in ((instance.mdp, instance.costs), (scattered, random_costs(rng, scattered, 2))):
        lattice = lt.build_cost_lattice(mdp, costs)
        kinds |= _block_kinds(lattice)
        logits = rng.normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions))
        policy = ce.MarkovPolicy.from_logits(logits)
        assert lt.violation_probability(lattice, policy.probs) == pytest.approx(
            _node_engine_probability(mdp, policy, costs), rel=1e-12, abs=1e-15
        )
        np.testing.assert_allclose(
            lt.violation_gradient(lattice, policy.probs, True), _node_engine_gradient(mdp, policy, costs), atol=1e-13
        )
    assert kinds == {"restricted", "banded", "gathered"}


def test_a_gradient_after_the_probability_of_the_same_policy_reuses_its_pass_and_equals_a_cold_one():
    instance = lake(8, constraints="two_holes", horizon=30)
    mdp, costs = instance.mdp, instance.costs
    lattice = lt.build_cost_lattice(mdp, costs)
    rng = np.random.default_rng(3)
    probs = ce.softmax(rng.normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions)))
    cold = lt.violation_gradient(lattice, probs, False)
    lt.violation_probability(lattice, probs)
    assert "_kept_pass" in lattice.__dict__
    np.testing.assert_array_equal(lt.violation_gradient(lattice, probs, False), cold)
    assert "_kept_pass" not in lattice.__dict__  # used once, then dropped
    other = ce.softmax(rng.normal(size=probs.shape))
    lt.violation_probability(lattice, other)
    np.testing.assert_array_equal(lt.violation_gradient(lattice, probs, False), cold)
    # Past the budget's share nothing is kept.
    lt.violation_probability(lattice, probs, memory_budget=1000)
    assert "_kept_pass" not in lattice.__dict__


def test_threaded_products_give_the_same_floats(monkeypatch):
    # Past PARALLEL_ENTRIES the lattice's products are split by rows over threads: each row's sums are unchanged.
    instance = lake(9, constraints="two_holes", horizon=25)
    mdp, costs = instance.mdp, instance.costs
    probs = ce.softmax(np.random.default_rng(5).normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions)))
    lattice = lt.build_cost_lattice(mdp, costs)
    alone = lt.violation_probability(lattice, probs), lt.violation_gradient(lattice, probs, True)
    monkeypatch.setattr(lt, "PARALLEL_ENTRIES", 1)
    monkeypatch.setattr(lt, "_workers", lambda: (lt.concurrent.futures.ThreadPoolExecutor(3), 3))
    threaded = lt.violation_probability(lattice, probs), lt.violation_gradient(lattice, probs, True)
    assert threaded[0] == alone[0]
    np.testing.assert_array_equal(threaded[1], alone[1])


def test_a_gradient_whose_recomputation_runs_alongside_gives_the_floats_of_one_in_sequence(monkeypatch):
    # The segment before is recomputed in a thread while the backward pass goes on, within the budget's room for a
    # third segment of layers; below that room, in sequence. Both orders do the same operations.
    instance = lake(8, constraints="two_holes", horizon=40)
    mdp, costs = instance.mdp, instance.costs
    probs = ce.softmax(np.random.default_rng(8).normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions)))
    lattice = lt.build_cost_lattice(mdp, costs)
    threads = []
    real = lt.concurrent.futures.ThreadPoolExecutor

    def counted(*args, **kwargs):
        threads.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(lt.concurrent.futures, "ThreadPoolExecutor", counted)
    monkeypatch.setattr(lt, "_workers", lambda: (None, 2))  # as on two cores
    monkeypatch.setattr(lt, "OVERLAP_ENTRIES", 1)  # as for the layers of a large lattice
    sequential_room = int(lt.gradient_bytes(lattice)) + 1
    assert sequential_room < lt.gradient_bytes(lattice, overlapped=True)
    in_sequence = lt.violation_gradient(lattice, probs, True, memory_budget=sequential_room)
    assert threads == []
    alongside = lt.violation_gradient(lattice, probs, True)
    assert len(threads) == 1
    np.testing.assert_array_equal(alongside, in_sequence)


def test_the_public_product_path_gives_the_same_numbers(monkeypatch):
    # Without SciPy's in-place kernel the passes fall back to ``@`` and a copy (or +=): the same numbers to rounding.
    instance = lake(7, constraints="two_holes", horizon=15)
    mdp, costs = instance.mdp, instance.costs
    probs = ce.softmax(np.random.default_rng(6).normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions)))
    lattice = lt.build_cost_lattice(mdp, costs)
    kernel = lt.violation_probability(lattice, probs, memory_budget=1000), lt.violation_gradient(lattice, probs, True)
    monkeypatch.setattr(lt, "_CSR_MATVECS", None)
    public = lt.violation_probability(lattice, probs, memory_budget=1000), lt.violation_gradient(lattice, probs, True)
    assert public[0] == pytest.approx(kernel[0], rel=1e-13)
    np.testing.assert_allclose(public[1], kernel[1], rtol=1e-12, atol=1e-16)
