"""The simulator server under malformed input: every bad frame or request gets an ``error`` frame,
the server keeps serving while the stream is in sync and exits cleanly (status 2, no traceback) where it is not, and
nothing a prefix merely announces is allocated.

The server runs as a script under the current interpreter with the stand-in environment ``clhf-fake-v0``; the
frames are written raw to its stdin (:meth:`~clhf_exact.envs.safety_gym.SimulatorProcess.exchange`).
"""

from __future__ import annotations

import json
import struct
import sys
import time

import numpy as np
import pytest

from clhf_exact.envs import _safety_gym_server as protocol
from clhf_exact.envs import safety_gym as sg

pytestmark = pytest.mark.integration

FAKE = protocol.FAKE_ENV_ID


def _started():
    process = sg.SimulatorProcess(sys.executable, timeout=60)
    process.request({"type": "hello"})  # started and imported: memory measured from here is the server's own
    return process


@pytest.fixture(scope="module")
def server():
    """One server for the whole module: each test's bad input must leave it serving the next test."""
    process = _started()
    yield process
    process.close()


@pytest.fixture()
def own_server():
    """A server of its own, for the tests that end it."""
    process = _started()
    yield process
    process.close()


def _frame(header, payload: bytes = b"", *, arrays=None, raw_header: bytes | None = None) -> bytes:
    """A frame built by hand: ``arrays`` is written into the header as given (no checks), ``payload`` as is."""
    text = raw_header if raw_header is not None else json.dumps(dict(header, arrays=arrays or [])).encode()
    return struct.pack("<IQ", len(text), len(payload)) + text + payload


def _vm_size_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmSize:"):
                return int(line.split()[1])
    raise AssertionError("no VmSize")


def _assert_still_serving(server):
    assert server.alive
    assert server.request({"type": "hello"})[0]["protocol"] == protocol.PROTOCOL


def _assert_no_traceback_death(server):
    tail = server.stderr_tail()
    assert "Traceback" not in tail, tail


# ---------------------------------------------------------------------------------------------------------------
# Malformed frames while the stream is in sync: error frame, then the next request is served


def _spec(shape, dtype="<f8", name="a"):
    return [{"name": name, "dtype": dtype, "shape": shape}]


