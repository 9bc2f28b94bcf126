"""Save/load of MDPs, exact costs, policies and C-CMDP / E-CMDP results (npz + JSON, no pickle)."""

from __future__ import annotations

import json
import math
from fractions import Fraction

import numpy as np
import pytest

import clhf_exact as ce
from clhf_exact.engine.trajectories import enumerate_trajectories
from clhf_exact.io import persistence
from clhf_exact.testing import random_costs, random_mdp


def _round_trip(tmp_path, obj, name="object.npz"):
    path = ce.save(tmp_path / name, obj)
    assert path.exists()
    return ce.load(path)


def test_mdp_round_trip(tmp_path):
    mdp = random_mdp(np.random.default_rng(0), 4, 3, 5)
    back = _round_trip(tmp_path, mdp)
    assert isinstance(back, ce.FiniteMDP) and back.horizon == 5
    for name in ("initial", "transition", "reward"):
        np.testing.assert_array_equal(getattr(back, name), getattr(mdp, name))
    assert back.fingerprint == mdp.fingerprint


def test_costs_round_trip_keeps_exact_ties(tmp_path):
    for seed in range(20):
        mdp = random_mdp(np.random.default_rng(seed), 3, 2, 4)
        costs = random_costs(np.random.default_rng(seed), mdp, 2)
        back = _round_trip(tmp_path, costs)
        assert back.scale == costs.scale and back.bounded and back.denominator is None
        np.testing.assert_array_equal(back.integer_values, costs.integer_values)
        np.testing.assert_array_equal(back.integer_thresholds, costs.integer_thresholds)
        np.testing.assert_array_equal(back.values, costs.values)
        trajectories = enumerate_trajectories(mdp)
        nu = costs.nu(trajectories.states, trajectories.actions)
        np.testing.assert_array_equal(back.nu(trajectories.states, trajectories.actions), nu)
        np.testing.assert_array_equal(back.violates(trajectories.states, trajectories.actions), nu > 0)
    # A tie that floats get wrong: thirty steps of 0.2 and twenty of -0.3 sum to exactly 0 (safe).
    tie = ce.Costs(np.array([0.2, -0.3]).reshape(1, 1, 2, 1), [0.0])
    back = _round_trip(tmp_path, tie)
    states, actions = np.zeros((1, 51), dtype=int), np.array([[0] * 30 + [1] * 20])
    assert not back.violates(states, actions)[0] and back.nu(states, actions)[0] == 0


def test_costs_given_as_fractions_and_rounded_costs_survive(tmp_path):
    fractions = np.array([Fraction(1, 3_000_007), Fraction(-2, 7)], dtype=object).reshape(1, 1, 2, 1)
    exact = ce.Costs(fractions, [Fraction(1, 9)])
    back = _round_trip(tmp_path, exact)
    assert back.scale == exact.scale
    for ours, theirs in zip(back.exact_values(), exact.exact_values()):
        assert ours.tolist() == theirs.tolist()
    rounded = ce.Costs(np.array([0.123, -0.26]).reshape(1, 1, 2, 1), [0.3], denominator=4, bounded=False)
    back = _round_trip(tmp_path, rounded)
    assert back.denominator == 4 and not back.bounded
    np.testing.assert_array_equal(back.values, rounded.values)  # the floats as given
    np.testing.assert_array_equal(back.integer_values, rounded.integer_values)  # and their grid values


def test_markov_policy_round_trip(tmp_path):
    probs = np.random.default_rng(2).dirichlet(np.ones(3), size=(4, 5))
    back = _round_trip(tmp_path, ce.MarkovPolicy(probs))
    assert isinstance(back, ce.MarkovPolicy)
    np.testing.assert_array_equal(back.probs, probs)


