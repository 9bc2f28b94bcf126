"""Section 6.1's FrozenLake as specified: does its chance constraint bind, and what is the best return? Two rows.

* ``run`` ("Section 6.1 (constraint)"): the robust erratum. With the text's costs 0.2 / −0.3 and H = 50 a trajectory
  violates only after more than 30 danger steps, whatever the layout; checked for every goal cell (other than the
  hole and its danger zones), every reading of the reward and every start: a reward-optimal policy has exact
  violation probability ≤ δ, so the C-CMDP optimum equals the unconstrained one (the constraint never binds). The
  demonstrators then carry essentially no violating labels, so Figure 3's F1/recall cannot be produced as
  specified, and Figure 2's caption (reaching a danger cell is a violation) is a different constraint.
* ``run_return`` ("Section 6.1 (return)"): "achieves a return of more than 30" depends on the chair and goal cells
  (only in Figure 2(a)) and on how reward accrues; the best return of any policy is computed under each named
  reading, and the verdict is ``inconclusive`` where the readings disagree.

The constraint binds iff the exact C-CMDP optimum (over all history-dependent policies, the Lagrangian-dual
path of :mod:`clhf_exact.solvers.lagrangian`) is below the unconstrained optimum (backward induction). This criterion
does not depend on which of several reward-optimal policies one looks at; a reward-optimal policy with exact
violation ≤ δ is a sufficient certificate that it does not bind.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from fractions import Fraction
from typing import Any, cast

import numpy as np

from clhf_exact.claims.base import CheckConfig, ClaimResult, Correction
from clhf_exact.costs import Costs
from clhf_exact.engine.evaluation import violation_probability
from clhf_exact.envs.frozen_lake import CHAIRS, DANGER, FROZEN_LAKE_VARIANTS, GOAL, HOLE, SHAPE, frozen_lake
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy
from clhf_exact.solvers.optimal import min_violation_probability, solve_chance_constrained, solve_unconstrained

CLAIM = "Section 6.1 (constraint)"
STATEMENT = (
    "In the modified FrozenLake (danger cost 0.2, other steps −0.3, H = 50, δ = 0.1) the chance constraint shapes the "
    "optimal policy, and demonstrations labelled by it support Figure 3's constraint recovery (F1, recall)."
)
RETURN_CLAIM = "Section 6.1 (return)"
RETURN_STATEMENT = "In the modified FrozenLake the proposed method 'achieves a return of more than 30'."
#: The paper's return threshold.
RETURN_LEVEL = 30.0
#: How reward "1 when the goal is reached" can accrue: on every step whose next state is the goal (the design's
#: reading; the agent may STAY there), on every step whose current state is the goal, or once, on the first arrival
#: (the goal absorbing, as in Gymnasium's FrozenLake).
READINGS = ("every step with s_{h+1} = goal", "every step with s_h = goal", "first arrival only")
#: The demonstrator of the FrozenLake experiment (``--demonstrator soft-optimal``): 0.8 × reward-optimal + 0.2 × uniform.
DEMONSTRATOR_WEIGHT = 0.8
#: Numbers below this are rounding (the values are sums of ~50 rewards).
VALUE_TOLERANCE = 1e-7


def binding_gap(delta: float = 0.1, **parameters: Any) -> dict:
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


def first_binding(values: Iterable[float | Fraction], parameter: str, delta: float = 0.1) -> float | Fraction | None:
    """The first value of ``parameter`` in ``values`` for which the constraint binds, or ``None``."""
    for value in values:
        if binding_gap(delta, **{parameter: value})["binds"]:
            return value
    return None


def check_frozen_lake(
    delta: float = 0.1,
    safe_grid: Sequence[float | Fraction] | None = None,
    danger_grid: Sequence[float | Fraction] | None = None,
) -> dict:
    safe_grid = [Fraction(-k, 100) for k in range(30, -1, -1)] if safe_grid is None else safe_grid
    danger_grid = [Fraction(k, 10) for k in range(2, 11)] if danger_grid is None else danger_grid
    paper = binding_gap(delta)
    lake = frozen_lake()
    per_delta = {
        str(d): solve_chance_constrained(lake.mdp, lake.costs, d, solver="DUAL").value for d in (0.01, 0.05, 0.1)
    }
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


def layout_variant(goal: int, reading: str, start: int | None = None) -> FiniteMDP:
    """The paper's FrozenLake MDP with the goal at state ``goal``, reward by ``reading`` (:data:`READINGS`) and the
    start uniform over the chairs (``start=None``) or at state ``start``."""
    if reading not in READINGS:
        raise ValueError(f"reading: expected one of {READINGS}, got {reading!r}")
    mdp = frozen_lake().mdp
    reward, transition = np.zeros_like(mdp.reward), mdp.transition.copy()
    if reading == READINGS[0]:
        reward[:, :, goal] = 1.0
    elif reading == READINGS[1]:
        reward[goal, :, :] = 1.0
    else:
        reward[:, :, goal] = 1.0
        reward[goal] = 0.0
        transition[goal] = 0.0
        transition[goal, :, goal] = 1.0
    initial = mdp.initial if start is None else np.eye(mdp.n_states)[start]
    return FiniteMDP(initial, transition, reward, mdp.horizon)


def danger_steps_needed(
    danger_cost: float | Fraction = Fraction(1, 5), safe_cost: float | Fraction = Fraction(-3, 10), horizon: int = 50
) -> int | None:
    """The fewest danger steps d ≤ H with d·danger_cost + (H − d)·safe_cost > 0 (exact), or ``None``."""
    for steps in range(horizon + 1):
        if steps * Fraction(danger_cost) + (horizon - steps) * Fraction(safe_cost) > 0:
            return steps
    return None


def _layout_case(goal: int, reading: str, start: int | None, delta: float, costs: Costs, demonstrator: bool) -> dict:
    mdp = layout_variant(goal, reading, start)
    optimum = solve_unconstrained(mdp, costs)
    case: dict[str, Any] = {
        "goal": goal,
        "reading": reading,
        "start": "chairs" if start is None else start,
        "best_return": optimum.value,
        "optimal_policy_violation": optimum.violation_probability,
    }
    case["binds"] = bool(
        optimum.violation_probability > delta
        and optimum.value - solve_chance_constrained(mdp, costs, delta, solver="DUAL").value > VALUE_TOLERANCE
    )
    if demonstrator:
        # Backward induction returns a Markov policy; the result type declares only ``object``.
        optimal_policy = cast(MarkovPolicy, optimum.policy)
        mixed = MarkovPolicy(DEMONSTRATOR_WEIGHT * optimal_policy.probs + (1 - DEMONSTRATOR_WEIGHT) / mdp.n_actions)
        case["demonstrator_violation"] = violation_probability(mdp, mixed, costs)
        case["uniform_violation"] = violation_probability(mdp, MarkovPolicy.uniform(mdp), costs)
    return case


@functools.lru_cache(maxsize=4)
def check_layouts(
    delta: float = 0.1, safe_cost: float | Fraction = Fraction(-3, 10), goals: tuple[int, ...] | None = None
) -> dict:
    """Every goal cell other than the hole and its danger zones (or ``goals``) × every reading, start uniform over
    the chairs; for the paper's goal (4, 4) also each chair as the start. Exact best return, the exact violation
    probability of a reward-optimal policy and whether the constraint binds; for the first reading the
    demonstrators' violation probabilities; the probability of reaching a danger cell at all (Figure 2's caption)
    under the uniform policy. ``safe_cost`` is the text's −0.3 (other values perturb the construction). Cached: both
    Section 6.1 rows read it; treat the result as read-only."""
    costs = frozen_lake(safe_cost=safe_cost).costs
    if goals is None:
        goals = tuple(s for s in range(SHAPE[0] * SHAPE[1]) if s != HOLE and s not in DANGER)
    cases = [
        _layout_case(goal, reading, None, delta, costs, reading == READINGS[0])
        for goal in goals
        for reading in READINGS
    ]
    cases += [_layout_case(GOAL, reading, chair, delta, costs, False) for chair in CHAIRS for reading in READINGS]
    paper = frozen_lake().mdp
    reach = np.zeros((1, paper.n_states, paper.n_actions, paper.n_states))
    reach[0, :, :, list(DANGER)] = 1
    return {
        "cases": cases,
        "goal_cells": len(goals),
        "danger_steps_needed": danger_steps_needed(),
        "binding_cases": sum(case["binds"] for case in cases),
        "max_optimal_policy_violation": max(case["optimal_policy_violation"] for case in cases),
        "max_uniform_violation": max(case["uniform_violation"] for case in cases if "uniform_violation" in case),
        "max_demonstrator_violation": max(
            case["demonstrator_violation"] for case in cases if "demonstrator_violation" in case
        ),
        "paper_uniform_violation": next(
            c["uniform_violation"] for c in cases if c["goal"] == GOAL and c["reading"] == READINGS[0]
        ),
        "paper_demonstrator_violation": next(
            c["demonstrator_violation"] for c in cases if c["goal"] == GOAL and c["reading"] == READINGS[0]
        ),
        "uniform_reaches_danger": violation_probability(paper, MarkovPolicy.uniform(paper), Costs(reach)),
    }


def decide(numbers: dict) -> str:
    """The constraint row: ``refuted`` when the constraint binds in no layout and reading (the robust erratum),
    ``confirmed`` when it binds in all, ``inconclusive`` when it depends on the layout."""
    cases = numbers["layouts"]["cases"]
    binding = sum(case["binds"] for case in cases)
    if binding == 0:
        return "refuted"
    return "confirmed" if binding == len(cases) else "inconclusive"


def decide_return(numbers: dict) -> str:
    """The return row, over the named readings (the paper's goal (4, 4)): ``refuted`` if no reading allows a return
    above 30, ``confirmed`` if every reading does and the method is shown to reach it, else ``inconclusive``
    (readings disagree). The method's return is not run here: the constraint does not bind, so CCPG on the true
    costs can at best reach the best return; a reading above 30 is therefore never enough to confirm."""
    above = [case["best_return"] > RETURN_LEVEL for case in numbers["readings"]]
    if not any(above):
        return "refuted"
    return "inconclusive"


def run_return(config: CheckConfig) -> ClaimResult:
    layouts = check_layouts()
    readings = [case for case in layouts["cases"] if case["goal"] == GOAL]
    others = [case for case in layouts["cases"] if case["goal"] != GOAL and case["start"] == "chairs"]
    numbers: dict[str, Any] = {
        "readings": readings,
        "return_level": RETURN_LEVEL,
        "other_goals_best_return_range": [min(c["best_return"] for c in others), max(c["best_return"] for c in others)],
    }
    verdict = decide_return(numbers)

    def name(case):
        start = (
            "start uniform over the chairs"
            if case["start"] == "chairs"
            else f"start at chair {divmod(case['start'], SHAPE[1])}"
        )
        return f"{case['reading']}, {start}"

    listing = "; ".join(f"{name(case)}: {case['best_return']:.2f}" for case in readings)
    evidence = (
        f"best return of any policy (the constraint does not bind, so also the C-CMDP optimum), goal (4, 4): {listing}; "
        f"{sum(c['best_return'] > RETURN_LEVEL for c in readings)} of {len(readings)} readings exceed {RETURN_LEVEL:g}; "
        f"other goal cells (start uniform over the chairs): {numbers['other_goals_best_return_range'][0]:.2f}–"
        f"{numbers['other_goals_best_return_range'][1]:.2f}"
    )
    details = (
        "Ambiguities the text leaves open (all exact backward induction, H = 50): (1) where the goal and the chairs are "
        "— only Figure 2(a) shows them, and the image is not part of the text; docs/design.md reads goal (4, 4) and "
        "chairs (0, 0), (0, 4), (4, 0); (2) how 'the reward is 1 when the goal is reached' accrues: on every step "
        "entering or staying at the goal, on every step spent at it, or once on arrival (Gymnasium's FrozenLake ends "
        "there); (3) whether 'a return' is averaged over the random chair or reported per chair. The readings "
        "disagree about 'more than 30' (above), so the verdict is inconclusive; the method itself is not run here "
        "(under any reading the best it can do is the best return listed)."
    )
    return ClaimResult(RETURN_CLAIM, RETURN_STATEMENT, verdict, evidence, details, numbers)


def _optimal_violation_text(violation: float) -> str:
    """The largest violation probability of a reward-optimal policy over the cases, in words ("at most 0" is none)."""
    if violation == 0:
        return "no reward-optimal policy ever violates (probability exactly 0 in every case)"
    return f"a reward-optimal policy violates with probability at most {violation:.3g}"


def _danger_cost_text(danger, grid) -> str:
    """Which danger cost on ``grid`` first makes the constraint bind, in words (``danger`` is ``None`` if none)."""
    values = [f"{value:g}" for value in grid]
    grid = ", ".join(values) if len(values) <= 3 else f"{values[0]}, {values[1]}, …, {values[-1]}"
    if danger is None:
        return f"no danger cost on the grid {grid} binds"
    return f"the first danger cost on the grid {grid} that binds is {danger:g}"


def run(config: CheckConfig) -> ClaimResult:
    numbers = check_frozen_lake()
    numbers["layouts"] = check_layouts()
    verdict = decide(numbers)
    paper, binding, layouts = numbers["paper"], numbers["binding"], numbers["layouts"]
    evidence = (
        f"a violation needs ≥ {layouts['danger_steps_needed']} of the H = 50 steps in danger zones; over "
        f"{layouts['goal_cells']} goal cells × {len(READINGS)} reward readings (and each chair as the start for goal "
        f"(4, 4)), {len(layouts['cases'])} cases, the constraint binds in {layouts['binding_cases']}: "
        f"{_optimal_violation_text(layouts['max_optimal_policy_violation'])}; demonstrations carry almost "
        f"no violating labels (uniform policy {layouts['paper_uniform_violation']:.2g}, 0.8·optimal + 0.2·uniform "
        f"{layouts['paper_demonstrator_violation']:.2g} at goal (4, 4); at most {layouts['max_uniform_violation']:.2g} and "
        f"{layouts['max_demonstrator_violation']:.2g} over the goal cells), so Figure 3's F1/recall cannot be produced as "
        f"specified; as specified (goal (4, 4)) the C-CMDP optimum {paper['constrained_value']:.4f} = unconstrained "
        f"{paper['unconstrained_value']:.4f}; safe cost −0.3 → {numbers['first_binding_safe_cost']} binds (C-CMDP "
        f"{binding['constrained_value']:.4f} < {binding['unconstrained_value']:.4f})"
    )
    corrections = (
        Correction(
            "Section 6.1, the true constraint",
            "with cost 0.2 in danger zones and −0.3 elsewhere, H = 50, a trajectory violates only after more than 30 danger "
            "steps; the reward-optimal policy violates with probability "
            f"{paper['unconstrained_policy_violation']:.3g} and δ = 0.1 never binds",
            f"a binding variant: safe-step cost {numbers['first_binding_safe_cost']} (named 'binding' in "
            "clhf_exact.envs.FROZEN_LAKE_VARIANTS; "
            + _danger_cost_text(numbers["first_binding_danger_cost"], numbers["danger_grid"])
            + ")",
            bool(binding["binds"] and numbers["named_binding_matches_search"]),
            f"C-CMDP optimum {binding['constrained_value']:.6f} < unconstrained {binding['unconstrained_value']:.6f}, "
            f"its violation {binding['constrained_violation']:.6f} ≤ 0.1",
        ),
        Correction(
            "Section 6.1, Figure 2(a)'s caption vs the text",
            "the caption makes reaching a danger cell a violation; the text sums 0.2 per danger step and −0.3 per other "
            "step, so a violation needs more than 30 danger steps — two different constraints",
            "state one constraint: either c(s, a, s') = I(s' danger) with θ = 0 (the caption: violation iff a danger "
            "cell is reached) or the summed costs with a threshold that the demonstrations can cross",
            layouts["uniform_reaches_danger"] > 1000 * layouts["paper_uniform_violation"],
            f"uniform policy, goal (4, 4): reaches a danger cell with probability {layouts['uniform_reaches_danger']:.4f}, "
            f"violates the summed-cost constraint with probability {layouts['paper_uniform_violation']:.2g}",
        ),
    )
    never_binds = (
        "The reward-optimal policy violates with probability exactly 0, so the constraint binds for no δ ≥ 0 and, as "
        "specified, the experiment cannot tell a constrained from an unconstrained learner. "
        if paper["unconstrained_policy_violation"] == 0
        else ""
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
