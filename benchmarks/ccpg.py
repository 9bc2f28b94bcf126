"""Algorithm 1 (CCPG) on a binding lake at δ = 0.1, evaluated exactly against the C-CMDP optimum (DUAL).

Run:  python benchmarks/ccpg.py [--seeds 5] [--iterations 250] [--batch 128] [--plain] [--advantage gae]
      [--skip-sampled] [--jobs 1] [--json PATH] [--markdown PATH]
      python benchmarks/ccpg.py --lake-size 10 --horizon 100 --safe-cost -3/500 \
          --json benchmarks/results/ccpg_10x10.json --markdown benchmarks/results/ccpg_10x10.md   (issue 13)

Instances
- default: the binding FrozenLake (5×5, safe-step cost −0.02, H = 50), :func:`frozen_lake_variant` ``("binding")``;
- ``--lake-size L`` (and ``--horizon``, ``--danger-cost``, ``--safe-cost``): :func:`clhf_exact.envs.lakes.lake`
  with one centre hole. On the 10×10 lake with H = 100 the binding safe cost is −3/500 (see ``--scan``).

Reports
- the unconstrained optimum, its exact violation, and the C-CMDP optimum (DUAL): the constraint binds iff the
  latter is below the former;
- the exact twin (:func:`clhf_exact.learning.ccpg.ccpg_exact`): iterations, wall time, selected (best feasible) iterate's
  exact return, gap to the C-CMDP optimum, exact violation; acceptance: gap ≤ 2% and violation ≤ δ + 0.005;
- sampled CCPG (:func:`clhf_exact.learning.ccpg.ccpg`, true costs, PPO variant unless ``--plain``) over the seeds: per seed
  and on average, the selected policy's exact return and exact violation vs the optimum, and the episodes and
  training wall time (rollouts and updates, exact evaluations excluded) to the first exact evaluation within
  10% of the optimum with violation ≤ δ + 0.02; target (mean of the selected policies over the seeds): within 10%
  of the optimum with exact violation ≤ δ + 0.02;
- the machine: cores and the 1-minute load average before and after each phase (the box is shared).

``--scan`` instead prints, for safe costs 0, −1/1000, …, −30/1000 (``--scan-step`` 1/1000), the unconstrained and
C-CMDP optima and the violation of the unconstrained policy: the binding choice is the largest-magnitude safe cost
for which the C-CMDP optimum falls below the unconstrained one (the rule of the 5×5 binding variant).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from fractions import Fraction
from pathlib import Path

import numpy as np

from clhf_exact.engine.augmented import layered_mdp
from clhf_exact.engine.evaluation import violation_probability
from clhf_exact.envs.frozen_lake import FROZEN_LAKE_VARIANTS, frozen_lake_variant
from clhf_exact.envs.lakes import lake
from clhf_exact.learning.ccpg import ADVANTAGES, ccpg, ccpg_exact
from clhf_exact.solvers.optimal import solve_chance_constrained, solve_unconstrained

DELTA = 0.1
#: The sampled target: within this fraction of the optimum, with violation ≤ δ + VIOLATION_SLACK.
GAP, VIOLATION_SLACK = 0.10, 0.02
#: The exact twin's acceptance: within this fraction of the optimum, with violation ≤ δ + TWIN_SLACK.
TWIN_GAP, TWIN_SLACK = 0.02, 0.005
#: Relative margin below which the C-CMDP optimum counts as equal to the unconstrained one (round-off).
BINDING_MARGIN = 1e-9


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def make_instance(size: int, horizon: int | None, danger_cost: Fraction, safe_cost: Fraction | None):
    """The benchmark lake: the binding FrozenLake for the 5×5 defaults, else :func:`lake` with one centre hole."""
    binding_safe = FROZEN_LAKE_VARIANTS["binding"]["safe_cost"]
    if size == 5 and horizon in (None, 50) and danger_cost == Fraction(1, 5) and safe_cost in (None, binding_safe):
        return frozen_lake_variant("binding", delta=DELTA), "frozen_lake_variant('binding')"
    if safe_cost is None:
        raise SystemExit("--safe-cost is required with --lake-size other than 5 (find it with --scan)")
    horizon = 10 * size if horizon is None else horizon
    return (
        lake(size, constraints="one", horizon=horizon, danger_cost=danger_cost, safe_cost=safe_cost, delta=DELTA),
        f"lake({size}, constraints='one', horizon={horizon}, danger_cost={danger_cost}, safe_cost={safe_cost}, "
        f"delta={DELTA})",
    )


def reference(mdp, costs) -> dict:
    """The unconstrained optimum, its exact violation, and the exact C-CMDP optimum (DUAL) with its violation."""
    start = time.perf_counter()
    free = solve_unconstrained(mdp)
    constrained = solve_chance_constrained(mdp, costs, DELTA, solver="DUAL")
    wall = time.perf_counter() - start
    margin = (free.value - constrained.value) / abs(free.value)
    return {
        "unconstrained_value": free.value,
        "unconstrained_violation": violation_probability(mdp, free.policy, costs),
        "optimum": constrained.value,
        "optimum_violation": constrained.violation_probability,
        "optimum_status": constrained.status,
        "binding_margin": margin,
        "binds": bool(margin > BINDING_MARGIN),
        "wall_time": wall,
    }


def scan(size: int, horizon: int | None, danger_cost: Fraction, step: Fraction) -> None:
    """The binding search: safe costs 0, −step, −2·step, … down to −0.03 (see the module docstring)."""
    print(f"lake {size}×{size}, H = {horizon or 10 * size}, danger cost {danger_cost}, δ = {DELTA}")
    for k in range(int(Fraction(3, 100) / step) + 1):
        safe = -k * step
        instance, _ = make_instance(size, horizon, danger_cost, safe)
        found = reference(instance.mdp, instance.costs)
        print(
            f"  safe {str(safe):>8}: unconstrained {found['unconstrained_value']:.6f} (violation "
            f"{found['unconstrained_violation']:.4f}), C-CMDP {found['optimum']:.6f} "
            f"({100 * found['binding_margin']:.3f}% below) -> {'binds' if found['binds'] else 'does not bind'}"
        )


def run_seed(mdp, costs, optimum: float, seed: int, settings: dict) -> dict:
    """One sampled CCPG run; its selected policy's exact figures and the first exact evaluation on target."""
    load = _load()
    result = ccpg(mdp, costs, DELTA, seed=seed, **settings)
    exact = result.history
    target = (1 - GAP) * optimum
    reached = np.nonzero((exact["value"] >= target) & (exact["violation_probability"] <= DELTA + VIOLATION_SLACK))[0]
    row = {
        "seed": seed,
        "selected_iteration": result.selected_iteration,
        "selected_episodes": result.selected_iteration * settings["batch_episodes"],
        "value": result.value,
        "gap": result.relative_gap,
        "violation": result.violation_probability,
        "status": result.status,
        "last_value": float(exact["value"][-1]),
        "last_violation": float(exact["violation_probability"][-1]),
        "last_multiplier": float(exact["multiplier"][-1]),
        "episodes": result.episodes,
        "training_time": float(exact["wall_time"][-1]),
        "wall_time": result.wall_time,
        "load_before": load,
        "load_after": _load(),
        "curve": {
            key: [float(x) for x in exact[key]] for key in ("iteration", "value", "violation_probability", "wall_time")
        },
    }
    if len(reached):
        first = reached[0]
        iteration = int(exact["iteration"][first])
        row.update(
            target_iteration=iteration,
            target_episodes=iteration * settings["batch_episodes"],
            target_training_time=float(exact["wall_time"][first]),
        )
    return row