def test_augmented_policy_round_trip_rebuilds_its_layered_mdp(tmp_path):
    rng = np.random.default_rng(3)
    mdp = random_mdp(rng, 3, 2, 4)
    costs = random_costs(rng, mdp, 2)
    layered = ce.build_layered_mdp(mdp, costs, collapse=False)
    policy = ce.AugmentedPolicy.from_logits(layered, [rng.normal(size=(n, 2)) for n in layered.layer_sizes[:-1]])
    back = _round_trip(tmp_path, policy)
    assert isinstance(back, ce.AugmentedPolicy) and back.layered is not layered and not back.layered.collapse
    for ours, theirs in zip(back.probs, policy.probs):
        np.testing.assert_array_equal(ours, theirs)
    assert ce.violation_probability(mdp, back, costs) == ce.violation_probability(mdp, policy, costs)
    layer = layered.layers[2]
    for node in range(layer.size):
        c = [Fraction(int(v), costs.scale) for v in layer.cumulative[node]]
        np.testing.assert_array_equal(back.action_probabilities(2, int(layer.states[node]), c), policy.probs[2][node])


def _same(a, b) -> bool:
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    return a == b


@pytest.mark.parametrize("problem", ["C-CMDP", "E-CMDP"])
def test_results_round_trip(problem, tmp_path, binding_lake_optimum):
    import dataclasses

    instance, chance = binding_lake_optimum
    result = chance if problem == "C-CMDP" else ce.solve_expected_constrained(instance.mdp, instance.costs)
    back = _round_trip(tmp_path, result)
    assert isinstance(back, ce.ConstrainedResult)
    for field in dataclasses.fields(result):
        if field.name != "policy":
            assert _same(getattr(result, field.name), getattr(back, field.name)), field.name
    assert type(back.policy) is type(result.policy)
    if problem == "C-CMDP":
        assert ce.violation_probability(instance.mdp, back.policy, instance.costs) == result.violation_probability
    else:
        np.testing.assert_array_equal(back.policy.probs, result.policy.probs)


def _rewrite(path, change):
    with np.load(path, allow_pickle=False) as archive:
        arrays = {name: archive[name] for name in archive.files}
    header = json.loads(str(arrays["header"]))
    change(header, arrays)
    arrays["header"] = np.array(json.dumps(header))
    np.savez(path, **arrays)


