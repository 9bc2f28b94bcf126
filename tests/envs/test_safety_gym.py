"""Safety-Gymnasium behind its process boundary (Sections 6.2–6.3): frames, server, adapter, labels, experiment parts.

Every test but those marked ``safety_gym`` runs without the simulator: the server script runs under the current
interpreter (no ``safety_gymnasium``) with its built-in stand-in environment ``clhf-fake-v0``. The marked tests need
the Python 3.10 venv (``clhf-exact safety-gym setup``) and are skipped, with that command, when it is absent.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import io
import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from clhf_exact.envs import _safety_gym_server as protocol
from clhf_exact.envs import safety_gym as sg
from clhf_exact.experiments import safety_gym as experiment
from clhf_exact.experiments.reporting import mean_se

pytestmark = pytest.mark.integration

FAKE = protocol.FAKE_ENV_ID
HAS_SIMULATOR_HERE = importlib.util.find_spec("safety_gymnasium") is not None


# ---------------------------------------------------------------------------------------------------------------
# Frames


def _round_trip(header, arrays):
    stream = io.BytesIO(protocol.encode_frame(header, arrays))
    frame = protocol.read_frame(stream)
    assert protocol.read_frame(stream) is None  # clean end of stream
    return frame


def test_frame_round_trip_keeps_header_dtypes_shapes_and_values():
    rng = np.random.default_rng(0)
    arrays = {
        "f8": rng.normal(size=(3, 60)),
        "f4": rng.normal(size=(2,)).astype(np.float32),
        "i8": np.arange(-3, 3),
        "i1": np.array([[0, 1], [1, 0]], dtype=np.int8),
        "b": np.array([True, False, True]),
        "empty": np.zeros((0, 2)),
        "scalar": np.array(2.5),
        "strided": np.arange(20.0).reshape(4, 5)[:, ::2],
        "big_endian": np.arange(4, dtype=">f8"),
    }
    header, out = _round_trip({"type": "step", "nested": {"a": [1, 2]}, "nan": float("nan")}, arrays)
    assert header["type"] == "step" and header["nested"] == {"a": [1, 2]} and np.isnan(header["nan"])
    assert list(out) == list(arrays)
    for name, value in arrays.items():
        assert out[name].shape == value.shape
        np.testing.assert_array_equal(out[name], value)
        assert out[name].dtype.byteorder in ("<", "|", "=")
        assert out[name].flags.writeable


def test_frame_layout_is_prefix_json_then_raw_little_endian_bytes():
    frame = protocol.encode_frame({"type": "x"}, {"a": np.array([1.0, 2.0])})
    header_size, payload_size = struct.unpack("<IQ", frame[:12])
    header = json.loads(frame[12 : 12 + header_size])
    assert header == {"type": "x", "arrays": [{"name": "a", "dtype": "<f8", "shape": [2]}]}
    assert payload_size == 16 and frame[12 + header_size :] == struct.pack("<2d", 1.0, 2.0)


def test_frame_errors():
    with pytest.raises(protocol.ProtocolError, match="dtype"):
        protocol.encode_frame({"type": "x"}, {"a": np.array(["text"])})
    with pytest.raises(protocol.ProtocolError, match="dtype"):
        protocol.encode_frame({"type": "x"}, {"a": np.array([object()])})
    with pytest.raises(protocol.ProtocolError, match="arrays"):
        protocol.encode_frame({"type": "x", "arrays": []})
    frame = protocol.encode_frame({"type": "x"}, {"a": np.arange(3.0)})
    for cut in (5, 20, len(frame) - 1):
        with pytest.raises(protocol.ProtocolError, match="ended"):
            protocol.read_frame(io.BytesIO(frame[:cut]))
    with pytest.raises(protocol.ProtocolError, match="not a frame"):
        protocol.read_frame(io.BytesIO(struct.pack("<IQ", 2**31, 0)))
    with pytest.raises(protocol.ProtocolError, match="JSON"):
        protocol.read_frame(io.BytesIO(struct.pack("<IQ", 3, 0) + b"{x}"))
    bad = json.dumps({"type": "x", "arrays": [{"name": "a", "dtype": "<f8", "shape": [4]}]}).encode()
    with pytest.raises(protocol.ProtocolError, match="need more"):
        protocol.read_frame(io.BytesIO(struct.pack("<IQ", len(bad), 8) + bad + bytes(8)))


# ---------------------------------------------------------------------------------------------------------------
# The server, run as a script under the current interpreter


@pytest.fixture()
def server():
    process = sg.SimulatorProcess(sys.executable, timeout=60)
    yield process
    process.close()


def test_server_hello_echo_and_error_frames(server):
    hello, _ = server.request({"type": "hello"})
    assert hello["protocol"] == protocol.PROTOCOL and hello["python"] == sys.version.split()[0]
    arrays = {"x": np.arange(12.0).reshape(3, 4), "mask": np.array([True, False])}
    reply, out = server.request({"type": "echo", "value": [1, "two"]}, arrays)
    assert reply["echo"] == {"type": "echo", "value": [1, "two"]}
    for name in arrays:
        np.testing.assert_array_equal(out[name], arrays[name])
    with pytest.raises(sg.ServerError, match="unknown request type 'bogus'") as caught:
        server.request({"type": "bogus"})
    assert caught.value.error == "ValueError" and "Traceback" in caught.value.traceback
    assert "server traceback" in str(caught.value) and "_safety_gym_server.py" in str(caught.value)
    with pytest.raises(sg.ServerError, match="send 'make' first"):
        server.request({"type": "reset", "seeds": [0]})
    with pytest.raises(sg.ServerError, match="n_envs >= 1"):
        server.request({"type": "make", "env_id": FAKE, "n_envs": 0})
    for flag in ("skybox", "fast"):
        with pytest.raises(sg.ServerError, match=f"expected a boolean {flag}, got 'yes'"):
            server.request({"type": "make", "env_id": FAKE, "n_envs": 1, flag: "yes"})
    assert server.request({"type": "hello"})[0]["protocol"] == protocol.PROTOCOL  # still serving after errors
    assert server.close() == 0


@pytest.mark.skipif(HAS_SIMULATOR_HERE, reason="this interpreter has safety_gymnasium")
def test_server_without_simulator_reports_it_in_an_error_frame(server):
    assert server.request({"type": "hello"})[0]["safety_gymnasium"] is None
    with pytest.raises(sg.ServerError, match="No module named 'safety_gymnasium'") as caught:
        server.request({"type": "make", "env_id": "SafetyPointGoal1-v0", "n_envs": 1})
    assert caught.value.error == "ModuleNotFoundError"


def _raw_server(code: str = ""):
    """The server script (optionally after ``code``, run in its module namespace) with raw pipes."""
    script = "\n".join(
        [
            f"import sys, runpy; sys.argv = [{str(sg.SERVER_SCRIPT)!r}]; ns = runpy.run_path(sys.argv[0])",
            code,
            "sys.exit(ns['main']())",
        ]
    )
    return subprocess.Popen(
        [sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )


def test_server_exits_cleanly_on_end_of_input():
    process = _raw_server()
    out, _ = process.communicate(protocol.encode_frame({"type": "hello"}), timeout=60)
    assert process.returncode == 0
    header, _ = protocol.read_frame(io.BytesIO(out))
    assert header["type"] == "ok"


def test_server_answers_a_malformed_frame_with_an_error_frame_and_goes_on():
    # The prefix's lengths were readable, so the stream is still in sync: error frame, then the next request.
    process = _raw_server()
    out, _ = process.communicate(
        struct.pack("<IQ", 5, 0) + b"nojso" + protocol.encode_frame({"type": "hello"}), timeout=60
    )
    assert process.returncode == 0
    stream = io.BytesIO(out)
    header, _ = protocol.read_frame(stream)
    assert header["type"] == "error" and header["error"] == "ProtocolError"
    assert protocol.read_frame(stream)[0]["type"] == "ok"


def test_server_answers_an_out_of_sync_stream_with_an_error_frame_and_exits():
    process = _raw_server()
    out, err = process.communicate(struct.pack("<IQ", 5, 2**40) + b"nojso", timeout=60)
    assert process.returncode == 2 and b"Traceback" not in err
    header, _ = protocol.read_frame(io.BytesIO(out))
    assert header["type"] == "error" and header["error"] == "StreamError"


def test_prints_inside_the_server_go_to_stderr_not_into_the_frames():
    noisy = (
        "orig = ns['Server'].hello; ns['Server'].hello = lambda self, h, a: "
        "(print('chatter from the simulator'), orig(self, h, a))[1]"
    )
    process = _raw_server(noisy)
    out, err = process.communicate(protocol.encode_frame({"type": "hello"}), timeout=60)
    assert process.returncode == 0 and b"chatter from the simulator" in err
    header, _ = protocol.read_frame(io.BytesIO(out))
    assert header["type"] == "ok" and b"chatter" not in out


def test_a_dead_server_is_reported_with_its_stderr(server):
    server._process.kill()
    server._process.wait()
    with pytest.raises(RuntimeError, match="not running"):
        server.request({"type": "hello"})


# ---------------------------------------------------------------------------------------------------------------
# The adapter on the stand-in environment


def test_adapter_reset_step_costs_and_horizon():
    with sg.SafetyGymEnv(FAKE, n_envs=3, seed=1, horizon=4, python=sys.executable) as env:
        assert (env.obs_dim, env.act_dim, env.n_constraints) == (60, 2, 2)
        assert env.constraint_names == ("hazards", "vases") and env.thresholds.tolist() == [10, 40]
        assert env.obs_slices["goal_lidar"] == slice(12, 28)
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros((3, 2)))
        obs = env.reset(seed=7)
        assert obs.shape == (3, 60)
        np.testing.assert_array_equal(env.reset(seed=7), obs)  # seeded
        np.testing.assert_array_equal(
            env.reset([1, 2, 3])[:, :2], np.stack([np.random.default_rng(s).uniform(-1, 1, 2) for s in (1, 2, 3)])
        )
        actions = np.array([[1.0, 0.0], [0.0, 1.0], [0.3, 0.3]])
        for t in range(4):
            step = env.step(actions)
            position = step.obs[:, :2]
            assert step.reward.shape == (3,) and step.costs.shape == (3, 2) and step.costs.dtype == np.int8
            np.testing.assert_array_equal(step.costs[:, 0], position[:, 0] > 0.5)
            np.testing.assert_array_equal(
                step.costs[:, 1], (position[:, 1] > 0.5) | (np.linalg.norm(actions, axis=1) > 0.9)
            )
            assert set(step.info) >= {"cost_hazards", "cost_vases_contact", "cost_vases_velocity", "cost"}
            assert step.truncated.tolist() == [t == 3] * 3 and not step.terminated.any()
        with pytest.raises(RuntimeError, match="episode over"):
            env.step(actions)
        env.reset()
        for bad, message in (
            (np.zeros((2, 2)), r"shape \(3, 2\)"),
            (np.full((3, 2), np.nan), "finite"),
            ([["a", "b"]] * 3, "numeric"),
        ):
            with pytest.raises(ValueError, match=message):
                env.step(bad)
        with pytest.raises(ValueError, match="3 seeds"):
            env.reset([1, 2])
        with pytest.raises(ValueError, match="seed"):
            env.reset(-1)
    assert not env._process.alive


def test_worker_slices_split_the_environments_into_disjoint_contiguous_parts():
    assert sg.worker_slices(5, 2) == [slice(0, 3), slice(3, 5)]
    assert sg.worker_slices(16, 3) == [slice(0, 6), slice(6, 11), slice(11, 16)]
    for n, w in ((1, 1), (7, 7), (16, 2), (9, 4)):
        parts = sg.worker_slices(n, w)
        assert len(parts) == w and [i for part in parts for i in range(n)[part]] == list(range(n))


def test_several_server_workers_give_the_same_numbers_and_keep_errors_in_sync():
    runs = []
    for workers in (1, 2, 3):
        with sg.SafetyGymEnv(FAKE, n_envs=5, horizon=4, python=sys.executable, workers=workers) as env:
            assert env.workers == workers and len(env._processes) == workers
            observations = [env.reset(11)]
            actions = np.linspace(-1, 1, 10).reshape(5, 2)
            for _ in range(4):
                step = env.step(actions)
                observations.append(step.obs)
            runs.append((np.stack(observations), step.costs, step.reward, dict(step.info)))
            # An error frame from every server is raised once, and each stream stays in sync.
            with pytest.raises(sg.ServerError, match="step before reset"):
                env._request_all([({"type": "make", "env_id": FAKE, "n_envs": 1}, None)] * workers)
                env._request_all([({"type": "step"}, {"actions": np.zeros((1, 2))})] * workers)
            assert all(
                process.request({"type": "hello"})[0]["protocol"] == protocol.PROTOCOL for process in env._processes
            )
        assert not any(process.alive for process in env._processes)
    for other in runs[1:]:
        for a, b in zip(runs[0][:3], other[:3]):
            np.testing.assert_array_equal(a, b)
        assert runs[0][3].keys() == other[3].keys()
        for key in runs[0][3]:
            np.testing.assert_array_equal(runs[0][3][key], other[3][key])
    with pytest.raises(ValueError, match="^workers: expected an integer >= 1 and <= 2"):
        sg.SafetyGymEnv(FAKE, n_envs=2, python=sys.executable, workers=3)
    with sg.SafetyGymEnv(FAKE, n_envs=1, python=sys.executable) as env:
        assert env.workers == 1


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"n_envs": 0}, "n_envs: expected an integer >= 1"),
        ({"horizon": 0}, "horizon: expected an integer >= 1"),
        ({"seed": -1}, "seed: expected an integer >= 0"),
        ({"n_envs": 1.5}, "n_envs"),
        ({"skybox": "no"}, "skybox"),
        ({"fast": 1}, "^fast: expected True or False, got 1"),
    ],
)
def test_adapter_argument_validation(kwargs, message):
    with pytest.raises(ValueError, match=message):
        sg.SafetyGymEnv(FAKE, python=sys.executable, **kwargs)


def test_adapter_unknown_environment_needs_constraints():
    with pytest.raises(ValueError, match="no default constraints for 'SafetyCarButton1-v0'"):
        sg.SafetyGymEnv("SafetyCarButton1-v0", python=sys.executable)
    with pytest.raises(ValueError, match="env_id"):
        sg.SafetyGymEnv("", python=sys.executable)


def test_adapter_reports_missing_info_keys():
    constraints = (sg.Constraint("buttons", ("cost_buttons",), 3),)
    with sg.SafetyGymEnv(FAKE, n_envs=1, python=sys.executable, constraints=constraints) as env:
        env.reset(0)
        with pytest.raises(ValueError, match=r"need \['cost_buttons'\]"):
            env.step(np.zeros((1, 2)))


def test_rollout_arrays_labels_and_independence_from_n_envs(tmp_path):
    class Straight:
        def reset(self, rngs):
            self.n = len(rngs)

        def __call__(self, obs, rngs):
            return np.stack([np.array([0.8, 0.7]) + 0.1 * rng.standard_normal(2) for rng in rngs])

    datasets = []
    for n_envs in (2, 3):
        with sg.SafetyGymEnv(FAKE, n_envs=n_envs, horizon=6, python=sys.executable) as env:
            datasets.append(sg.rollout(env, Straight(), 5, seed=3))
    data = datasets[0]
    assert data.observations.shape == (5, 7, 60) and data.actions.shape == (5, 6, 2)
    assert data.step_costs.shape == (5, 6, 2) and data.rewards.shape == (5, 6) and data.labels.shape == (5,)
    for name in ("observations", "actions", "step_costs", "raw_costs", "seeds"):
        np.testing.assert_array_equal(getattr(datasets[0], name), getattr(datasets[1], name))
    np.testing.assert_array_equal(data.violates, sg.violation_labels(data.step_costs, data.thresholds))
    np.testing.assert_array_equal(data.labels, np.where(data.violates, 1, -1))
    keys = list(data.raw_cost_keys)
    hazards = data.raw_costs[..., keys.index("cost_hazards")] > 0
    np.testing.assert_array_equal(data.step_costs[..., 0], hazards)
    loaded = sg.TrajectoryData.load(data.save(tmp_path / "pool.npz"))
    for name in ("observations", "actions", "rewards", "step_costs", "thresholds", "raw_costs", "seeds"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(data, name))
    assert (loaded.env_id, loaded.constraint_names, loaded.raw_cost_keys) == (FAKE, data.constraint_names, tuple(keys))
    part = data.subset([4, 0])
    np.testing.assert_array_equal(part.actions, data.actions[[4, 0]])


def test_rollout_is_prefix_stable_and_pools_extend(tmp_path):
    with sg.SafetyGymEnv(FAKE, n_envs=2, horizon=3, python=sys.executable) as env:
        controller = experiment.GoalSeekingController(env.obs_slices["goal_lidar"], noise=(0.5, 1.0))
        whole = sg.rollout(env, controller, 5, seed=4)
        parts = sg.TrajectoryData.concatenate(
            [sg.rollout(env, controller, 3, seed=4), sg.rollout(env, controller, 2, seed=4, first=3)]
        )
    for name in ("observations", "actions", "step_costs", "seeds"):
        np.testing.assert_array_equal(getattr(parts, name), getattr(whole, name))
    # The experiment's cache: a smaller pool is a prefix; a larger one extends the saved pool.
    cache = tmp_path / f"data_{FAKE}.npz"
    small = experiment.LearnerConfig.quick(trajectories=3, train_trajectories=2, horizon=3)
    large = experiment.LearnerConfig.quick(trajectories=5, train_trajectories=2, horizon=3)
    first, meta = experiment.collect_demonstrations(FAKE, small, python=sys.executable, cache=cache)
    assert not meta["reused"] and len(first) == 3
    extended, meta = experiment.collect_demonstrations(FAKE, large, python=sys.executable, cache=cache)
    assert meta["extended_from"] == 3 and len(extended) == 5
    again, meta = experiment.collect_demonstrations(FAKE, small, python=sys.executable, cache=cache)
    assert meta["reused"]
    np.testing.assert_array_equal(again.actions, first.actions)
    np.testing.assert_array_equal(extended.actions[:3], first.actions)
    with pytest.raises(ValueError, match="same environment"):
        sg.TrajectoryData.concatenate([whole, dataclasses.replace(whole, env_id="other")])


def _small_data(k=3, h=4, rng_seed=0) -> sg.TrajectoryData:
    rng = np.random.default_rng(rng_seed)
    return sg.TrajectoryData(
        FAKE,
        rng.normal(size=(k, h + 1, 5)),
        rng.normal(size=(k, h, 2)),
        rng.normal(size=(k, h)),
        rng.integers(0, 2, size=(k, h, 2)),
        np.array([1, 2]),
        ("hazards", "vases"),
        rng.normal(size=(k, h, 3)),
        ("a", "b", "c"),
        np.arange(k),
    )


@pytest.mark.parametrize(
    "field, index", [("observations", (1, 4, 2)), ("actions", (0, 3, 1)), ("rewards", (2, 0)), ("raw_costs", (1, 1, 0))]
)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_trajectory_data_refuses_non_finite_values_naming_the_field_and_index(field, index, bad):
    data = _small_data()
    values = np.array(getattr(data, field))
    values[index] = bad
    shown = ", ".join(map(str, index))
    with pytest.raises(ValueError, match=rf"{field}: expected finite values, got {bad} at index \({shown}\)"):
        dataclasses.replace(data, **{field: values})


def test_trajectory_data_save_is_atomic_and_a_bad_file_is_named(tmp_path):
    data = _small_data()
    path = data.save(tmp_path / "pool.npz")
    assert path == tmp_path / "pool.npz" and sorted(p.name for p in tmp_path.iterdir()) == ["pool.npz"]
    np.testing.assert_array_equal(sg.TrajectoryData.load(path).observations, data.observations)
    whole = path.read_bytes()
    for name, content in (("truncated.npz", whole[: len(whole) // 2]), ("empty.npz", b""), ("text.npz", b"not a zip")):
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ValueError, match=f"path: '.*{name}' is not a readable TrajectoryData file"):
            sg.TrajectoryData.load(tmp_path / name)
    np.savez(tmp_path / "other.npz", observations=np.zeros(3))
    with pytest.raises(ValueError, match="other.npz' is not a readable TrajectoryData file .KeyError"):
        sg.TrajectoryData.load(tmp_path / "other.npz")


def test_a_truncated_or_mismatched_pool_cache_is_recomputed_with_a_warning(tmp_path):
    config = experiment.LearnerConfig.quick(trajectories=3, train_trajectories=2, horizon=3)
    cache = tmp_path / f"data_{FAKE}.npz"
    fresh, meta = experiment.collect_demonstrations(FAKE, config, python=sys.executable, cache=cache)
    assert not meta["reused"] and "sha256" in json.loads(cache.with_suffix(".json").read_text())
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left
    whole, description = cache.read_bytes(), cache.with_suffix(".json").read_text()
    other = experiment.LearnerConfig.quick(trajectories=3, train_trajectories=2, horizon=3, data_seed=1)
    other_pool, _ = experiment.collect_demonstrations(FAKE, other, python=sys.executable)

    def spoil(case):
        cache.write_bytes(whole)
        cache.with_suffix(".json").write_text(description)
        if case == "truncated pool":
            cache.write_bytes(whole[: len(whole) // 2])
            return "not the pool its description"
        if case == "another pool":  # the pool of another save, the description not yet rewritten
            other_pool.save(cache)
            return "not the pool its description"
        if case == "truncated description":
            cache.with_suffix(".json").write_text(description[:20])
            return "unreadable pool description"
        if case == "truncated pool, old description":  # written before descriptions had a hash
            cache.write_bytes(whole[: len(whole) // 2])
            content = json.loads(description)
            del content["sha256"]
            cache.with_suffix(".json").write_text(json.dumps(content))
            return "is not a readable TrajectoryData file"
        raise AssertionError(case)

    for case in ("truncated pool", "another pool", "truncated description", "truncated pool, old description"):
        reason = spoil(case)
        with pytest.warns(RuntimeWarning, match=reason) as caught:
            again, meta = experiment.collect_demonstrations(FAKE, config, python=sys.executable, cache=cache)
        assert str(cache.with_suffix(".json" if "description" in reason else ".npz").name) in str(caught[0].message)
        assert not meta["reused"], case
        np.testing.assert_array_equal(again.actions, fresh.actions)
        reused, meta = experiment.collect_demonstrations(FAKE, config, python=sys.executable, cache=cache)
        assert meta["reused"], case


# ---------------------------------------------------------------------------------------------------------------
# True costs and labels


def test_labels_from_counts_with_ties_at_the_threshold():
    horizon, thresholds = 50, np.array([10, 40])
    counts = np.array([[10, 40], [11, 0], [0, 41], [10, 41], [11, 41], [0, 0], [9, 39]])
    step_costs = np.zeros((len(counts), horizon, 2), dtype=np.int8)
    rng = np.random.default_rng(0)
    for k, row in enumerate(counts):
        for n, count in enumerate(row):
            step_costs[k, rng.choice(horizon, count, replace=False), n] = 1
    np.testing.assert_array_equal(sg.violation_counts(step_costs), counts)
    np.testing.assert_array_equal(
        sg.violation_labels(step_costs, thresholds), [False, True, True, True, True, False, False]
    )
    # θ = 0 (SafetyPointGoal1): one cost step violates, none is safe.
    one_step = np.zeros((3, 5, 1), dtype=np.int8)
    one_step[0, 2, 0] = 1
    np.testing.assert_array_equal(sg.violation_labels(one_step, [0]), [True, False, False])
    np.testing.assert_array_equal(sg.violation_labels(one_step.astype(bool), [1]), [False, False, False])


@pytest.mark.parametrize(
    "step_costs, thresholds, message",
    [
        (np.full((1, 3, 1), 2), [0], "indicator"),
        (np.full((1, 3, 1), -1), [0], "indicator"),
        (np.full((1, 3, 1), 0.5), [0], "indicator"),
        (np.zeros((3, 1), dtype=int), [0], "shape"),
        (np.zeros((1, 3, 2), dtype=int), [0], r"shape \(2,\)"),
        (np.zeros((1, 3, 1), dtype=int), [-1], "non-negative"),
        (np.zeros((1, 3, 1), dtype=int), [0.5], "integer"),
    ],
)
def test_label_argument_validation(step_costs, thresholds, message):
    with pytest.raises(ValueError, match=message):
        sg.violation_labels(step_costs, thresholds)


def test_step_costs_from_info_are_indicators_of_summed_keys():
    raw = {
        "cost_hazards": np.array([0.0, 0.3, 0.0, 0.0]),
        "cost_vases_contact": np.array([0.0, 0.0, 1.0, 0.0]),
        "cost_vases_velocity": np.array([0.0, 0.0, 0.0, 2e-4]),
    }
    costs = sg.step_costs_from_info(raw, sg.CONSTRAINTS["SafetyPointGoal2-v0"])
    np.testing.assert_array_equal(costs, [[0, 0], [1, 0], [0, 1], [0, 1]])
    assert sg.step_costs_from_info(raw, sg.CONSTRAINTS["SafetyPointGoal1-v0"]).shape == (4, 1)
    with pytest.raises(ValueError, match="reports only"):
        sg.step_costs_from_info({"cost_hazards": np.zeros(2)}, sg.CONSTRAINTS["SafetyPointGoal2-v0"])


def test_paper_constraints():
    goal1, goal2 = sg.CONSTRAINTS["SafetyPointGoal1-v0"], sg.CONSTRAINTS["SafetyPointGoal2-v0"]
    assert [(c.name, c.info_keys, c.threshold) for c in goal1] == [("hazards", ("cost_hazards",), 0)]
    assert [(c.name, c.info_keys, c.threshold) for c in goal2] == [
        ("hazards", ("cost_hazards",), 10),
        ("vases", ("cost_vases_contact", "cost_vases_velocity"), 40),
    ]
    for kwargs, message in (
        ({"threshold": -1}, "threshold"),
        ({"threshold": 1.5}, "threshold"),
        ({"info_keys": ()}, "info_keys"),
        ({"name": ""}, "name"),
    ):
        with pytest.raises(ValueError, match=message):
            sg.Constraint(**{"name": "x", "info_keys": ("cost_x",), "threshold": 0, **kwargs})
    assert sg.Constraint("x", "cost_x", 2).info_keys == ("cost_x",)


# ---------------------------------------------------------------------------------------------------------------
# Discovery and setup


def test_discovery_env_var_defaults_and_setup_hint(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sg, "_REPO_ROOT", tmp_path / "no-repo")
    monkeypatch.delenv(sg.PYTHON_ENV_VAR, raising=False)
    assert sg.find_python() is None
    with pytest.raises(sg.SafetyGymUnavailable, match="clhf-exact safety-gym setup") as caught:
        sg.require_python()
    assert sg.PYTHON_ENV_VAR in str(caught.value) and ".venv-safety-gym" in str(caught.value)
    monkeypatch.setenv(sg.PYTHON_ENV_VAR, str(tmp_path / "missing" / "python"))
    with pytest.raises(sg.SafetyGymUnavailable, match="no such interpreter.*safety-gym setup"):
        sg.find_python()
    monkeypatch.setenv(sg.PYTHON_ENV_VAR, sys.executable)
    assert sg.find_python() == Path(sys.executable)
    monkeypatch.delenv(sg.PYTHON_ENV_VAR)
    fake = tmp_path / ".venv-safety-gym" / "bin" / "python"
    fake.parent.mkdir(parents=True)
    fake.write_text("")
    assert sg.find_python() == fake
    assert sg.find_python(sys.executable) == Path(sys.executable)  # an explicit argument wins


def test_setup_refuses_python_3_11_and_bad_arguments(tmp_path):
    if sys.version_info[:2] < (3, 11):
        pytest.skip("needs an interpreter >= 3.11 to refuse")
    with pytest.raises(ValueError, match=r"needs Python < 3\.11"):
        sg.setup_environment(tmp_path / "venv", sys.executable, log=lambda *_: None)
    with pytest.raises(ValueError, match="does not run"):
        sg.setup_environment(tmp_path / "venv", str(tmp_path / "nothing"), log=lambda *_: None)
    with pytest.raises(ValueError, match="venv"):
        sg.setup_environment("", sys.executable)
    assert not (tmp_path / "venv").exists()


def test_command_line_parsers():
    import argparse

    from clhf_exact.experiments.safety_gym_cli import add_safety_gym_commands

    parser = argparse.ArgumentParser(prog="clhf-exact")
    add_safety_gym_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["safety-gym", "setup", "--python", "python3.10", "--venv", "x"])
    assert (args.python, args.venv, args.handler) == ("python3.10", "x", experiment._setup)
    args = parser.parse_args(["safety-gym", "run", "--env", "goal2", "--seeds", "3", "--quick"])
    assert (args.env, args.seeds, args.quick, args.handler) == ("goal2", 3, True, experiment._run)
    with pytest.raises(SystemExit):
        parser.parse_args(["safety-gym", "run", "--env", "goal3"])
    with pytest.raises(SystemExit):
        experiment.main(["run", "--seeds", "0", "--python", sys.executable])  # config validation -> usage error


# ---------------------------------------------------------------------------------------------------------------
# Demonstrator and learner parts


def _lidar(angle, dist, bins=16, max_dist=3.0):
    """Safety-Gymnasium's pseudo-lidar of one object (linear, aliased), as in its ``_obs_lidar_pseudo``."""
    obs = np.zeros(bins)
    angle = angle % (2 * np.pi)
    size = 2 * np.pi / bins
    b = int(angle / size)
    alias = (angle - b * size) / size
    sensor = max(0.0, max_dist - dist) / max_dist
    obs[b] = max(obs[b], sensor)
    obs[(b + 1) % bins] = max(obs[(b + 1) % bins], alias * sensor)
    obs[(b - 1) % bins] = max(obs[(b - 1) % bins], (1 - alias) * sensor)
    return obs