IN_SYNC = {
    "not JSON": _frame({}, raw_header=b"nojso"),
    "not UTF-8": _frame({}, raw_header=b'{"type": "\xff"}'),
    "not an object": _frame({}, raw_header=b"[1, 2]"),
    "nested 100000 deep": _frame({}, raw_header=b'{"type": "echo", "x": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"),
    "nested 200 deep": _frame({}, raw_header=b'{"type": "echo", "x": ' + b"[" * 200 + b"]" * 200 + b"}"),
    "an integer of 5000 digits": _frame({}, raw_header=b'{"type": "echo", "x": ' + b"7" * 5000 + b"}"),
    "no arrays list": _frame({}, raw_header=b'{"type": "echo"}'),
    "arrays not a list": _frame({}, raw_header=b'{"type": "echo", "arrays": {"a": 1}}'),
    "shape [2**32, 2**32]": _frame({"type": "echo"}, arrays=_spec([2**32, 2**32])),
    "shape [10**20]": _frame({"type": "echo"}, arrays=_spec([10**20])),
    "shape [0, 10**20]": _frame({"type": "echo"}, arrays=_spec([0, 10**20])),
    "float shape": _frame({"type": "echo"}, struct.pack("<2d", 1, 2), arrays=_spec([2.0])),
    "string shape": _frame({"type": "echo"}, struct.pack("<2d", 1, 2), arrays=_spec(["2"])),
    "boolean shape": _frame({"type": "echo"}, struct.pack("<d", 1), arrays=_spec([True])),
    "negative shape": _frame({"type": "echo"}, arrays=_spec([-1])),
    "shape not a list": _frame({"type": "echo"}, struct.pack("<d", 1), arrays=_spec(1)),
    "33 axes": _frame({"type": "echo"}, struct.pack("<d", 1), arrays=_spec([1] * 33)),
    "complex dtype": _frame({"type": "echo"}, bytes(16), arrays=_spec([1], "<c16")),
    "object dtype": _frame({"type": "echo"}, bytes(8), arrays=_spec([1], "|O")),
    "big-endian dtype": _frame({"type": "echo"}, bytes(8), arrays=_spec([1], ">f8")),
    "duplicate names": _frame({"type": "echo"}, bytes(16), arrays=_spec([1]) + _spec([1])),
    "extra spec field": _frame(
        {"type": "echo"}, bytes(8), arrays=[{"name": "a", "dtype": "<f8", "shape": [1], "offset": 3}]
    ),
    "payload too short": _frame({"type": "echo"}, bytes(8), arrays=_spec([2])),
    "payload too long": _frame({"type": "echo"}, bytes(24), arrays=_spec([2])),
}


@pytest.mark.parametrize("case", list(IN_SYNC))
def test_a_malformed_frame_in_sync_gets_an_error_frame_and_the_server_goes_on(server, case):
    before = _vm_size_kib(server._process.pid)
    reply, _ = server.exchange(IN_SYNC[case])
    assert reply["type"] == "error" and reply["error"] == "ProtocolError", reply
    assert reply["message"].startswith(("header:", "payload:")), reply["message"]
    _assert_still_serving(server)
    assert _vm_size_kib(server._process.pid) - before < 64 * 1024  # KiB: no allocation of what was announced
    _assert_no_traceback_death(server)


def test_bounds_named_in_the_messages(server):
    for case, bound in (
        ("shape [10**20]", "MAX_PAYLOAD_BYTES"),
        ("nested 200 deep", "MAX_HEADER_DEPTH"),
        ("an integer of 5000 digits", "MAX_INT_DIGITS"),
        ("complex dtype", "not one of"),
    ):
        reply, _ = server.exchange(IN_SYNC[case])
        assert bound in reply["message"], (case, reply["message"])


# ---------------------------------------------------------------------------------------------------------------
# Out of sync: error frame, then a clean exit with status 2


@pytest.mark.parametrize(
    "prefix",
    [struct.pack("<IQ", 2, 2**34), struct.pack("<IQ", 2**31, 0), struct.pack("<IQ", 2, protocol.MAX_PAYLOAD_BYTES + 1)],
)
def test_a_prefix_above_the_bounds_gets_an_error_frame_and_a_clean_exit(own_server, prefix):
    server = own_server
    reply, _ = server.exchange(prefix)
    assert reply["type"] == "error" and reply["error"] == "StreamError" and "not a frame" in reply["message"]
    assert server._process.wait(timeout=30) == 2
    _assert_no_traceback_death(server)


def test_an_announced_payload_is_not_preallocated(own_server):
    server = own_server
    # 256 MiB announced (at the bound, with matching specs), 1 KiB sent: memory follows the bytes received.
    count = protocol.MAX_PAYLOAD_BYTES // 8
    frame = _frame({"type": "echo"}, arrays=_spec([count]))
    header_size = struct.unpack("<I", frame[:4])[0]
    frame = struct.pack("<IQ", header_size, protocol.MAX_PAYLOAD_BYTES) + frame[12:]
    pid = server._process.pid
    before = _vm_size_kib(pid)
    server._process.stdin.write(frame + bytes(1024))
    server._process.stdin.flush()
    time.sleep(0.5)
    assert server.alive
    assert _vm_size_kib(pid) - before < 64 * 1024, (before, _vm_size_kib(pid))
    server._process.stdin.close()  # the stream ends inside the payload
    assert server._process.wait(timeout=30) == 2
    _assert_no_traceback_death(server)


def test_a_stream_that_ends_inside_a_frame_gets_an_error_frame_and_a_clean_exit():
    for cut in (3, 15):
        process = sg.SimulatorProcess(sys.executable, timeout=60)
        process._process.stdin.write(protocol.encode_frame({"type": "hello"})[:cut])
        process._process.stdin.close()
        header_size, payload_size = struct.unpack("<IQ", process._read_exactly(12))
        reply = protocol.parse_header(process._read_exactly(header_size))
        assert reply["type"] == "error" and reply["error"] == "StreamError" and "ended inside" in reply["message"]
        assert process._process.wait(timeout=30) == 2
        _assert_no_traceback_death(process)
        process.close()


# ---------------------------------------------------------------------------------------------------------------
# Requests the client would refuse, checked again on the server


def _server_error(server, header, arrays=None, match=""):
    with pytest.raises(sg.ServerError, match=match) as caught:
        server.request(header, arrays)
    return caught.value


@pytest.mark.parametrize("n_envs", [0, -1, protocol.MAX_ENVS + 1, 10**30, 2.5, "3", True, None])
def test_make_checks_n_envs(server, n_envs):
    error = _server_error(server, {"type": "make", "env_id": FAKE, "n_envs": n_envs}, match="n_envs")
    assert error.error == "ValueError" and f"MAX_ENVS = {protocol.MAX_ENVS}" in error.message
    _assert_still_serving(server)


@pytest.mark.parametrize("env_id", ["", 3, None, "x" * (protocol.MAX_ENV_ID_CHARS + 1)])
def test_make_checks_env_id(server, env_id):
    _server_error(server, {"type": "make", "env_id": env_id, "n_envs": 1}, match="env_id")
    _assert_still_serving(server)


def test_step_before_reset_and_after_the_episode_is_refused(server):
    server.request({"type": "make", "env_id": FAKE, "n_envs": 2})
    _server_error(server, {"type": "step"}, {"actions": np.zeros((2, 2))}, match="step before reset")
    server.request({"type": "reset", "seeds": [1, 2]})
    for _ in range(1000):  # the stand-in truncates its episodes at 1000 steps
        _, out = server.request({"type": "step"}, {"actions": np.zeros((2, 2))})
    assert out["truncated"].all()
    _server_error(server, {"type": "step"}, {"actions": np.zeros((2, 2))}, match="step before reset")
    server.request({"type": "reset", "seeds": [1, 2]})
    server.request({"type": "make", "env_id": FAKE, "n_envs": 1})
    _server_error(server, {"type": "step"}, {"actions": np.zeros((1, 2))}, match="step before reset")


@pytest.mark.parametrize(
    "actions, match",
    [
        (np.array([[0.0, np.nan], [0.0, 0.0]]), r"finite actions, got nan at index \(0, 1\)"),
        (np.array([[0.0, 0.0], [np.inf, 0.0]]), r"finite actions, got inf at index \(1, 0\)"),
        (np.array([[0.0, 0.0], [-np.inf, 0.0]], dtype=np.float32), "finite actions"),
        (np.zeros((2, 2), dtype=np.int64), "float array 'actions'"),
        (np.zeros((2, 2), dtype=bool), "float array 'actions'"),
        (np.zeros((2, 3)), r"shape \(2, 2\)"),
        (np.zeros(4), r"shape \(2, 2\)"),
        (None, "got None"),
    ],
)
def test_step_checks_actions(server, actions, match):
    server.request({"type": "make", "env_id": FAKE, "n_envs": 2})
    obs = server.request({"type": "reset", "seeds": [1, 2]})[1]["obs"]
    _server_error(server, {"type": "step"}, None if actions is None else {"actions": actions}, match=match)
    _, out = server.request({"type": "step"}, {"actions": np.zeros((2, 2))})  # the refused step changed nothing
    np.testing.assert_array_equal(out["obs"][:, :2], obs[:, :2])


@pytest.mark.parametrize("seeds", [[1], [1, -2], [1, 2.0], [1, "2"], [1, True], "12", None])
def test_reset_checks_seeds(server, seeds):
    server.request({"type": "make", "env_id": FAKE, "n_envs": 2})
    _server_error(server, {"type": "reset", "seeds": seeds}, match="reset: expected 'seeds'")
    _assert_still_serving(server)


@pytest.mark.parametrize("kind", [None, 3, ["hello"], {"a": 1}, "bogus"])
def test_request_types_are_checked(server, kind):
    _server_error(server, {"type": kind}, match="unknown request type")
    _assert_still_serving(server)


def test_after_every_kind_of_bad_input_the_server_is_the_same(own_server):
    server = own_server
    server.request({"type": "make", "env_id": FAKE, "n_envs": 1})
    reference = server.request({"type": "reset", "seeds": [5]})[1]["obs"]
    for frame in IN_SYNC.values():
        assert server.exchange(frame)[0]["type"] == "error"
    with pytest.raises(sg.ServerError):
        server.request({"type": "make", "env_id": FAKE, "n_envs": 0})
    np.testing.assert_array_equal(server.request({"type": "reset", "seeds": [5]})[1]["obs"], reference)
    assert server.close() == 0
    _assert_no_traceback_death(server)


def test_the_frame_functions_refuse_what_the_server_refuses():
    with pytest.raises(protocol.ProtocolError, match="MAX_PAYLOAD_BYTES"):
        protocol.decode_payload({"arrays": _spec([10**20])}, b"")
    with pytest.raises(protocol.ProtocolError, match="non-negative integers"):
        protocol.decode_payload({"arrays": _spec([1.0])}, bytes(8))
    with pytest.raises(protocol.ProtocolError, match="MAX_HEADER_DEPTH"):
        protocol.parse_header(b'{"a": ' + b"[" * 40 + b"]" * 40 + b"}")
    with pytest.raises(protocol.ProtocolError, match="bounds"):
        # A broadcast view: the size is refused before any byte is copied.
        protocol.encode_frame({"type": "x"}, {"a": np.broadcast_to(0.0, (protocol.MAX_PAYLOAD_BYTES // 8 + 1,))})
