"""Algorithm 1 (CCPG) on the binding FrozenLake (safe-step cost −0.02, H = 50) at δ = 0.1, evaluated exactly.

Run:  python benchmarks/ccpg.py [--seeds 5] [--iterations 300] [--batch 128] [--ppo] [--skip-sampled]

Reports
- the exact twin (:func:`clhf_exact.ccpg.ccpg_exact`): iterations, wall time, selected (best feasible) iterate's
  exact return, gap to the C-CMDP optimum, exact violation; acceptance: gap ≤ 2% and violation ≤ δ + 0.005;
- sampled CCPG (:func:`clhf_exact.ccpg.ccpg`, true costs) over the seeds: per seed and on average, the selected
  policy's exact return and exact violation vs the optimum, episodes and wall time; target (5-seed mean):
  within 10% of the optimum with exact violation ≤ δ + 0.02.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from clhf_exact.ccpg import ccpg, ccpg_exact
from clhf_exact.envs.frozen_lake import frozen_lake_variant

DELTA = 0.1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--twin-iterations", type=int, default=300)
    parser.add_argument("--learning-rate", type=float, default=1e-3)
    parser.add_argument("--critic-steps", type=int, default=20)
    parser.add_argument("--entropy", type=float, default=0.01)
    parser.add_argument("--ppo", action="store_true")
    parser.add_argument("--skip-sampled", action="store_true")
    args = parser.parse_args()
    print(f"python {platform.python_version()}, {os.cpu_count()} cores")
    instance = frozen_lake_variant("binding")
    mdp, costs = instance.mdp, instance.cost_model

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

    variant = "PPO" if args.ppo else "plain (line 15)"
    print(f"sampled CCPG [{variant}]: {args.iterations} iterations × {args.batch} episodes, lr {args.learning_rate}, "
          f"critic steps {args.critic_steps}, entropy {args.entropy}, exact evaluation every 25 iterations")
    values, violations = [], []
    for seed in range(args.seeds):
        result = ccpg(mdp, costs, DELTA, iterations=args.iterations, batch_episodes=args.batch, seed=seed,
                      learning_rate=args.learning_rate, ppo=args.ppo, critic_steps=args.critic_steps,
                      entropy=args.entropy, eval_every=25)
        values.append(result.value)
        violations.append(result.violation_probability)
        episodes_at = int(result.selected_iteration * args.batch)
        print(f"  seed {seed}: selected iteration {result.selected_iteration} ({episodes_at} episodes): exact return "
              f"{result.value:.4f} (gap {100 * result.optimality_gap:.2f}%), exact violation "
              f"{result.violation_probability:.4f}, {result.status}; last exact eval return "
              f"{result.history['exact_return'][-1]:.4f} violation {result.history['exact_violation'][-1]:.4f}; "
              f"{result.episodes} episodes, {result.wall_time:.1f} s")
    mean_value, mean_violation = float(np.mean(values)), float(np.mean(violations))
    gap = (twin.lp_optimum - mean_value) / abs(twin.lp_optimum)
    reached = gap <= 0.10 and mean_violation <= DELTA + 0.02
    print(f"sampled CCPG, {args.seeds}-seed mean: exact return {mean_value:.4f} (gap {100 * gap:.2f}%), exact violation "
          f"{mean_violation:.4f} -> target (gap ≤ 10%, violation ≤ δ + 0.02) {'REACHED' if reached else 'NOT reached'}")


if __name__ == "__main__":
    main()
