"""Algorithm 1 (CCPG) on the binding FrozenLake (safe-step cost −0.02, H = 50) at δ = 0.1, evaluated exactly.

Run:  python benchmarks/ccpg.py [--seeds 5] [--iterations 250] [--batch 128] [--plain] [--advantage gae]
      [--skip-sampled]

Reports
- the exact twin (:func:`clhf_exact.ccpg.ccpg_exact`): iterations, wall time, selected (best feasible) iterate's
  exact return, gap to the C-CMDP optimum, exact violation; acceptance: gap ≤ 2% and violation ≤ δ + 0.005;
- sampled CCPG (:func:`clhf_exact.ccpg.ccpg`, true costs, PPO variant unless ``--plain``) over the seeds: per seed
  and on average, the selected policy's exact return and exact violation vs the optimum, and the episodes and
  training wall time (rollouts and updates, exact evaluations excluded) to the first exact evaluation within
  10% of the optimum with violation ≤ δ + 0.02; target (5-seed mean of the selected policies): within 10% of
  the optimum with exact violation ≤ δ + 0.02.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from clhf_exact.ccpg import ADVANTAGES, ccpg, ccpg_exact
from clhf_exact.envs.frozen_lake import frozen_lake_variant

DELTA = 0.1
#: The sampled target: within this fraction of the optimum, with violation ≤ δ + VIOLATION_SLACK.
GAP, VIOLATION_SLACK = 0.10, 0.02


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--iterations", type=int, default=250)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--twin-iterations", type=int, default=300)
    parser.add_argument("--learning-rate", type=float, default=1e-3)
    parser.add_argument("--dual-learning-rate", type=float, default=20.0)
    parser.add_argument("--critic-steps", type=int, default=20)
    parser.add_argument("--entropy", type=float, default=0.01)
    parser.add_argument("--advantage", choices=ADVANTAGES, default="gae")
    parser.add_argument("--gae", type=float, default=0.8)
    parser.add_argument("--eval-every", type=int, default=10)
    parser.add_argument("--plain", action="store_true", help="line 15's policy-gradient step instead of PPO")
    parser.add_argument("--skip-sampled", action="store_true")
    args = parser.parse_args()
    print(f"python {platform.python_version()}, {os.cpu_count()} cores")
    instance = frozen_lake_variant("binding")
    mdp, costs = instance.mdp, instance.costs

    start = time.perf_counter()
    twin = ccpg_exact(mdp, costs, DELTA, iterations=args.twin_iterations, learning_rate=0.5, dual_learning_rate=20.0)
    wall = time.perf_counter() - start
    accepted = twin.optimality_gap <= 0.02 and twin.violation_probability <= DELTA + 0.005
    print(f"C-CMDP optimum (LP, δ = {DELTA}): {twin.lp_optimum:.10f}")
    print(f"exact twin: {args.twin_iterations} iterations, {wall:.2f} s, selected iteration {twin.selected_iteration}: "
          f"return {twin.value:.6f}, gap {100 * twin.optimality_gap:.3f}%, violation {twin.violation_probability:.6f}, "
          f"λ {twin.multiplier:.3f} -> {'PASS' if accepted else 'FAIL'} (gap ≤ 2%, violation ≤ δ + 0.005)")
    history = twin.history
    first_within = np.nonzero((twin.lp_optimum - history["value"] <= 0.02 * abs(twin.lp_optimum))
                              & (history["violation_probability"] <= DELTA + 0.005))[0]
    if len(first_within):
        print(f"  first iterate within 2% and ≤ δ + 0.005: iteration {first_within[0]}")
    if args.skip_sampled:
        return

    variant = "plain (line 15)" if args.plain else "PPO"
    print(f"sampled CCPG [{variant}, advantage {args.advantage}, gae {args.gae}]: {args.iterations} iterations × "
          f"{args.batch} episodes, lr {args.learning_rate}, dual lr {args.dual_learning_rate}, critic steps "
          f"{args.critic_steps}, entropy {args.entropy}, exact evaluation every {args.eval_every} iterations")
    target = (1 - GAP) * twin.lp_optimum
    values, violations, to_target = [], [], []
    for seed in range(args.seeds):
        result = ccpg(mdp, costs, DELTA, iterations=args.iterations, batch_episodes=args.batch, seed=seed,
                      learning_rate=args.learning_rate, ppo=not args.plain, dual_learning_rate=args.dual_learning_rate,
                      critic_steps=args.critic_steps, entropy=args.entropy, eval_every=args.eval_every,
                      advantage=args.advantage, gae=args.gae)
        values.append(result.value)
        violations.append(result.violation_probability)
        exact = result.history
        reached = np.nonzero((exact["exact_return"] >= target)
                             & (exact["exact_violation"] <= DELTA + VIOLATION_SLACK))[0]
        if len(reached):
            first = reached[0]
            iteration = int(exact["exact_iteration"][first])
            to_target.append((iteration * args.batch, exact["exact_wall_time"][first]))
            reach = (f"target first at iteration {iteration} ({iteration * args.batch} episodes, "
                     f"{exact['exact_wall_time'][first]:.1f} s training)")
        else:
            reach = "target not reached"
        print(f"  seed {seed}: selected iteration {result.selected_iteration} "
              f"({result.selected_iteration * args.batch} episodes): exact return {result.value:.4f} "
              f"(gap {100 * result.optimality_gap:.2f}%), exact violation {result.violation_probability:.4f}, "
              f"{result.status}; {reach}; last exact eval return {exact['exact_return'][-1]:.4f} violation "
              f"{exact['exact_violation'][-1]:.4f} λ {result.history['multiplier'][-1]:.2f}; {result.episodes} "
              f"episodes, {exact['exact_wall_time'][-1]:.1f} s training, {result.wall_time:.1f} s in all")
    mean_value, mean_violation = float(np.mean(values)), float(np.mean(violations))
    gap = (twin.lp_optimum - mean_value) / abs(twin.lp_optimum)
    reached = gap <= GAP and mean_violation <= DELTA + VIOLATION_SLACK
    print(f"sampled CCPG, {args.seeds}-seed mean: exact return {mean_value:.4f} (gap {100 * gap:.2f}%), exact violation "
          f"{mean_violation:.4f} -> target (gap ≤ {100 * GAP:.0f}%, violation ≤ δ + {VIOLATION_SLACK}) "
          f"{'REACHED' if reached else 'NOT reached'}")
    if to_target:
        episodes, seconds = np.mean(to_target, axis=0)
        print(f"  first exact evaluation on target in {len(to_target)}/{args.seeds} seeds; mean over those: "
              f"{episodes:.0f} episodes, {seconds:.1f} s training")


if __name__ == "__main__":
    main()