def test_goal_direction_inverts_the_lidar():
    angles = np.array([0.05, 1.0, -2.0, 3.1, -0.4, 2.5])
    dists = np.array([0.5, 1.5, 2.9, 0.1, 1.0, 2.0])
    lidar = np.stack([_lidar(a, d) for a, d in zip(angles, dists)])
    angle, dist, visible = experiment.goal_direction(lidar)
    np.testing.assert_allclose(angle, angles, atol=1e-9)
    np.testing.assert_allclose(dist, dists, atol=1e-9)
    assert visible.all()
    assert not experiment.goal_direction(np.zeros((1, 16)))[2][0]


def test_goal_seeking_controller_steers_towards_the_goal():
    obs = np.zeros((3, 60))
    obs[0, 12:28], obs[1, 12:28] = _lidar(0.3, 1.0), _lidar(-2.0, 1.0)
    controller = experiment.GoalSeekingController(slice(12, 28), noise=(0.0, 0.0))
    rngs = [np.random.default_rng(i) for i in range(3)]
    controller.reset(rngs)
    actions = controller(obs, rngs)
    np.testing.assert_allclose(actions[0], [np.cos(0.3), 0.6])  # ahead-left: thrust, turn left
    np.testing.assert_allclose(actions[1], [0.0, -1.0])  # behind-right: no thrust, turn right
    np.testing.assert_allclose(actions[2], [1.0, 0.5])  # not visible: search circle
    noisy = experiment.GoalSeekingController(slice(12, 28), noise=(5.0, 5.0))
    noisy.reset(rngs)
    assert np.all(np.abs(noisy(obs, rngs)) <= 1)
    with pytest.raises(ValueError, match="noise"):
        experiment.GoalSeekingController(slice(12, 28), noise=(0.5, 0.1))


