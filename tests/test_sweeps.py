"""Sweeps: joblib and a Dask LocalCluster give the same numbers; resume, failures and input checks."""

import json
import math
import warnings

import numpy as np
import pytest

from clhf_exact.experiments.data_size import learning_point
from clhf_exact.sweeps import (
    POINT_FORMAT,
    Point,
    SweepResult,
    grid,
    load_sweep,
    run_sweep,
    to_table,
)

pytestmark = pytest.mark.integration

distributed = pytest.importorskip("distributed")
pytest.importorskip("joblib")

#: 2 seeds × 2 dataset sizes × 2 methods: the smallest sweep with every axis.
POINTS = grid(seed=[0, 1], n_trajectories=[20, 100], method=["logistic", "squared"])


def _same_numbers(first: SweepResult, second: SweepResult) -> bool:
    # JSON text comparison: exact equality of every float, and NaN (an undefined precision) equals NaN.
    return [json.dumps(result, sort_keys=True) for result in first.results] == [
        json.dumps(result, sort_keys=True) for result in second.results
    ]


def _first(result: SweepResult, count: int) -> SweepResult:
    return SweepResult(result.points[:count], result.results[:count], (), (), (), result.out_dir)


def _interrupt_at_last(seed, n_trajectories, method):
    if (seed, n_trajectories, method) == (1, 100, "squared"):
        raise KeyboardInterrupt
    return learning_point(seed, n_trajectories, method)


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as dask_client:
            yield dask_client


@pytest.fixture(scope="module")
def joblib_run(tmp_path_factory):
    return run_sweep(
        learning_point, POINTS, out_dir=tmp_path_factory.mktemp("joblib"), backend="joblib", n_jobs=2, progress=False
    )


def test_grid_order_and_keys():
    points = grid(seed=[0, 1], n_trajectories=[20, 100])
    assert [dict(point) for point in points] == [
        {"seed": 0, "n_trajectories": 20},
        {"seed": 0, "n_trajectories": 100},
        {"seed": 1, "n_trajectories": 20},
        {"seed": 1, "n_trajectories": 100},
    ]
    assert len({point.key for point in points}) == 4
    assert Point({"n_trajectories": 20, "seed": 0}).key == points[0].key
    assert grid(seed=np.arange(2), n_trajectories=[20, 100]) == points
    assert json.loads(json.dumps(dict(points[0]))) == dict(points[0])


def test_joblib_and_dask_give_the_same_numbers(joblib_run, client, tmp_path):
    dask_run = run_sweep(learning_point, POINTS, out_dir=tmp_path, backend="dask", client=client, progress=False)
    assert joblib_run.ok and dask_run.ok
    assert len(joblib_run.computed) == len(dask_run.computed) == len(POINTS) == 8
    assert _same_numbers(joblib_run, dask_run)
    row = joblib_run.result({"seed": 0, "n_trajectories": 100, "method": "logistic"})
    assert 0 <= row["recall"] <= 1 and 0 <= row["f1"] <= 1
    saved = json.loads((tmp_path / "points" / f"{POINTS[0].key}.json").read_text())
    assert saved["format"] == POINT_FORMAT and saved["params"] == dict(POINTS[0])
    assert _same_numbers(
        load_sweep(tmp_path),
        run_sweep(
            learning_point,
            sorted(POINTS, key=lambda p: (p["method"], p["n_trajectories"], p["seed"])),
            out_dir=tmp_path,
            backend="serial",
            progress=False,
        ),
    )


def test_rerun_reuses_finished_points(joblib_run, tmp_path):
    half = run_sweep(learning_point, POINTS[::2], out_dir=tmp_path, backend="serial", progress=False)
    assert len(half.computed) == 4 and half.reused == ()
    full = run_sweep(learning_point, POINTS, out_dir=tmp_path, backend="joblib", n_jobs=2, progress=False)
    assert set(full.reused) == {point.key for point in POINTS[::2]}
    assert set(full.computed) == {point.key for point in POINTS[1::2]}
    assert _same_numbers(full, joblib_run)
    assert [list(row) for row in to_table(full, as_frame=False)] == [
        list(row) for row in to_table(joblib_run, as_frame=False)
    ]
    again = run_sweep(learning_point, POINTS, out_dir=tmp_path, backend="serial", progress=False)
    assert again.computed == () and len(again.reused) == 8


def test_interrupted_sweep_resumes(joblib_run, tmp_path):
    with pytest.raises(KeyboardInterrupt):
        run_sweep(_interrupt_at_last, POINTS, out_dir=tmp_path, backend="serial", progress=False)
    assert len(list((tmp_path / "points").glob("*.json"))) == 7
    assert not list((tmp_path / "points").glob(".*"))
    resumed = run_sweep(_interrupt_at_last, POINTS[:-1], out_dir=tmp_path, backend="serial", progress=False)
    assert len(resumed.reused) == 7 and resumed.computed == ()
    assert _same_numbers(resumed, _first(joblib_run, 7))