def test_other_versions_and_foreign_files_give_clear_errors(tmp_path):
    path = ce.save(tmp_path / "mdp.npz", random_mdp(np.random.default_rng(4), 2, 2, 2))
    _rewrite(path, lambda header, arrays: header.update(version=3))
    with pytest.raises(ValueError, match=r"mdp.npz: format version 3 .* reads version 2"):
        ce.load(path)
    np.savez(tmp_path / "plain.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="plain.npz: expected a clhf_exact .npz file .* found no JSON header"):
        ce.load(tmp_path / "plain.npz")
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(ValueError, match="text.npz: expected a clhf_exact .npz file .* could not read it"):
        ce.load(tmp_path / "text.npz")
    np.savez(tmp_path / "pickled.npz", header=np.array(["x", 1], dtype=object))
    with pytest.raises(ValueError, match="pickled.npz"):
        ce.load(tmp_path / "pickled.npz")
    ce.save(tmp_path / "mdp.npz", random_mdp(np.random.default_rng(4), 2, 2, 2))
    with pytest.raises(ValueError, match="mdp.npz: expected a Costs, the file holds a FiniteMDP"):
        ce.load(tmp_path / "mdp.npz", kind="Costs")
    with pytest.raises(TypeError, match="obj: expected one of"):
        ce.save(tmp_path / "x.npz", {"a": 1})


def test_damaged_contents_are_refused(tmp_path, binding_lake_optimum):
    mdp_path = ce.save(tmp_path / "mdp.npz", random_mdp(np.random.default_rng(5), 3, 2, 3))
    _rewrite(mdp_path, lambda header, arrays: arrays.update(reward=arrays["reward"] + 1))
    with pytest.raises(ValueError, match="fingerprint"):
        ce.load(mdp_path)
    costs_path = ce.save(tmp_path / "costs.npz", ce.Costs(np.full((1, 1, 1, 1), 0.1)))
    _rewrite(costs_path, lambda header, arrays: arrays.update(integer_values=arrays["integer_values"] + 1))
    with pytest.raises(ValueError, match="costs.npz: the costs do not come back exactly"):
        ce.load(costs_path)
    instance, result = binding_lake_optimum
    policy_path = ce.save(tmp_path / "policy.npz", result.policy)

    def shift(header, arrays):
        arrays["node_cumulative"] = arrays["node_cumulative"] + 1

    _rewrite(policy_path, shift)
    with pytest.raises(ValueError, match="policy.npz: the policy's nodes of layer h = 0"):
        ce.load(policy_path)


def test_saves_are_atomic(tmp_path, monkeypatch):
    path = ce.save(tmp_path / "policy.npz", ce.MarkovPolicy(np.full((1, 1, 2), 0.5)))
    before = path.read_bytes()

    def broken(handle, **arrays):
        handle.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(persistence.np, "savez_compressed", broken)
    with pytest.raises(OSError, match="disk full"):
        ce.save(path, ce.MarkovPolicy(np.full((1, 1, 2), 0.5)))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["policy.npz"]


def _lattice_result(delta_fraction: float):
    """A C-CMDP result solved on the cost lattice (a LatticePolicy): the 12×12 lake at H = 60, δ a fraction of the
    unconstrained policy's violation (below 1: the constraint binds and the policy mixes two)."""
    from fractions import Fraction

    from clhf_exact.engine import lattice as lt
    from clhf_exact.envs import lake

    instance = lake(12, horizon=60, danger_cost=Fraction(1, 5), safe_cost=Fraction(-1, 50))
    free = ce.solve_chance_constrained(instance.mdp, instance.costs, 1.0)
    saved_threshold = lt.SOLVER_MIN_ENTRIES
    lt.SOLVER_MIN_ENTRIES = lt.MIN_ENTRIES  # this lake is below the solvers' threshold for the lattice
    try:
        return instance, ce.solve_chance_constrained(
            instance.mdp, instance.costs, free.violation_probability * delta_fraction
        )
    finally:
        lt.SOLVER_MIN_ENTRIES = saved_threshold


@pytest.mark.parametrize("delta_fraction", [0.5, 1.0])
def test_a_result_on_the_cost_lattice_round_trips_and_is_re_evaluated(tmp_path, delta_fraction):
    from clhf_exact.engine.lattice_policy import LatticePolicy

    instance, result = _lattice_result(delta_fraction)
    assert isinstance(result.policy, LatticePolicy) and (result.policy.high is not None) == (delta_fraction < 1)
    back = ce.load(ce.save(tmp_path / "lattice.npz", result), mdp=instance.mdp, costs=instance.costs)
    assert isinstance(back.policy, LatticePolicy)
    assert back.value == result.value and back.violation_probability == result.violation_probability
    for h in (0, 7, 59):
        for a, b in zip(back.policy.layer_probs(h), result.policy.layer_probs(h)):
            np.testing.assert_array_equal(a, b)
    policy_back = ce.load(ce.save(tmp_path / "policy.npz", result.policy), kind="LatticePolicy")
    assert ce.violation_probability(instance.mdp, policy_back, instance.costs) == result.violation_probability
    assert not policy_back.low[3].flags.writeable and not policy_back.violated_low[3].flags.writeable


def test_a_damaged_lattice_policy_is_refused(tmp_path):
    _, result = _lattice_result(0.5)
    path = ce.save(tmp_path / "policy.npz", result.policy)
    cases = [
        (
            lambda header, arrays: arrays.update(low=np.full_like(arrays["low"], 9)),
            r"low must be .* actions in \[0, 5\)",
        ),
        (lambda header, arrays: arrays.update(low=arrays["low"][:-1]), "low must be"),
        (lambda header, arrays: arrays.update(share_values=arrays["share_values"] + 2), "must be probabilities"),
        (
            lambda header, arrays: arrays.update(share_indices=arrays["share_indices"][::-1].copy()),
            "must be increasing",
        ),
        (lambda header, arrays: arrays.update(share_counts=arrays["share_counts"] + 1), "shares do not fit together"),
    ]
    for change, message in cases:
        damaged = tmp_path / "damaged.npz"
        damaged.write_bytes(path.read_bytes())
        _rewrite(damaged, change)
        with pytest.raises(ValueError, match=message):
            ce.load(damaged)