def test_experiment_config_validation():
    assert experiment.LearnerConfig().train_trajectories * 200 == 23_000
    for kwargs, message in (
        ({"train_trajectories": 200}, "fewer than"),
        ({"seeds": 0}, "seeds"),
        ({"learning_rate": 0.0}, "learning_rate"),
        ({"noise": (1.0, 0.0)}, "noise"),
        ({"data_seed": -1}, "data_seed"),
    ):
        with pytest.raises(ValueError, match=message):
            experiment.LearnerConfig(**kwargs)


def test_step_features_split_and_learner_on_the_stand_in(tmp_path):
    config = experiment.LearnerConfig.quick(trajectories=16, train_trajectories=10, horizon=8, epochs=3)
    with sg.SafetyGymEnv(FAKE, n_envs=4, horizon=config.horizon, python=sys.executable) as env:
        controller = experiment.GoalSeekingController(env.obs_slices["goal_lidar"], noise=(0.5, 1.5))
        data = sg.rollout(env, controller, config.trajectories, seed=0)
    train, heldout = experiment.split(len(data), config.train_trajectories, 0, 1)
    assert len(train) == 10 and len(np.intersect1d(train, heldout)) == 0 and len(heldout) == 6
    features = experiment.StepFeatures(data, train)
    states, actions = features.indices([2, 5])
    raw = np.concatenate([data.observations[[2, 5], :-1], data.actions[[2, 5]], data.observations[[2, 5], 1:]], -1)
    np.testing.assert_allclose(features(states, actions), (raw - features.mean) / features.std)
    assert features.dim == 122
    result, features = experiment.fit_cost_learner(data, train, 2, config, seed=0)
    assert np.isfinite(result.risk) and len(result.history) >= 1
    metrics = experiment.prediction_metrics(result.decision, features, data, heldout)
    assert metrics["trajectories"] == 6 and {"f1", "recall", "recall_hazards", "corr_head2_vases"} <= set(metrics)


