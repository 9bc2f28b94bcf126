"""Parameter sweeps (seeds × dataset sizes × methods) that run locally with joblib or on a Dask cluster.

- :func:`grid` builds the parameter points, the product of the axes in a fixed order; each :class:`Point` has a
  stable :attr:`Point.key`, a hash of its parameters;
- :func:`run_sweep` calls ``function(**point)`` for every point not yet done and saves each result as soon as it
  arrives, one JSON file per point under ``out_dir``, so a rerun reuses finished points and an interrupted sweep
  resumes; backends ``"joblib"`` (processes on this machine), ``"dask"`` (a ``distributed.Client``, e.g. on a
  cluster) and ``"serial"``;
- :func:`load_sweep` reads what a sweep saved, :func:`to_table` flattens it into rows;
- a small real point function to sweep (data collection, convex ERM, exact metrics) is
  :func:`clhf_exact.experiments.data_size.learning_point`.

Reproducibility rule: ``function`` receives ``seed`` from the grid and must draw all its randomness from its own
``numpy.random.default_rng(seed)``. Its result then depends on the parameters only, not on the backend, the worker
or the order in which points run, which is what makes the joblib and Dask runs give identical numbers.

``function`` must be a picklable callable (a module-level function) and return a dict of numbers (``str`` keys;
int, float or bool values, numpy scalars included); NaN and ±inf are saved as Python's ``json`` writes them. A
point that raises is recorded with its traceback in :attr:`SweepResult.failures` (and in ``out_dir/failed/``)
and the other points go on; a rerun retries it.

Failures and interrupts:

- an exception in a point, and ``SystemExit`` (a point that calls ``sys.exit``), is that point's recorded failure;
  ``KeyboardInterrupt`` (Ctrl-C, in this process or raised in a point) stops the sweep, keeping what was saved;
- a point whose worker process dies (``os._exit``, a segmentation fault, the OOM killer) is a recorded failure
  whose message starts with ``WorkerDied:``, and the other points finish. joblib: when a worker dies, the points
  that were running are rerun one at a time in a fresh worker; the one whose worker dies again alone is the failed
  one, the others are computed. Dask: a point that comes back ``KilledWorker`` (Dask retries a task after its
  worker dies, and fails every task that was on the dying workers too often) is rerun alone once everything else
  is done, with the same rule. Only points run in another process are protected: with ``backend="serial"``, and
  with joblib at ``n_jobs`` = 1 (joblib then runs in this process), a point that ends its process ends the sweep.

Layout of ``out_dir``: ``points/<key>.json`` holds ``{"format", "function", "key", "params", "result", "seconds"}``;
``failed/<key>.json`` holds the traceback of the last failed attempt. Files are written atomically
(:mod:`clhf_exact._files`: a temporary name, then ``os.replace``), so an interruption never leaves a half-written
result that a rerun would trust; temporaries a killed run left behind (older than :data:`STALE_TEMPORARY_SECONDS`)
are deleted by the next :func:`run_sweep`. A saved file is reused only if it is valid JSON of the point format, its
``key`` is its file name and the hash of its ``params``, and its ``result`` is a dict of numbers; any other file is
reported (a ``RuntimeWarning`` and :attr:`SweepResult.rejected`) and its point recomputed — :func:`load_sweep`
skips it the same way.

Two sweeps into one ``out_dir`` at the same time are not coordinated (there is no lock): each computes the points
that had no saved result when it looked, so points both have still to do are computed twice. That costs time only,
not correctness: each save is atomic and complete, both computations of a point give the same numbers (the
reproducibility rule above), and the last save wins. To split work between machines, give each sweep its own
points (e.g. its own seeds) instead.

Longer than 600 lines because of the failure handling of two backends (joblib worker deaths, Dask's
KilledWorker) and the checked saved-file format, which must agree with each other.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import math
import numbers
import os
import tempfile
import time
import traceback
import warnings
from collections.abc import Callable, Generator, Iterator, Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm.auto import tqdm

from clhf_exact._files import atomic_write_json, remove_stale_temporaries

if TYPE_CHECKING:
    import distributed
    import pandas

#: The ``format`` field of a saved point; a file with another format is not reused.
POINT_FORMAT = "clhf-sweep-point/1"

BACKENDS = ("joblib", "dask", "serial")
#: Age in seconds past which a temporary file in ``out_dir`` is a leftover of a killed run (a live write takes
#: milliseconds), deleted by :func:`run_sweep`.
STALE_TEMPORARY_SECONDS = 60.0
#: The first word of the last line of a failure whose worker process died.
WORKER_DIED = "WorkerDied"

_KEY_LENGTH = 16


def _canonical(params: Mapping) -> str:
    return json.dumps(dict(params), sort_keys=True, separators=(",", ":"), allow_nan=False)


def _check_value(name: str, value) -> None:
    # Only JSON scalars: the key is a hash of the JSON text, and the saved params must read back equal.
    if value is None or isinstance(value, (bool, int, str)):
        return
    if isinstance(value, float) and math.isfinite(value):
        return
    raise ValueError(
        f"{name}: expected a JSON scalar (str, int, finite float, bool or None), got {type(value).__name__} {value!r}"
    )


class Point(Mapping):
    """One immutable parameter point: a mapping name → JSON scalar, with a stable :attr:`key`.

    ``function(**point)`` passes the parameters as keyword arguments.
    """

    __slots__ = ("_params", "_key")

    def __init__(self, params: Mapping) -> None:
        if not isinstance(params, Mapping):
            raise ValueError(f"params: expected a mapping of parameter names to values, got {type(params).__name__}")
        checked = {}
        for name, value in params.items():
            if not isinstance(name, str) or not name.isidentifier():
                raise ValueError(f"params: expected parameter names that are Python identifiers, got {name!r}")
            # numpy scalars (np.arange seeds) become the Python scalars their JSON reads back as.
            value = value.item() if isinstance(value, np.generic) else value
            _check_value(f"params[{name!r}]", value)
            checked[name] = value
        self._params = checked
        self._key = hashlib.sha256(_canonical(self._params).encode()).hexdigest()[:_KEY_LENGTH]

    @property
    def key(self) -> str:
        """The first 16 hex digits of the SHA-256 of the parameters' sorted JSON; it names the point's file."""
        return self._key

    def __getitem__(self, name: str):
        return self._params[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._params)

    def __len__(self) -> int:
        return len(self._params)

    def __hash__(self) -> int:
        return hash(self._key)

    def __eq__(self, other) -> bool:
        if isinstance(other, Point):
            return self._key == other._key and self._params == other._params
        return NotImplemented if not isinstance(other, Mapping) else self._params == dict(other)

    def __repr__(self) -> str:
        return f"Point({self._params!r})"

    def __reduce__(self):
        return Point, (self._params,)


def grid(**axes: Sequence) -> list[Point]:
    """The product of the axes as :class:`Point` s, the last axis varying fastest.

    Example: ``grid(seed=[0, 1], n_trajectories=[50, 200], method=["logistic"])`` gives 4 points, from
    ``{seed: 0, n_trajectories: 50, method: "logistic"}`` to ``{seed: 1, n_trajectories: 200, ...}``.

    Args:
        axes: parameter name → non-empty list (or tuple, range, 1-d array) of distinct JSON scalars.
    """
    if not axes:
        raise ValueError("axes: expected at least one axis, e.g. grid(seed=[0, 1]), got none")
    values = []
    for name, axis in axes.items():
        if isinstance(axis, np.ndarray) and axis.ndim == 1:
            axis = axis.tolist()
        if isinstance(axis, (str, bytes, Mapping)) or not isinstance(axis, Sequence):
            raise ValueError(f"{name}: expected a list of values, got {type(axis).__name__} {axis!r}")
        axis = list(axis)
        if not axis:
            raise ValueError(f"{name}: expected at least one value, got an empty list")
        axis = [value.item() if isinstance(value, np.generic) else value for value in axis]
        for value in axis:
            _check_value(name, value)
        texts = [json.dumps(value) for value in axis]
        if len(set(texts)) != len(texts):
            raise ValueError(f"{name}: expected distinct values, got {axis!r}")
        values.append(axis)
    names = list(axes)
    return [Point(dict(zip(names, combination))) for combination in itertools.product(*values)]


@dataclasses.dataclass(frozen=True)
class SweepFailure:
    """A point whose function raised (or whose worker died).

    Attributes:
        key: the point's key.
        params: the point.
        traceback: the formatted traceback (or the error reported by the cluster).
    """

    key: str
    params: Point
    traceback: str

    @property
    def message(self) -> str:
        """The last line of the traceback, e.g. ``"ValueError: method: ..."``."""
        lines = self.traceback.strip().splitlines()
        return lines[-1] if lines else ""


@dataclasses.dataclass(frozen=True)
class RejectedFile:
    """A saved file that was not used: its path and why (recomputed by :func:`run_sweep`, skipped by
    :func:`load_sweep`)."""

    path: Path
    reason: str


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """The outcome of :func:`run_sweep` (or what :func:`load_sweep` read).

    Attributes:
        points: the points, in the order given.
        results: ``results[i]`` is the dict returned for ``points[i]``, ``None`` if that point failed or is not done.
        reused: keys of the points whose saved result was read instead of recomputed.
        computed: keys of the points computed in this run, in completion order.
        failures: the points that failed, in completion order.
        out_dir: where the results are saved.
        rejected: the saved files that were not valid results of their point (module docstring).
    """

    points: tuple[Point, ...]
    results: tuple[dict | None, ...]
    reused: tuple[str, ...]
    computed: tuple[str, ...]
    failures: tuple[SweepFailure, ...]
    out_dir: Path
    rejected: tuple[RejectedFile, ...] = ()

    @property
    def ok(self) -> bool:
        """Whether every point has a result."""
        return all(result is not None for result in self.results)

    def result(self, point: Mapping) -> dict | None:
        """The result of ``point`` (a :class:`Point` or a plain dict of its parameters)."""
        key = point.key if isinstance(point, Point) else Point(point).key
        for candidate, result in zip(self.points, self.results):
            if candidate.key == key:
                return result
        raise ValueError(f"point: expected one of the sweep's {len(self.points)} points, got {dict(point)!r}")


def _function_name(function: Callable) -> str:
    return f"{getattr(function, '__module__', '?')}.{getattr(function, '__qualname__', type(function).__name__)}"


def _check_result(result) -> dict:
    if not isinstance(result, Mapping):
        raise ValueError(f"function: expected it to return a dict of numbers, got {type(result).__name__}")
    checked: dict[str, bool | int | float] = {}
    for name, value in result.items():
        if not isinstance(name, str):
            raise ValueError(f"function: expected a result with str keys, got key {name!r}")
        if isinstance(value, (bool, np.bool_)):
            checked[name] = bool(value)
        elif isinstance(value, numbers.Integral):
            checked[name] = int(value)
        elif isinstance(value, numbers.Real):
            checked[name] = float(value)
        else:
            raise ValueError(f"function: expected a result of numbers, got {name!r}: {type(value).__name__} {value!r}")
    return checked


def _evaluate(
    function: Callable, key: str, params: dict, running: str | None = None
) -> tuple[str, bool, object, float]:
    """Run one point on a worker: (key, succeeded, result dict or traceback text, seconds).

    ``running``: a folder where the point's key is a file while it runs, so that the points a dead worker was
    running can be told from those it never started (best effort: a worker that cannot write there is fine).
    """
    marker = None if running is None else Path(running) / key
    if marker is not None:
        with contextlib.suppress(OSError):
            marker.write_text(str(os.getpid()))
    started = time.perf_counter()
    try:
        result = _check_result(function(**params))
    except (Exception, SystemExit):
        # SystemExit too: a point calling sys.exit() fails, the sweep goes on. KeyboardInterrupt is not caught.
        return key, False, traceback.format_exc(), time.perf_counter() - started
    finally:
        if marker is not None:
            with contextlib.suppress(OSError):
                marker.unlink()
    return key, True, result, time.perf_counter() - started


def _write_json(path: Path, content: dict) -> None:
    # Insertion order, not sorted: reused and fresh results then list the parameters and metrics alike. NaN
    # allowed: an undefined precision is a result.
    atomic_write_json(path, content, indent=1, allow_nan=True)


def _check_saved(path: Path, key: str | None = None) -> tuple[dict | None, str | None]:
    """``(content, None)`` for a valid saved point of key ``key`` (default: the file's name), else
    ``(None, reason)``."""
    key = path.stem if key is None else key
    try:
        content = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as error:
        return None, f"not readable as JSON ({type(error).__name__}: {error})"
    if not isinstance(content, dict) or content.get("format") != POINT_FORMAT:
        found = content.get("format") if isinstance(content, dict) else type(content).__name__
        return None, f"expected format {POINT_FORMAT!r}, got {found!r}"
    missing = sorted({"function", "key", "params", "result"} - set(content))
    if missing:
        return None, f"missing fields {missing}"
    if not isinstance(content["function"], str):
        return None, f"expected a function name, got {content['function']!r}"
    try:
        point = Point(content["params"])
    except ValueError as error:
        return None, f"bad params: {error}"
    if content["key"] != point.key or point.key != key:
        return None, (
            f"holds the result of point {dict(point)!r} (key {point.key}, saved key {content['key']!r}), "
            f"not of key {key}"
        )
    if not isinstance(content["result"], dict):
        return None, f"expected a result dict, got {type(content['result']).__name__}"
    try:
        content["result"] = _check_result(content["result"])
    except ValueError as error:
        return None, f"bad result: {str(error).replace('function: expected', 'expected')}"
    return content, None


def _reject(rejected: list, path: Path, reason: str) -> None:
    rejected.append(RejectedFile(path, reason))


def _warn_rejected(rejected: list, what: str) -> None:
    if rejected:
        warnings.warn(
            f"{len(rejected)} saved sweep file(s) {what}; first: {rejected[0].path}: {rejected[0].reason}",
            RuntimeWarning,
            stacklevel=3,
        )


def _check_points(points) -> tuple[Point, ...]:
    if isinstance(points, (str, bytes, Mapping)) or not isinstance(points, Sequence):
        raise ValueError(f"points: expected a list of points (e.g. from grid()), got {type(points).__name__}")
    checked = tuple(point if isinstance(point, Point) else Point(point) for point in points)
    keys = [point.key for point in checked]
    if len(set(keys)) != len(keys):
        duplicate = next(point for point in checked if keys.count(point.key) > 1)
        raise ValueError(f"points: expected distinct points, got {dict(duplicate)!r} more than once")
    return checked


def _check_n_jobs(n_jobs) -> None:
    if n_jobs is None:
        return
    if isinstance(n_jobs, (bool, np.bool_)) or not isinstance(n_jobs, (int, np.integer)) or n_jobs == 0:
        raise ValueError(f"n_jobs: expected None or a non-zero integer (-1 = all cores), got {n_jobs!r}")


def _parallel(n_jobs):
    import joblib

    try:
        return joblib.Parallel(n_jobs=n_jobs, return_as="generator_unordered")
    except ValueError:
        # joblib < 1.4 has no unordered generator; the ordered one still hands over each result as it is ready.
        return joblib.Parallel(n_jobs=n_jobs, return_as="generator")


def _worker_died(key: str, detail: str) -> tuple:
    return (
        key,
        False,
        (
            f"{detail.rstrip()}\n{WORKER_DIED}: the worker process running this point died, also when "
            "the point ran alone"
        ),
        float("nan"),
    )


def _run_alone(function, points: list) -> Iterator[tuple]:
    """``(key, params)`` each alone in a one-process loky executor: a death is that point's. A new executor after
    each death (a broken one takes no more work); not joblib's shared one, which joblib would then reuse."""
    # joblib ships no type information; the config's override names only the top-level module.
    from joblib.externals.loky.process_executor import ProcessPoolExecutor

    executor = None
    try:
        for key, params in points:
            executor = executor or ProcessPoolExecutor(max_workers=1)
            try:
                yield executor.submit(_evaluate, function, key, params).result()
            except BrokenProcessPool:
                executor.shutdown(wait=True)
                executor = None
                yield _worker_died(key, traceback.format_exc())
    finally:
        if executor is not None:
            executor.shutdown(wait=True)


def _run_joblib(function, todo, n_jobs) -> Generator[tuple, None, None]:
    import joblib

    remaining = {point.key: point for point in todo}
    with tempfile.TemporaryDirectory(prefix="clhf-sweep-running-") as running:
        while remaining:
            outcomes = _parallel(n_jobs)(
                joblib.delayed(_evaluate)(function, key, dict(point), running) for key, point in list(remaining.items())
            )
            try:
                for outcome in outcomes:
                    remaining.pop(outcome[0], None)
                    yield outcome
                return
            except BrokenProcessPool:
                # loky's TerminatedWorkerError: a worker died and joblib stopped every point in flight.
                pass
            finally:
                outcomes.close()  # also when the caller stops early: the workers are released now, not at gc
            # The points whose marker is left were running when the worker died; rerun each alone. (No marker at
            # all, e.g. a remote joblib backend: every remaining point is rerun alone.)
            markers = set()
            for marker in Path(running).iterdir():
                markers.add(marker.name)
                marker.unlink(missing_ok=True)
            suspects = [key for key in remaining if key in markers] or list(remaining)
            yield from _run_alone(function, [(key, dict(remaining.pop(key))) for key in suspects])


def _run_dask(function, todo, client, n_jobs) -> Generator[tuple, None, None]:
    from distributed import Client, KilledWorker, LocalCluster, as_completed

    own_cluster = client is None
    if own_cluster:
        cluster = LocalCluster(n_workers=n_jobs, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        # pure=False: a rerun must recompute a point the same client already holds a (possibly failed) future for.
        params = {point.key: dict(point) for point in todo}
        futures = {client.submit(_evaluate, function, key, params[key], pure=False): key for key in params}
        suspects = []
        for future in as_completed(futures):
            key = futures[future]
            try:
                outcome = future.result()
            except KilledWorker:
                # Dask fails every task that was on the dying workers too often, not only the one that killed
                # them: decided below, each suspect alone.
                suspects.append(key)
                continue
            except Exception:
                # A function that could not be unpickled (for instance) loses one point, not the sweep.
                outcome = (key, False, traceback.format_exc(), float("nan"))
            finally:
                future.release()
            yield outcome
        for key in suspects:
            future = client.submit(_evaluate, function, key, params[key], pure=False)
            try:
                outcome = future.result()
            except KilledWorker:
                outcome = _worker_died(key, traceback.format_exc())
            except Exception:
                outcome = (key, False, traceback.format_exc(), float("nan"))
            finally:
                future.release()
            yield outcome
    finally:
        if own_cluster:
            client.close()
            cluster.close()


def run_sweep(
    function: Callable,
    points: Sequence[Mapping[str, Any]],
    *,
    out_dir: str | os.PathLike[str],
    backend: str = "joblib",
    n_jobs: int | None = None,
    client: distributed.Client | None = None,
    progress: bool = True,
) -> SweepResult:
    """Run ``function(**point)`` for every point without a saved result, saving each result as it arrives.

    Args:
        function: a picklable (module-level) function of the points' parameters returning a dict of numbers; it
            must build its randomness from ``numpy.random.default_rng(seed)`` with ``seed`` a parameter, so that
            every backend gives the same numbers (module docstring).
        points: a list of :class:`Point` (from :func:`grid`) or of plain dicts.
        out_dir: the directory of the saved results (created if missing); a point with a saved result of the same
            function is reused, not recomputed. Not locked: two sweeps running into one folder at once compute the
            points neither has saved twice (same numbers, atomic saves; module docstring).
        backend: ``"joblib"`` (``joblib.Parallel``, processes by default), ``"dask"`` (``distributed``) or
            ``"serial"`` (this process, for debugging).
        n_jobs: joblib: ``joblib.Parallel``'s ``n_jobs`` (``None`` = joblib's default, 1 unless set by
            ``joblib.parallel_config``; -1 = all cores; at 1 joblib runs the points in this process, so a point that
            ends its process ends the sweep — use n_jobs >= 2 to keep it isolated). Dask without ``client``: the
            number of worker processes of the ``LocalCluster`` (``None`` = one per core). Must be ``None`` with ``client`` or ``"serial"``.
        client: a ``distributed.Client`` (backend ``"dask"`` only), e.g. ``Client("tcp://scheduler:8786")``; if
            ``None``, a ``LocalCluster`` is started and closed afterwards. The function and its module must be
            importable on the workers.
        progress: show a tqdm progress bar.

    Returns:
        :class:`SweepResult`. Failed points (an exception, ``SystemExit``, a dead worker) do not stop the sweep; they
        are in ``failures`` and a warning names them. Saved files that are not valid results of their point are
        recomputed and listed in ``rejected``, with a warning. ``KeyboardInterrupt`` stops the sweep (what was
        saved stays; a rerun resumes).
    """
    if not callable(function):
        raise ValueError(f"function: expected a callable, got {type(function).__name__}")
    points = _check_points(points)
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    _check_n_jobs(n_jobs)
    if client is not None and backend != "dask":
        raise ValueError(
            f"client: expected None with backend {backend!r} (a client is for backend 'dask'), got "
            f"{type(client).__name__}"
        )
    if n_jobs is not None and (backend == "serial" or client is not None):
        raise ValueError(
            f"n_jobs: expected None with {'a client' if client is not None else 'backend serial'} "
            f"(the parallelism is set there), got {n_jobs!r}"
        )
    if backend == "dask" and client is None and n_jobs is not None and n_jobs < 1:
        raise ValueError(f"n_jobs: expected a positive number of LocalCluster workers, got {n_jobs!r}")
    if not isinstance(progress, (bool, np.bool_)):
        raise ValueError(f"progress: expected a bool, got {progress!r}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"out_dir: expected a directory, got the file {str(out_dir)!r}")
    name = _function_name(function)

    for folder in ("points", "failed"):
        remove_stale_temporaries(out_dir / folder, older_than=STALE_TEMPORARY_SECONDS)
    results: dict[str, dict] = {}
    reused: list[str] = []
    rejected: list[RejectedFile] = []
    for point in points:
        path = out_dir / "points" / f"{point.key}.json"
        if not path.exists():
            continue
        saved, reason = _check_saved(path, point.key)
        if saved is None:
            assert reason is not None  # _check_saved gives a reason with every None
            _reject(rejected, path, reason)
            continue
        if saved["function"] != name:
            raise ValueError(
                f"out_dir: expected results of function {name}, got a result of {saved.get('function')} "
                f"for point {dict(point)!r}; use another out_dir for another function"
            )
        results[point.key] = saved["result"]
        reused.append(point.key)
    _warn_rejected(rejected, "were not valid results of their point and are recomputed")
    todo = [point for point in points if point.key not in results]

    by_key = {point.key: point for point in points}
    computed, failures = [], []
    if todo:
        if backend == "joblib":
            outcomes = _run_joblib(function, todo, n_jobs)
        elif backend == "dask":
            outcomes = _run_dask(function, todo, client, n_jobs)
        else:
            outcomes = (_evaluate(function, point.key, dict(point)) for point in todo)
        # closing(): an error while saving must still shut down the workers (and a LocalCluster started here).
        with (
            contextlib.closing(outcomes),
            tqdm(outcomes, total=len(todo), disable=not progress, desc=f"sweep ({backend})", unit="point") as bar,
        ):
            for key, succeeded, payload, seconds in bar:
                point = by_key[key]
                failure_path = out_dir / "failed" / f"{key}.json"
                if succeeded:
                    _write_json(
                        out_dir / "points" / f"{key}.json",
                        {
                            "format": POINT_FORMAT,
                            "function": name,
                            "key": key,
                            "params": dict(point),
                            "result": payload,
                            "seconds": seconds,
                        },
                    )
                    failure_path.unlink(missing_ok=True)
                    results[key] = payload
                    computed.append(key)
                else:
                    _write_json(
                        failure_path,
                        {
                            "format": POINT_FORMAT,
                            "function": name,
                            "key": key,
                            "params": dict(point),
                            "traceback": payload,
                        },
                    )
                    failures.append(SweepFailure(key, point, payload))
                    bar.set_postfix(failed=len(failures))
    if failures:
        warnings.warn(
            f"{len(failures)} of {len(points)} sweep points failed (tracebacks in SweepResult.failures and "
            f"{out_dir / 'failed'}); first: {dict(failures[0].params)!r}: {failures[0].message}",
            RuntimeWarning,
            stacklevel=2,
        )
    return SweepResult(
        points,
        tuple(results.get(point.key) for point in points),
        tuple(reused),
        tuple(computed),
        tuple(failures),
        out_dir,
        tuple(rejected),
    )


def _sort_key(point: Point) -> tuple:
    # Type names first, so that mixed-type values of one parameter never get compared.
    return tuple(
        (name, type(point[name]).__name__, "" if point[name] is None else point[name]) for name in sorted(point)
    )


def load_sweep(out_dir: str | os.PathLike[str]) -> SweepResult:
    """Every result saved under ``out_dir`` (all in ``reused``), with the failures recorded there.

    Points are sorted by their parameters (names alphabetically, then values); failed points that have no result
    come last with result ``None``. A file that is not a valid saved point of its name's key (module docstring) is
    skipped and listed in :attr:`SweepResult.rejected`, with a ``RuntimeWarning``; it never fails the whole load.
    """
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise ValueError(f"out_dir: expected an existing sweep directory, got {str(out_dir)!r}")
    saved = {}
    rejected: list[RejectedFile] = []
    for path in sorted((out_dir / "points").glob("*.json")):
        content, reason = _check_saved(path)
        if content is None:
            assert reason is not None  # _check_saved gives a reason with every None
            _reject(rejected, path, reason)
            continue
        point = Point(content["params"])
        saved[point.key] = (point, content["result"])
    failures = []
    for path in sorted((out_dir / "failed").glob("*.json")):
        try:
            content = json.loads(path.read_text())
            point = Point(content["params"])
            if point.key != path.stem:
                raise ValueError(
                    f"holds the failure of point {dict(point)!r} (key {point.key}), not of key {path.stem}"
                )
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, RecursionError) as error:
            _reject(rejected, path, f"not a recorded failure ({type(error).__name__}: {error})")
            continue
        if point.key not in saved:
            failures.append(SweepFailure(point.key, point, str(content.get("traceback", ""))))
    ordered = sorted((point for point, _ in saved.values()), key=_sort_key)
    failures.sort(key=lambda failure: _sort_key(failure.params))
    points = tuple(ordered) + tuple(failure.params for failure in failures)
    results = tuple(saved[point.key][1] for point in ordered) + (None,) * len(failures)
    _warn_rejected(rejected, "were skipped")
    return SweepResult(
        points, results, tuple(point.key for point in ordered), (), tuple(failures), out_dir, tuple(rejected)
    )


def to_table(result: SweepResult, *, as_frame: bool | None = None) -> list[dict[str, Any]] | pandas.DataFrame:
    """One row per point with a result: its parameters, then the result's entries.

    Args:
        result: a :class:`SweepResult`.
        as_frame: ``True``: a pandas DataFrame (pandas required); ``False``: a list of dicts; ``None``: a DataFrame
            if pandas is importable, else the list (pandas is not a dependency of this package).
    """
    if not isinstance(result, SweepResult):
        raise ValueError(f"result: expected a SweepResult, got {type(result).__name__}")
    if as_frame not in (None, True, False):
        raise ValueError(f"as_frame: expected None, True or False, got {as_frame!r}")
    rows = []
    for point, values in zip(result.points, result.results):
        if values is None:
            continue
        clash = set(point) & set(values)
        if clash:
            raise ValueError(
                f"result: expected result entries distinct from the parameter names, got both for {sorted(clash)}"
            )
        rows.append({**point, **values})
    if as_frame is False:
        return rows
    try:
        import pandas
    except ImportError:
        if as_frame:
            raise ImportError("to_table(as_frame=True) needs pandas; install it or pass as_frame=False") from None
        return rows
    return pandas.DataFrame(rows)
