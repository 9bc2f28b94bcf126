"""Speed of the exact engine on the paper's FrozenLake, against Monte Carlo and against enumeration.

Run ``python benchmarks/exact_engine.py``. It prints

1. for the paper's FrozenLake (H = 50) under a softmax policy with seeded random logits and under the
   uniform policy: the size of the cost-augmented layered MDP (collapsed and not), the time of the exact
   violation probability with and without building that structure, the time of its Theorem 2 gradient,
   and a vectorised numpy Monte Carlo estimate of the same probability run until its standard error is
   1e-3 (N chosen from a pilot run, SE = sqrt(p(1-p)/N); the pilot is not timed), with the ratio
   MC time / exact (probability + gradient) time against the 20x target. With the
   paper's costs the probability is ~1e-12, so 1e-3 is reached by any pilot run; the binding variant
   safe_cost = -0.01 (violation iff more than 2 of the 50 steps enter a danger zone) is reported too;
2. the enumeration crossover: on a random 3-state, 2-action MDP with every transition positive, the
   dynamic programme against brute-force enumeration of all (S·A)^H·S trajectories, H = 1, 2, ...

Timings are the best of several repeats (time.perf_counter), each repeat looping a fast call enough
times to last at least ``MIN_BATCH_SECONDS``.
"""

from __future__ import annotations

import math
import time
from functools import partial

import numpy as np

from clhf_exact import (
    Costs,
    FiniteMDP,
    MarkovPolicy,
    build_layered_mdp,
    violation_probability,
    violation_probability_gradient,
)
from clhf_exact.envs import frozen_lake
from clhf_exact.trajectories import count_trajectories, violation_probability_by_enumeration

REPEATS = 5
MIN_BATCH_SECONDS = 0.05
TARGET_STANDARD_ERROR = 1e-3
PILOT_EPISODES = 20_000
TARGET_SPEEDUP = 20.0
SEED = 20240601