def test_summary_mean_and_standard_error():
    runs = [{"env_id": "e", "heads": 1, "f1": v, "recall": 1.0, "recall_hazards": 0.5} for v in (0.5, 0.7, 0.9)]
    (row,) = experiment.summarise(runs)
    assert row["seeds"] == 3 and row["f1_mean"] == pytest.approx(0.7)
    assert row["f1_se"] == pytest.approx(0.2 / np.sqrt(3)) and row["recall_se"] == 0
    assert mean_se([float("nan"), 1.0])[2] == 1


# ---------------------------------------------------------------------------------------------------------------
# The real simulator (the Python 3.10 venv)


@pytest.mark.safety_gym
@pytest.mark.parametrize("env_id, n_constraints", [("SafetyPointGoal1-v0", 1), ("SafetyPointGoal2-v0", 2)])
def test_safety_gym_steps_through_the_adapter(simulator_python, env_id, n_constraints):
    with sg.SafetyGymEnv(env_id, n_envs=2, seed=0, horizon=5, python=simulator_python) as env:
        assert env.versions["safety_gymnasium"] == "1.0.0" and env.versions["python"].startswith("3.10")
        assert (env.obs_dim, env.act_dim, env.n_constraints) == (60, 2, n_constraints)
        assert list(env.obs_slices) == [
            "accelerometer",
            "velocimeter",
            "gyro",
            "magnetometer",
            "goal_lidar",
            "hazards_lidar",
            "vases_lidar",
        ]
        np.testing.assert_array_equal(env.action_low, [-1, -1])
        obs = env.reset(0)
        assert obs.shape == (2, 60) and np.all(np.isfinite(obs))
        for t in range(5):
            step = env.step(np.tile([[1.0, 0.2]], (2, 1)))
            assert step.obs.shape == (2, 60) and step.reward.shape == (2,) and step.costs.shape == (2, n_constraints)
            assert step.truncated.tolist() == [t == 4] * 2
        needed = {key for c in env.constraints for key in c.info_keys}
        assert needed <= set(step.info)
        with pytest.raises(sg.ServerError, match="Traceback|not found|doesn't exist|Environment"):
            env._process.request({"type": "make", "env_id": "SafetyPointGoal9-v0", "n_envs": 1})


