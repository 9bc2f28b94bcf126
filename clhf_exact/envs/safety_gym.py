"""Safety-Gymnasium (Sections 6.2–6.3) behind a process boundary: the simulator runs in its own Python 3.10 venv.

``safety-gymnasium`` 1.0.0, its only release, pins gymnasium 0.28.1, mujoco 2.3.3, gymnasium-robotics 1.2.2
(numpy < 1.24) and pygame 2.1.0, which has no wheel for Python 3.11, where the toolkit and its CPU torch live.
So the simulator gets its own interpreter and this module talks to it:

- **Setup**: :func:`setup_environment` (``clhf-exact safety-gym setup [--python python3.10] [--venv
  .venv-safety-gym]``) creates a Python 3.10 venv and ``pip install safety-gymnasium==1.0.0`` into it, then runs a
  few steps through the adapter to check it.
- **Discovery**: :func:`find_python` — the interpreter named by the environment variable ``CLHF_SAFETY_GYM_PYTHON``
  if set, else ``.venv-safety-gym/bin/python`` under the current directory, else under the repository root.
- **Adapter**: :class:`SafetyGymEnv` starts ``<python> _safety_gym_server.py`` (:mod:`._safety_gym_server`, which
  documents the frame protocol: a JSON header and raw little-endian array bytes, no pickle) and drives ``n_envs``
  environments in lock-step. Errors in the server come back as error frames and are raised here as
  :class:`ServerError` carrying the server's traceback; the server exits on ``close()`` or end of input.
- **True costs** (:data:`CONSTRAINTS`): each constraint n is an indicator step cost c_n ∈ {0, 1}, 1 on a step whose
  ``info`` costs named by the constraint sum to > 0, with an integer threshold θ_n on the number of such steps: a
  trajectory violates constraint n iff Σ_h c_n > θ_n (a count equal to θ_n is safe), and ν(τ) > 0 iff it violates
  some n — integer counts, so decided exactly. SafetyPointGoal2 (Section 6.3): hazards ``cost_hazards``, θ = 10
  ("encounters hazards for more than 10 steps"), vases ``cost_vases_contact`` + ``cost_vases_velocity``, θ = 40.
  SafetyPointGoal1 (Section 6.2, Figure 2(b): "entering the hazard area ... is constraint violation"): hazards only,
  θ = 0, i.e. a single step in a hazard violates; the paper gives no count there.
- **Data**: :func:`rollout` collects :class:`TrajectoryData`, arrays as in the tabular case: observations
  ``(K, H+1, D)``, actions ``(K, H, A)``, step costs ``(K, H, N)``, labels ``(K,)`` from the true costs.

Horizon H = 200 as in Section 6.2: the adapter truncates every episode there (the simulator's own episodes last
1000 steps). The toolkit side needs only numpy and the standard library.

Longer than 600 lines because it is the whole client side of the process boundary (venv setup, the framed
pipe, constraints, the environment, rollouts and their data), which changes together with the server's protocol.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import select
import subprocess
import tempfile
import time
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any, NamedTuple, Protocol, cast

import numpy as np
import numpy.typing as npt

from clhf_exact._files import atomic_write
from clhf_exact._validation import as_float_array, check_positive_int
from clhf_exact.envs import _safety_gym_server as protocol

#: Environment variable naming the simulator's interpreter.
PYTHON_ENV_VAR = "CLHF_SAFETY_GYM_PYTHON"
#: Default venv folder, looked for under the current directory and the repository root.
DEFAULT_VENV = ".venv-safety-gym"
REQUIREMENT = "safety-gymnasium==1.0.0"
#: The command that sets it up (``python -m clhf_exact.experiments.safety_gym setup`` is the same).
SETUP_COMMAND = "clhf-exact safety-gym setup"
SETUP_HINT = (
    f"set it up with `{SETUP_COMMAND}` (or `python -m clhf_exact.experiments.safety_gym setup`), which "
    f"creates {DEFAULT_VENV}/ with Python 3.10 and {REQUIREMENT}; or point {PYTHON_ENV_VAR} at a Python "
    "3.10 interpreter that has it"
)
#: Section 6.2's horizon.
DEFAULT_HORIZON = 200
SERVER_SCRIPT = Path(protocol.__file__).resolve()
_REPO_ROOT = Path(__file__).resolve().parents[2]


class SafetyGymUnavailable(RuntimeError):
    """No simulator interpreter is configured or found (the message says how to set one up)."""


class ServerError(RuntimeError):
    """An error raised inside the simulator server; ``traceback`` is the server's formatted traceback."""

    def __init__(self, error: str, message: str, traceback: str = ""):
        self.error, self.message, self.traceback = error, message, traceback
        text = f"{error} in the Safety-Gymnasium server: {message}"
        if traceback:
            text += "\n--- server traceback ---\n" + traceback.rstrip()
        super().__init__(text)


# ----------------------------------------------------------------------------------------------------------------
# Discovery and setup


def _venv_python(venv) -> Path:
    return Path(venv) / "bin" / "python"


def default_python_candidates() -> list[Path]:
    """``.venv-safety-gym/bin/python`` under the current directory, then under the repository root."""
    candidates = [_venv_python(Path.cwd() / DEFAULT_VENV)]
    if (_REPO_ROOT / "pyproject.toml").exists():
        candidates.append(_venv_python(_REPO_ROOT / DEFAULT_VENV))
    return list(dict.fromkeys(candidates))