def best_time(function, repeats: int = REPEATS) -> float:
    """Best-of-``repeats`` seconds per call of ``function()``."""
    start = time.perf_counter()
    function()
    once = time.perf_counter() - start
    number = max(1, math.ceil(MIN_BATCH_SECONDS / max(once, 1e-9)))
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            function()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def _support_tables(transition: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each row P(· | s, a) as its padded support ``(S, A, W)`` and cumulative probabilities ``(S, A, W)``.

    W is the largest support (3 on FrozenLake), so sampling a next state compares W numbers, not S.
    """
    width = int((transition > 0).sum(axis=2).max())
    order = np.argsort(-transition, axis=2, kind="stable")[:, :, :width]
    cdf = np.cumsum(np.take_along_axis(transition, order, axis=2), axis=2)
    cdf[:, :, -1] = 1.0
    return order, cdf


def monte_carlo_violation(mdp: FiniteMDP, policy: MarkovPolicy, costs: Costs, n_episodes: int,
                          rng: np.random.Generator) -> float:
    """Fraction of ``n_episodes`` sampled trajectories with ν(τ) > 0, all episodes stepped in parallel.

    Cumulative costs are carried as the exact integers of :attr:`Costs.integer_values`, so a tie ν = 0 is
    safe exactly as in the engine.
    """
    support, transition_cdf = _support_tables(mdp.transition)
    policy_cdf = np.cumsum(policy.probs, axis=2)
    policy_cdf[:, :, -1] = 1.0
    initial_cdf = np.cumsum(mdp.initial)
    initial_cdf[-1] = 1.0
    integer_costs = np.moveaxis(costs.integer_values, 0, -1)  # (S, A, S, N)
    # Index of the first cumulative probability exceeding u: zero-probability entries are never chosen.
    states = (initial_cdf[None, :] <= rng.random(n_episodes)[:, None]).sum(axis=1)
    total = np.zeros((n_episodes, costs.n_constraints), dtype=np.int64)
    for h in range(mdp.horizon):
        actions = (policy_cdf[h, states] <= rng.random(n_episodes)[:, None]).sum(axis=1)
        slot = (transition_cdf[states, actions] <= rng.random(n_episodes)[:, None]).sum(axis=1)
        next_states = support[states, actions, slot]
        total += integer_costs[states, actions, next_states]
        states = next_states
    return float(np.mean(np.any(total > costs.integer_thresholds, axis=1)))


def frozen_lake_rows(label: str, lake, logits: np.ndarray, rng: np.random.Generator) -> dict:
    mdp, costs = lake.mdp, lake.cost_model
    policy = MarkovPolicy.from_logits(logits)
    build = best_time(lambda: build_layered_mdp(mdp, costs), repeats=3)
    collapsed = build_layered_mdp(mdp, costs)
    uncollapsed = build_layered_mdp(mdp, costs, collapse=False)
    exact = violation_probability(mdp, policy, costs)  # also fills the layered-MDP cache
    evaluate = best_time(lambda: violation_probability(mdp, policy, costs))
    gradient = best_time(lambda: violation_probability_gradient(mdp, logits, costs))

    pilot = monte_carlo_violation(mdp, policy, costs, PILOT_EPISODES, rng)
    needed = math.ceil(pilot * (1 - pilot) / TARGET_STANDARD_ERROR**2)
    n_episodes = max(PILOT_EPISODES, needed)
    estimates = []
    mc_time = best_time(lambda: estimates.append(monte_carlo_violation(mdp, policy, costs, n_episodes, rng)), repeats=3)
    estimate = estimates[-1]
    mc_se = math.sqrt(estimate * (1 - estimate) / n_episodes)
    return {
        "label": label,
        "exact": exact,
        "nodes": collapsed.n_nodes,
        "nodes_uncollapsed": uncollapsed.n_nodes,
        "build": build,
        "evaluate": evaluate,
        "gradient": gradient,
        "pilot": pilot,
        "trivial": needed <= PILOT_EPISODES,
        "n_episodes": n_episodes,
        "estimate": estimate,
        "mc_se": mc_se,
        "mc_time": mc_time,
    }


def print_frozen_lake(rows: list[dict]) -> None:
    print("FrozenLake (paper, 5x5, H = 50): exact engine vs vectorised Monte Carlo to SE 1e-3")
    header = (f"{'policy / costs':<34}{'P exact':>12}{'nodes':>8}{'uncoll.':>9}{'build':>10}{'P excl.':>10}"
              f"{'P incl.':>10}{'grad':>10}{'MC N':>10}{'MC P':>9}{'MC SE':>9}{'z':>7}{'MC time':>10}")
    print(header)
    print("-" * len(header))
    for row in rows:
        z = (row["estimate"] - row["exact"]) / row["mc_se"] if row["mc_se"] > 0 else float("nan")
        print(f"{row['label']:<34}{row['exact']:>12.4e}{row['nodes']:>8}{row['nodes_uncollapsed']:>9}"
              f"{row['build'] * 1e3:>8.2f}ms{row['evaluate'] * 1e3:>8.2f}ms"
              f"{(row['build'] + row['evaluate']) * 1e3:>8.2f}ms{row['gradient'] * 1e3:>8.2f}ms"
              f"{row['n_episodes']:>10}{row['estimate']:>9.4f}{row['mc_se']:>9.2e}{z:>7.2f}"
              f"{row['mc_time'] * 1e3:>8.1f}ms")
    print()
    print("Ratio MC time (probability alone, SE 1e-3, pilot run not counted) / exact time (probability + "
          "Theorem 2 gradient):")
    for row in rows:
        pair = row["evaluate"] + row["gradient"]
        ratios = (row["mc_time"] / (row["build"] + pair), row["mc_time"] / pair)
        if row["trivial"]:
            verdict = "target n/a: p ~ 0, the pilot run already has SE <= 1e-3 (MC sees no violation at all)"
        else:
            verdict = (f"target {TARGET_SPEEDUP:.0f}x: {'met' if ratios[0] >= TARGET_SPEEDUP else 'NOT met'} "
                       f"(build included), {'met' if ratios[1] >= TARGET_SPEEDUP else 'NOT met'} (build excluded)")
        print(f"  {row['label']:<34} build included {ratios[0]:7.1f}x   build excluded {ratios[1]:7.1f}x   {verdict}")
    print()


def random_small_mdp(rng: np.random.Generator, horizon: int) -> tuple[FiniteMDP, Costs, np.ndarray]:
    """3 states, 2 actions, every transition and start probability positive; costs k/10 in [-0.5, 0.5]."""
    n_states, n_actions = 3, 2
    initial = rng.dirichlet(np.ones(n_states))
    transition = rng.dirichlet(np.ones(n_states), size=(n_states, n_actions))
    reward = rng.uniform(-1, 1, size=(n_states, n_actions, n_states))
    costs = Costs(rng.integers(-5, 6, size=(1, n_states, n_actions, n_states)) / 10)
    logits = rng.normal(size=(horizon, n_states, n_actions))
    return FiniteMDP(initial, transition, reward, horizon), costs, logits


def crossover(rng: np.random.Generator, max_horizon: int = 7) -> None:
    print("Enumeration crossover: random MDP S = 3, A = 2 (all transitions positive), violation probability")
    header = (f"{'H':>3}{'trajectories':>14}{'DP cold':>12}{'DP warm':>12}{'enumeration':>14}"
              f"{'enum/cold':>11}{'|diff|':>10}")
    print(header)
    print("-" * len(header))
    base, costs, logits = random_small_mdp(rng, max_horizon)
    first_slower = {"cold": None, "warm": None}
    for horizon in range(1, max_horizon + 1):
        mdp = base.with_horizon(horizon)
        policy = MarkovPolicy.from_logits(logits[:horizon])
        build = best_time(partial(build_layered_mdp, mdp, costs))
        exact = violation_probability(mdp, policy, costs)
        warm = best_time(partial(violation_probability, mdp, policy, costs))
        brute = violation_probability_by_enumeration(mdp, policy, costs)
        enumeration = best_time(partial(violation_probability_by_enumeration, mdp, policy, costs))
        cold = build + warm
        for key, dp in (("cold", cold), ("warm", warm)):
            if first_slower[key] is None and enumeration > dp:
                first_slower[key] = horizon
        print(f"{horizon:>3}{count_trajectories(mdp):>14,}{cold * 1e6:>10.0f}us{warm * 1e6:>10.0f}us"
              f"{enumeration * 1e6:>12.0f}us{enumeration / cold:>11.2f}{abs(brute - exact):>10.1e}")
    print(f"First H where enumeration is slower than the DP including the build (cold): H = {first_slower['cold']}")
    print(f"First H where enumeration is slower than the DP on a built layered MDP (warm): H = {first_slower['warm']}")


def main() -> None:
    rng = np.random.default_rng(SEED)
    logits = rng.normal(size=(50, 25, 5))
    rows = []
    for cost_label, lake in (("paper costs", frozen_lake()), ("binding: safe_cost=-0.01", frozen_lake(safe_cost=-0.01))):
        rows.append(frozen_lake_rows(f"softmax, {cost_label}", lake, logits, rng))
        rows.append(frozen_lake_rows(f"uniform, {cost_label}", lake, np.zeros_like(logits), rng))
    print_frozen_lake(rows)
    crossover(rng)


if __name__ == "__main__":
    main()
