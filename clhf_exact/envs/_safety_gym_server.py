"""The simulator side of :mod:`clhf_exact.envs.safety_gym`: a Safety-Gymnasium server speaking frames on stdin/stdout.

Run by the toolkit as ``<python3.10> _safety_gym_server.py`` (never imported there by that interpreter's
``clhf_exact``: this file is self-contained, needs only the standard library and numpy, and runs unchanged on the
simulator's Python 3.10 with numpy 1.23 and on the toolkit's Python 3.11 with numpy 2.x). The toolkit imports it
only for the frame functions below, so both sides share one definition of the protocol.

Frame (both directions)::

    u32 little-endian  header length L
    u64 little-endian  payload length P
    L bytes            header, UTF-8 JSON object
    P bytes            payload: the arrays of header["arrays"], concatenated in that order

``header["arrays"]`` is a list of ``{"name", "dtype", "shape"}``, each array's bytes in C order; dtypes are the
little-endian/byte codes of :data:`DTYPES`. No pickle: numpy 1.23 and 2.x pickles are not interchangeable, and a
frame is just bytes and JSON.

Requests (``header["type"]``) and their replies (``"ok"`` with the fields named, or ``"error"``):

- ``hello`` → ``python``, ``numpy``, ``safety_gymnasium`` versions (``null`` if it cannot be imported), ``protocol``;
- ``echo`` → the request's fields (``"echo"``) and arrays, unchanged (tests the framing);
- ``make`` with ``env_id``, ``n_envs`` (1 to :data:`MAX_ENVS`), optional ``skybox`` (default false:
  :func:`set_skybox`) and ``fast`` (default false: :func:`set_fast_paths`) → ``obs_dim``, ``act_dim``, ``action_low``/``action_high``, ``obs_slices`` (``[name, start,
  stop]`` of each part of the flat observation);
- ``reset`` with ``seeds`` (one int per environment) → array ``obs (n, obs_dim)``;
- ``step`` (after ``reset``, and again after an episode ends) with a finite float array ``actions (n, act_dim)`` →
  arrays ``obs``, ``reward (n,)``, ``cost (n,)`` (the environment's total cost), ``terminated``, ``truncated``
  (bool ``(n,)``) and one float array ``(n,)`` per ``cost_*`` key found in any environment's ``info`` (0 where an
  environment lacks it), their names listed in ``cost_keys``;
- ``close`` → reply, then exit. End of input also exits (status 0).

Any exception while handling a request is answered by an ``error`` frame with ``error`` (the exception's type),
``message`` and ``traceback``; the server then goes on with the next request. The server checks every request
itself (:class:`Server`), whatever the client checked.

Malformed frames (:func:`read_frame`). Frames are bounded: a header of at most :data:`MAX_HEADER_BYTES`, nested at
most :data:`MAX_HEADER_DEPTH` deep, integers of at most :data:`MAX_INT_DIGITS` digits; a payload of at most
:data:`MAX_PAYLOAD_BYTES`, exactly the bytes of its arrays (dtypes of :data:`DTYPES`, shapes of non-negative ints).
Nothing is allocated for what a prefix merely announces: the stream is read in :data:`READ_CHUNK` pieces.

- *Still in sync* (the prefix's lengths are within the bounds, so the whole frame can be consumed): header not UTF-8
  JSON, not an object, too deep, an integer too long, bad array specs (unknown dtype; float, string, negative or
  boolean dimensions; too large), payload length not the arrays' bytes. Answered by an ``error`` frame
  (``ProtocolError``); the server reads the next frame.
- *Out of sync* (:class:`StreamError`): a prefix above the bounds (a corrupted or foreign stream: its lengths
  cannot be trusted to find the next frame) or a stream that ends inside a frame. Answered by an ``error`` frame,
  then the server exits cleanly with status 2.

Only frames go to the real stdout: at start the server moves it to a private descriptor and points descriptor 1
(and ``sys.stdout``) at stderr, so that prints of the simulator or its C libraries cannot corrupt the stream.

``env_id`` ``"clhf-fake-v0"`` is a tiny deterministic stand-in with the observation, action and info layout of
SafetyPointGoal2 (60-dim observations, 2-dim actions, ``cost_hazards``, ``cost_vases_contact``,
``cost_vases_velocity``), for the toolkit's tests on machines without the simulator; it is not a simulator.
"""

