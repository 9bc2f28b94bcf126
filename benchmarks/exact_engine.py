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

``python benchmarks/exact_engine.py --scale [--out DIR]`` instead runs issue 13's scale cases on the L×L lakes of
:func:`clhf_exact.envs.lake` (each in its own subprocess, timed cold: building every structure is included, and
its peak RSS is the child's own, :func:`clhf_exact.budget.peak_rss`): the exact violation probability plus Theorem 2 gradient of a random
full-support Markov policy, the DUAL C-CMDP optimum and the smallest violation probability (its λ → ∞ end), against
L, H and N. Each figure is printed with its ratio
to the 5×5 FrozenLake Monte Carlo baseline (binding costs, SE 1e-3) measured in the same run, and the acceptance
points are checked; ``DIR/scale.png`` and ``DIR/scale.md`` (default ``benchmarks/results/``) hold the curves.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

from clhf_exact import (
    Costs,
    FiniteMDP,
    MarkovPolicy,
    build_layered_mdp,
    violation_probability,
    violation_probability_gradient,
)
from clhf_exact.budget import peak_rss
from clhf_exact.engine.trajectories import count_trajectories, violation_probability_by_enumeration
from clhf_exact.envs import frozen_lake, lake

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


def monte_carlo_violation(
    mdp: FiniteMDP, policy: MarkovPolicy, costs: Costs, n_episodes: int, rng: np.random.Generator
) -> float:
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
    mdp, costs = lake.mdp, lake.costs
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
    header = (
        f"{'policy / costs':<34}{'P exact':>12}{'nodes':>8}{'uncoll.':>9}{'build':>10}{'P excl.':>10}"
        f"{'P incl.':>10}{'grad':>10}{'MC N':>10}{'MC P':>9}{'MC SE':>9}{'z':>7}{'MC time':>10}"
    )
    print(header)
    print("-" * len(header))
    for row in rows:
        z = (row["estimate"] - row["exact"]) / row["mc_se"] if row["mc_se"] > 0 else float("nan")
        print(
            f"{row['label']:<34}{row['exact']:>12.4e}{row['nodes']:>8}{row['nodes_uncollapsed']:>9}"
            f"{row['build'] * 1e3:>8.2f}ms{row['evaluate'] * 1e3:>8.2f}ms"
            f"{(row['build'] + row['evaluate']) * 1e3:>8.2f}ms{row['gradient'] * 1e3:>8.2f}ms"
            f"{row['n_episodes']:>10}{row['estimate']:>9.4f}{row['mc_se']:>9.2e}{z:>7.2f}"
            f"{row['mc_time'] * 1e3:>8.1f}ms"
        )
    print()
    print(
        "Ratio MC time (probability alone, SE 1e-3, pilot run not counted) / exact time (probability + "
        "Theorem 2 gradient):"
    )
    for row in rows:
        pair = row["evaluate"] + row["gradient"]
        ratios = (row["mc_time"] / (row["build"] + pair), row["mc_time"] / pair)
        if row["trivial"]:
            verdict = "target n/a: p ~ 0, the pilot run already has SE <= 1e-3 (MC sees no violation at all)"
        else:
            verdict = (
                f"target {TARGET_SPEEDUP:.0f}x: {'met' if ratios[0] >= TARGET_SPEEDUP else 'NOT met'} "
                f"(build included), {'met' if ratios[1] >= TARGET_SPEEDUP else 'NOT met'} (build excluded)"
            )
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
    header = (
        f"{'H':>3}{'trajectories':>14}{'DP cold':>12}{'DP warm':>12}{'enumeration':>14}{'enum/cold':>11}{'|diff|':>10}"
    )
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
        print(
            f"{horizon:>3}{count_trajectories(mdp):>14,}{cold * 1e6:>10.0f}us{warm * 1e6:>10.0f}us"
            f"{enumeration * 1e6:>12.0f}us{enumeration / cold:>11.2f}{abs(brute - exact):>10.1e}"
        )
    print(f"First H where enumeration is slower than the DP including the build (cold): H = {first_slower['cold']}")
    print(f"First H where enumeration is slower than the DP on a built layered MDP (warm): H = {first_slower['warm']}")


#: Issue 13's scale cases: name -> (L, H, constraints, danger cost, safe cost, task).
SCALE_CASES = {
    "N1 L20 H200": (20, 200, "one", "1/5", "-3/10", "gradient"),
    "N2 L20 H200": (20, 200, "two_holes", "1/5", "-1/50", "gradient"),
    "DUAL N1 L20 H200": (20, 200, "one", "1/5", "-1/50", "dual"),
    "N1 L5 H200": (5, 200, "one", "1/5", "-3/10", "gradient"),
    "N1 L10 H200": (10, 200, "one", "1/5", "-3/10", "gradient"),
    "N1 L30 H200": (30, 200, "one", "1/5", "-3/10", "gradient"),
    "N1 L20 H50": (20, 50, "one", "1/5", "-3/10", "gradient"),
    "N1 L20 H100": (20, 100, "one", "1/5", "-3/10", "gradient"),
    "N1 L20 H400": (20, 400, "one", "1/5", "-3/10", "gradient"),
    "N2 L10 H100": (10, 100, "two_holes", "1/5", "-1/50", "gradient"),
    "N2 L20 H100": (20, 100, "two_holes", "1/5", "-1/50", "gradient"),
    "N2 moving L10 H100": (10, 100, "moving", "1/5", "-3/10", "gradient"),
    "DUAL N1 L10 H100": (10, 100, "one", "1/5", "-1/50", "dual"),
    "DUAL N1 L20 H200 paper": (20, 200, "one", "1/5", "-3/10", "dual"),
    "MIN N1 L20 H200": (20, 200, "one", "1/5", "-1/50", "min_violation"),
    # Issue 21's rows (the 7th field overrides the lake's δ = 0.1).
    "DUAL N2 L20 H200 d1e-6": (20, 200, "two_holes", "1/5", "-1/50", "dual", 1e-6),
    **{f"DUAL N1 L20 H200 d{d:g}": (20, 200, "one", "1/5", "-1/50", "dual", d) for d in (1e-6, 1e-4, 1e-3, 1e-2, 0.1)},
    "N1 L50 H500": (50, 500, "one", "1/5", "-3/10", "gradient"),
    "N2 L50 H500": (50, 500, "two_holes", "1/5", "-1/50", "gradient"),
}
#: (case, limit as a multiple of the baseline, RSS limit in bytes) of issue 13.
ACCEPTANCE = (
    ("N1 L20 H200", 1.0, 1 << 30),
    ("N2 L20 H200", 8.0, 2 << 30),
    ("DUAL N1 L20 H200", 1.0, None),
    # Issue 21.
    ("DUAL N2 L20 H200 d1e-6", 3.0, 2 * 10**9),
    *((f"DUAL N1 L20 H200 d{d:g}", 1.0, None) for d in (1e-6, 1e-4, 1e-3, 1e-2, 0.1)),
    ("N1 L50 H500", 3.0, 1.5 * 10**9),
    ("N2 L50 H500", 15.0, 4 * 10**9),
)
#: The cases ``--scale --issue 21`` runs (with the baseline).
ISSUE_21 = tuple(name for name, *_ in ACCEPTANCE[3:])
CASE_TIMEOUT = 300


def scale_instance(size: int, horizon: int, constraints: str, danger: str, safe: str):
    """The L×L lake of a scale case (costs given as exact fractions)."""
    from fractions import Fraction

    return lake(size, constraints=constraints, horizon=horizon, danger_cost=Fraction(danger), safe_cost=Fraction(safe))


def run_case(name: str) -> dict:
    """One scale case, cold, in this process: seconds, the result and this process's peak RSS."""
    from clhf_exact import min_violation_probability, solve_chance_constrained

    size, horizon, constraints, danger, safe, task, *delta = SCALE_CASES[name]
    rng = np.random.default_rng(SEED)
    start = time.perf_counter()
    instance = scale_instance(size, horizon, constraints, danger, safe)
    mdp, costs = instance.mdp, instance.costs
    result = {"name": name}
    if task == "gradient":
        logits = rng.normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions))
        result["probability"] = violation_probability(mdp, MarkovPolicy.from_logits(logits), costs)
        gradient = violation_probability_gradient(mdp, logits, costs)
        result["gradient_norm"] = float(np.abs(gradient).sum())
    elif task == "dual":
        solution = solve_chance_constrained(mdp, costs, delta[0] if delta else instance.delta, solver="DUAL")
        result["probability"] = solution.violation_probability
        result["value"] = solution.value
        result["sweeps"] = solution.iterations
        result["multiplier"] = solution.multiplier
    else:
        result["probability"] = min_violation_probability(mdp, costs)
    result["seconds"] = time.perf_counter() - start
    result["rss"] = peak_rss()
    return result


