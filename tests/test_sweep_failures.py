"""Sweeps that survive their points: dead workers, ``SystemExit``, bad saved files, stale
temporaries. The worker-death tests start real worker processes (joblib's loky, a Dask ``LocalCluster``)."""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
import warnings

import numpy as np
import pytest

from clhf_exact._files import TEMPORARY_SUFFIX
from clhf_exact.sweeps import (
    POINT_FORMAT,
    STALE_TEMPORARY_SECONDS,
    WORKER_DIED,
    grid,
    load_sweep,
    run_sweep,
)

pytestmark = pytest.mark.integration

pytest.importorskip("joblib")

#: Point 1 ends its worker process, point 2 calls sys.exit, the others return a number drawn from their seed.
DEADLY = grid(seed=[0, 1, 2, 3, 4])


def _deadly(seed):
    if seed == 1:
        os._exit(3)
    if seed == 2:
        sys.exit(4)
    time.sleep(0.1)  # in flight beside the deadly points: an innocent that a dying worker takes down with it
    return {"value": float(np.random.default_rng(seed).random())}


def _value(seed, scale=1.0):
    return {"value": float(np.random.default_rng(seed).random()) * scale, "undefined": float("nan"), "flag": True}


def _check_deadly(result):
    assert [value is None for value in result.results] == [False, True, True, False, False]
    for seed in (0, 3, 4):
        assert result.result({"seed": seed}) == {"value": float(np.random.default_rng(seed).random())}
    failures = {failure.params["seed"]: failure for failure in result.failures}
    assert set(failures) == {1, 2}
    assert failures[1].message.startswith(f"{WORKER_DIED}: the worker process running this point died")
    assert failures[2].message == "SystemExit: 4"
    failed = {path.stem for path in (result.out_dir / "failed").glob("*.json")}
    assert failed == {DEADLY[1].key, DEADLY[2].key}
    assert WORKER_DIED in json.loads((result.out_dir / "failed" / f"{DEADLY[1].key}.json").read_text())["traceback"]


def test_a_dead_joblib_worker_is_one_failed_point_and_the_others_finish(tmp_path):
    with pytest.warns(RuntimeWarning, match="2 of 5 sweep points failed"):
        result = run_sweep(_deadly, DEADLY, out_dir=tmp_path, backend="joblib", n_jobs=2, progress=False)
    _check_deadly(result)
    assert not list(tmp_path.rglob(f"*{TEMPORARY_SUFFIX}"))


@pytest.mark.slow
def test_a_dead_dask_worker_is_one_failed_point_and_the_innocent_ones_finish(tmp_path):
    distributed = pytest.importorskip("distributed")
    import dask

    # No retries after a worker death: Dask then fails every task that was on the dying worker, innocent or not.
    with (
        dask.config.set({"distributed.scheduler.allowed-failures": 0}),
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        distributed.Client(cluster) as client,
    ):
        client.run(lambda path: sys.path.insert(0, path), os.path.dirname(__file__))
        with pytest.warns(RuntimeWarning, match="2 of 5 sweep points failed"):
            result = run_sweep(_deadly, DEADLY, out_dir=tmp_path, backend="dask", client=client, progress=False)
    _check_deadly(result)


def test_system_exit_in_a_point_is_a_failure_and_ctrl_c_still_stops(tmp_path):
    with pytest.warns(RuntimeWarning, match="1 of 2 sweep points failed"):
        result = run_sweep(_deadly, grid(seed=[0, 2]), out_dir=tmp_path, backend="serial", progress=False)
    assert result.failures[0].message == "SystemExit: 4" and result.results[0] is not None
    with pytest.raises(KeyboardInterrupt):
        run_sweep(_interrupt, grid(seed=[0, 1]), out_dir=tmp_path / "interrupted", backend="serial", progress=False)


def _interrupt(seed):
    raise KeyboardInterrupt


# ---------------------------------------------------------------------------------------------------------------
# Saved files are checked before they are reused


def _saved(tmp_path, point):
    return tmp_path / "points" / f"{point.key}.json"


POINTS = grid(seed=[0, 1, 2])