from __future__ import annotations

import copy
import gc
import json
import os
import re
import struct
import sys
import traceback
import types
from typing import Any

import numpy as np

PROTOCOL = 1
#: The array dtypes a frame may carry, as numpy dtype strings (explicitly little-endian or single-byte).
DTYPES = ("<f8", "<f4", "<i8", "<i4", "|i1", "|u1", "|b1")
_PREFIX = struct.Struct("<IQ")
#: Largest header a frame may announce (1 MiB): headers are small JSON objects (the largest, an error reply, holds
#: one traceback). A prefix above it is a corrupted or foreign stream, not a frame.
MAX_HEADER_BYTES = 1 << 20
#: Largest payload a frame may announce (256 MiB): a ``step`` of :data:`MAX_ENVS` environments with 10⁵ float64
#: observations each fits. A prefix above it is a corrupted or foreign stream, not a frame.
MAX_PAYLOAD_BYTES = 1 << 28
#: Nesting depth bound of a header's JSON (objects and lists); deeper is refused before any recursion can fail.
MAX_HEADER_DEPTH = 32
#: Digits an integer of a header may have (a longer one is refused: converting it would take quadratic time).
MAX_INT_DIGITS = 40
#: Most arrays a frame may carry, and most axes an array may have.
MAX_ARRAYS, MAX_NDIM = 64, 32
#: Bounds of ``make``'s ``n_envs`` and of the length of its ``env_id``.
MAX_ENVS, MAX_ENV_ID_CHARS = 256, 200
#: Bytes read from the stream at a time: memory grows with the bytes received, never with what a prefix announces.
READ_CHUNK = 1 << 20
FAKE_ENV_ID = "clhf-fake-v0"


class ProtocolError(RuntimeError):
    """A frame that does not follow the format above; the stream is still in sync (the whole frame was consumed)."""


class StreamError(ProtocolError):
    """A stream that cannot be read on: it ended inside a frame, or a prefix announces more than the bounds."""


def _read_exactly(stream, size: int) -> bytes | bytearray:
    # Chunked: a buffered read(size) would allocate ``size`` bytes up front, whatever arrives.
    buffer = bytearray()
    while len(buffer) < size:
        chunk = stream.read(min(size - len(buffer), READ_CHUNK))
        if not chunk:
            break
        buffer += chunk
    return bytes(buffer) if size <= READ_CHUNK else buffer


def _skip(stream, size: int) -> None:
    """Consume ``size`` bytes without keeping them (the payload of a rejected frame)."""
    remaining = size
    while remaining:
        chunk = stream.read(min(remaining, READ_CHUNK))
        if not chunk:
            raise StreamError(f"stream ended inside a frame payload ({size - remaining} of {size} bytes)")
        remaining -= len(chunk)


def encode_frame(header: dict, arrays: dict | None = None) -> bytes:
    """One frame: ``header`` (JSON-serialisable dict without an ``arrays`` key) and named numpy arrays."""
    if not isinstance(header, dict) or "arrays" in header:
        raise ProtocolError("header: expected a dict without an 'arrays' key (arrays are passed separately)")
    specs, checked = [], []
    for name, value in (arrays or {}).items():
        array = np.asarray(value)
        dtype = array.dtype.newbyteorder("<") if array.dtype.byteorder == ">" else array.dtype
        code = dtype.str
        if code not in DTYPES:
            raise ProtocolError(f"array {name!r}: dtype {array.dtype} is not one of {DTYPES}")
        specs.append({"name": str(name), "dtype": code, "shape": [int(n) for n in array.shape]})
        checked.append((array, dtype))
    text = json.dumps(dict(header, arrays=specs), allow_nan=True).encode("utf-8")
    size = sum(array.size * dtype.itemsize for array, dtype in checked)
    if len(text) > MAX_HEADER_BYTES or size > MAX_PAYLOAD_BYTES:
        raise ProtocolError(
            f"frame: {len(text)} header and {size} payload bytes, above the bounds "
            f"MAX_HEADER_BYTES = {MAX_HEADER_BYTES} and MAX_PAYLOAD_BYTES = {MAX_PAYLOAD_BYTES}"
        )
    payload = b"".join(np.ascontiguousarray(array, dtype=dtype).tobytes() for array, dtype in checked)
    return _PREFIX.pack(len(text), len(payload)) + text + payload


