"""Exact optima on the paper's FrozenLake (Section 6.1): C-CMDP by LP (Clarabel, HiGHS) and by the
Lagrangian-dual path, problem sizes before and after collapsing, and the best Markov policy's gap.

Run:  python benchmarks/exact_optima.py [--markov-iterations N]

Reports
- the paper's instance: unconstrained optimum, E-CMDP optimum, smallest achievable violation probability,
  C-CMDP optimum for δ ∈ {0.01, 0.05, 0.1}, and whether the chance constraint binds as the paper specifies it;
- binding variants, found by computation: the smallest change of the threshold θ (steps of 0.1) and of
  safe_cost (steps of 0.01) after which every return-optimal policy violates with probability > δ = 0.1;
  the chosen one is the smaller change, measured by the largest change it makes to ν(τ) over trajectories
  (|Δθ|, or H·|Δsafe_cost|); both are reported (safe_cost is the project's named binding variant);
- for each at δ = 0.1: variables before/after collapsing, build and solve times with Clarabel, HiGHS (interior
  point) and the dual path, their optima, the targets (LP < 10 s on 2 cores; dual ≥ 100× faster than
  the Clarabel LP, same optimum to 1e-6).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings
from fractions import Fraction

import numpy as np

from clhf_exact.engine.augmented import UNDECIDED, build_layered_mdp, layered_mdp
from clhf_exact.envs.frozen_lake import frozen_lake, frozen_lake_variant
from clhf_exact.solvers.lagrangian import lagrangian_policy
from clhf_exact.solvers.markov_chance import best_markov_policy
from clhf_exact.solvers.optimal import (
    chance_lp,
    min_violation_probability,
    solve_chance_constrained,
    solve_expected_constrained,
    solve_unconstrained,
)

DELTA = 0.1
DELTAS = (0.01, 0.05, 0.1)
HIGHS_IPM = {"highs_options": {"solver": "ipm"}}
DUAL_REPEATS = 5
LP_TARGET_SECONDS = 10.0
SPEEDUP_TARGET = 100.0
AGREEMENT_TARGET = 1e-6


def _timed(function, *args, **kwargs):
    start = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - start


def _least_violation_of_optimal(instance) -> float:
    """P(ν > 0) of the least-violating return-optimal policy: the constraint binds iff this exceeds δ."""
    return lagrangian_policy(layered_mdp(instance.mdp, instance.costs), 0.0).violation_probability


def _smallest_binding_step(make, limit: int) -> int:
    """Smallest k in 1..limit with make(k) binding at δ, by bisection (the violation is monotone in k)."""
    low, high = 0, limit
    if _least_violation_of_optimal(make(high)) <= DELTA:
        raise RuntimeError(f"no binding variant up to step {limit}")
    while high - low > 1:
        middle = (low + high) // 2
        if _least_violation_of_optimal(make(middle)) > DELTA:
            high = middle
        else:
            low = middle
    return high


def _binding_variants(horizon: int) -> list[tuple[str, object]]:
    """The two single-parameter binding variants, the one with the smaller change of ν first."""
    threshold = Fraction(-_smallest_binding_step(lambda k: frozen_lake(threshold=Fraction(-k, 10)), 500), 10)
    safe_cost = Fraction(
        -30 + _smallest_binding_step(lambda k: frozen_lake(safe_cost=Fraction(-30 + k, 100)), 130), 100
    )
    variants = [
        (
            float(abs(threshold)),
            f"threshold={float(threshold):g}",
            frozen_lake(threshold=threshold),
            "steps of 0.1",
            "|Δθ|",
        ),
        (
            horizon * float(abs(safe_cost - Fraction(-3, 10))),
            f"safe_cost={float(safe_cost):g}",
            frozen_lake(safe_cost=safe_cost),
            "steps of 0.01",
            "H·|Δsafe_cost|",
        ),
    ]
    variants.sort(key=lambda variant: variant[0])
    print(
        "binding variants (smallest change of one parameter after which every return-optimal policy violates "
        f"w.p. > {DELTA:g}; size of a change = the largest change it makes to ν(τ) over trajectories):"
    )
    for change, name, instance, steps, measure in variants:
        print(
            f"  {name} ({steps}; {measure} = {change:g}): least violation of return-optimal policies "
            f"{_least_violation_of_optimal(instance):.6f}"
        )
    named = frozen_lake_variant("binding")
    matches = [
        name
        for _, name, instance, _, _ in variants
        if instance.mdp.fingerprint == named.mdp.fingerprint and instance.costs.fingerprint == named.costs.fingerprint
    ]
    print(
        f"  chosen: {variants[0][1]} (smallest change of ν); "
        f"clhf_exact.envs FROZEN_LAKE_VARIANTS['binding'] = {matches[0] if matches else 'neither'}"
    )
    return [(name, instance) for _, name, instance, _, _ in variants]


def _report_instance(name: str, instance) -> None:
    mdp, costs = instance.mdp, instance.costs
    layered = layered_mdp(mdp, costs)
    unconstrained = solve_unconstrained(mdp, costs)
    least = lagrangian_policy(layered, 0.0)
    print(f"[{name}] unconstrained optimum (backward induction): {unconstrained.value:.10f}")
    print(
        f"[{name}]   violation probability of the backward-induction policy: {unconstrained.violation_probability:.6g}; "
        f"least among return-optimal policies: {least.violation_probability:.6g}"
    )
    expected = solve_expected_constrained(mdp, costs)
    print(
        f"[{name}] E-CMDP optimum (v_c <= 0, Clarabel): {expected.value:.10f} (v_c = {expected.expected_costs[0]:.6g}, "
        f"its violation probability {expected.violation_probability:.6g})"
    )
    smallest, dp_time = _timed(min_violation_probability, mdp, costs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        smallest_lp, lp_time = _timed(min_violation_probability, mdp, costs, solver="CLARABEL")
    print(
        f"[{name}] smallest achievable violation probability: {smallest:.10g} (backward induction, {dp_time:.3f} s); "
        f"LP with the violation as objective (Clarabel): {smallest_lp:.3g} ({lp_time:.2f} s)"
    )
    for delta in DELTAS:
        result = solve_chance_constrained(mdp, costs, delta, solver="DUAL")
        binds = result.value < unconstrained.value - 1e-9
        print(
            f"[{name}] C-CMDP optimum, δ = {delta:g}: {result.value:.10f} (violation {result.violation_probability:.6g}, "
            f"λ* = {result.multiplier:.6g}); constraint binds: {'yes' if binds else 'no'}"
        )


def _report_timings(name: str, instance) -> dict:
    mdp, costs = instance.mdp, instance.costs
    full, full_time = _timed(build_layered_mdp, mdp, costs, collapse=False)
    collapsed, collapsed_time = _timed(build_layered_mdp, mdp, costs, collapse=True)
    problem, lp_build_time = _timed(chance_lp, layered_mdp(mdp, costs))
    undecided = sum(int(np.count_nonzero(layer.status == UNDECIDED)) for layer in collapsed.layers[:-1])
    n_open = sum(len(nodes) for nodes in problem.undecided)
    print(
        f"[{name}] nodes: {full.n_nodes} uncollapsed, {collapsed.n_nodes} collapsed; in layers 0..H-1 {undecided} "
        f"undecided by the collapse rule, {n_open} open"
    )
    print(
        f"[{name}] LP variables (node, action): {full.n_state_actions} uncollapsed -> {collapsed.n_state_actions} collapsed "
        f"-> {problem.n_variables} in the LP (open nodes: both outcomes still reachable); "
        f"{problem.equality.shape[0] + 1} constraints"
    )
    print(
        f"[{name}] build: layered MDP {full_time:.3f} s uncollapsed, {collapsed_time:.3f} s collapsed; LP assembly {lp_build_time:.3f} s"
    )
    results = {}
    for solver, options in (("CLARABEL", {}), ("HIGHS", HIGHS_IPM)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = solve_chance_constrained(mdp, costs, DELTA, solver=solver, solver_options=options)
        label = solver + (" (ipm)" if options else "")
        results[label] = result
        print(
            f"[{name}] {label:22s} status {result.status:18s} solve {result.solve_time:8.3f} s (solver {result.solver_time:.3f} s, "
            f"{result.iterations} it, {result.n_variables} vars) build {result.build_time:.3f} s; LP optimum {result.lp_value:.10f}, "
            f"policy re-evaluated {result.value:.10f}, violation {result.violation_probability:.3e}, engine vs solver {result.discrepancy:.1e}"
        )
    dual_times = []
    for _ in range(DUAL_REPEATS):
        dual = solve_chance_constrained(mdp, costs, DELTA, solver="DUAL")
        dual_times.append(dual.solve_time)
    results["DUAL"] = dual
    print(
        f"[{name}] {'DUAL':22s} solve {min(dual_times):8.4f} s (best of {DUAL_REPEATS}; median {np.median(dual_times):.4f} s, "
        f"{dual.iterations} batched backward sweeps) build {dual.build_time:.3f} s; optimum {dual.value:.10f} "
        f"(D(λ*) = {dual.lp_value:.10f}, λ* = {dual.multiplier:.6g}), violation {dual.violation_probability:.12g}"
    )
    clarabel = results["CLARABEL"]
    speedup = clarabel.solve_time / min(dual_times)
    agreement = abs(clarabel.lp_value - dual.value)
    print(
        f"[{name}] targets: Clarabel LP {clarabel.solve_time:.2f} s {'<' if clarabel.solve_time < LP_TARGET_SECONDS else '>='} "
        f"{LP_TARGET_SECONDS:g} s: {'met' if clarabel.solve_time < LP_TARGET_SECONDS else 'NOT met'}; "
        f"dual {speedup:.0f}x faster than the Clarabel LP (target {SPEEDUP_TARGET:g}x): "
        f"{'met' if speedup >= SPEEDUP_TARGET else 'NOT met'}; |LP optimum - dual optimum| = {agreement:.1e} "
        f"(re-evaluated LP policy: {abs(clarabel.value - dual.value):.1e}; target {AGREEMENT_TARGET:g}): "
        f"{'met' if agreement <= AGREEMENT_TARGET else 'NOT met'}"
    )
    highs = results["HIGHS (ipm)"]
    print(f"[{name}] Clarabel vs HiGHS optimum: {abs(clarabel.lp_value - highs.lp_value):.1e}")
    return results


def _report_markov(name: str, instance, iterations: int, augmented) -> None:
    result, elapsed = _timed(
        best_markov_policy,
        instance.mdp,
        instance.costs,
        DELTA,
        restarts=4,
        iterations=iterations,
        seed=0,
        augmented=augmented,
    )
    print(
        f"[{name}] best Markov policy π_h(a|s) (primal-dual, 4 restarts x {iterations} iterations, seed 0, {elapsed:.1f} s): "
        f"return {result.value:.10f}, violation {result.violation_probability:.6g}, feasible {result.feasible}; "
        f"gap to the augmented optimum {result.optimum:.10f}: {result.gap:.6g}"
    )
    print(
        f"[{name}]   per restart (projection of the augmented optimum, uniform, random, random): "
        + ", ".join(f"{v:.6f}" for v in result.restart_values)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--markov-iterations", type=int, default=300, help="primal-dual iterations per restart")
    args = parser.parse_args()

    from importlib.metadata import version

    print(
        f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} (1 min); python {platform.python_version()}, "
        f"numpy {np.__version__}, cvxpy {version('cvxpy')}, clarabel {version('clarabel')}, highspy {version('highspy')}"
    )
    paper = frozen_lake()
    print(
        f"paper's FrozenLake: S = {paper.mdp.n_states}, A = {paper.mdp.n_actions}, H = {paper.mdp.horizon}, "
        f"danger_cost 0.2, safe_cost -0.3, θ = 0, δ = {paper.delta:g}"
    )
    _report_instance("paper", paper)
    variants = _binding_variants(paper.mdp.horizon)
    for name, instance in variants:
        _report_instance(name, instance)
    for name, instance in [("paper", paper), *variants]:
        results = _report_timings(name, instance)
        if name != "paper":
            _report_markov(name, instance, args.markov_iterations, results["DUAL"])
    print(f"load average at the end: {os.getloadavg()[0]:.2f} (timings on a shared machine scale with it)")


if __name__ == "__main__":
    main()