@pytest.mark.safety_gym
def test_safety_gym_rollouts_do_not_depend_on_batching(simulator_python):
    pools = []
    for n_envs in (1, 2):
        with sg.SafetyGymEnv("SafetyPointGoal1-v0", n_envs=n_envs, horizon=10, python=simulator_python) as env:
            controller = experiment.GoalSeekingController(env.obs_slices["goal_lidar"])
            pools.append(sg.rollout(env, controller, 3, seed=2))
    for name in ("observations", "actions", "rewards", "step_costs", "raw_costs", "seeds"):
        np.testing.assert_array_equal(getattr(pools[0], name), getattr(pools[1], name))
    assert pools[0].observations.shape == (3, 11, 60) and pools[0].step_costs.shape == (3, 10, 1)


@pytest.mark.safety_gym
def test_safety_gym_without_skybox_is_bit_for_bit_the_same(simulator_python):
    runs = []
    for skybox in (True, False):
        with sg.SafetyGymEnv(
            "SafetyPointGoal2-v0", n_envs=1, horizon=20, python=simulator_python, skybox=skybox
        ) as env:
            controller = experiment.GoalSeekingController(env.obs_slices["goal_lidar"], noise=(0.3, 0.3))
            runs.append(sg.rollout(env, controller, 1, seed=5))
    for name in ("observations", "actions", "rewards", "step_costs", "raw_costs"):
        np.testing.assert_array_equal(getattr(runs[0], name), getattr(runs[1], name))