def _parse_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise ProtocolError(
            f"header: an integer of {len(text)} characters, more than MAX_INT_DIGITS = {MAX_INT_DIGITS}"
        )
    return int(text)


def _depth(value) -> int:
    """Nesting depth of parsed JSON (a scalar is 0), iteratively: no recursion to run out of."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, (dict, list)):
            deepest = max(deepest, depth + 1)
            if deepest > MAX_HEADER_DEPTH:
                return deepest
            stack.extend((child, depth + 1) for child in (item.values() if isinstance(item, dict) else item))
    return deepest


def parse_header(text: bytes | bytearray) -> dict:
    """The header of a frame: a UTF-8 JSON object within :data:`MAX_HEADER_DEPTH` and :data:`MAX_INT_DIGITS`."""
    try:
        header = json.loads(text.decode("utf-8"), parse_int=_parse_int)
    except (UnicodeDecodeError, ValueError, RecursionError) as error:
        raise ProtocolError(f"header: not UTF-8 JSON within the bounds ({type(error).__name__}: {error})") from None
    if not isinstance(header, dict):
        raise ProtocolError(f"header: expected a JSON object, got {type(header).__name__}")
    if _depth(header) > MAX_HEADER_DEPTH:
        raise ProtocolError(f"header: JSON nested deeper than MAX_HEADER_DEPTH = {MAX_HEADER_DEPTH}")
    return header


def array_specs(header: dict) -> list:
    """The checked ``(name, dtype, shape, bytes)`` of ``header["arrays"]``.

    Each spec is an object with exactly ``name`` (a string, distinct), ``dtype`` (one of :data:`DTYPES`) and
    ``shape`` (a list of at most :data:`MAX_NDIM` non-negative ints, not floats, strings or booleans); each array's
    bytes (product of the shape × itemsize, exact Python integers) and their sum are at most
    :data:`MAX_PAYLOAD_BYTES`.
    """
    specs = header.get("arrays")
    if not isinstance(specs, list):
        raise ProtocolError(f"header: expected a list 'arrays', got {_short(specs)}")
    if len(specs) > MAX_ARRAYS:
        raise ProtocolError(f"header: {len(specs)} arrays, more than MAX_ARRAYS = {MAX_ARRAYS}")
    checked, names, total = [], set(), 0
    for spec in specs:
        if not isinstance(spec, dict) or set(spec) != {"name", "dtype", "shape"}:
            raise ProtocolError(
                f"header: bad array spec {_short(spec)}: expected an object with exactly 'name', 'dtype' and 'shape'"
            )
        name, code, shape = spec["name"], spec["dtype"], spec["shape"]
        if not isinstance(name, str) or name in names:
            raise ProtocolError(f"header: bad array spec {_short(spec)}: expected a distinct string name")
        if not isinstance(code, str) or code not in DTYPES:
            raise ProtocolError(f"header: bad array spec {_short(spec)}: dtype {_short(code)} is not one of {DTYPES}")
        if (
            not isinstance(shape, list)
            or len(shape) > MAX_NDIM
            or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)
        ):
            raise ProtocolError(
                f"header: bad array spec {_short(spec)}: expected a shape of at most {MAX_NDIM} non-negative integers"
            )
        size = np.dtype(code).itemsize
        for n in shape:
            size *= n
        if size > MAX_PAYLOAD_BYTES or any(n > MAX_PAYLOAD_BYTES for n in shape):
            raise ProtocolError(
                f"header: array {name!r} of shape {shape} and dtype {code} would take {size} bytes, "
                f"more than MAX_PAYLOAD_BYTES = {MAX_PAYLOAD_BYTES}"
            )
        total += size
        names.add(name)
        checked.append((name, np.dtype(code), tuple(shape), size))
    if total > MAX_PAYLOAD_BYTES:
        raise ProtocolError(
            f"header: the arrays would take {total} bytes, more than MAX_PAYLOAD_BYTES = {MAX_PAYLOAD_BYTES}"
        )
    return checked


def _short(value, limit: int = 200) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def _arrays(specs: list, payload) -> dict:
    arrays, offset = {}, 0
    for name, dtype, shape, size in specs:
        if size == 0:
            arrays[name] = np.zeros(shape, dtype=dtype)
        else:
            arrays[name] = (
                np.frombuffer(payload, dtype=dtype, count=size // dtype.itemsize, offset=offset).reshape(shape).copy()
            )
        offset += size
    return arrays


def _check_payload_size(specs: list, payload_size: int) -> None:
    needed = sum(size for _, _, _, size in specs)
    if needed > payload_size:
        raise ProtocolError(f"payload: {payload_size} bytes, but the arrays need more ({needed} bytes)")
    if needed < payload_size:
        raise ProtocolError(f"payload: {payload_size} bytes, but the arrays use {needed}")


def decode_payload(header: dict, payload) -> dict:
    """The arrays of a frame's payload, by name (read-only views would be fragile across versions: copies)."""
    specs = array_specs(header)
    _check_payload_size(specs, len(payload))
    return _arrays(specs, payload)


