"""clhf_exact against the Storm model checker (exact mode) on the same instances: wall time and peak memory.

For each instance and query, clhf_exact and Storm each run in a fresh subprocess (so that its peak RSS,
:func:`clhf_exact.budget.peak_rss`, is the peak of that one computation plus the interpreter and its imports), and
the script prints both numbers, their ratio (Storm / clhf_exact) and the largest difference of the values:

- ``violation``: P^π(ν(T) > 0) of the uniform Markov policy (clhf_exact's engine; Storm's DTMC ``P=? [F "violated"]``);
- ``min violation``: min_π P^π(ν(T) > 0) (``min_violation_probability``; ``Pmin=? [F "violated"]``);
- ``C-CMDP``: the optimum at δ (``solve_chance_constrained`` with DUAL; ``multi(R{"r"}max=? [C], P<=δ [F "violated"])``).

Storm's time is export (:func:`clhf_exact.io.export.to_prism`) + parse + exact model build + model checking, with
a timeout per run (120 s by default). clhf_exact's time is the layered build plus the query, from a cold cache.

Run ``python benchmarks/vs_storm.py`` (default instances) or call :func:`run` with other instances: each is
``(label, factory, keyword arguments)`` with ``factory`` a function name in :mod:`clhf_exact.envs`.

``python benchmarks/vs_storm.py --lakes [--out DIR]`` runs issue 13's curve instead: the L×L lakes of
:func:`clhf_exact.envs.lake` against L (5, 10, 20, 30), H (50, 100, 200) and N (one hole; two holes; the hole and a
moving cost), the violation probability of the uniform policy for every instance and the DUAL C-CMDP optimum for a
few, and writes ``DIR/vs_storm_lakes.md`` and ``DIR/vs_storm_lakes.png`` (time and peak memory of both tools;
default ``DIR`` is ``benchmarks/results/``, next to the engine-only curve ``scale.md`` of
``benchmarks/exact_engine.py --scale``). Within a series (growing L, or growing H), Storm is not run past an
instance on which it timed out: the larger product cannot be faster; those rows say so.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

#: (label, factory in clhf_exact.envs, keyword arguments). Larger lakes: add e.g. an L×L lake family here.
DEFAULT_INSTANCES = (
    ("FrozenLake (paper), H = 50", "frozen_lake", {}),
    ("FrozenLake (binding), H = 50", "frozen_lake_variant", {"name": "binding"}),
    ("FrozenLake (binding), H = 100", "frozen_lake_variant", {"name": "binding", "horizon": 100}),
    ("FrozenLake (paper), H = 100", "frozen_lake", {"horizon": 100}),
)
QUERIES = ("violation", "min violation", "C-CMDP")
DELTA = (1, 10)

#: Issue 13's curve: (label, L, H, constraints, danger cost, safe cost, queries, series). The paper's costs
#: (0.2 / −0.3) for N = 1; danger 1/5, safe −1/50 for the two-hole lake (as in ``exact_engine.py --scale``) and
#: for the C-CMDP rows, where the constraint then matters. ``series`` names the curve(s) a row belongs to.
LAKE_CASES = (
    ("L5 H50 N1", 5, 50, "one", 0.2, -0.3, ("violation", "C-CMDP"), ("L", "H")),
    ("L10 H50 N1", 10, 50, "one", 0.2, -0.3, ("violation", "C-CMDP"), ("L", "N")),
    ("L20 H50 N1", 20, 50, "one", 0.2, -0.3, ("violation",), ("L",)),
    ("L30 H50 N1", 30, 50, "one", 0.2, -0.3, ("violation",), ("L",)),
    ("L5 H100 N1", 5, 100, "one", 0.2, -0.3, ("violation",), ("H",)),
    ("L5 H200 N1", 5, 200, "one", 0.2, -0.3, ("violation",), ("H",)),
    ("L10 H50 N2 two holes", 10, 50, "two_holes", 0.2, -0.02, ("violation",), ("N",)),
    ("L10 H50 N2 moving", 10, 50, "moving", 0.2, -0.3, ("violation",), ("N",)),
    ("L5 H50 N1 binding", 5, 50, "one", 0.2, -0.02, ("C-CMDP",), ()),
    ("L10 H50 N1 binding", 10, 50, "one", 0.2, -0.02, ("C-CMDP",), ()),
    ("L20 H200 N1", 20, 200, "one", 0.2, -0.3, ("violation",), ()),
    ("L20 H200 N1 binding", 20, 200, "one", 0.2, -0.02, ("C-CMDP",), ()),
)


def _instance(factory: str, kwargs: dict):
    from clhf_exact import envs

    return getattr(envs, factory)(**kwargs)


def _worker(tool: str, query: str, factory: str, kwargs: dict) -> dict:
    """One computation in this process: its value, wall seconds and peak RSS."""
    import numpy as np

    from clhf_exact.budget import peak_rss

    lake = _instance(factory, kwargs)
    mdp, costs = lake.mdp, lake.costs
    uniform = np.full((mdp.horizon, mdp.n_states, mdp.n_actions), 1.0 / mdp.n_actions)
    start = time.perf_counter()
    if tool == "clhf_exact":
        import clhf_exact as ce

        if query == "violation":
            value = ce.violation_probability(mdp, uniform, costs)
        elif query == "min violation":
            value = ce.min_violation_probability(mdp, costs)
        else:
            value = ce.solve_chance_constrained(mdp, costs, DELTA[0] / DELTA[1]).value
        states = None
    else:
        import tempfile

        import stormpy

        from clhf_exact.io.export import to_prism

        formula = {
            "violation": 'P=? [F "violated"]',
            "min violation": 'Pmin=? [F "violated"]',
            "C-CMDP": f'multi(R{{"r"}}max=? [C], P<={DELTA[0]}/{DELTA[1]} [F "violated"])',
        }[query]
        with tempfile.NamedTemporaryFile("w", suffix=".prism", delete=False) as handle:
            handle.write(to_prism(mdp, costs, uniform if query == "violation" else None))
        program = stormpy.parse_prism_program(handle.name)
        properties = stormpy.parse_properties(formula, program)
        model = stormpy.build_model[stormpy.Rational](program, properties)
        environment = stormpy.environments.exact()
        environment.modelchecker().multi().precision = stormpy.Rational(0)
        result = stormpy.model_checking(model, properties[0], only_initial_states=True, environment=environment)
        value = float(result.get_value(model.initial_states[0]))
        states = int(model.nr_states)
    seconds = time.perf_counter() - start
    peak = peak_rss() / 2**20
    return {"value": float(value), "seconds": seconds, "peak_mib": peak, "states": states}


def _measure(tool: str, query: str, factory: str, kwargs: dict, timeout: float) -> dict:
    arguments = json.dumps({"tool": tool, "query": query, "factory": factory, "kwargs": kwargs})
    try:
        completed = subprocess.run(
            [sys.executable, __file__, "--worker", arguments], capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {timeout:g} s"}
    if completed.returncode != 0:
        return {"error": completed.stderr.strip().splitlines()[-1] if completed.stderr.strip() else "failed"}
    return json.loads(completed.stdout.strip().splitlines()[-1])


def run(instances=DEFAULT_INSTANCES, queries=QUERIES, *, storm_timeout: float = 120.0) -> list[dict]:
    """Measure every (instance, query) with both tools and print one row each; returns the rows."""
    rows = []
    header = (
        f"{'instance':32} {'query':14} {'clhf s':>8} {'Storm s':>8} {'time x':>7} {'clhf MiB':>9} "
        f"{'Storm MiB':>9} {'mem x':>6} {'Storm states':>12} {'|diff|':>9}"
    )
    print(header)
    print("-" * len(header))
    for label, factory, kwargs in instances:
        for query in queries:
            ours = _measure("clhf_exact", query, factory, kwargs, timeout=600)
            storm = _measure("storm", query, factory, kwargs, timeout=storm_timeout)
            row = {"instance": label, "query": query, "clhf_exact": ours, "storm": storm}
            rows.append(row)
            if "error" in ours or "error" in storm:
                print(f"{label:32} {query:14} clhf_exact: {ours.get('error', 'ok')}; Storm: {storm.get('error', 'ok')}")
                continue
            print(
                f"{label:32} {query:14} {ours['seconds']:8.3f} {storm['seconds']:8.3f} "
                f"{storm['seconds'] / ours['seconds']:7.1f} {ours['peak_mib']:9.0f} {storm['peak_mib']:9.0f} "
                f"{storm['peak_mib'] / ours['peak_mib']:6.2f} {storm['states']:12,} "
                f"{abs(storm['value'] - ours['value']):9.1e}",
                flush=True,
            )
    return rows


def lakes(out: Path, *, storm_timeout: float = 120.0) -> list[dict]:
    """Issue 13's curve on the L×L lakes (see the module docstring): prints every row, writes the table and figure."""
    header = (
        f"{'instance':24} {'query':10} {'clhf s':>8} {'Storm s':>9} {'time x':>7} {'clhf MiB':>9} "
        f"{'Storm MiB':>9} {'Storm states':>12} {'rel diff':>9}"
    )
    print(header)
    print("-" * len(header))
    rows, timed_out = [], {}
    for label, size, horizon, constraints, danger, safe, queries, series in LAKE_CASES:
        kwargs = {
            "size": size,
            "horizon": horizon,
            "constraints": constraints,
            "danger_cost": danger,
            "safe_cost": safe,
        }
        for query in queries:
            ours = _measure("clhf_exact", query, "lake", kwargs, timeout=600)
            # A Storm timeout on a smaller instance of the same curve (same query, same N and costs) rules out
            # the larger ones: each has a larger product.
            key = (query, constraints, safe)
            blocker = next(
                (name for (k, name), (l0, h0) in timed_out.items() if k == key and size >= l0 and horizon >= h0), None
            )
            if blocker is not None:
                storm = {"error": f"not run: Storm timed out on the smaller {blocker}"}
            else:
                storm = _measure("storm", query, "lake", kwargs, timeout=storm_timeout)
                if storm.get("error", "").startswith("timeout"):
                    timed_out[(key, label)] = (size, horizon)
            row = {
                "instance": label,
                "query": query,
                "L": size,
                "H": horizon,
                "constraints": constraints,
                "series": list(series),
                "clhf_exact": ours,
                "storm": storm,
            }
            rows.append(row)
            storm_cells = (
                f"{storm['seconds']:9.3f} {storm['seconds'] / ours['seconds']:7.1f}"
                if "error" not in storm
                else f"{'-':>9} {'-':>7}"
            )
            ours_cells = f"{ours['seconds']:8.3f}" if "error" not in ours else f"{'-':>8}"
            print(
                f"{label:24} {query:10} {ours_cells} {storm_cells} "
                f"{ours.get('peak_mib', float('nan')):9.0f} {storm.get('peak_mib', float('nan')):9.0f} "
                f"{storm.get('states') or 0:12,} "
                f"{_relative_difference(storm.get('value', float('nan')), ours.get('value', float('nan'))):9.1e}"
                f"{'  clhf_exact: ' + ours['error'] if 'error' in ours else ''}"
                f"{'  Storm: ' + storm['error'] if 'error' in storm else ''}",
                flush=True,
            )
    behind = [
        row
        for row in rows
        if "error" not in row["storm"]
        and "error" not in row["clhf_exact"]
        and row["clhf_exact"]["seconds"] >= row["storm"]["seconds"]
    ]
    print()
    if behind:
        for row in behind:
            print(f"clhf_exact NOT ahead of Storm: {row['instance']} {row['query']}")
    else:
        finished = sum("error" not in row["storm"] for row in rows)
        print(f"clhf_exact ahead of Storm on every row where Storm finishes ({finished} of {len(rows)} rows)")
    write_lakes(rows, out, storm_timeout)
    return rows