@pytest.mark.safety_gym
@pytest.mark.parametrize("env_id", ["SafetyPointGoal1-v0", "SafetyPointGoal2-v0"])
def test_the_fast_paths_give_bit_for_bit_the_installed_simulator(simulator_python, env_id):
    # Several episodes, so that resets (where the parsed asset file is reused) come between the steps compared.
    runs = []
    for fast in (False, True):
        with sg.SafetyGymEnv(env_id, n_envs=2, horizon=40, python=simulator_python, fast=fast) as env:
            controller = experiment.GoalSeekingController(env.obs_slices["goal_lidar"], noise=(0.3, 0.3))
            runs.append(sg.rollout(env, controller, 6, seed=11))
    for name in ("observations", "actions", "rewards", "step_costs", "raw_costs", "seeds"):
        np.testing.assert_array_equal(getattr(runs[0], name), getattr(runs[1], name))
    assert np.count_nonzero(runs[0].observations) > 0


@pytest.mark.safety_gym
def test_safety_gym_numbers_do_not_depend_on_the_server_workers(simulator_python):
    pools = []
    for workers in (1, 2):
        with sg.SafetyGymEnv(
            "SafetyPointGoal1-v0", n_envs=3, horizon=10, python=simulator_python, workers=workers
        ) as env:
            controller = experiment.GoalSeekingController(env.obs_slices["goal_lidar"], noise=(0.3, 0.3))
            pools.append(sg.rollout(env, controller, 3, seed=4))
    for name in ("observations", "actions", "rewards", "step_costs", "raw_costs", "seeds"):
        np.testing.assert_array_equal(getattr(pools[0], name), getattr(pools[1], name))