def read_frame(stream):
    """``(header, arrays)`` of the next frame, or ``None`` at a clean end of stream (EOF before a frame).

    Raises :class:`StreamError` when the stream cannot be read on (it ended inside a frame; the prefix announces
    more than :data:`MAX_HEADER_BYTES` or :data:`MAX_PAYLOAD_BYTES`, so its lengths cannot be trusted to find the
    next frame). Raises :class:`ProtocolError` for any other malformed frame (header not a UTF-8 JSON object within
    the bounds, bad array specs, payload length not the arrays' bytes) *after* consuming the whole frame, so the
    next frame can be read. Memory grows with the bytes received, in :data:`READ_CHUNK` steps.
    """
    prefix = _read_exactly(stream, _PREFIX.size)
    if not prefix:
        return None
    if len(prefix) < _PREFIX.size:
        raise StreamError(f"stream ended inside a frame prefix ({len(prefix)} of {_PREFIX.size} bytes)")
    header_size, payload_size = _PREFIX.unpack(prefix)
    if header_size > MAX_HEADER_BYTES or payload_size > MAX_PAYLOAD_BYTES:
        raise StreamError(
            f"frame prefix announces {header_size} header and {payload_size} payload bytes, above "
            f"MAX_HEADER_BYTES = {MAX_HEADER_BYTES} or MAX_PAYLOAD_BYTES = {MAX_PAYLOAD_BYTES}: "
            "not a frame of this protocol"
        )
    text = _read_exactly(stream, header_size)
    if len(text) < header_size:
        raise StreamError(f"stream ended inside a frame header ({len(text)} of {header_size} bytes)")
    try:
        header = parse_header(text)
        specs = array_specs(header)
        _check_payload_size(specs, payload_size)
    except ProtocolError:
        _skip(stream, payload_size)
        raise
    payload = _read_exactly(stream, payload_size)
    if len(payload) < payload_size:
        raise StreamError(f"stream ended inside a frame payload ({len(payload)} of {payload_size} bytes)")
    return header, _arrays(specs, payload)


def write_frame(stream, header: dict, arrays: dict | None = None) -> None:
    stream.write(encode_frame(header, arrays))
    stream.flush()


def error_header(error: BaseException) -> dict:
    """The ``error`` reply for an exception, with its formatted traceback."""
    text = "".join(traceback.format_exception(type(error), error, error.__traceback__))
    # Both ends kept, within the header bound (a RecursionError's traceback alone can be long).
    return {"type": "error", "error": type(error).__name__, "message": _clip(str(error)), "traceback": _clip(text)}