def _relative_difference(first: float, second: float) -> float:
    """|a − b| / max(|a|, |b|) (0 if both are 0): the violation probabilities here go down to 1e-50."""
    if math.isnan(first) or math.isnan(second):  # a missing value
        return float("nan")
    scale = max(abs(first), abs(second))
    return abs(first - second) / scale if scale > 0 else 0.0


def write_lakes(rows: list[dict], out: Path, storm_timeout: float) -> None:
    """``out/vs_storm_lakes.md`` (every row) and ``out/vs_storm_lakes.png`` (time and memory against L, H, N)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    lines = [
        "clhf_exact vs Storm (exact mode) on the L×L lakes, each run cold in its own process; Storm timeout "
        f"{storm_timeout:g} s. Engine-only curve up to L = 30, H = 400: `scale.md` "
        "(`benchmarks/exact_engine.py --scale`).",
        "",
        "| instance | L | H | constraints | query | clhf_exact s | Storm s | Storm / clhf_exact | clhf_exact MiB "
        "| Storm MiB | Storm states | relative diff |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        ours, storm = row["clhf_exact"], row["storm"]
        ours_s = f"{ours['seconds']:.3f}" if "error" not in ours else ours["error"]
        if "error" in storm:
            storm_cells = f"{storm['error']} | | {ours.get('peak_mib', float('nan')):.0f} | | "
            diff = ""
        else:
            ratio = f"{storm['seconds'] / ours['seconds']:.1f}" if "error" not in ours else ""
            storm_cells = (
                f"{storm['seconds']:.3f} | {ratio} | {ours.get('peak_mib', float('nan')):.0f} | "
                f"{storm['peak_mib']:.0f} | {storm['states']:,}"
            )
            diff = f"{_relative_difference(storm['value'], ours['value']):.1e}" if "error" not in ours else ""
        lines.append(
            f"| {row['instance']} | {row['L']} | {row['H']} | {row['constraints']} | {row['query']} | "
            f"{ours_s} | {storm_cells} | {diff} |"
        )
    (out / "vs_storm_lakes.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (out / "vs_storm_lakes.json").write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")

    panels = (
        ("L", "L (H = 50, N = 1)", lambda row: row["L"]),
        ("H", "H (L = 5, N = 1)", lambda row: row["H"]),
        ("N", "N (L = 10, H = 50)", lambda row: {"one": 1, "two_holes": 2, "moving": 3}[row["constraints"]]),
    )
    figure, axes = plt.subplots(2, len(panels), figsize=(4.5 * len(panels), 7))
    for column, (series, label, x_of) in enumerate(panels):
        chosen = sorted((row for row in rows if series in row["series"] and row["query"] == "violation"), key=x_of)
        for tool, marker in (("clhf_exact", "o-"), ("storm", "s--")):
            done = [row for row in chosen if "error" not in row[tool]]
            axes[0, column].plot([x_of(r) for r in done], [r[tool]["seconds"] for r in done], marker, label=tool)
            axes[1, column].plot([x_of(r) for r in done], [r[tool]["peak_mib"] for r in done], marker, label=tool)
        missing = [row for row in chosen if "error" in row["storm"]]
        if missing:
            axes[0, column].scatter(
                [x_of(r) for r in missing],
                [storm_timeout] * len(missing),
                marker="x",
                color="red",
                label=f"Storm > {storm_timeout:g} s (or not run)",
            )
        axes[0, column].set(xlabel=label, ylabel="seconds (violation probability, cold)", yscale="log")
        axes[1, column].set(xlabel=label, ylabel="peak RSS (MiB)", yscale="log")
        if series == "N":
            for axis in axes[:, column]:
                axis.set_xticks([1, 2, 3], ["one hole", "two holes", "hole + moving"])
        axes[0, column].legend(fontsize=8)
        axes[1, column].legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(out / "vs_storm_lakes.png", dpi=120)
    print(f"wrote {out / 'vs_storm_lakes.md'} and {out / 'vs_storm_lakes.png'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--storm-timeout", type=float, default=120.0, help="seconds per Storm run (default 120)")
    parser.add_argument("--lakes", action="store_true", help="run issue 13's L×L lake curve instead")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    arguments = parser.parse_args()
    if arguments.worker:
        spec = json.loads(arguments.worker)
        print(json.dumps(_worker(spec["tool"], spec["query"], spec["factory"], spec["kwargs"])))
        return
    if arguments.lakes:
        lakes(arguments.out, storm_timeout=arguments.storm_timeout)
        return
    run(storm_timeout=arguments.storm_timeout)


if __name__ == "__main__":
    main()
