"""No silent wrong number from a file or an override; one test per case, each reproducing the case as it was found
and showing the fixed behaviour. The corruption fuzz is tests/io/test_corruption_fuzz.py, the Storm runs of
float MDPs tests/io/test_prism_float_mdps.py.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import threading
from fractions import Fraction

import numpy as np
import pytest

import clhf_exact as ce
from clhf_exact import cli
from clhf_exact.engine.rationals import MAX_LITERAL
from clhf_exact.envs import frozen_lake_variant
from clhf_exact.io import persistence
from clhf_exact.io.export import to_prism, write_prism
from clhf_exact.sweeps import grid, load_sweep, run_sweep
from clhf_exact.testing import random_costs, random_mdp

# thresholds= keeps Fractions exact ------------------------------------------------------------------------------


def _three_steps(cost) -> tuple[ce.FiniteMDP, np.ndarray, np.ndarray]:
    """One state, one action, H = 3: every trajectory pays ``cost`` three times."""
    mdp = ce.FiniteMDP(np.ones(1), np.ones((1, 1, 1)), np.zeros((1, 1, 1)), 3)
    return mdp, np.ones((3, 1, 1)), np.array([[[[cost]]]], dtype=object)


def test_thresholds_override_keeps_fractions_exact():
    # 3 · 333333333333333334/10^18 = 1.000000000000000002 > θ = 1: every trajectory violates. Through floats the
    # cost read 1/3 and the sum tied θ (violation 0).
    mdp, policy, cost = _three_steps(Fraction(333333333333333334, 10**18))
    direct = ce.violation_probability(mdp, policy, ce.Costs(cost, [1]))
    overridden = ce.violation_probability(mdp, policy, ce.Costs(cost, [0]), thresholds=[1])
    assert direct == overridden == 1.0
    with pytest.raises(ValueError, match="smallest achievable violation probability is 1"):
        ce.solve_chance_constrained(mdp, ce.Costs(cost, [0]), 0.5, thresholds=[1])
    # Fractions whose floats are no short rationals: the override used to ask for "exact fractions".
    mdp, policy, cost = _three_steps(Fraction(1, 1234567))
    assert ce.violation_probability(mdp, policy, ce.Costs(cost, [0]), thresholds=[Fraction(3, 1234567)]) == 0.0
    assert ce.violation_probability(mdp, policy, ce.Costs(cost, [0]), thresholds=[Fraction(2, 1234567)]) == 1.0


@pytest.mark.parametrize("denominator", [None, 8])
def test_with_thresholds_equals_the_constructor(denominator):
    rng = np.random.default_rng(1)
    values = rng.integers(-4, 5, size=(2, 3, 2, 3)) / 8
    costs = ce.Costs(values, [0.25, 0.5], denominator=denominator)
    for thresholds in ([0, 0], [0.125, 1], [Fraction(3, 8), -2], None):
        changed, built = costs.with_thresholds(thresholds), ce.Costs(values, thresholds, denominator=denominator)
        assert changed.fingerprint == built.fingerprint and changed.scale == built.scale
        np.testing.assert_array_equal(changed.thresholds, built.thresholds)
    if denominator is None:
        assert costs.with_thresholds([Fraction(1, 3), 0]).scale == 24
    else:
        with pytest.raises(ValueError, match=r"thresholds\[0\]: value 1/3 is not a multiple of 1/8"):
            costs.with_thresholds([Fraction(1, 3), 0])


# load re-evaluates what it reads --------------------------------------------------------------------------------


def _members(path) -> tuple[dict, dict]:
    with np.load(path, allow_pickle=False) as archive:
        arrays = {name: archive[name] for name in archive.files}
    return json.loads(str(arrays.pop("header"))), arrays


def _rewrite(source, target, change, *, keep_digest: bool = False):
    header, arrays = _members(source)
    if not keep_digest:
        header.pop("digest")
    change(header, arrays)
    np.savez(target, header=np.array(json.dumps(header)), **arrays)
    return target


@pytest.fixture(scope="module")
def lake_results(tmp_path_factory, binding_lake_optimum):
    lake, chance = binding_lake_optimum
    folder = tmp_path_factory.mktemp("results")
    expected = ce.solve_expected_constrained(lake.mdp, lake.costs)
    return lake, ce.save(folder / "chance.npz", chance), ce.save(folder / "expected.npz", expected)


def test_a_loaded_result_is_re_evaluated_against_its_policy(lake_results, tmp_path):
    lake, chance, _ = lake_results
    back = ce.load(chance)
    assert (
        back.status == "optimal" and abs(back.value - 29.0518) < 1e-3 and abs(back.violation_probability - 0.1) < 1e-12
    )

    def forged(header, arrays):
        arrays.update(value=np.float64(99.0), violation_probability=np.float64(0.0))

    for keep_digest in (False, True):
        path = _rewrite(chance, tmp_path / "forged.npz", forged, keep_digest=keep_digest)
        with pytest.raises(ValueError, match=r"forged.npz: the result's value 99.0 is not that of its policy, 29.05"):
            ce.load(path)
    # A result re-saved through the API with a wrong number is refused the same way.
    wrong = dataclasses.replace(back, value=99.0, optimum=99.0)
    with pytest.raises(ValueError, match="re-saved.npz: the result's value 99.0 is not that of its policy"):
        ce.load(ce.save(tmp_path / "re-saved.npz", wrong))


def test_another_problems_policy_status_and_array_values_are_refused(lake_results, tmp_path):
    lake, chance, _ = lake_results
    paper = frozen_lake_variant("paper")
    other = ce.save(tmp_path / "other.npz", ce.solve_chance_constrained(paper.mdp, paper.costs, 0.3))
    other_header, other_arrays = _members(other)

    def splice(header, arrays):
        for name in [name for name in arrays if name.startswith("policy.")]:
            del arrays[name]
        arrays.update({name: array for name, array in other_arrays.items() if name.startswith("policy.")})
        header["content"]["policy"] = other_header["content"]["policy"]

    cases = {
        "spliced": (splice, r"the result's value 29.05\d* is not that of its policy, 29.43"),
        "status": (lambda h, a: h["content"]["fields"].update(status=12345), "the result's 'status' must be a string"),
        "unknown status": (
            lambda h, a: h["content"]["fields"].update(status="great"),
            "the status of a C-CMDP result must be one of",
        ),
        "array value": (lambda h, a: a.update(value=np.zeros(3)), "the result's 'value' must be a number"),
        "gap": (
            lambda h, a: a.update(constraint_gap=np.float64(0.5)),
            "the result's constraint_gap 0.5 does not follow",
        ),
    }
    for name, (change, message) in cases.items():
        path = _rewrite(chance, tmp_path / f"{name}.npz", change)
        with pytest.raises(ValueError, match=f"{name}.npz: {message}"):
            ce.load(path)


def test_markov_policy_results_are_re_evaluated_against_a_given_mdp(lake_results, tmp_path):
    lake, _, expected = lake_results
    back = ce.load(expected, mdp=lake.mdp, costs=lake.costs)
    assert back.problem == "E-CMDP"
    forged = _rewrite(
        expected, tmp_path / "forged.npz", lambda h, a: a.update(value=np.float64(99.0), optimum=np.float64(99.0))
    )
    with pytest.raises(ValueError, match="forged.npz: the result's value 99.0 is not that of its policy"):
        ce.load(forged, mdp=lake.mdp, costs=lake.costs)
    doubled = ce.FiniteMDP(lake.mdp.initial, lake.mdp.transition, 2 * lake.mdp.reward, lake.mdp.horizon)
    with pytest.raises(ValueError, match="the result's value .* is not that of its policy"):
        ce.load(expected, mdp=doubled, costs=lake.costs)
    # With the checksum kept, an edit is refused even without the MDP to re-evaluate against.
    edited = _rewrite(
        expected, tmp_path / "edited.npz", lambda h, a: a.update(solver_time=np.float64(5.0)), keep_digest=True
    )
    with pytest.raises(ValueError, match="edited.npz: the arrays and header do not match the SHA-256 checksum"):
        ce.load(edited)


# file headers and sizes -----------------------------------------------------------------------------------------


def test_header_types_size_budget_and_a_254_byte_file_name(tmp_path, monkeypatch):
    mdp = random_mdp(np.random.default_rng(3), 2, 2, 3)
    name = "m" * 250 + ".npz"
    assert len(name.encode()) == 254
    path = ce.save(tmp_path / name, mdp)  # the temporary name used to be longer than 255 bytes
    assert ce.load(path).fingerprint == mdp.fingerprint and [p.name for p in tmp_path.iterdir()] == [name]
    for version in (True, 1.0, 2.0):
        bad = _rewrite(path, tmp_path / "version.npz", lambda h, a, v=version: h.update(version=v))
        with pytest.raises(ValueError, match=re.escape(f"version.npz: format version {version!r}")):
            ce.load(bad)
    bad = _rewrite(path, tmp_path / "horizon.npz", lambda h, a: h["content"].update(horizon=3.7))
    with pytest.raises(ValueError, match="horizon.npz: the header's 'horizon' must be an integer >= 1, got 3.7"):
        ce.load(bad)
    monkeypatch.setattr(persistence, "MAX_LOAD_BYTES", 100)
    with pytest.raises(
        ValueError, match=r"\.npz: its arrays take \d+ bytes uncompressed, more than MAX_LOAD_BYTES = 100"
    ):
        ce.load(path)


# PRISM export of float MDPs -------------------------------------------------------------------------------------


def test_a_dirichlet_mdp_exports_with_64_bit_literals_only():
    rng = np.random.default_rng(4)
    transition = rng.dirichlet(np.ones(4), size=(4, 2))
    mdp = ce.FiniteMDP(rng.dirichlet(np.ones(4)), transition, rng.exponential(1.0, size=(4, 2, 4)), 3)
    costs = random_costs(rng, mdp, 1)
    policy = ce.MarkovPolicy(rng.dirichlet(np.ones(2), size=(3, 4)))
    for text in (to_prism(mdp, costs), to_prism(mdp, costs, policy)):
        body = "\n".join(line.split("//")[0] for line in text.splitlines())
        assert max(int(number) for number in re.findall(r"\d+", body)) < MAX_LITERAL
    # The exact binary value of the first row's expected reward, what used to be written, is past 64 bits.
    exact = sum(Fraction(float(p)) * Fraction(float(r)) for p, r in zip(transition[0, 0], mdp.reward[0, 0]))
    assert exact.denominator >= MAX_LITERAL


# CLI limits checked before any work -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["check", "--seed", "18446744073709551616"], "argument --seed: expected a seed below 2**32"),
        (["check", "--seed", str(2**32)], "argument --seed: expected a seed below 2**32"),
        (
            ["frozenlake", "--backend", "dask", "--n-jobs", "-3"],
            "n_jobs: expected None or a positive number of Dask workers with backend 'dask'",
        ),
        (
            ["frozenlake", "--steps", "99999999999999999990"],
            "argument --steps: expected comma-separated integers <= 1000000000",
        ),
    ],
)
def test_limits_are_checked_before_any_work(monkeypatch, capsys, tmp_path, arguments, message):
    import clhf_exact.claims
    import clhf_exact.experiments.plan

    def work_started(*args, **kwargs):
        raise AssertionError("the command started working before rejecting its arguments")

    monkeypatch.setattr(clhf_exact.claims, "run_all", work_started)
    monkeypatch.setattr(clhf_exact.experiments.plan, "run_experiment", work_started)
    with pytest.raises(SystemExit) as exit_info:
        cli.main([*arguments, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and message in err and "Traceback" not in err, err
    assert cli.non_negative_int(str(2**32 - 1)) == 2**32 - 1 and cli.comma_positive_ints("1000000000") == (10**9,)


# feasibility at delta = 0 ---------------------------------------------------------------------------------------


def test_the_binding_lake_at_delta_0_has_a_feasible_markov_policy():
    lake = frozen_lake_variant("binding")
    result = ce.best_markov_policy(lake.mdp, lake.costs, 0.0, restarts=1, iterations=3)
    # The local search alone finds nothing feasible (its restart has no feasible return); the exact candidates do.
    assert np.isnan(result.restart_values).all()
    assert result.status == "feasible" and result.violation_probability == 0.0
    assert ce.violation_probability(lake.mdp, result.policy, lake.costs) == 0.0
    assert "deterministic candidate" in result.message


def test_no_feasible_markov_policy_is_not_called_infeasible():
    # Which of two actions at s1 is safe depends on the path taken to s1 (C = (1, 0) or (0, 1)): a history-dependent
    # policy has violation 0, every Markov policy 1/2.
    n_states, end = 5, 4
    transition = np.zeros((n_states, 2, n_states))
    transition[0, :, 1] = transition[0, :, 2] = 0.5
    transition[1, :, 3] = transition[2, :, 3] = 1.0
    transition[3, :, end] = transition[end, :, end] = 1.0
    costs = np.zeros((2, n_states, 2, n_states))
    costs[0, 1, :, 3] = costs[1, 2, :, 3] = 1  # sA -> s1 costs (1, 0), sB -> s1 costs (0, 1)
    costs[1, 3, 0, end] = costs[0, 3, 1, end] = 1  # at s1: a0 costs (0, 1), a1 costs (1, 0)
    mdp = ce.FiniteMDP(np.eye(n_states)[0], transition, np.zeros_like(transition), 4)
    problem = ce.Costs(costs, [1, 1])
    assert ce.min_violation_probability(mdp, problem) == 0.0
    result = ce.best_markov_policy(mdp, problem, 0.1, restarts=2, iterations=20)
    assert result.status == "no_feasible_found" and not result.feasible
    assert abs(result.violation_probability - 0.5) < 1e-12
    assert "no feasible Markov policy found (local search" in result.message and "infeasible" not in result.message


# atomic writes and shared folders -------------------------------------------------------------------------------


def test_write_prism_is_atomic(tmp_path, monkeypatch):
    mdp = random_mdp(np.random.default_rng(7), 2, 2, 2)
    costs = np.zeros((1, 2, 2, 2))
    path = write_prism(tmp_path / "model.prism", mdp, costs)
    before = path.read_text(encoding="utf-8")

    def disk_full(descriptor):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", disk_full)
    with pytest.raises(OSError, match="disk full"):
        write_prism(path, mdp, costs, collapse=False)
    assert path.read_text(encoding="utf-8") == before and [p.name for p in tmp_path.iterdir()] == ["model.prism"]


_CALLS: list[int] = []
_CALLS_LOCK = threading.Lock()


def _counted_point(*, seed: int) -> dict:
    with _CALLS_LOCK:
        _CALLS.append(seed)
    return {"square": float(seed * seed), "draw": float(np.random.default_rng(seed).random())}


def test_two_sweeps_into_one_folder_give_every_point_once_correctly(tmp_path):
    # Not locked (documented in clhf_exact.sweeps): points may be computed twice, but every saved result is whole
    # and the same numbers either way.
    points = grid(seed=list(range(12)))
    _CALLS.clear()
    threads = [
        threading.Thread(
            target=run_sweep,
            args=(_counted_point, points),
            kwargs={"out_dir": tmp_path, "backend": "serial", "progress": False},
        )
        for _ in range(2)
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(points) <= len(_CALLS) <= 2 * len(points)
    loaded = load_sweep(tmp_path)
    assert not loaded.rejected and len(loaded.points) == len(points)
    for point, result in zip(loaded.points, loaded.results):
        assert result == _counted_point(seed=point["seed"])