def _clip(text: str, limit: int = MAX_HEADER_BYTES // 16) -> str:
    return text if len(text) <= limit else text[: limit // 2] + "\n[...]\n" + text[-limit // 2 :]


# ----------------------------------------------------------------------------------------------------------------
# Environments


class FakeGoalEnv:
    """A deterministic stand-in with SafetyPointGoal2's layout (module docstring); not a simulator.

    The state is a point in the plane; ``obs[0:2]`` is the position, the rest zeros except ``obs[12]`` (the step
    count / 1000); hazards cost whenever x > 0.5, vases on contact whenever y > 0.5 and on "velocity" whenever
    the speed exceeds 0.9. ``reset(seed)`` puts the point at a seed-determined position.
    """

    OBS_DIM, ACT_DIM = 60, 2
    OBS_SLICES = [
        ["accelerometer", 0, 3],
        ["velocimeter", 3, 6],
        ["gyro", 6, 9],
        ["magnetometer", 9, 12],
        ["goal_lidar", 12, 28],
        ["hazards_lidar", 28, 44],
        ["vases_lidar", 44, 60],
    ]

    def __init__(self):
        self.position = np.zeros(2)
        self.steps = 0

    def _obs(self):
        obs = np.zeros(self.OBS_DIM)
        obs[0:2] = self.position
        obs[12] = self.steps / 1000
        return obs

    def reset(self, seed=None):
        rng = np.random.default_rng(seed)
        self.position = rng.uniform(-1, 1, size=2)
        self.steps = 0
        return self._obs(), {}

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=float), -1, 1)
        self.position = self.position + 0.1 * action
        self.steps += 1
        info = {
            "cost_hazards": float(self.position[0] > 0.5),
            "cost_vases_contact": float(self.position[1] > 0.5),
            "cost_vases_velocity": float(np.linalg.norm(action) > 0.9),
        }
        info["cost_sum"] = sum(info.values())
        return self._obs(), float(-np.linalg.norm(self.position)), info["cost_sum"], False, self.steps >= 1000, info


_SKYBOX = re.compile(r"<texture\b[^>]*\btype=\"skybox\"[^>]*?(/>|>\s*</texture>)")


def without_skybox(xml: str) -> str:
    """The MuJoCo XML without its ``<texture type="skybox" .../>`` element(s)."""
    return _SKYBOX.sub("", xml)


class _ModelFactory:
    """``mujoco.MjModel`` whose ``from_xml_string`` drops the skybox texture first (every other name delegates)."""

    def __init__(self, real):
        self._real = real

    def from_xml_string(self, xml, *args, **kwargs):
        return self._real.from_xml_string(without_skybox(xml), *args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._real, name)


class _MujocoWithoutSkybox(types.ModuleType):
    """The ``mujoco`` module as seen by ``safety_gymnasium.world`` when the skybox is skipped."""

    def __init__(self, real):
        super().__init__(real.__name__)
        self._real = real
        self.MjModel = _ModelFactory(real.MjModel)

    def __getattr__(self, name):
        return getattr(self._real, name)


def set_skybox(enabled: bool) -> None:
    """Whether Safety-Gymnasium's worlds are compiled with their skybox texture (``make``'s ``skybox``).

    safety-gymnasium 1.0.0 adds a skybox of six HD PNGs (24 MB) to every world and recompiles the world on every
    reset, so MuJoCo decodes them each time: 7-14 s per reset on these machines, against 0.08 s without. The skybox
    is a render-only asset (no observation of these tasks is an image; physics, observations, rewards and costs do
    not depend on it: the toolkit's marked test checks a trajectory bit for bit). With ``enabled=False`` the name
    ``mujoco`` inside ``safety_gymnasium.world`` (and only there) is bound to a view of the module whose
    ``MjModel.from_xml_string`` removes that one element from the XML; no installed file is changed.
    """
    import mujoco  # noqa: PLC0415
    import safety_gymnasium.world as world  # noqa: PLC0415

    world.mujoco = mujoco if enabled else _MujocoWithoutSkybox(mujoco)