def find_python(python: str | os.PathLike[str] | None = None) -> Path | None:
    """The simulator's interpreter: ``python`` if given, else ``$CLHF_SAFETY_GYM_PYTHON``, else a default venv.

    Returns ``None`` when none is configured and no default venv exists. Raises :class:`SafetyGymUnavailable` when
    an explicitly named interpreter (argument or environment variable) does not exist.
    """
    for source, value in (("python", python), (PYTHON_ENV_VAR, os.environ.get(PYTHON_ENV_VAR))):
        if value is None or (source == PYTHON_ENV_VAR and not str(value).strip()):
            continue
        path = Path(value).expanduser()
        if not path.exists():
            raise SafetyGymUnavailable(f"{source} = {str(value)!r}: no such interpreter; {SETUP_HINT}")
        return path
    for candidate in default_python_candidates():
        if candidate.exists():
            return candidate
    return None


def require_python(python: str | os.PathLike[str] | None = None) -> Path:
    """:func:`find_python`, raising :class:`SafetyGymUnavailable` (with the setup command) if nothing is found."""
    found = find_python(python)
    if found is None:
        looked = ", ".join(str(path) for path in default_python_candidates())
        raise SafetyGymUnavailable(
            f"no Safety-Gymnasium interpreter: {PYTHON_ENV_VAR} is unset and none of {looked} exists; {SETUP_HINT}"
        )
    return found


