"""The one result family: shared fields, keyword-only construction, read-only arrays, short repr."""

import dataclasses
import json

import numpy as np
import pytest

import clhf_exact as ce
from clhf_exact.learning.ccpg import CCPGResult, ccpg_exact
from clhf_exact.learning.icrl import ICRLResult
from clhf_exact.results import History, PolicyResult
from clhf_exact.solvers.markov_chance import MarkovChanceResult, best_markov_policy
from clhf_exact.solvers.optimal import ConstrainedResult, solve_chance_constrained, solve_expected_constrained
from clhf_exact.testing import random_costs, random_mdp

SHARED = (
    "status",
    "message",
    "policy",
    "value",
    "violation_probability",
    "delta",
    "multiplier",
    "optimum",
    "relative_gap",
    "wall_time",
    "history",
)


def _problem():
    rng = np.random.default_rng(7)
    mdp = random_mdp(rng, 4, 2, 3)
    return mdp, random_costs(rng, mdp, 1)


def test_every_result_type_extends_the_base_with_the_shared_fields():
    for cls in (ConstrainedResult, CCPGResult, MarkovChanceResult, ICRLResult):
        assert issubclass(cls, PolicyResult)
        names = [field.name for field in dataclasses.fields(cls)]
        assert all(name in names for name in SHARED), cls
        assert all(field.kw_only for field in dataclasses.fields(cls)), cls


def test_results_are_built_by_keyword_only():
    mdp, costs = _problem()
    result = solve_chance_constrained(mdp, costs, 0.5)
    values = {field.name: getattr(result, field.name) for field in dataclasses.fields(result)}
    with pytest.raises(TypeError):
        ConstrainedResult(*values.values())
    assert ConstrainedResult(**values).value == result.value


def test_chance_result_fields_repr_and_read_only_arrays():
    mdp, costs = _problem()
    result = solve_chance_constrained(mdp, costs, 0.5)
    assert isinstance(result.multiplier, float) and result.optimum == result.value and result.relative_gap == 0.0
    assert result.wall_time == pytest.approx(result.build_time + result.solve_time)
    text = repr(result)
    assert text.startswith("ConstrainedResult(status='optimal', value=") and "δ=0.5" in text and "solver=DUAL" in text
    assert "\n" not in text and len(text) < 200
    with pytest.raises(ValueError):
        result.expected_costs[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.value = 0.0


def test_expected_result_has_one_multiplier_per_constraint():
    rng = np.random.default_rng(3)
    mdp = random_mdp(rng, 3, 2, 2)
    costs = ce.Costs(np.zeros((2, 3, 2, 3)), thresholds=np.zeros(2))
    result = solve_expected_constrained(mdp, costs)
    assert result.multiplier.shape == (2,) and not result.multiplier.flags.writeable
    assert "violation=" in repr(result) and "δ" not in repr(result)


def test_ccpg_and_markov_results_share_the_names():
    mdp, costs = _problem()
    delta = 0.5
    optimum = solve_chance_constrained(mdp, costs, delta).value
    run = ccpg_exact(mdp, costs, delta, iterations=5, seed=0)
    assert run.optimum == pytest.approx(optimum)
    assert run.relative_gap == pytest.approx((optimum - run.value) / max(abs(optimum), 1e-12))
    curve = run.learning_curve()
    assert curve.value.shape == (6,) and np.array_equal(curve.value, run.history["value"])
    assert not run.history["value"].flags.writeable
    assert repr(run).startswith("CCPGResult(status=") and "iterations=5" in repr(run)
    markov = best_markov_policy(mdp, costs, delta, restarts=2, iterations=10)
    assert markov.optimum == pytest.approx(optimum) and markov.gap == pytest.approx(optimum - markov.value)
    assert markov.feasible == (markov.status == "feasible") and markov.wall_time > 0


def test_history_is_read_only_and_names_missing_keys():
    history = History({"value": [1.0, 2.0]})
    with pytest.raises(ValueError):
        history["value"][0] = 3.0
    with pytest.raises(TypeError):
        history["other"] = np.zeros(1)
    with pytest.raises(AttributeError):
        history.extra = 1
    with pytest.raises(KeyError, match=r"history has no 'violation'; it has \['value'\]"):
        history["violation"]
    with pytest.raises(TypeError, match="arrays: expected a mapping"):
        History([1.0])


def test_saved_result_round_trips_and_old_versions_are_refused(tmp_path):
    mdp, costs = _problem()
    result = solve_chance_constrained(mdp, costs, 0.5)
    path = ce.save(tmp_path / "result.npz", result)
    loaded = ce.load(path)
    assert loaded.multiplier == result.multiplier and loaded.wall_time == result.wall_time
    assert loaded.optimum == result.optimum and len(loaded.history) == 0
    with np.load(path, allow_pickle=False) as archive:
        arrays = {name: archive[name] for name in archive.files}
    header = json.loads(str(arrays["header"]))
    header["version"] = 1
    arrays["header"] = np.array(json.dumps(header))
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match="result.npz: a ConstrainedResult of format version 1 .* solve the problem"):
        ce.load(path)