def monte_carlo_baseline(rng: np.random.Generator) -> float:
    """Seconds of the 5×5 FrozenLake (binding, safe cost −0.01, uniform policy) Monte Carlo estimate at SE 1e-3."""
    instance = frozen_lake(safe_cost=-0.01)
    policy = MarkovPolicy.uniform(instance.mdp)
    pilot = monte_carlo_violation(instance.mdp, policy, instance.costs, PILOT_EPISODES, rng)
    n_episodes = max(PILOT_EPISODES, math.ceil(pilot * (1 - pilot) / TARGET_STANDARD_ERROR**2))
    return best_time(lambda: monte_carlo_violation(instance.mdp, policy, instance.costs, n_episodes, rng), repeats=3)


def compiled_loops() -> str:
    """Compile the engine's Numba loops (:mod:`clhf_exact.engine.kernels`) once, on small lakes, so that each cold
    child loads them from Numba's disk cache as it loads ``.pyc`` files: the children time the engine, not the
    compiler. Returns what the cases run with: ``"numba X.Y"`` or ``"none (SciPy and NumPy kernels)"``."""
    from fractions import Fraction

    from clhf_exact import softmax
    from clhf_exact.engine import kernels
    from clhf_exact.engine import lattice as lt

    if kernels.compiled() is None:
        return "none (SciPy and NumPy kernels)"
    import numba

    threshold, lt.COMPILED_ENTRIES = lt.COMPILED_ENTRIES, 0  # small lakes: every loop, with the types of large ones
    try:
        for constraints in ("one", "two_holes"):
            instance = lake(
                8, constraints=constraints, horizon=30, danger_cost=Fraction(1, 5), safe_cost=Fraction(-1, 50)
            )
            lattice = lt.build_cost_lattice(instance.mdp, instance.costs)
            probs = softmax(
                np.random.default_rng(SEED).normal(size=(30, instance.mdp.n_states, instance.mdp.n_actions))
            )
            lt.violation_gradient(lattice, probs, False)
    finally:
        lt.COMPILED_ENTRIES = threshold
    return f"numba {numba.__version__}"


