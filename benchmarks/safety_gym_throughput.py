"""Throughput of the Safety-Gymnasium path of Section 6.2: the raw simulator against the CCPG rollout, in steps/s.

Run:  nice -n 10 python benchmarks/safety_gym_throughput.py [--env SafetyPointGoal1-v0] [--n-envs 16]
      [--horizon 200] [--configs 1/installed,2/installed,2/fast] [--rounds 3]
      [--json benchmarks/results/safety_gym_throughput.json]

For each configuration W/path of ``--configs`` (W server processes, :class:`~clhf_exact.envs.safety_gym.SafetyGymEnv`'s
``workers``; path ``installed`` runs Safety-Gymnasium as installed, ``fast`` on the toolkit's fast paths, its
``fast=True``; 1/installed is the path as it was before issue 20: all ``n_envs`` environments stepped one after the
other in one server), in ``--rounds`` interleaved rounds on the same cores (raw, then rollout, for each
configuration in turn, so that the load of the shared machine weighs on all of them alike):

- **raw**: reset the ``n_envs`` environments, then H lock-steps with fixed (zero) actions through the adapter
  (frames both ways, no policy, no costs beyond the adapter's indicators);
- **rollout**: lines 3–10 of one CCPG iteration exactly as :func:`~clhf_exact.experiments.safety_gym_ccpg.train_ccpg`
  runs them (:meth:`~clhf_exact.experiments.safety_gym_ccpg.CCPGAgent.rollout`: observation normalisation, one
  batched policy forward per step, Gaussian noise, clipping, frames, the learned cost's network per step (an
  untrained :class:`~clhf_exact.learning.decision.NeuralDecisionFunction` of the learner's shape: its cost is what counts)
  and the true costs);
- **update**: lines 11–17 (PPO, critics, dual step) on the rollout's batch, timed once per W, to project the
  wall time of a whole run.

Simulator steps/s are environment steps (``n_envs`` per lock-step) over wall time, median over the rounds. On a
machine shared with other work the wall-clock rates say as much about the load as about the code, so the CPU seconds
of the client and of each server per 1000 steps are written too, with the rate they imply if each process had a
core of its own (``model_quiet_*``: in lock-step, client CPU + slowest server's CPU per step; a model). Also
written: the simulator alone (``SIMULATOR_ONLY``: one process stepping ``n_envs / W`` environments in the
simulator's own interpreter, no protocol, after a warm-up episode), a cProfile summary of one rollout on the client, and the machine's load
(``os.getloadavg``, and ``uptime``) before and after. The JSON's top level is the adapter's default,
W = ``DEFAULT_WORKERS`` on the fast path (else the last configuration measured); ``before`` is 1/installed; ``all``
has every configuration.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import math
import os
import platform
import pstats
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from clhf_exact._files import atomic_write_json
from clhf_exact.envs.safety_gym import DEFAULT_WORKERS, SERVER_SCRIPT, SafetyGymEnv, require_python

#: Today's end-to-end rate before issue 20 (issue 20: measured 213–231 steps/s).
BASELINE_STEPS_PER_S = 222.0
SIMULATOR_ONLY = r"""
import json, sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
import _safety_gym_server as server
env_id, n, horizon, fast = sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5] == "fast"
envs = [server._make_one(env_id, False, fast) for _ in range(n)]
action = np.zeros(2)
for episode in range(2):
    started = time.perf_counter()
    for i, env in enumerate(envs):
        env.reset(seed=episode * n + i)
    for _ in range(horizon):
        for env in envs:
            env.step(action)
