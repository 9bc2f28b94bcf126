"""Issue 13: the L×L lakes and the dense cost-lattice engine, against the node engine and enumeration."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import clhf_exact as ce
from clhf_exact import lattice as lt
from clhf_exact.envs import frozen_lake, lake
from clhf_exact.testing import central_difference, cost_functions, finite_mdps, logit_tables, problems
from clhf_exact.trajectories import violation_probability_by_enumeration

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
    np.testing.assert_allclose(lt.violation_gradient(lattice, policy.probs, True),
                               _node_engine_gradient(instance.mdp, policy, instance.costs), atol=1e-13)


def test_public_functions_use_the_lattice_on_large_problems_with_the_same_numbers(monkeypatch):
    large = lake(10, horizon=60)
    assert lt.lattice_for(large.mdp, large.costs) is not None  # 94,900 entries ≥ MIN_ENTRIES
    assert lt.lattice_for(*_walk(5)) is None  # tiny: the node engine
    called = []
    original = lt.violation_gradient
    monkeypatch.setattr("clhf_exact.gradients.violation_gradient", lambda *args: called.append(1) or original(*args))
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