def scale(out: Path, names=tuple(SCALE_CASES)) -> None:
    import os

    loops = compiled_loops()
    print(f"Compiled loops: {loops}")
    rng = np.random.default_rng(SEED)
    load_before = os.getloadavg()
    baseline = monte_carlo_baseline(rng)
    print(f"Baseline: 5x5 FrozenLake Monte Carlo at SE 1e-3 (binding costs, uniform policy): {baseline:.3f} s")
    print()
    header = f"{'case':<22}{'seconds':>10}{'x baseline':>12}{'peak RSS':>12}  result"
    print(header)
    print("-" * (len(header) + 30))
    rows = {}
    for name in names:
        try:
            finished = subprocess.run(
                [sys.executable, __file__, "--case", name], capture_output=True, text=True, timeout=CASE_TIMEOUT
            )
            row = (
                json.loads(finished.stdout.strip().splitlines()[-1])
                if finished.returncode == 0
                else {"name": name, "error": finished.stderr.strip().splitlines()[-1][:120]}
            )
        except subprocess.TimeoutExpired:
            row = {"name": name, "error": f"timeout after {CASE_TIMEOUT} s"}
        rows[name] = row
        if "error" in row:
            print(f"{name:<22}{'-':>10}{'-':>12}{'-':>12}  {row['error']}")
            continue
        detail = f"P = {row['probability']:.6g}" + (f", optimum {row['value']:.6g}" if "value" in row else "")
        print(
            f"{name:<22}{row['seconds']:>10.3f}{row['seconds'] / baseline:>12.2f}{row['rss'] / 2**20:>10.0f}MB  "
            f"{detail}"
        )
    load_after = os.getloadavg()
    print(f"Load average (1, 5, 15 min) before {load_before}, after {load_after}; 2 cores")
    print()
    print("Acceptance (issue 13, issue 21):")
    verdicts = {}
    for name, limit, rss_limit in ACCEPTANCE:
        if name not in rows:
            continue
        row = rows[name]
        if "error" in row:
            print(f"  {name:<20} NOT met: {row['error']}")
            verdicts[name] = {"ratio": None, "limit": limit, "rss_limit": rss_limit, "met": False}
            continue
        ratio = row["seconds"] / baseline
        time_ok = ratio <= limit
        rss_ok = rss_limit is None or row["rss"] <= rss_limit
        rss_text = (
            ""
            if rss_limit is None
            else f", RSS {row['rss'] / 2**20:.0f} MB <= {rss_limit / 2**20:.0f} MB: {'met' if rss_ok else 'NOT met'}"
        )
        print(f"  {name:<20} {ratio:.2f}x <= {limit:g}x: {'met' if time_ok else 'NOT met'}{rss_text}")
        verdicts[name] = {"ratio": ratio, "limit": limit, "rss_limit": rss_limit, "met": bool(time_ok and rss_ok)}
    write_results(rows, baseline, verdicts, (load_before, load_after), out, loops)
    if set(names) >= set(SERIES_CASES):
        write_curves(rows, baseline, out)


