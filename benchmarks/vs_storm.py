"""clhf_exact against the Storm model checker (exact mode) on the same instances: wall time and peak memory.

For each instance and query, clhf_exact and Storm each run in a fresh subprocess (so that ``ru_maxrss`` is the
peak of that one computation plus the interpreter and its imports), and the script prints both numbers, their
ratio (Storm / clhf_exact) and the largest difference of the values:

- ``violation``: P^π(ν(T) > 0) of the uniform Markov policy (clhf_exact's engine; Storm's DTMC ``P=? [F "violated"]``);
- ``min violation``: min_π P^π(ν(T) > 0) (``min_violation_probability``; ``Pmin=? [F "violated"]``);
- ``C-CMDP``: the optimum at δ (``solve_chance_constrained`` with DUAL; ``multi(R{"r"}max=? [C], P<=δ [F "violated"])``).

Storm's time is export (:func:`clhf_exact.export.to_prism`) + parse + exact model build + model checking, with
a timeout per run (120 s by default). clhf_exact's time is the layered build plus the query, from a cold cache.

Run ``python benchmarks/vs_storm.py`` (default instances) or call :func:`run` with other instances: each is
``(label, factory, keyword arguments)`` with ``factory`` a function name in :mod:`clhf_exact.envs`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

#: (label, factory in clhf_exact.envs, keyword arguments). Larger lakes: add e.g. an L×L lake family here.
DEFAULT_INSTANCES = (
    ("FrozenLake (paper), H = 50", "frozen_lake", {}),
    ("FrozenLake (binding), H = 50", "frozen_lake_variant", {"name": "binding"}),
    ("FrozenLake (binding), H = 100", "frozen_lake_variant", {"name": "binding", "horizon": 100}),
    ("FrozenLake (paper), H = 100", "frozen_lake", {"horizon": 100}),
)
QUERIES = ("violation", "min violation", "C-CMDP")
DELTA = (1, 10)


def _instance(factory: str, kwargs: dict):
    from clhf_exact import envs

    return getattr(envs, factory)(**kwargs)


def _worker(tool: str, query: str, factory: str, kwargs: dict) -> dict:
    """One computation in this process: its value, wall seconds and peak RSS."""
    import resource

    import numpy as np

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

        from clhf_exact.export import to_prism

        formula = {"violation": 'P=? [F "violated"]', "min violation": 'Pmin=? [F "violated"]',
                   "C-CMDP": f'multi(R{{"r"}}max=? [C], P<={DELTA[0]}/{DELTA[1]} [F "violated"])'}[query]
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
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"value": float(value), "seconds": seconds, "peak_mib": peak, "states": states}


def _measure(tool: str, query: str, factory: str, kwargs: dict, timeout: float) -> dict:
    arguments = json.dumps({"tool": tool, "query": query, "factory": factory, "kwargs": kwargs})
    try:
        completed = subprocess.run([sys.executable, __file__, "--worker", arguments], capture_output=True, text=True,
                                   timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {timeout:g} s"}
    if completed.returncode != 0:
        return {"error": completed.stderr.strip().splitlines()[-1] if completed.stderr.strip() else "failed"}
    return json.loads(completed.stdout.strip().splitlines()[-1])


def run(instances=DEFAULT_INSTANCES, queries=QUERIES, *, storm_timeout: float = 120.0) -> list[dict]:
    """Measure every (instance, query) with both tools and print one row each; returns the rows."""
    rows = []
    header = (f"{'instance':32} {'query':14} {'clhf s':>8} {'Storm s':>8} {'time x':>7} {'clhf MiB':>9} "
              f"{'Storm MiB':>9} {'mem x':>6} {'Storm states':>12} {'|diff|':>9}")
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
            print(f"{label:32} {query:14} {ours['seconds']:8.3f} {storm['seconds']:8.3f} "
                  f"{storm['seconds'] / ours['seconds']:7.1f} {ours['peak_mib']:9.0f} {storm['peak_mib']:9.0f} "
                  f"{storm['peak_mib'] / ours['peak_mib']:6.2f} {storm['states']:12,} "
                  f"{abs(storm['value'] - ours['value']):9.1e}", flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--storm-timeout", type=float, default=120.0, help="seconds per Storm run (default 120)")
    arguments = parser.parse_args()
    if arguments.worker:
        spec = json.loads(arguments.worker)
        print(json.dumps(_worker(spec["tool"], spec["query"], spec["factory"], spec["kwargs"])))
        return
    run(storm_timeout=arguments.storm_timeout)


if __name__ == "__main__":
    main()