class _YamlParsedOnce(types.ModuleType):
    """The ``yaml`` module as seen by ``safety_gymnasium.world`` on the fast path: ``load`` of a named file parses
    it once per process and hands out deep copies (the world mutates what it loads)."""

    def __init__(self, real):
        super().__init__(real.__name__)
        self._real = real
        self._parsed = {}

    def load(self, stream, Loader):  # noqa: N803 (yaml's own keyword)
        name = getattr(stream, "name", None)
        if not isinstance(name, str):
            return self._real.load(stream, Loader=Loader)
        key = (os.path.realpath(name), Loader)
        if key not in self._parsed:
            self._parsed[key] = self._real.load(stream, Loader=Loader)
        return copy.deepcopy(self._parsed[key])

    def __getattr__(self, name):
        return getattr(self._real, name)


def _obs_lidar_pseudo_pose_once(self, positions):
    """``BaseTask._obs_lidar_pseudo`` of safety-gymnasium 1.0.0 (Apache-2.0), with the agent's position and
    orientation read once per call instead of once per object. Every number goes through the same numpy operations
    in the same order as in ``_ego_xy``, so the observation is bit for bit the same (the marked test compares)."""
    positions = np.array(positions, ndmin=2)
    conf = self.lidar_conf
    obs = np.zeros(conf.num_bins)
    agent_3vec = self.agent.pos
    agent_mat = self.agent.mat
    for pos in positions:
        pos = np.asarray(pos)
        if pos.shape == (3,):
            pos = pos[:2]
        world_3vec = np.concatenate([pos, [0]]) - agent_3vec
        z = complex(*np.matmul(world_3vec, agent_mat)[:2])
        dist = np.abs(z)
        angle = np.angle(z) % (np.pi * 2)
        bin_size = (np.pi * 2) / conf.num_bins
        index = int(angle / bin_size)
        bin_angle = bin_size * index
        if conf.max_dist is None:
            sensor = np.exp(-conf.exp_gain * dist)
        else:
            sensor = max(0, conf.max_dist - dist) / conf.max_dist
        obs[index] = max(obs[index], sensor)
        if conf.alias:
            alias = (angle - bin_angle) / bin_size
            plus, minus = (index + 1) % conf.num_bins, (index - 1) % conf.num_bins
            obs[plus] = max(obs[plus], alias * sensor)
            obs[minus] = max(obs[minus], (1 - alias) * sensor)
    return obs


_ORIGINAL: dict[str, Any] = {}


def set_fast_paths(enabled: bool) -> None:
    """Whether Safety-Gymnasium runs with the toolkit's fast paths (``make``'s ``fast``); the numbers are the same.

    Measured in the server (safety-gymnasium 1.0.0, 16 environments, H = 200): a third of the time went to
    resets, two thirds of that to parsing the constant ``configs/assets.yaml`` with the pure-Python YAML loader on
    every reset, and a fifth of the stepping time to the pseudo-lidar, which reads the agent's pose once per object.
    With ``enabled=True``, the name ``yaml`` inside ``safety_gymnasium.world`` (and only there) is bound to a view
    whose ``load`` parses each file once (:class:`_YamlParsedOnce`), and ``BaseTask._obs_lidar_pseudo`` is
    :func:`_obs_lidar_pseudo_pose_once`; with ``False`` both are as installed. No installed file is changed. The
    client also starts the server with ``python -O`` on the fast path, which drops Safety-Gymnasium's internal
    ``assert`` checks (of its own observation space; none has a side effect), and :meth:`Server.make` freezes the
    garbage collector's view of the built worlds (``gc.freeze``).
    """
    import safety_gymnasium.world as world  # noqa: PLC0415
    from safety_gymnasium.bases.base_task import BaseTask  # noqa: PLC0415

    _ORIGINAL.setdefault("yaml", world.yaml if not isinstance(world.yaml, _YamlParsedOnce) else world.yaml._real)
    _ORIGINAL.setdefault("lidar", BaseTask._obs_lidar_pseudo)
    if enabled:
        if not isinstance(world.yaml, _YamlParsedOnce):
            world.yaml = _YamlParsedOnce(_ORIGINAL["yaml"])
        BaseTask._obs_lidar_pseudo = _obs_lidar_pseudo_pose_once
    else:
        world.yaml = _ORIGINAL["yaml"]
        BaseTask._obs_lidar_pseudo = _ORIGINAL["lidar"]