@pytest.mark.parametrize("backend", ["serial", "dask"])
def test_a_failing_point_is_recorded_and_the_others_finish(backend, client, tmp_path):
    points = grid(seed=[0, 1], n_trajectories=[20], method=["logistic", "hinge"])
    with pytest.warns(RuntimeWarning, match="2 of 4 sweep points failed"):
        result = run_sweep(
            learning_point,
            points,
            out_dir=tmp_path,
            backend=backend,
            client=client if backend == "dask" else None,
            progress=False,
        )
    assert not result.ok
    assert {failure.params["method"] for failure in result.failures} == {"hinge"}
    assert all("ValueError: method: expected one of" in failure.message for failure in result.failures)
    assert all("Traceback" in failure.traceback for failure in result.failures)
    assert [result is None for result in result.results] == [False, True, False, True]
    loaded = load_sweep(tmp_path)
    assert len(loaded.failures) == 2 and loaded.results[-2:] == (None, None)
    with pytest.warns(RuntimeWarning):
        retried = run_sweep(learning_point, points, out_dir=tmp_path, backend="serial", progress=False)
    assert len(retried.reused) == 2 and len(retried.failures) == 2


def test_to_table(joblib_run):
    rows = to_table(joblib_run, as_frame=False)
    assert len(rows) == 8 and rows[0]["method"] == "logistic" and "f1" in rows[0]
    try:
        import pandas  # noqa: F401
    except ImportError:
        assert to_table(joblib_run) == rows
        with pytest.raises(ImportError, match="needs pandas"):
            to_table(joblib_run, as_frame=True)
    else:
        assert len(to_table(joblib_run)) == 8


def test_learning_point_is_reproducible():
    first = learning_point(3, 30, "squared")
    assert first == learning_point(3, 30, "squared")
    assert set(first) == {"f1", "recall", "precision", "accuracy", "risk", "positive_fraction"}
    assert all(isinstance(value, float) and not math.isinf(value) for value in first.values())


@pytest.mark.parametrize(
    "axes, match",
    [
        ({}, "axes: expected at least one axis"),
        ({"seed": 3}, "seed: expected a list of values, got int"),
        ({"seed": "01"}, "seed: expected a list of values, got str"),
        ({"seed": []}, "seed: expected at least one value"),
        ({"seed": [0, 0]}, "seed: expected distinct values"),
        ({"seed": [0, [1]]}, "seed: expected a JSON scalar"),
        ({"rate": [float("nan")]}, "rate: expected a JSON scalar"),
    ],
)
def test_grid_errors(axes, match):
    with pytest.raises(ValueError, match=match):
        grid(**axes)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"backend": "spark"}, "backend: expected one of"),
        ({"n_jobs": 0}, "n_jobs: expected None or a non-zero integer"),
        ({"n_jobs": True}, "n_jobs: expected None or a non-zero integer"),
        ({"backend": "serial", "n_jobs": 2}, "n_jobs: expected None with backend serial"),
        ({"backend": "dask", "n_jobs": -1}, "n_jobs: expected a positive number of LocalCluster workers"),
        ({"client": object()}, "client: expected None with backend 'joblib'"),
        ({"progress": "yes"}, "progress: expected a bool"),
    ],
)
def test_run_sweep_argument_errors(kwargs, match, tmp_path):
    with pytest.raises(ValueError, match=match):
        run_sweep(learning_point, POINTS, out_dir=tmp_path, **kwargs)


def test_run_sweep_input_errors(tmp_path):
    with pytest.raises(ValueError, match="function: expected a callable"):
        run_sweep("learning_point", POINTS, out_dir=tmp_path)
    with pytest.raises(ValueError, match="points: expected a list of points"):
        run_sweep(learning_point, {"seed": 0}, out_dir=tmp_path)
    with pytest.raises(ValueError, match="points: expected distinct points"):
        run_sweep(learning_point, [POINTS[0], dict(POINTS[0])], out_dir=tmp_path)
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="out_dir: expected a directory"):
        run_sweep(learning_point, POINTS, out_dir=tmp_path / "file")
    with pytest.raises(ValueError, match="out_dir: expected an existing sweep directory"):
        load_sweep(tmp_path / "missing")
    with pytest.raises(ValueError, match="result: expected a SweepResult"):
        to_table([])


def test_results_of_another_function_are_not_reused(tmp_path):
    run_sweep(learning_point, POINTS[:1], out_dir=tmp_path, backend="serial", progress=False)
    with pytest.raises(ValueError, match="out_dir: expected results of function .*_interrupt_at_last"):
        run_sweep(_interrupt_at_last, POINTS[:1], out_dir=tmp_path, backend="serial", progress=False)


def test_bad_results_are_failures(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = run_sweep(_text_result, grid(seed=[0]), out_dir=tmp_path, backend="serial", progress=False)
    assert "function: expected a result of numbers, got 'status'" in result.failures[0].message


def _text_result(seed):
    return {"status": "optimal", "seed": seed}


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"seed": -1, "n_trajectories": 10}, "seed: expected a non-negative integer"),
        ({"seed": 0, "n_trajectories": 0}, "n_trajectories: expected an integer >= 1"),
        ({"seed": 0, "n_trajectories": 10, "method": "hinge"}, "method: expected one of"),
    ],
)
def test_learning_point_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        learning_point(**kwargs)