def _corrupt(case, tmp_path):
    """Spoil the saved file of POINTS[1] in one way; the reason the sweep must give."""
    path = _saved(tmp_path, POINTS[1])
    content = json.loads(path.read_text())
    if case == "another point's file":
        shutil.copy(_saved(tmp_path, POINTS[0]), path)
        return "holds the result of point {'seed': 0}"
    if case == "truncated":
        path.write_bytes(path.read_bytes()[:30])
        return "not readable as JSON"
    if case == "not UTF-8":
        path.write_bytes(b"\xff\xfe")
        return "not readable as JSON"
    if case == "a list":
        path.write_text("[1, 2]")
        return "expected format"
    edits = {
        "another format": ("format", "clhf-sweep-point/0", "expected format"),
        "key of another point": ("key", POINTS[0].key, "saved key"),
        "params of another point": ("params", {"seed": 2}, "holds the result of point {'seed': 2}"),
        "bad params": ("params", {"seed": [1]}, "bad params"),
        "text result": ("result", {"value": "0.5"}, "bad result: expected a result of numbers"),
        "result not a dict": ("result", [0.5], "expected a result dict"),
        "no result": ("result", None, "missing fields ['result']"),
    }
    field, value, reason = edits[case]
    if value is None:
        del content[field]
    else:
        content[field] = value
    path.write_text(json.dumps(content))
    return reason


CASES = [
    "another point's file",
    "truncated",
    "not UTF-8",
    "a list",
    "another format",
    "key of another point",
    "params of another point",
    "bad params",
    "text result",
    "result not a dict",
    "no result",
]


@pytest.mark.parametrize("case", CASES)
def test_a_mismatched_or_malformed_file_is_reported_and_recomputed(case, tmp_path):
    fresh = run_sweep(_value, POINTS, out_dir=tmp_path, backend="serial", progress=False)
    assert fresh.rejected == () and fresh.result({"seed": 1})["value"] == _value(1)["value"]
    reason = _corrupt(case, tmp_path)
    with pytest.warns(RuntimeWarning, match="1 saved sweep file.* recomputed"):
        again = run_sweep(_value, POINTS, out_dir=tmp_path, backend="serial", progress=False)
    assert [rejected.path for rejected in again.rejected] == [_saved(tmp_path, POINTS[1])]
    assert reason in again.rejected[0].reason, again.rejected[0].reason
    assert again.computed == (POINTS[1].key,) and set(again.reused) == {POINTS[0].key, POINTS[2].key}
    assert json.dumps(again.results) == json.dumps(fresh.results)  # the right numbers, NaN included
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert run_sweep(_value, POINTS, out_dir=tmp_path, backend="serial", progress=False).rejected == ()


@pytest.mark.parametrize("case", CASES)
def test_load_sweep_skips_and_reports_a_bad_file(case, tmp_path):
    run_sweep(_value, POINTS, out_dir=tmp_path, backend="serial", progress=False)
    reason = _corrupt(case, tmp_path)
    with pytest.warns(RuntimeWarning, match="1 saved sweep file.* skipped"):
        loaded = load_sweep(tmp_path)
    assert [dict(point) for point in loaded.points] == [{"seed": 0}, {"seed": 2}]
    assert len(loaded.rejected) == 1 and reason in loaded.rejected[0].reason


def test_load_sweep_skips_a_bad_failure_record(tmp_path):
    with pytest.warns(RuntimeWarning):
        run_sweep(_deadly, grid(seed=[0, 2]), out_dir=tmp_path, backend="serial", progress=False)
    (tmp_path / "failed" / "0123456789abcdef.json").write_text('{"params": {"seed": 7}}')
    (tmp_path / "failed" / "fedcba9876543210.json").write_text("{")
    with pytest.warns(RuntimeWarning, match="2 saved sweep file"):
        loaded = load_sweep(tmp_path)
    assert [failure.params["seed"] for failure in loaded.failures] == [2] and loaded.results[0] is not None
    assert {path.path.name for path in loaded.rejected} == {"0123456789abcdef.json", "fedcba9876543210.json"}


def test_stale_temporaries_are_removed_and_live_ones_kept(tmp_path):
    run_sweep(_value, POINTS[:1], out_dir=tmp_path, backend="serial", progress=False)
    stale = [tmp_path / folder / f".{POINTS[1].key}.json.x1{TEMPORARY_SUFFIX}" for folder in ("points", "failed")]
    live = tmp_path / "points" / f".{POINTS[2].key}.json.x2{TEMPORARY_SUFFIX}"
    for path in [*stale, live]:
        path.parent.mkdir(exist_ok=True)
        path.write_text('{"format": "half a fi')
    old = time.time() - STALE_TEMPORARY_SECONDS - 10
    for path in stale:
        os.utime(path, (old, old))
    result = run_sweep(_value, POINTS, out_dir=tmp_path, backend="serial", progress=False)
    assert result.ok and not any(path.exists() for path in stale) and live.exists()
    assert [dict(point) for point in load_sweep(tmp_path).points] == [dict(point) for point in POINTS]


def test_saved_points_have_the_format_and_key(tmp_path):
    run_sweep(_value, POINTS[:1], out_dir=tmp_path, backend="serial", progress=False)
    content = json.loads(_saved(tmp_path, POINTS[0]).read_text())
    assert content["format"] == POINT_FORMAT and content["key"] == POINTS[0].key
    assert np.isnan(content["result"]["undefined"])
