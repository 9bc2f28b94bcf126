"""Section 6.1's FrozenLake as specified: does its chance constraint bind, and what is the best return?

The constraint binds iff the exact C-CMDP optimum (over all history-dependent policies, the Lagrangian-dual
path of :mod:`clhf_exact.lagrangian`) is below the unconstrained optimum (backward induction). This criterion
does not depend on which of several reward-optimal policies one looks at.
"""

from __future__ import annotations

from fractions import Fraction

from clhf_exact.claims.base import CheckConfig, ClaimResult, Correction
from clhf_exact.envs.frozen_lake import FROZEN_LAKE_VARIANTS, frozen_lake
from clhf_exact.optimal import min_violation_probability, solve_chance_constrained, solve_unconstrained

CLAIM = "Section 6.1"
STATEMENT = (
    "In the modified FrozenLake (danger cost 0.2, other steps −0.3, H = 50, δ = 0.1) the chance constraint shapes the "
    "optimal policy, and the proposed method 'achieves a return of more than 30'."
)
#: Numbers below this are rounding (the values are sums of ~50 rewards).
VALUE_TOLERANCE = 1e-7


def binding_gap(delta: float = 0.1, **parameters) -> dict:
    """Unconstrained optimum, C-CMDP optimum and their gap for ``frozen_lake(**parameters)``."""
    lake = frozen_lake(delta=delta, **parameters)
    unconstrained = solve_unconstrained(lake.mdp, lake.costs)
    constrained = solve_chance_constrained(lake.mdp, lake.costs, delta, solver="DUAL")
    return {
        "unconstrained_value": unconstrained.value,
        "unconstrained_policy_violation": unconstrained.violation_probability,
        "constrained_value": constrained.value,
        "constrained_violation": constrained.violation_probability,
        "gap": unconstrained.value - constrained.value,
        "binds": unconstrained.value - constrained.value > VALUE_TOLERANCE,
    }


def first_binding(values, parameter: str, delta: float = 0.1):
    """The first value of ``parameter`` in ``values`` for which the constraint binds, or ``None``."""
    for value in values:
        if binding_gap(delta, **{parameter: value})["binds"]:
            return value
    return None


def check_frozen_lake(delta: float = 0.1, safe_grid=None, danger_grid=None) -> dict:
    safe_grid = [Fraction(-k, 100) for k in range(30, -1, -1)] if safe_grid is None else safe_grid
    danger_grid = [Fraction(k, 10) for k in range(2, 11)] if danger_grid is None else danger_grid
    paper = binding_gap(delta)
    lake = frozen_lake()
    per_delta = {str(d): solve_chance_constrained(lake.mdp, lake.costs, d, solver="DUAL").value for d in (0.01, 0.05, 0.1)}
    smallest = min_violation_probability(lake.mdp, lake.costs)
    safe_binding = first_binding(safe_grid, "safe_cost", delta)
    danger_binding = first_binding(danger_grid, "danger_cost", delta)
    named = binding_gap(delta, **FROZEN_LAKE_VARIANTS["binding"])
    return {
        "paper": paper,
        "paper_constrained_value_by_delta": per_delta,
        "paper_min_violation_probability": getattr(smallest, "value", smallest),
        "first_binding_safe_cost": None if safe_binding is None else float(safe_binding),
        "first_binding_danger_cost": None if danger_binding is None else float(danger_binding),
        "danger_grid": [float(v) for v in danger_grid],
        "named_binding_variant": {k: float(v) for k, v in FROZEN_LAKE_VARIANTS["binding"].items()},
        "named_binding_matches_search": safe_binding is not None
        and Fraction(FROZEN_LAKE_VARIANTS["binding"].get("safe_cost", 0)) == safe_binding,
        "binding": named,
    }


def decide(numbers: dict) -> str:
    """``refuted`` when the constraint does not bind as specified or the best return is ≤ 30."""
    if not numbers["paper"]["binds"] or numbers["paper"]["unconstrained_value"] <= 30:
        return "refuted"
    return "confirmed"


def run(config: CheckConfig) -> ClaimResult:
    numbers = check_frozen_lake()
    verdict = decide(numbers)
    paper, binding = numbers["paper"], numbers["binding"]
    evidence = (
        f"as specified the constraint does not bind: unconstrained optimum {paper['unconstrained_value']:.4f} (its exact "
        f"violation probability {paper['unconstrained_policy_violation']:.3g}) = C-CMDP optimum at δ = 0.1; the best return "
        f"of any policy is {paper['unconstrained_value']:.2f} ≤ 30; safe cost −0.3 → {numbers['first_binding_safe_cost']} "
        f"binds (C-CMDP {binding['constrained_value']:.4f} < {binding['unconstrained_value']:.4f})"
    )
    corrections = (
        Correction(
            "Section 6.1, the true constraint",
            "with cost 0.2 in danger zones and −0.3 elsewhere, H = 50, a trajectory violates only after more than 30 danger "
            "steps; the reward-optimal policy violates with probability "
            f"{paper['unconstrained_policy_violation']:.3g} and δ = 0.1 never binds",
            f"a binding variant: safe-step cost {numbers['first_binding_safe_cost']} (named 'binding' in "
            "clhf_exact.envs.FROZEN_LAKE_VARIANTS; danger cost up to 1 does not bind: first binding danger cost "
            f"{numbers['first_binding_danger_cost']})",
            bool(binding["binds"] and numbers["named_binding_matches_search"]),
            f"C-CMDP optimum {binding['constrained_value']:.6f} < unconstrained {binding['unconstrained_value']:.6f}, "
            f"its violation {binding['constrained_violation']:.6f} ≤ 0.1",
        ),
    )
    never_binds = (
        "The reward-optimal policy violates with probability exactly 0, so the constraint binds for no δ ≥ 0 and, as "
        "specified, the experiment cannot tell a constrained from an unconstrained learner. "
        if paper["unconstrained_policy_violation"] == 0 else ""
    )
    danger = numbers["first_binding_danger_cost"]
    details = (
        "Exact optima on the paper's FrozenLake (docs/design.md's reading of Section 6.1): C-CMDP optimum by δ "
        f"{numbers['paper_constrained_value_by_delta']}, smallest achievable violation probability "
        f"{numbers['paper_min_violation_probability']:.3g}. {never_binds}"
        f"On the safe-step cost grid −0.30, −0.29, …, 0 the first binding value is {numbers['first_binding_safe_cost']}; "
        f"on the danger-cost grid {numbers['danger_grid']} "
        + ("none binds. " if danger is None else f"the first binding value is {danger}. ")
        + f"The best return of any policy is {paper['unconstrained_value']:.4f} (start uniform over the three chairs, "
        "reward 1 per step at the goal), against the paper's 'more than 30'."
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers, corrections=corrections)