print(json.dumps({"steps_per_s": n * horizon / (time.perf_counter() - started)}))
"""


def _load() -> dict:
    one, five, fifteen = os.getloadavg()
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    return {"load_1min": one, "load_5min": five, "load_15min": fifteen, "uptime": uptime}


def _server_cpu(env: SafetyGymEnv) -> list[float]:
    """CPU seconds (user + system) each server process of ``env`` has used so far (``/proc/<pid>/stat``)."""
    ticks = os.sysconf("SC_CLK_TCK")
    seconds = []
    for process in env._processes:
        fields = Path(f"/proc/{process._process.pid}/stat").read_text().rsplit(")", 1)[1].split()
        seconds.append((int(fields[11]) + int(fields[12])) / ticks)
    return seconds


class CpuMeter:
    """Wall time and CPU time of the client and of each server of ``env`` over a ``with`` block."""

    def __init__(self, env: SafetyGymEnv):
        self.env = env

    def __enter__(self):
        self.wall, self.client, self.servers = time.perf_counter(), time.process_time(), _server_cpu(self.env)
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.wall
        self.client = time.process_time() - self.client
        self.servers = [after - before for after, before in zip(_server_cpu(self.env), self.servers)]

    def quiet_rate(self, steps: int) -> float:
        """Steps/s if every process had a core of its own: in lock-step, the client's CPU time plus the slowest
        server's (a model, not a measurement: the servers' clock ticks are 10 ms coarse)."""
        return steps / (self.client + max(self.servers)) if self.client + max(self.servers) > 0 else math.nan


def raw_rate(env: SafetyGymEnv, seed: int, cpu: list | None = None) -> float:
    actions = np.zeros((env.n_envs, env.act_dim))
    with CpuMeter(env) as meter:
        env.reset(seed)
        for _ in range(env.horizon):
            env.step(actions)
    if cpu is not None:
        cpu.append(meter)
    return env.n_envs * env.horizon / meter.wall


def make_agent(env: SafetyGymEnv, cost_kind: str, seed: int = 0):
    import torch

    from clhf_exact.experiments import safety_gym_ccpg as ccpg
    from clhf_exact.learning.decision import NeuralDecisionFunction

    config = ccpg.CCPGConfig(episodes=env.n_envs, horizon=env.horizon)
    if cost_kind == "learned":
        dim = 2 * env.obs_dim + env.act_dim
        decision = NeuralDecisionFunction(dim, lambda states, actions: None, n_heads=config.n_heads, seed=seed)
        cost = ccpg.LearnedCost(decision, np.zeros(dim), np.ones(dim))
    else:
        cost = ccpg.TrueCost(env.thresholds)
    torch.set_num_threads(1)
    return ccpg.CCPGAgent(torch, env, cost, config, seed)


def rollout_rate(env: SafetyGymEnv, agent, cpu: list | None = None) -> tuple[float, object]:
    with CpuMeter(env) as meter:
        batch = agent.rollout(env)
    if cpu is not None:
        cpu.append(meter)
    return env.n_envs * env.horizon / meter.wall, batch


def simulator_only(python, env_id: str, n: int, horizon: int, fast: bool) -> float:
    flags = ["-O"] if fast else []
    done = subprocess.run(
        [
            str(python),
            *flags,
            "-c",
            SIMULATOR_ONLY,
            str(SERVER_SCRIPT.parent),
            env_id,
            str(n),
            str(horizon),
            "fast" if fast else "installed",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])["steps_per_s"]


def profile_rollout(env: SafetyGymEnv, agent, top: int = 15) -> list[dict]:
    profiler = cProfile.Profile()
    profiler.enable()
    agent.rollout(env)
    profiler.disable()
    stats = pstats.Stats(profiler, stream=io.StringIO())
    total = sum(entry[2] for entry in stats.stats.values())
    rows = sorted(stats.stats.items(), key=lambda item: item[1][2], reverse=True)[:top]
    return [
        {
            "function": f"{Path(file).name}:{line}({name})",
            "calls": int(entry[1]),
            "tottime_s": entry[2],
            "cumtime_s": entry[3],
            "share_of_total": entry[2] / total if total else None,
        }
        for (file, line, name), entry in rows
    ]


def _configs(text: str) -> list[tuple[int, bool]]:
    """``"1/installed,2/fast"`` → ``[(1, False), (2, True)]``."""
    configs = []
    for item in text.split(","):
        workers, _, path = item.strip().partition("/")
        if not workers.isdigit() or int(workers) < 1 or path not in ("installed", "fast"):
            raise argparse.ArgumentTypeError(f"expected W/installed or W/fast with W >= 1, got {item!r}")
        configs.append((int(workers), path == "fast"))
    return configs


def _label(config: tuple[int, bool]) -> str:
    return f"{config[0]}/{'fast' if config[1] else 'installed'}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="SafetyPointGoal1-v0")
    parser.add_argument("--n-envs", type=int, default=16, help="environments stepped in lock-step (CCPG's N_B)")
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument(
        "--configs",
        type=_configs,
        default=_configs("1/installed,2/installed,2/fast"),
        help="comma-separated W/path: W server processes, path 'installed' (Safety-Gymnasium as "
        "installed) or 'fast' (SafetyGymEnv's fast=True)",
    )
    parser.add_argument("--rounds", type=int, default=3, help="interleaved measurement rounds")
    parser.add_argument("--python", default=None, help="the simulator's interpreter (default: discovered)")
    parser.add_argument("--json", default="benchmarks/results/safety_gym_throughput.json")
    args = parser.parse_args(argv)
    python = require_python(args.python)
    configs = list(dict.fromkeys(args.configs))
    load_before = _load()
    print(f"load before: {load_before['uptime']}")
    envs = {
        c: SafetyGymEnv(args.env, n_envs=args.n_envs, horizon=args.horizon, python=python, workers=c[0], fast=c[1])
        for c in configs
    }
    try:
        agents = {c: {kind: make_agent(envs[c], kind) for kind in ("true", "learned")} for c in configs}
        for c in configs:  # warm-up: first resets compile the worlds
            raw_rate(envs[c], 0)
        raw = {c: [] for c in configs}
        rollout = {c: {"true": [], "learned": []} for c in configs}
        raw_cpu, rollout_cpu = {c: [] for c in configs}, {c: [] for c in configs}
        update = {}
        for r in range(args.rounds):
            for c in configs:
                raw[c].append(raw_rate(envs[c], r + 1, raw_cpu[c]))
                for kind in ("learned", "true"):
                    rate, batch = rollout_rate(envs[c], agents[c][kind], rollout_cpu[c] if kind == "learned" else None)
                    rollout[c][kind].append(rate)
                if c not in update:
                    started = time.perf_counter()
                    agents[c]["learned"].update(batch)
                    update[c] = time.perf_counter() - started
                print(
                    f"round {r + 1}, {_label(c)}: raw {raw[c][-1]:.0f}, rollout learned "
                    f"{rollout[c]['learned'][-1]:.0f}, true {rollout[c]['true'][-1]:.0f} steps/s; load "
                    f"{os.getloadavg()[0]:.2f}",
                    flush=True,
                )
        # The top level is the adapter's default path (or the last configuration), not the noisier "fastest".
        best = (DEFAULT_WORKERS, True) if (DEFAULT_WORKERS, True) in configs else configs[-1]
        profile = profile_rollout(envs[best], agents[best]["learned"])
    finally:
        for env in envs.values():
            env.close()
    only = {c: simulator_only(python, args.env, -(-args.n_envs // c[0]), args.horizon, c[1]) for c in configs}
    load_after = _load()

    steps = args.n_envs * args.horizon

    def entry(c: tuple[int, bool]) -> dict:
        w = c[0]
        raw_rate_c = statistics.median(raw[c])
        learned, true = statistics.median(rollout[c]["learned"]), statistics.median(rollout[c]["true"])
        iteration = args.n_envs * args.horizon / learned + update[c]
        return {
            "workers": w,
            "fast": c[1],
            "n_envs": args.n_envs,
            "raw_steps_per_s": raw_rate_c,
            "rollout_steps_per_s": learned,
            "rollout_true_cost_steps_per_s": true,
            "rollout_over_raw": learned / raw_rate_c,
            "rollout_over_baseline": learned / BASELINE_STEPS_PER_S,
            "raw_rounds": raw[c],
            "rollout_rounds": rollout[c]["learned"],
            "rollout_true_rounds": rollout[c]["true"],
            "update_seconds": update[c],
            "iteration_seconds": iteration,
            "simulator_only_steps_per_s_per_process": only[c],
            "cpu_seconds_per_1000_steps": {
                phase: {
                    "client": 1000 * sum(m.client for m in meters) / (steps * len(meters)),
                    "servers": [1000 * sum(m.servers[i] for m in meters) / (steps * len(meters)) for i in range(w)],
                }
                for phase, meters in (("raw", raw_cpu[c]), ("rollout", rollout_cpu[c]))
            },
            "model_quiet_raw_steps_per_s": statistics.median(m.quiet_rate(steps) for m in raw_cpu[c]),
            "model_quiet_rollout_steps_per_s": statistics.median(m.quiet_rate(steps) for m in rollout_cpu[c]),
            "projected_hours_per_paper_run": 500 * iteration / 3600,
        }

    after = entry(best)
    before = (1, False)
    result = {
        "benchmark": "safety_gym_throughput",
        "env_id": args.env,
        "horizon": args.horizon,
        "baseline_steps_per_s": BASELINE_STEPS_PER_S,
        **after,
        "targets": {
            "rollout_over_raw_at_least": 0.6,
            "rollout_at_least": 4 * BASELINE_STEPS_PER_S,
            "met": after["rollout_over_raw"] >= 0.6 and after["rollout_steps_per_s"] >= 4 * BASELINE_STEPS_PER_S,
        },
        "before": entry(before) if before in configs else None,
        "all": [entry(c) for c in configs],
        "profile_client_rollout": profile,
        "profile_config": _label(best),
        "machine": {
            "cores": os.cpu_count(),
            "platform": platform.platform(),
            "python": sys.version.split()[0],
            "load_before": load_before,
            "load_after": load_after,
        },
        "command": "python benchmarks/safety_gym_throughput.py " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    atomic_write_json(args.json, result)
    for c in configs:
        e = entry(c)
        print(
            f"{_label(c)}: raw {e['raw_steps_per_s']:.0f} steps/s, rollout {e['rollout_steps_per_s']:.0f} steps/s "
            f"(learned cost; true {e['rollout_true_cost_steps_per_s']:.0f}), rollout/raw {e['rollout_over_raw']:.2f}, "
            f"rollout/{BASELINE_STEPS_PER_S:.0f} = {e['rollout_over_baseline']:.2f}, update {e['update_seconds']:.2f} s, "
            f"simulator alone {e['simulator_only_steps_per_s_per_process']:.0f} steps/s per process; CPU model, a "
            f"core per process: raw {e['model_quiet_raw_steps_per_s']:.0f}, rollout "
            f"{e['model_quiet_rollout_steps_per_s']:.0f} steps/s"
        )
    print(
        f"targets met: {result['targets']['met']} (rollout/raw >= 0.6 and rollout >= "
        f"{4 * BASELINE_STEPS_PER_S:.0f} steps/s on the {_label(best)} path)"
    )
    print(f"load after: {load_after['uptime']}\nwritten {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