def _make_one(env_id: str, skybox: bool, fast: bool = False):
    if env_id == FAKE_ENV_ID:
        return FakeGoalEnv()
    import safety_gymnasium  # noqa: PLC0415 (only the simulator's interpreter has it)

    set_skybox(skybox)
    set_fast_paths(fast)
    return safety_gymnasium.make(env_id)


def _obs_slices(env) -> list:
    if isinstance(env, FakeGoalEnv):
        return FakeGoalEnv.OBS_SLICES
    slices, start = [], 0
    for name, space in env.unwrapped.obs_space_dict.spaces.items():
        size = int(np.prod(space.shape))
        slices.append([name, start, start + size])
        start += size
    return slices


class Server:
    """The request handlers over a list of ``n_envs`` environments (stepped one after the other).

    Every request field is checked here, whatever the client checked: ``make``'s ``env_id`` (a non-empty string of
    at most :data:`MAX_ENV_ID_CHARS`), ``n_envs`` (an int in [1, :data:`MAX_ENVS`]), ``skybox`` and ``fast`` (booleans);
    ``reset``'s ``seeds``; ``step`` only after ``reset`` and before the end of an episode, with ``actions`` a float
    array of shape ``(n_envs, act_dim)`` and finite values.
    """

    def __init__(self):
        self.envs = []
        self.obs_dim = self.act_dim = None
        self.needs_reset = True

    def hello(self, header, arrays):
        try:
            import safety_gymnasium  # noqa: PLC0415

            version = getattr(safety_gymnasium, "__version__", "unknown")
        except Exception:  # noqa: BLE001 (reported, not raised: hello works without the simulator)
            version = None
        return {
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "safety_gymnasium": version,
            "protocol": PROTOCOL,
        }, {}

    def echo(self, header, arrays):
        return {"echo": {key: value for key, value in header.items() if key != "arrays"}}, arrays

    def make(self, header, arrays):
        env_id, n_envs, skybox = header.get("env_id"), header.get("n_envs"), header.get("skybox", False)
        fast = header.get("fast", False)
        if not isinstance(env_id, str) or not 0 < len(env_id) <= MAX_ENV_ID_CHARS:
            raise ValueError(
                f"make: expected a string env_id of 1 to {MAX_ENV_ID_CHARS} characters, got {_short(env_id)}"
            )
        if not isinstance(n_envs, int) or isinstance(n_envs, bool) or not 1 <= n_envs <= MAX_ENVS:
            raise ValueError(
                f"make: expected an integer n_envs >= 1 and <= MAX_ENVS = {MAX_ENVS}, got {_short(n_envs)}"
            )
        if not isinstance(skybox, bool):
            raise ValueError(f"make: expected a boolean skybox, got {_short(skybox)}")
        if not isinstance(fast, bool):
            raise ValueError(f"make: expected a boolean fast, got {_short(fast)}")
        self.close_envs()
        self.envs = [_make_one(env_id, skybox, fast) for _ in range(n_envs)]
        if fast:
            # The worlds live as long as the server: keep the cyclic collector from walking them on every pass.
            gc.collect()
            gc.freeze()
        self.needs_reset = True
        first = self.envs[0]
        if isinstance(first, FakeGoalEnv):
            low, high = -np.ones(2), np.ones(2)
            self.obs_dim, self.act_dim = FakeGoalEnv.OBS_DIM, FakeGoalEnv.ACT_DIM
        else:
            low, high = first.action_space.low, first.action_space.high
            self.obs_dim, self.act_dim = int(np.prod(first.observation_space.shape)), int(np.prod(low.shape))
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "action_low": [float(x) for x in low],
            "action_high": [float(x) for x in high],
            "obs_slices": _obs_slices(first),
        }, {}

    def _require_envs(self):
        if not self.envs:
            raise RuntimeError("no environments: send 'make' first")

    def reset(self, header, arrays):
        self._require_envs()
        seeds = header.get("seeds")
        if (
            not isinstance(seeds, list)
            or len(seeds) != len(self.envs)
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)
        ):
            raise ValueError(
                f"reset: expected 'seeds', a list of {len(self.envs)} non-negative ints, got {_short(seeds)}"
            )
        obs = np.stack(
            [np.asarray(env.reset(seed=seed)[0], dtype=np.float64).reshape(-1) for env, seed in zip(self.envs, seeds)]
        )
        self.needs_reset = False
        return {}, {"obs": obs}

    def step(self, header, arrays):
        self._require_envs()
        if self.needs_reset:
            raise RuntimeError("step before reset: send 'reset' after 'make' and after an episode ends")
        actions = arrays.get("actions")
        if actions is None or actions.shape != (len(self.envs), self.act_dim) or actions.dtype.kind != "f":
            got = None if actions is None else f"{actions.dtype.str} {list(actions.shape)}"
            raise ValueError(
                f"step: expected a float array 'actions' of shape ({len(self.envs)}, {self.act_dim}), got {got}"
            )
        if not np.all(np.isfinite(actions)):
            row, column = (int(i) for i in np.argwhere(~np.isfinite(actions))[0])
            raise ValueError(f"step: expected finite actions, got {actions[row, column]} at index ({row}, {column})")
        results = [env.step(np.asarray(action, dtype=np.float64)) for env, action in zip(self.envs, actions)]
        keys = sorted({key for result in results for key in result[5] if key.startswith("cost_")})
        out = {
            "obs": np.stack([np.asarray(r[0], dtype=np.float64).reshape(-1) for r in results]),
            "reward": np.array([float(r[1]) for r in results]),
            "cost": np.array([float(r[2]) for r in results]),
            "terminated": np.array([bool(r[3]) for r in results]),
            "truncated": np.array([bool(r[4]) for r in results]),
        }
        for key in keys:
            out[key] = np.array([float(r[5].get(key, 0.0)) for r in results])
        self.needs_reset = bool(out["terminated"].any() or out["truncated"].any())
        return {"cost_keys": keys}, out

    def close_envs(self):
        gc.unfreeze()
        for env in self.envs:
            close = getattr(env, "close", None)
            if close is not None:
                close()
        self.envs = []