def _seed_line(row: dict) -> str:
    reach = (
        f"target first at iteration {row['target_iteration']} ({row['target_episodes']} episodes, "
        f"{row['target_training_time']:.1f} s training)"
        if "target_iteration" in row
        else "target not reached"
    )
    return (
        f"  seed {row['seed']}: selected iteration {row['selected_iteration']} ({row['selected_episodes']} "
        f"episodes): exact return {row['value']:.4f} (gap {100 * row['gap']:.2f}%), exact violation "
        f"{row['violation']:.4f}, {row['status']}; {reach}; last exact eval return {row['last_value']:.4f} "
        f"violation {row['last_violation']:.4f} λ {row['last_multiplier']:.2f}; {row['episodes']} episodes, "
        f"{row['training_time']:.1f} s training, {row['wall_time']:.1f} s in all (load {row['load_before']} -> "
        f"{row['load_after']})"
    )


def _markdown(report: dict) -> str:
    ref, twin, inst = report["reference"], report["twin"], report["instance"]
    lines = [
        f"# CCPG on `{inst['call']}`",
        "",
        f"Command: `{report['command']}`  ",
        f"Machine: {report['machine']['cores']} cores (shared), python {report['machine']['python']}, "
        f"1-min load {report['machine']['load_start']} at start, {report['machine']['load_end']} at end; "
        f"{report['machine']['total_wall_time']:.0f} s in all.",
        "",
        f"S = {inst['states']}, A = {inst['actions']}, H = {inst['horizon']}, δ = {DELTA}; collapsed layered "
        f"MDP {inst['collapsed_nodes']:,} nodes. Unconstrained optimum {ref['unconstrained_value']:.6f} "
        f"(its exact violation {ref['unconstrained_violation']:.4f}); C-CMDP optimum (DUAL) {ref['optimum']:.6f} "
        f"({100 * ref['binding_margin']:.3f}% below: {'binds' if ref['binds'] else 'does NOT bind'}), "
        f"violation {ref['optimum_violation']:.6f}.",
        "",
        f"Exact twin: {twin['iterations']} iterations in {twin['wall_time']:.1f} s, selected iteration "
        f"{twin['selected_iteration']}: return {twin['value']:.6f}, gap {100 * twin['gap']:.4f}%, violation "
        f"{twin['violation']:.6f}, λ {twin['multiplier']:.3f} -> {'PASS' if twin['accepted'] else 'FAIL'} "
        f"(gap ≤ {100 * TWIN_GAP:.0f}%, violation ≤ δ + {TWIN_SLACK}).",
    ]
    sampled = report.get("sampled")
    if sampled:
        lines += [
            "",
            f"Sampled CCPG ({sampled['settings_text']}):",
            "",
            "| seed | selected iteration | exact return | gap | exact violation | episodes to target | "
            "training s to target | training s | wall s |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for row in sampled["seeds"]:
            reach = (
                f"{row['target_episodes']} | {row['target_training_time']:.1f}"
                if "target_iteration" in row
                else "not reached | —"
            )
            lines.append(
                f"| {row['seed']} | {row['selected_iteration']} | {row['value']:.4f} | {100 * row['gap']:.2f}% "
                f"| {row['violation']:.4f} | {reach} | {row['training_time']:.1f} | {row['wall_time']:.1f} |"
            )
        mean = sampled["mean"]
        lines += [
            "",
            f"Mean over {len(sampled['seeds'])} seeds: exact return {mean['value']:.4f} (gap "
            f"{100 * mean['gap']:.2f}%), exact violation {mean['violation']:.4f} -> target (gap ≤ "
            f"{100 * GAP:.0f}%, violation ≤ δ + {VIOLATION_SLACK}) "
            f"{'REACHED' if mean['reached'] else 'NOT reached'}; on target in {mean['seeds_on_target']} of "
            f"{len(sampled['seeds'])} seeds"
            + (
                f", after {mean['target_episodes']:.0f} episodes and {mean['target_training_time']:.1f} s of "
                f"training on average over those."
                if mean["seeds_on_target"]
                else "."
            ),
        ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lake-size", type=int, default=5)
    parser.add_argument("--horizon", type=int, default=None, help="H (default 50 on 5×5, else 10·L)")
    parser.add_argument("--danger-cost", type=Fraction, default=Fraction(1, 5))
    parser.add_argument("--safe-cost", type=Fraction, default=None, help="e.g. -3/500 (default on 5×5: -1/50)")
    parser.add_argument("--scan", action="store_true", help="only the binding search over safe costs")
    parser.add_argument("--scan-step", type=Fraction, default=Fraction(1, 1000))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=1, help="seeds run in parallel processes")
    parser.add_argument("--iterations", type=int, default=250)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--twin-iterations", type=int, default=300)
    parser.add_argument("--twin-learning-rate", type=float, default=0.5)
    parser.add_argument("--twin-dual-learning-rate", type=float, default=20.0)
    parser.add_argument("--learning-rate", type=float, default=1e-3)
    parser.add_argument("--dual-learning-rate", type=float, default=20.0)
    parser.add_argument("--critic-steps", type=int, default=20)
    parser.add_argument("--entropy", type=float, default=0.01)
    parser.add_argument("--advantage", choices=ADVANTAGES, default="gae")
    parser.add_argument("--gae", type=float, default=0.8)
    parser.add_argument("--eval-every", type=int, default=10)
    parser.add_argument("--plain", action="store_true", help="line 15's policy-gradient step instead of PPO")
    parser.add_argument("--skip-sampled", action="store_true")
    parser.add_argument("--json", type=Path, default=None, help="write every figure here")
    parser.add_argument("--markdown", type=Path, default=None, help="write a short summary here")
    args = parser.parse_args()
    if args.scan:
        scan(args.lake_size, args.horizon, args.danger_cost, args.scan_step)
        return
    begin, load_start = time.perf_counter(), _load()
    print(f"python {platform.python_version()}, {os.cpu_count()} cores, 1-min load {load_start}")
    instance, call = make_instance(args.lake_size, args.horizon, args.danger_cost, args.safe_cost)
    mdp, costs = instance.mdp, instance.costs
    nodes = int(sum(layered_mdp(mdp, costs).layer_sizes))
    print(f"{call}: S = {mdp.n_states}, A = {mdp.n_actions}, H = {mdp.horizon}, collapsed layered MDP {nodes:,} nodes")
    ref = reference(mdp, costs)
    print(
        f"unconstrained optimum {ref['unconstrained_value']:.10f} (exact violation "
        f"{ref['unconstrained_violation']:.6f}); C-CMDP optimum (DUAL, δ = {DELTA}) {ref['optimum']:.10f}, "
        f"violation {ref['optimum_violation']:.6f}: {100 * ref['binding_margin']:.3f}% below -> "
        f"{'binds' if ref['binds'] else 'does NOT bind'} ({ref['wall_time']:.1f} s)"
    )

    load = _load()
    start = time.perf_counter()
    twin = ccpg_exact(
        mdp,
        costs,
        DELTA,
        iterations=args.twin_iterations,
        learning_rate=args.twin_learning_rate,
        dual_learning_rate=args.twin_dual_learning_rate,
    )
    wall = time.perf_counter() - start
    accepted = twin.relative_gap <= TWIN_GAP and twin.violation_probability <= DELTA + TWIN_SLACK
    print(
        f"exact twin (lr {args.twin_learning_rate}, dual lr {args.twin_dual_learning_rate}): {args.twin_iterations} "
        f"iterations, {wall:.2f} s (load {load} -> {_load()}), selected iteration {twin.selected_iteration}: "
        f"return {twin.value:.6f}, gap {100 * twin.relative_gap:.4f}%, violation {twin.violation_probability:.6f}, "
        f"λ {twin.multiplier:.3f} -> {'PASS' if accepted else 'FAIL'} (gap ≤ {100 * TWIN_GAP:.0f}%, violation ≤ "
        f"δ + {TWIN_SLACK})"
    )
    history = twin.history
    first_within = np.nonzero(
        (twin.optimum - history["value"] <= TWIN_GAP * abs(twin.optimum))
        & (history["violation_probability"] <= DELTA + TWIN_SLACK)
    )[0]
    if len(first_within):
        print(f"  first iterate within {100 * TWIN_GAP:.0f}% and ≤ δ + {TWIN_SLACK}: iteration {first_within[0]}")
    report = {
        "command": "python benchmarks/ccpg.py " + " ".join(sys.argv[1:]),
        "instance": {
            "call": call,
            "states": mdp.n_states,
            "actions": mdp.n_actions,
            "horizon": mdp.horizon,
            "delta": DELTA,
            "collapsed_nodes": nodes,
        },
        "reference": ref,
        "twin": {
            "iterations": args.twin_iterations,
            "learning_rate": args.twin_learning_rate,
            "dual_learning_rate": args.twin_dual_learning_rate,
            "wall_time": wall,
            "selected_iteration": twin.selected_iteration,
            "value": twin.value,
            "gap": twin.relative_gap,
            "violation": twin.violation_probability,
            "multiplier": twin.multiplier,
            "accepted": bool(accepted),
            "first_within_iteration": int(first_within[0]) if len(first_within) else None,
        },
    }

    if not args.skip_sampled:
        variant = "plain (line 15)" if args.plain else "PPO"
        settings = {
            "iterations": args.iterations,
            "batch_episodes": args.batch,
            "learning_rate": args.learning_rate,
            "ppo": not args.plain,
            "dual_learning_rate": args.dual_learning_rate,
            "critic_steps": args.critic_steps,
            "entropy": args.entropy,
            "eval_every": args.eval_every,
            "advantage": args.advantage,
            "gae": args.gae,
        }
        text = (
            f"{variant}, advantage {args.advantage}, gae {args.gae}: {args.iterations} iterations × {args.batch} "
            f"episodes, lr {args.learning_rate}, dual lr {args.dual_learning_rate}, critic steps "
            f"{args.critic_steps}, entropy {args.entropy}, exact evaluation every {args.eval_every} iterations, "
            f"{args.jobs} seed(s) at a time"
        )
        print(f"sampled CCPG [{text}]")
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        if args.jobs > 1:
            with ProcessPoolExecutor(max_workers=args.jobs) as pool:
                futures = [pool.submit(run_seed, mdp, costs, twin.optimum, seed, settings) for seed in seeds]
                rows = []
                for future in futures:
                    rows.append(future.result())
                    print(_seed_line(rows[-1]), flush=True)
        else:
            rows = []
            for seed in seeds:
                rows.append(run_seed(mdp, costs, twin.optimum, seed, settings))
                print(_seed_line(rows[-1]), flush=True)
        mean_value = float(np.mean([row["value"] for row in rows]))
        mean_violation = float(np.mean([row["violation"] for row in rows]))
        gap = (twin.optimum - mean_value) / abs(twin.optimum)
        reached = gap <= GAP and mean_violation <= DELTA + VIOLATION_SLACK
        print(
            f"sampled CCPG, {len(rows)}-seed mean: exact return {mean_value:.4f} (gap {100 * gap:.2f}%), exact "
            f"violation {mean_violation:.4f} -> target (gap ≤ {100 * GAP:.0f}%, violation ≤ δ + {VIOLATION_SLACK}) "
            f"{'REACHED' if reached else 'NOT reached'}"
        )
        on_target = [(row["target_episodes"], row["target_training_time"]) for row in rows if "target_iteration" in row]
        mean = {
            "value": mean_value,
            "gap": gap,
            "violation": mean_violation,
            "reached": bool(reached),
            "seeds_on_target": len(on_target),
            "last_value": float(np.mean([row["last_value"] for row in rows])),
            "last_violation": float(np.mean([row["last_violation"] for row in rows])),
        }
        if on_target:
            episodes, seconds = np.mean(on_target, axis=0)
            mean.update(target_episodes=float(episodes), target_training_time=float(seconds))
            print(
                f"  first exact evaluation on target in {len(on_target)}/{len(rows)} seeds; mean over those: "
                f"{episodes:.0f} episodes, {seconds:.1f} s training"
            )
        print(f"  last iterates: exact return {mean['last_value']:.4f}, exact violation {mean['last_violation']:.4f}")
        report["sampled"] = {"settings": settings, "settings_text": text, "seeds": rows, "mean": mean}

    report["machine"] = {
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "load_start": load_start,
        "load_end": _load(),
        "total_wall_time": time.perf_counter() - begin,
    }
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1, default=str) + "\n")
        print(f"wrote {args.json}")
    if args.markdown is not None:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(_markdown(report))
        print(f"wrote {args.markdown}")


if __name__ == "__main__":
    main()