def write_results(rows: dict, baseline: float, verdicts: dict, load, out: Path, loops: str) -> None:
    """``out/scale.md`` (every case run, with its ratio to the baseline and the acceptance verdicts) and
    ``out/scale.json`` (the same numbers, with provenance)."""
    from clhf_exact._files import atomic_write_json, atomic_write_text
    from clhf_exact.experiments import provenance as provenance_module

    out.mkdir(parents=True, exist_ok=True)
    lines = [
        f"Baseline (5x5 FrozenLake Monte Carlo, SE 1e-3): {baseline:.3f} s, measured in the same run; load "
        f"average before {load[0][0]:.1f}, after {load[1][0]:.1f} (2 cores); compiled loops: {loops}",
        "",
        "| case | L | H | constraints | task | seconds | x baseline | target | peak RSS (MB) | met |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in rows.items():
        size, horizon, constraints, _, _, task, *delta = SCALE_CASES[name]
        verdict = verdicts.get(name)
        target = (
            ""
            if verdict is None
            else f"<= {verdict['limit']:g}x"
            + (f", <= {verdict['rss_limit'] / 1e9:g} GB" if verdict["rss_limit"] else "")
        )
        met = "" if verdict is None else ("yes" if verdict["met"] else "**no**")
        if "error" in row:
            lines.append(
                f"| {name} | {size} | {horizon} | {constraints} | {task} | {row['error']} | | {target} | | {met} |"
            )
        else:
            lines.append(
                f"| {name} | {size} | {horizon} | {constraints} | {task} | {row['seconds']:.3f} | "
                f"{row['seconds'] / baseline:.2f} | {target} | {row['rss'] / 2**20:.0f} | {met} |"
            )
    atomic_write_text(out / "scale.md", "\n".join(lines) + "\n")
    content = {
        "baseline_seconds": baseline,
        "load_average": {"before": load[0], "after": load[1]},
        "compiled_loops": loops,
        "rows": rows,
        "acceptance": verdicts,
    }
    config = {"cases": {name: SCALE_CASES[name] for name in rows}, "seed": SEED, "compiled_loops": loops}
    if "benchmark" in provenance_module.KINDS:
        content["provenance"] = provenance_module.provenance("benchmark", config, {"cases": len(rows)}, smoke=False)
    atomic_write_json(out / "scale.json", content)
    print(f"wrote {out / 'scale.md'} and {out / 'scale.json'}")


#: The cases of the curves in ``scale.png``.
SERIES_CASES = (
    "N1 L5 H200",
    "N1 L10 H200",
    "N1 L20 H200",
    "N1 L30 H200",
    "N1 L20 H50",
    "N1 L20 H100",
    "N1 L20 H400",
    "N2 L10 H100",
    "N2 L20 H100",
)


def write_curves(rows: dict, baseline: float, out: Path) -> None:
    """``out/scale.png``: time and peak RSS against L, H and N."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = {
        "L (H = 200, N = 1)": [
            (SCALE_CASES[n][0], n) for n in ("N1 L5 H200", "N1 L10 H200", "N1 L20 H200", "N1 L30 H200")
        ],
        "H (L = 20, N = 1)": [
            (SCALE_CASES[n][1], n) for n in ("N1 L20 H50", "N1 L20 H100", "N1 L20 H200", "N1 L20 H400")
        ],
        "L (H = 100, N = 2 two holes)": [(SCALE_CASES[n][0], n) for n in ("N2 L10 H100", "N2 L20 H100")],
    }
    figure, axes = plt.subplots(2, len(series), figsize=(4 * len(series), 6))
    for column, (label, points) in enumerate(series.items()):
        points = [(x, rows[n]) for x, n in points if "error" not in rows[n]]
        xs = [x for x, _ in points]
        axes[0, column].plot(xs, [r["seconds"] for _, r in points], "o-")
        axes[0, column].axhline(baseline, color="grey", linestyle="--", label="5x5 MC baseline")
        axes[0, column].set(xlabel=label, ylabel="seconds (P + Theorem 2 gradient)", yscale="log")
        axes[0, column].legend()
        axes[1, column].plot(xs, [r["rss"] / 2**20 for _, r in points], "o-")
        axes[1, column].set(xlabel=label, ylabel="peak RSS (MB)")
    figure.tight_layout()
    figure.savefig(out / "scale.png", dpi=120)
    print(f"wrote {out / 'scale.png'}")


def frontier_figure(out: Path) -> None:
    """``out/frontier.png``: the exact C-CMDP frontier V(δ) of the binding FrozenLake (H = 50) and of the 10×10 lake
    (H = 100, danger 1/5, safe −1/50), with the time each took (:func:`clhf_exact.solvers.frontier.chance_constrained_frontier`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from clhf_exact.envs import frozen_lake_variant
    from clhf_exact.solvers.frontier import chance_constrained_frontier

    figure, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, (label, instance) in zip(
        axes,
        (
            ("binding FrozenLake 5x5, H = 50", frozen_lake_variant("binding")),
            ("lake 10x10, H = 100, N = 1", scale_instance(10, 100, "one", "1/5", "-1/50")),
        ),
    ):
        start = time.perf_counter()
        frontier = chance_constrained_frontier(instance.mdp, instance.costs)
        seconds = time.perf_counter() - start
        frontier.plot(ax)
        ax.set_title(f"{label}\n{len(frontier.deltas)} breakpoints, {seconds:.2f} s", fontsize=10)
        print(
            f"{label}: {len(frontier.deltas)} breakpoints on [{frontier.smallest_delta:.3g}, "
            f"{frontier.deltas[-1]:.3g}], {frontier.sweeps} sweeps, {seconds:.2f} s"
        )
    figure.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    figure.savefig(out / "frontier.png", dpi=120)
    print(f"wrote {out / 'frontier.png'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", action="store_true", help="run issue 13's scale cases instead")
    parser.add_argument("--frontier", action="store_true", help="draw the exact C-CMDP frontiers (frontier.png)")
    parser.add_argument("--issue", type=int, choices=(21,), help="with --scale: only that issue's cases")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--case", choices=sorted(SCALE_CASES), help=argparse.SUPPRESS)
    arguments = parser.parse_args()
    if arguments.case:
        print(json.dumps(run_case(arguments.case)))
        return
    if arguments.frontier:
        frontier_figure(arguments.out)
        return
    if arguments.scale:
        scale(arguments.out, ISSUE_21 if arguments.issue == 21 else tuple(SCALE_CASES))
        return
    rng = np.random.default_rng(SEED)
    logits = rng.normal(size=(50, 25, 5))
    rows = []
    for cost_label, instance in (
        ("paper costs", frozen_lake()),
        ("binding: safe_cost=-0.01", frozen_lake(safe_cost=-0.01)),
    ):
        rows.append(frozen_lake_rows(f"softmax, {cost_label}", instance, logits, rng))
        rows.append(frozen_lake_rows(f"uniform, {cost_label}", instance, np.zeros_like(logits), rng))
    print_frozen_lake(rows)
    crossover(rng)


if __name__ == "__main__":
    main()