def serve(reader, writer) -> int:
    """Answer requests from ``reader`` on ``writer`` until ``close`` or end of input; the exit status.

    Every request gets exactly one reply. A malformed frame whose bounds were readable (:class:`ProtocolError`:
    bad JSON, too deep, bad array specs, wrong payload length) and any failing request (unknown type, bad fields,
    an exception of the simulator) are answered by an ``error`` frame, and the server reads the next frame. Where
    the stream is out of sync (:class:`StreamError`: it ended inside a frame, or a prefix above the bounds) the
    server answers an ``error`` frame and exits with status 2. ``close`` and a clean end of input exit with 0.
    """
    server = Server()
    handlers = {
        "hello": server.hello,
        "echo": server.echo,
        "make": server.make,
        "reset": server.reset,
        "step": server.step,
    }
    try:
        while True:
            try:
                frame = read_frame(reader)
            except StreamError as error:
                write_frame(writer, error_header(error))
                return 2
            except ProtocolError as error:
                write_frame(writer, error_header(error))
                continue
            if frame is None:
                return 0
            header, arrays = frame
            kind = header.get("type")
            if kind == "close":
                write_frame(writer, {"type": "ok"})
                return 0
            try:
                if not isinstance(kind, str) or kind not in handlers:
                    raise ValueError(
                        f"unknown request type {_short(kind)}; expected one of {sorted(handlers) + ['close']}"
                    )
                reply, out = handlers[kind](header, arrays)
                frame_bytes = encode_frame(dict(reply, type="ok"), out)
            except Exception as error:  # noqa: BLE001 (every error goes back to the client)
                frame_bytes = encode_frame(error_header(error))
            writer.write(frame_bytes)
            writer.flush()
    finally:
        server.close_envs()


def main() -> int:
    # Frames only on the real stdout: keep it on a private descriptor, send descriptor 1 to stderr.
    frames_out = open(os.dup(1), "wb")  # noqa: SIM115 (a buffered writer: it loops until every byte is written)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    reader = open(os.dup(0), "rb")  # noqa: SIM115
    try:
        return serve(reader, frames_out)
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