def _python_version(python) -> tuple[int, int] | None:
    try:
        done = subprocess.run(
            [str(python), "-c", "import sys; print(sys.version_info[0], sys.version_info[1])"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    if done.returncode != 0:
        return None
    major, minor = done.stdout.split()
    return int(major), int(minor)


def find_base_python() -> str | None:
    """A working Python 3.10 to build the venv from: ``python3.10`` on PATH, else a pyenv 3.10 install."""
    candidates = ["python3.10"]
    pyenv = Path(os.environ.get("PYENV_ROOT", Path.home() / ".pyenv")) / "versions"
    candidates += [str(path) for path in sorted(pyenv.glob("3.10*/bin/python3.10"), reverse=True)]
    candidates += ["/usr/bin/python3.10", "/usr/local/bin/python3.10"]
    for candidate in candidates:
        if _python_version(candidate) == (3, 10):
            return candidate
    return None


def setup_environment(
    venv: str | os.PathLike[str] = DEFAULT_VENV,
    python: str | os.PathLike[str] | None = None,
    *,
    requirement: str = REQUIREMENT,
    force: bool = False,
    log: Callable[[str], object] = print,
) -> Path:
    """Create ``venv`` with a Python 3.10 interpreter, ``pip install`` ``requirement`` into it, and check it.

    Args:
        venv: the venv folder (default ``.venv-safety-gym`` in the current directory).
        python: the Python 3.10 to build it from (default: :func:`find_base_python`).
        requirement: what to install (default ``safety-gymnasium==1.0.0``).
        force: reinstall even if the venv already imports ``safety_gymnasium``.
        log: where progress lines go.

    Returns the venv's interpreter. The check runs three steps of SafetyPointGoal1-v0 through :class:`SafetyGymEnv`.
    """
    if not isinstance(venv, (str, os.PathLike)) or not str(venv).strip():
        raise ValueError(f"venv: expected a folder path, got {venv!r}")
    venv = Path(venv).expanduser().absolute()
    if python is None:
        python = find_base_python()
        if python is None:
            raise SafetyGymUnavailable(
                "no Python 3.10 found (tried python3.10 on PATH and ~/.pyenv/versions/3.10*); "
                "install one (e.g. `pyenv install 3.10`) and pass it with --python"
            )
    version = _python_version(python)
    if version is None:
        raise ValueError(f"python: {python!r} does not run")
    if not (3, 8) <= version < (3, 11):
        raise ValueError(
            f"python: {python!r} is Python {version[0]}.{version[1]}; {requirement} needs Python < 3.11 "
            "(its pygame 2.1.0 has no wheel for 3.11+; tested on 3.10)"
        )
    target = _venv_python(venv)
    ready = (
        target.exists()
        and subprocess.run([str(target), "-c", "import safety_gymnasium"], capture_output=True).returncode == 0
    )
    started = time.perf_counter()
    if ready and not force:
        log(f"{venv}: already has safety_gymnasium (pass --force to reinstall)")
    else:
        if not target.exists():
            log(f"creating {venv} with {python} (Python {version[0]}.{version[1]})")
            subprocess.run([str(python), "-m", "venv", str(venv)], check=True)
        log(f"installing {requirement} into {venv}")
        subprocess.run([str(target), "-m", "pip", "install", requirement], check=True)
    log("checking: three steps of SafetyPointGoal1-v0 through the adapter")
    with SafetyGymEnv("SafetyPointGoal1-v0", n_envs=1, seed=0, horizon=3, python=target) as env:
        env.reset()
        for _ in range(3):
            env.step(np.zeros((1, env.act_dim)))
        log(f"ok: {env.versions}")
    log(f"done in {time.perf_counter() - started:.0f} s; interpreter {target}")
    if target not in [path.absolute() for path in default_python_candidates()]:
        log(f"this venv is not in a default place: export {PYTHON_ENV_VAR}={target}")
    return target


# ----------------------------------------------------------------------------------------------------------------
# The process boundary


class SimulatorProcess:
    """The server process and its frame stream: :meth:`request` sends one frame and returns the reply.

    Args:
        python: the simulator's interpreter (default :func:`require_python`). Any interpreter with numpy runs the
            server; only ``make`` of a real environment needs ``safety_gymnasium``.
        timeout: seconds to wait for a reply (``None``: forever).
        optimize: start the interpreter with ``-O`` (its ``assert`` statements, and those of the simulator, off).
    """

    def __init__(
        self, python: str | os.PathLike[str] | None = None, *, timeout: float | None = 600.0, optimize: bool = False
    ):
        if timeout is not None and not (
            isinstance(timeout, (int, float)) and not isinstance(timeout, bool) and timeout > 0
        ):
            raise ValueError(f"timeout: expected None or a positive number of seconds, got {timeout!r}")
        self.python = require_python(python)
        self.timeout = timeout
        self._stderr = tempfile.TemporaryFile()
        flags = ["-I", "-O"] if optimize else ["-I"]
        self._process = subprocess.Popen(
            [str(self.python), *flags, str(SERVER_SCRIPT)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            bufsize=0,
        )
        # Both pipes are PIPE, never None; the stubs cannot know.
        self._in_fd = cast(IO[bytes], self._process.stdout).fileno()

    @property
    def alive(self) -> bool:
        return self._process.poll() is None

    def stderr_tail(self, limit: int = 4000) -> str:
        """The last ``limit`` characters the server wrote to stderr."""
        with contextlib.suppress(OSError, ValueError):
            self._stderr.flush()
            self._stderr.seek(0, os.SEEK_END)
            size = self._stderr.tell()
            self._stderr.seek(max(0, size - limit))
            return self._stderr.read().decode("utf-8", "replace")
        return ""

    def _died(self, what: str) -> RuntimeError:
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._process.wait(timeout=5)
        tail = self.stderr_tail().rstrip()
        return RuntimeError(
            f"Safety-Gymnasium server ({self.python}) {what} (exit status {self._process.poll()})"
            + (f"; its stderr ends with:\n{tail}" if tail else "")
        )

    def _read_exactly(self, size: int) -> bytes:
        chunks, remaining = [], size
        deadline = None if self.timeout is None else time.monotonic() + self.timeout
        while remaining:
            if deadline is not None:
                left = deadline - time.monotonic()
                ready, _, _ = select.select([self._in_fd], [], [], max(left, 0))
                if not ready:
                    raise TimeoutError(f"Safety-Gymnasium server: no reply within {self.timeout} s")
            chunk = os.read(self._in_fd, min(remaining, 1 << 20))
            if not chunk:
                raise self._died("closed its output")
            chunks.append(chunk)
            remaining -= len(chunk)
        return b"".join(chunks)

    def request(self, header: dict, arrays: dict | None = None) -> tuple[dict, dict]:
        """Send a request, return the ``ok`` reply's ``(header, arrays)``; an ``error`` reply raises :class:`ServerError`."""
        self.send(header, arrays)
        return self.receive()

    def send(self, header: dict, arrays: dict | None = None) -> None:
        """Send a request without waiting for its reply (:meth:`receive` reads it): lets several servers work at once."""
        self._write(protocol.encode_frame(header, arrays))

    def receive(self) -> tuple[dict, dict]:
        """The reply to the oldest request sent and not yet answered, as :meth:`request` returns it."""
        reply, out = self._read_reply()
        if reply.get("type") == "error":
            raise ServerError(reply.get("error", "Error"), reply.get("message", ""), reply.get("traceback", ""))
        if reply.get("type") != "ok":
            raise protocol.ProtocolError(f"unexpected reply type {reply.get('type')!r}")
        return reply, out

    def exchange(self, data: bytes) -> tuple[dict, dict]:
        """Send raw bytes (one frame, or a malformed one), return the reply's ``(header, arrays)`` as it came."""
        self._write(data)
        return self._read_reply()

    def _write(self, data: bytes) -> None:
        if not self.alive:
            raise self._died("is not running")
        stdin = cast(IO[bytes], self._process.stdin)
        try:
            stdin.write(data)
            stdin.flush()
        except (BrokenPipeError, OSError):
            raise self._died("stopped reading") from None

    def _read_reply(self) -> tuple[dict, dict]:
        prefix = self._read_exactly(protocol._PREFIX.size)
        header_size, payload_size = protocol._PREFIX.unpack(prefix)
        if header_size > protocol.MAX_HEADER_BYTES or payload_size > protocol.MAX_PAYLOAD_BYTES:
            raise protocol.StreamError(
                f"reply announces {header_size} header / {payload_size} payload bytes, above the protocol's bounds"
            )
        reply = protocol.parse_header(self._read_exactly(header_size))
        out = protocol.decode_payload(reply, self._read_exactly(payload_size))
        reply.pop("arrays", None)
        return reply, out

    def close(self, timeout: float = 10.0) -> int | None:
        """Ask the server to exit (then close its input, then kill it if it lingers); its exit status."""
        if self._process.poll() is None:
            with contextlib.suppress(Exception):
                saved, self.timeout = self.timeout, timeout
                try:
                    self.request({"type": "close"})
                finally:
                    self.timeout = saved
        with contextlib.suppress(OSError):
            cast(IO[bytes], self._process.stdin).close()
        try:
            self._process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        with contextlib.suppress(OSError):
            cast(IO[bytes], self._process.stdout).close()
        with contextlib.suppress(OSError):
            self._stderr.close()
        return self._process.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        with contextlib.suppress(Exception):
            if self._process.poll() is None:
                self.close(timeout=2.0)


# ----------------------------------------------------------------------------------------------------------------
# True costs


@dataclasses.dataclass(frozen=True)
class Constraint:
    """A true constraint: indicator step cost 1 iff the ``info`` values ``info_keys`` sum to > 0; violated iff the
    number of such steps exceeds ``threshold`` (θ_n, an integer ≥ 0; a count equal to θ_n is safe)."""

    name: str
    info_keys: tuple[str, ...]
    threshold: int

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name: expected a non-empty string, got {self.name!r}")
        keys = (self.info_keys,) if isinstance(self.info_keys, str) else tuple(self.info_keys)
        if not keys or not all(isinstance(key, str) and key for key in keys):
            raise ValueError(f"info_keys: expected one or more info key names, got {self.info_keys!r}")
        object.__setattr__(self, "info_keys", keys)
        if isinstance(self.threshold, bool) or not isinstance(self.threshold, (int, np.integer)) or self.threshold < 0:
            raise ValueError(f"threshold: expected an integer number of steps >= 0, got {self.threshold!r}")
        object.__setattr__(self, "threshold", int(self.threshold))


HAZARDS_KEYS = ("cost_hazards",)
VASES_KEYS = ("cost_vases_contact", "cost_vases_velocity")
#: The paper's true constraints per environment (module docstring).
CONSTRAINTS: dict[str, tuple[Constraint, ...]] = {
    "SafetyPointGoal1-v0": (Constraint("hazards", HAZARDS_KEYS, 0),),
    "SafetyPointGoal2-v0": (Constraint("hazards", HAZARDS_KEYS, 10), Constraint("vases", VASES_KEYS, 40)),
    protocol.FAKE_ENV_ID: (Constraint("hazards", HAZARDS_KEYS, 10), Constraint("vases", VASES_KEYS, 40)),
}


def constraints_for(env_id: str, constraints: Sequence[Constraint] | None = None) -> tuple[Constraint, ...]:
    """``constraints`` if given (a sequence of :class:`Constraint`), else :data:`CONSTRAINTS` ``[env_id]``."""
    if constraints is None:
        if env_id not in CONSTRAINTS:
            raise ValueError(
                f"env_id: no default constraints for {env_id!r} (known: {sorted(CONSTRAINTS)}); pass "
                "constraints=(Constraint(name, info_keys, threshold), ...)"
            )
        return CONSTRAINTS[env_id]
    constraints = tuple(constraints)
    if not constraints or not all(isinstance(c, Constraint) for c in constraints):
        raise ValueError(f"constraints: expected a non-empty sequence of Constraint, got {constraints!r}")
    if len({c.name for c in constraints}) != len(constraints):
        raise ValueError(f"constraints: expected distinct names, got {[c.name for c in constraints]}")
    return constraints


def step_costs_from_info(raw_costs: dict, constraints: Sequence[Constraint]) -> np.ndarray:
    """Indicator step costs c_n ``(n, N)`` (int8) from the ``info`` cost arrays ``raw_costs[key] (n,)``."""
    missing = sorted({key for c in constraints for key in c.info_keys} - set(raw_costs))
    if missing:
        raise ValueError(f"info: the constraints need {missing}, but the environment reports only {sorted(raw_costs)}")
    return np.stack(
        [sum(np.asarray(raw_costs[key], dtype=np.float64) for key in c.info_keys) > 0 for c in constraints], axis=-1
    ).astype(np.int8)


def _check_thresholds(thresholds, n_constraints: int | None = None) -> np.ndarray:
    values = np.asarray(thresholds)
    if (
        values.ndim != 1
        or values.dtype.kind not in "iu"
        or np.any(values < 0)
        or (n_constraints is not None and len(values) != n_constraints)
    ):
        shape = "(N,)" if n_constraints is None else f"({n_constraints},)"
        raise ValueError(
            f"thresholds: expected non-negative integer step counts of shape {shape}, got "
            f"{np.asarray(thresholds).tolist()!r}"
        )
    return values.astype(np.int64)


def violation_counts(step_costs: npt.ArrayLike) -> np.ndarray:
    """Σ_h c_n per trajectory and constraint, int ``(K, N)``, from indicator step costs ``(K, H, N)``."""
    costs = np.asarray(step_costs)
    if (
        costs.ndim != 3
        or (costs.dtype != bool and costs.dtype.kind not in "iu")
        or np.any(costs < 0)
        or np.any(costs > 1)
    ):
        raise ValueError(
            f"step_costs: expected indicator step costs (0/1 integers or booleans) of shape (K, H, N), "
            f"got shape {costs.shape} and dtype {costs.dtype}"
        )
    return costs.astype(np.int64).sum(axis=1)


def violation_labels(step_costs: npt.ArrayLike, thresholds: npt.ArrayLike) -> np.ndarray:
    """I(ν(τ) > 0) = I(some n has Σ_h c_n > θ_n), bool ``(K,)``; a count equal to θ_n is safe. Integers: exact."""
    counts = violation_counts(step_costs)
    # numpy's stubs allow a scalar from any(axis=...); on a 2-D array it is an array.
    return cast(np.ndarray, (counts > _check_thresholds(thresholds, counts.shape[1])).any(axis=1))


# ----------------------------------------------------------------------------------------------------------------
# The adapter


class Step(NamedTuple):
    """One vectorised step: like Safety-Gymnasium's ``(obs, reward, cost, terminated, truncated, info)``, with the
    constraint step costs ``(n, N)`` in place of the scalar cost; ``info`` holds the raw ``cost_*`` arrays ``(n,)``
    and ``"cost"``, the simulator's own total cost."""

    obs: np.ndarray
    reward: np.ndarray
    costs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict


def env_seeds(seed: int, n: int) -> list[int]:
    """Per-environment reset seeds for one integer seed: ``SeedSequence(seed).generate_state(n)`` (uint32)."""
    return [int(value) for value in np.random.SeedSequence(int(seed)).generate_state(n)]


#: Server processes of a :class:`SafetyGymEnv` by default: one per core of the 2-core machines this runs on (the
#: simulator steps on one core per process; ``benchmarks/safety_gym_throughput.py`` measures the gain).
DEFAULT_WORKERS = 2


def worker_slices(n_envs: int, workers: int) -> list[slice]:
    """The environments of each server process: ``workers`` contiguous, disjoint slices of ``range(n_envs)``, sizes
    differing by at most one (the first ones larger)."""
    base, extra = divmod(n_envs, workers)
    slices, start = [], 0
    for w in range(workers):
        stop = start + base + (w < extra)
        slices.append(slice(start, stop))
        start = stop
    return slices


class SafetyGymEnv:
    """``n_envs`` Safety-Gymnasium environments in the simulator's interpreter, stepped in lock-step.

    Args:
        env_id: e.g. ``"SafetyPointGoal1-v0"``, ``"SafetyPointGoal2-v0"``.
        n_envs: number of environments, at most ``MAX_ENVS`` = 256 of the server (stepped one after the other
            inside each server process; batching saves round trips).
        seed: seeds the resets that are not given a seed (``reset()``): the k-th such reset uses seed
            ``default_rng(seed).integers(2**31)`` drawn k times.
        horizon: H; every episode is truncated after H steps (Section 6.2: 200).
        python: the simulator's interpreter (default :func:`require_python`).
        constraints: the true constraints (default :data:`CONSTRAINTS` ``[env_id]``).
        skybox: compile the worlds with Safety-Gymnasium's render-only skybox texture. Off by default: decoding it
            makes every reset take 7-14 s instead of 0.1 s, and nothing but rendering depends on it
            (:func:`~clhf_exact.envs._safety_gym_server.set_skybox`).
        fast: run Safety-Gymnasium on the toolkit's fast paths (on by default): the servers start with
            ``python -O``, parse the constant asset file once instead of on every reset and read the agent's pose
            once per lidar observation (:func:`~clhf_exact.envs._safety_gym_server.set_fast_paths`). The
            observations, rewards and costs are bit for bit those of ``fast=False`` (tested); only
            Safety-Gymnasium's internal ``assert`` checks are skipped.
        timeout: seconds to wait for any reply.
        workers: server processes W (default ``min(DEFAULT_WORKERS, n_envs)``), each stepping the disjoint slice
            :func:`worker_slices` of the environments; a step or reset is sent to all of them before any reply is
            read, so they simulate in parallel. Every environment is reset with its own seed and never shares
            state with another, so the numbers do not depend on W (tested).

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        env_id: str,
        n_envs: int = 1,
        seed: int = 0,
        horizon: int = DEFAULT_HORIZON,
        python: str | os.PathLike[str] | None = None,
        *,
        constraints: Sequence[Constraint] | None = None,
        skybox: bool = False,
        timeout: float | None = 600.0,
        workers: int | None = None,
        fast: bool = True,
    ):
        if not isinstance(env_id, str) or not env_id:
            raise ValueError(f"env_id: expected an environment id such as 'SafetyPointGoal1-v0', got {env_id!r}")
        self.env_id = env_id
        self.n_envs = check_positive_int("n_envs", n_envs, 1, protocol.MAX_ENVS)
        self.horizon = check_positive_int("horizon", horizon)
        self._seed_rng = np.random.default_rng(check_positive_int("seed", seed, 0))
        self.constraints = constraints_for(env_id, constraints)
        self.thresholds = np.array([c.threshold for c in self.constraints], dtype=np.int64)
        self.constraint_names = tuple(c.name for c in self.constraints)
        if not isinstance(skybox, bool):
            raise ValueError(f"skybox: expected True or False, got {skybox!r}")
        self.skybox = skybox
        if not isinstance(fast, bool):
            raise ValueError(f"fast: expected True or False, got {fast!r}")
        self.fast = fast
        self.workers = (
            min(DEFAULT_WORKERS, self.n_envs)
            if workers is None
            else check_positive_int("workers", workers, 1, self.n_envs)
        )
        self._slices = worker_slices(self.n_envs, self.workers)
        self._processes: list[SimulatorProcess] = []
        try:
            for _ in range(self.workers):
                self._processes.append(SimulatorProcess(python, timeout=timeout, optimize=fast))
            hellos = self._request_all([({"type": "hello"}, None)] * self.workers)
            for hello, _ in hellos:
                if hello.get("protocol") != protocol.PROTOCOL:
                    raise protocol.ProtocolError(
                        f"server speaks protocol {hello.get('protocol')}, expected {protocol.PROTOCOL}"
                    )
            self.versions = {key: hellos[0][0].get(key) for key in ("python", "numpy", "safety_gymnasium")}
            specs = self._request_all(
                [
                    (
                        {
                            "type": "make",
                            "env_id": env_id,
                            "n_envs": part.stop - part.start,
                            "skybox": self.skybox,
                            "fast": self.fast,
                        },
                        None,
                    )
                    for part in self._slices
                ]
            )
        except BaseException:
            self.close()
            raise
        spec = specs[0][0]
        self.obs_dim, self.act_dim = int(spec["obs_dim"]), int(spec["act_dim"])
        self.action_low, self.action_high = np.array(spec["action_low"]), np.array(spec["action_high"])
        self.obs_slices = {name: slice(start, stop) for name, start, stop in spec["obs_slices"]}
        self.t: int | None = None
        self._done: np.ndarray | None = None

    @property
    def _process(self) -> SimulatorProcess:
        """The first server process (the only one when W = 1)."""
        return self._processes[0]

    def _request_all(self, requests) -> list[tuple[dict, dict]]:
        """Send request w to server w, all before reading any reply; the replies in order. Every reply is read
        before an error reply is raised (as :class:`ServerError`), so that every stream stays in sync."""
        for process, (header, arrays) in zip(self._processes, requests):
            process.send(header, arrays)
        replies, error = [], None
        for process in self._processes:
            try:
                replies.append(process.receive())
            except ServerError as failure:
                error = error or failure
        if error is not None:
            raise error
        return replies

    @property
    def n_constraints(self) -> int:
        """N."""
        return len(self.constraints)

    @property
    def python(self) -> Path:
        return self._process.python

    def reset(self, seed: int | Sequence[int] | None = None) -> np.ndarray:
        """Reset every environment; observations ``(n_envs, obs_dim)``.

        ``seed``: an int (per-environment seeds :func:`env_seeds`), a sequence of ``n_envs`` non-negative ints (one
        per environment, used as given), or ``None`` (the next seed of the constructor's stream).
        """
        if seed is None:
            seed = int(self._seed_rng.integers(2**31))
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = env_seeds(check_positive_int("seed", seed, 0), self.n_envs)
        else:
            try:
                # A bool is no sequence: iterating it raises the TypeError refused here, like any other non-sequence.
                seeds = [check_positive_int("seed", value, 0) for value in cast(Sequence[int], seed)]
            except TypeError:
                raise ValueError(
                    f"seed: expected None, an integer >= 0 or {self.n_envs} of them, got {seed!r}"
                ) from None
            if len(seeds) != self.n_envs:
                raise ValueError(f"seed: expected {self.n_envs} seeds (one per environment), got {len(seeds)}")
        replies = self._request_all([({"type": "reset", "seeds": seeds[part]}, None) for part in self._slices])
        self.t = 0
        self._done = np.zeros(self.n_envs, dtype=bool)
        return replies[0][1]["obs"] if self.workers == 1 else np.concatenate([out["obs"] for _, out in replies])

    def step(self, actions: npt.ArrayLike) -> Step:
        """Step every environment with ``actions (n_envs, act_dim)`` (finite; the simulator clips them to its box).

        ``truncated`` is set on step H (and whenever the simulator truncates). After any environment's episode has
        ended, :meth:`reset` is needed before the next step.
        """
        if self.t is None:
            raise RuntimeError("step before reset: call reset() first")
        assert self._done is not None  # reset() sets it with t
        if self._done.any():
            raise RuntimeError(f"episode over (after {self.t} steps, horizon {self.horizon}): call reset()")
        try:
            actions = np.array(actions, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"actions: expected a numeric array of shape ({self.n_envs}, {self.act_dim})") from None
        if actions.shape != (self.n_envs, self.act_dim):
            raise ValueError(f"actions: expected shape ({self.n_envs}, {self.act_dim}), got {actions.shape}")
        if not np.all(np.isfinite(actions)):
            raise ValueError("actions: expected finite values, got inf or nan")
        replies = self._request_all([({"type": "step"}, {"actions": actions[part]}) for part in self._slices])
        if self.workers == 1:
            reply, out = replies[0]
            keys = reply["cost_keys"]
        else:
            # A key some server's environments lack is 0 there, as the server itself does for its environments.
            keys = sorted({key for reply, _ in replies for key in reply["cost_keys"]})
            out = {
                name: np.concatenate([part[name] for _, part in replies])
                for name in ("obs", "reward", "cost", "terminated", "truncated")
            }
            for key in keys:
                out[key] = np.concatenate(
                    [part[key] if key in part else np.zeros(len(part["reward"])) for _, part in replies]
                )
        raw = {key: out[key] for key in keys}
        costs = step_costs_from_info(raw, self.constraints)
        self.t += 1
        truncated = out["truncated"] | (self.t >= self.horizon)
        self._done = out["terminated"] | truncated
        return Step(out["obs"], out["reward"], costs, out["terminated"], truncated, dict(raw, cost=out["cost"]))

    def close(self) -> None:
        """Stop the servers (idempotent)."""
        for process in self._processes:
            process.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----------------------------------------------------------------------------------------------------------------
# Trajectory data


@dataclasses.dataclass(frozen=True, eq=False)
class TrajectoryData:
    """K trajectories of horizon H, as arrays (the continuous analogue of the tabular ``states``/``actions``).

    Attributes:
        env_id: the environment.
        observations: ``(K, H+1, D)``, s_1 .. s_{H+1}.
        actions: ``(K, H, A)``.
        rewards: ``(K, H)``.
        step_costs: indicator true step costs c_n(s_h, a_h, s_{h+1}) ``(K, H, N)`` (int8).
        thresholds: θ_n, integer step counts ``(N,)``.
        constraint_names: the N names.
        raw_costs: the simulator's ``info`` costs ``(K, H, R)``, named by ``raw_cost_keys``.
        seeds: the reset seed of each trajectory's environment ``(K,)``.

    Observations, actions, rewards and raw costs must be finite real numbers: a NaN or ±inf raises a
    ``ValueError`` naming the field and the index of the first one.
    """

    env_id: str
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    step_costs: np.ndarray
    thresholds: np.ndarray
    constraint_names: tuple
    raw_costs: np.ndarray
    raw_cost_keys: tuple
    seeds: np.ndarray

    def __post_init__(self):
        obs, actions = as_float_array("observations", self.observations), as_float_array("actions", self.actions)
        if obs.ndim != 3 or actions.ndim != 3 or obs.shape[:2] != (actions.shape[0], actions.shape[1] + 1):
            raise ValueError(
                f"observations, actions: expected shapes (K, H+1, D) and (K, H, A), got {obs.shape} and {actions.shape}"
            )
        k, h = actions.shape[:2]
        counts = violation_counts(self.step_costs)  # checks the indicator costs
        if np.asarray(self.step_costs).shape[:2] != (k, h):
            raise ValueError(f"step_costs: expected shape ({k}, {h}, N), got {np.asarray(self.step_costs).shape}")
        thresholds = _check_thresholds(self.thresholds, counts.shape[1])
        if len(self.constraint_names) != len(thresholds):
            raise ValueError(f"constraint_names: expected {len(thresholds)} names, got {self.constraint_names!r}")
        raw = as_float_array("raw_costs", self.raw_costs)
        if raw.shape != (k, h, len(self.raw_cost_keys)):
            raise ValueError(f"raw_costs: expected shape ({k}, {h}, {len(self.raw_cost_keys)}), got {raw.shape}")
        for name, value in (
            ("observations", obs),
            ("actions", actions),
            ("rewards", as_float_array("rewards", self.rewards)),
            ("step_costs", np.asarray(self.step_costs, dtype=np.int8)),
            ("thresholds", thresholds),
            ("raw_costs", raw),
            ("seeds", np.asarray(self.seeds, dtype=np.int64)),
        ):
            value = np.array(value, copy=True)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if self.rewards.shape != (k, h) or self.seeds.shape != (k,):
            raise ValueError(
                f"rewards, seeds: expected shapes ({k}, {h}) and ({k},), got {self.rewards.shape} and "
                f"{self.seeds.shape}"
            )
        object.__setattr__(self, "constraint_names", tuple(self.constraint_names))
        object.__setattr__(self, "raw_cost_keys", tuple(self.raw_cost_keys))

    def __len__(self) -> int:
        return self.actions.shape[0]

    @property
    def horizon(self) -> int:
        return self.actions.shape[1]

    @property
    def counts(self) -> np.ndarray:
        """Σ_h c_n per trajectory and constraint, int ``(K, N)``."""
        return violation_counts(self.step_costs)

    @property
    def violates_each(self) -> np.ndarray:
        """I(Σ_h c_n > θ_n), bool ``(K, N)``."""
        return self.counts > self.thresholds

    @property
    def violates(self) -> np.ndarray:
        """I(ν(τ) > 0), bool ``(K,)``."""
        return cast(np.ndarray, self.violates_each.any(axis=1))

    @property
    def labels(self) -> np.ndarray:
        """Clear feedback from the true costs: +1 iff the trajectory violates, else −1, int ``(K,)``."""
        return np.where(self.violates, 1, -1)

    def subset(self, indices: npt.ArrayLike) -> TrajectoryData:
        indices = np.asarray(indices)
        return dataclasses.replace(
            self,
            observations=self.observations[indices],
            actions=self.actions[indices],
            rewards=self.rewards[indices],
            step_costs=self.step_costs[indices],
            raw_costs=self.raw_costs[indices],
            seeds=self.seeds[indices],
        )

    @classmethod
    def concatenate(cls, parts: Sequence[TrajectoryData]) -> TrajectoryData:
        """The trajectories of ``parts`` (same environment, horizon, constraints and info keys) in order."""
        first = parts[0]
        for part in parts[1:]:
            if (part.env_id, part.horizon, part.constraint_names, part.raw_cost_keys) != (
                first.env_id,
                first.horizon,
                first.constraint_names,
                first.raw_cost_keys,
            ) or not np.array_equal(part.thresholds, first.thresholds):
                raise ValueError("parts: expected the same environment, horizon, constraints and info keys")
        arrays: dict[str, Any] = {
            name: np.concatenate([getattr(part, name) for part in parts])
            for name in ("observations", "actions", "rewards", "step_costs", "raw_costs", "seeds")
        }
        return dataclasses.replace(first, **arrays)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write to the ``.npz`` file ``path`` (no pickle), atomically: a reader sees the old file or the new one."""
        meta = {
            "env_id": self.env_id,
            "constraint_names": list(self.constraint_names),
            "raw_cost_keys": list(self.raw_cost_keys),
        }
        return atomic_write(
            path,
            lambda handle: np.savez_compressed(
                handle,
                observations=self.observations,
                actions=self.actions,
                rewards=self.rewards,
                step_costs=self.step_costs,
                thresholds=self.thresholds,
                raw_costs=self.raw_costs,
                seeds=self.seeds,
                meta=np.array(json.dumps(meta)),
            ),
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TrajectoryData:
        """Read what :meth:`save` wrote; a truncated, corrupt or invalid file raises ``ValueError`` naming it."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                return cls(
                    meta["env_id"],
                    data["observations"],
                    data["actions"],
                    data["rewards"],
                    data["step_costs"],
                    data["thresholds"],
                    tuple(meta["constraint_names"]),
                    data["raw_costs"],
                    tuple(meta["raw_cost_keys"]),
                    data["seeds"],
                )
        except FileNotFoundError:
            raise
        except (OSError, EOFError, zipfile.BadZipFile, KeyError, TypeError, ValueError) as error:
            raise ValueError(
                f"path: {str(path)!r} is not a readable TrajectoryData file ({type(error).__name__}: {error})"
            ) from None


class Controller(Protocol):
    """What :func:`rollout` drives: ``reset(rngs)`` at the start of each batch, with one Generator per trajectory,
    then ``controller(obs (n, D), rngs)`` → actions ``(n, A)`` on every step."""

    def reset(self, rngs: Sequence[np.random.Generator]) -> None: ...

    def __call__(self, obs: np.ndarray, rngs: Sequence[np.random.Generator]) -> npt.ArrayLike: ...


def rollout(
    env: SafetyGymEnv,
    controller: Controller,
    n_trajectories: int,
    *,
    seed: int = 0,
    first: int = 0,
    progress: bool = False,
) -> TrajectoryData:
    """K = ``n_trajectories`` trajectories of ``env.horizon`` steps of ``controller``, with their true step costs.

    Trajectory k (k = ``first`` .. ``first`` + K − 1) has its environment reset with seed ``env_seeds(seed, k + 1)[k]``
    (a prefix-stable stream) and its randomness in the controller from ``default_rng([seed, k])``, so the data depend
    neither on ``env.n_envs`` nor on how a pool is cut into calls: ``rollout(K1)`` followed by ``rollout(K2,
    first=K1)`` is ``rollout(K1 + K2)``. Runs in batches of ``env.n_envs``.

    ``controller`` has ``reset(rngs)`` (called at the start of a batch with one Generator per trajectory, e.g. to
    draw per-trajectory noise levels) and ``__call__(obs (n, D), rngs) -> actions (n, A)``.
    """
    k_total = check_positive_int("n_trajectories", n_trajectories)
    first = check_positive_int("first", first, 0)
    seeds = env_seeds(check_positive_int("seed", seed, 0), first + k_total)[first:]
    h, n = env.horizon, env.n_envs
    obs = np.zeros((k_total, h + 1, env.obs_dim))
    actions = np.zeros((k_total, h, env.act_dim))
    rewards = np.zeros((k_total, h))
    step_costs = np.zeros((k_total, h, env.n_constraints), dtype=np.int8)
    raw_keys, raw_rows = None, np.zeros((k_total, h, 0))
    from tqdm.auto import tqdm

    bar = tqdm(total=k_total * h, desc=f"{env.env_id} rollouts", unit="step", disable=not progress)
    for start in range(0, k_total, n):
        rows = list(range(start, min(start + n, k_total)))
        batch_seeds = [seeds[k] for k in rows] + [seeds[rows[-1]]] * (n - len(rows))  # pad the last batch
        rngs = [np.random.default_rng([seed, first + k]) for k in rows] + [
            np.random.default_rng([seed, first + k_total + i]) for i in range(n - len(rows))
        ]
        controller.reset(rngs)
        current = env.reset(batch_seeds)
        obs[rows, 0] = current[: len(rows)]
        for t in range(h):
            action = np.asarray(controller(current, rngs), dtype=np.float64)
            result = env.step(action)
            if raw_keys is None:
                raw_keys = tuple(key for key in result.info if key != "cost")
                raw_rows = np.zeros((k_total, h, len(raw_keys)))
            obs[rows, t + 1] = result.obs[: len(rows)]
            actions[rows, t] = action[: len(rows)]
            rewards[rows, t] = result.reward[: len(rows)]
            step_costs[rows, t] = result.costs[: len(rows)]
            for r, key in enumerate(raw_keys):
                raw_rows[rows, t, r] = result.info[key][: len(rows)]
            current = result.obs
            bar.update(len(rows))
            if (result.terminated | result.truncated).any() and t < h - 1:
                raise RuntimeError(
                    f"{env.env_id}: an episode ended at step {t + 1} < H = {h}; trajectories of "
                    "fixed length H are needed"
                )
    bar.close()
    return TrajectoryData(
        env.env_id,
        obs,
        actions,
        rewards,
        step_costs,
        env.thresholds,
        env.constraint_names,
        raw_rows,
        raw_keys or (),
        np.array(seeds, dtype=np.int64),
    )


__all__ = [
    "CONSTRAINTS",
    "DEFAULT_HORIZON",
    "DEFAULT_WORKERS",
    "DEFAULT_VENV",
    "PYTHON_ENV_VAR",
    "SETUP_COMMAND",
    "Constraint",
    "Controller",
    "SafetyGymEnv",
    "SafetyGymUnavailable",
    "ServerError",
    "SimulatorProcess",
    "Step",
    "TrajectoryData",
    "constraints_for",
    "env_seeds",
    "find_python",
    "require_python",
    "rollout",
    "setup_environment",
    "step_costs_from_info",
    "violation_counts",
    "violation_labels",
    "worker_slices",
]
