"""Theorem 2 (and Remark 2), checked exactly on random MDPs.

The paper's formula Σ_h E[P_h(S_h, A_h, C_h) ∇ ln π_h(A_h | S_h)] is computed exactly over the nodes of the
cost-augmented layered MDP (:func:`clhf_exact.violation_probability_gradient`) and compared with two
independent derivatives of the exact violation probability: torch autograd through the forward pass, and
central finite differences. Instances include zero transition probabilities, exact cost ties, thresholds,
N ≤ 3 constraints, and cost-augmented policies π_h(a | s, C_h) (Remark 2).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from clhf_exact.claims.base import CheckConfig, ClaimResult
from clhf_exact.costs import CostsLike
from clhf_exact.engine.augmented import build_layered_mdp
from clhf_exact.engine.evaluation import violation_probability
from clhf_exact.engine.gradients import (
    augmented_violation_probability_gradient,
    augmented_violation_probability_gradient_autograd,
    violation_probability_gradient,
    violation_probability_gradient_autograd,
)
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import softmax
from clhf_exact.testing.random import central_difference, random_problem

CLAIM = "Theorem 2"
STATEMENT = (
    "For a differentiable policy π_v, ∇_v P(max_n C_{n,H+1} > 0) = Σ_h E[P_h(S_h, A_h, C_h) ∇_v ln π_{v,h}(A_h | S_h)] "
    "with P_h(s, a, c) = P(max_n C_{n,H+1} > 0 | S_h = s, A_h = a, C_h = c); by Remark 2 also with P_h − V_h, "
    "and for policies that depend on C_h."
)

#: An estimator maps (mdp, logits (H, S, A), costs) to a gradient (H, S, A).
Estimator = Callable

AUTOGRAD_TOLERANCE = 1e-10
FINITE_DIFFERENCE_TOLERANCE = 1e-6


def theorem_2_estimator(mdp: FiniteMDP, logits: np.ndarray, costs: CostsLike) -> np.ndarray:
    """The paper's formula, plain form (no baseline)."""
    return violation_probability_gradient(mdp, logits, costs, baseline=False)


def remark_2_estimator(mdp: FiniteMDP, logits: np.ndarray, costs: CostsLike) -> np.ndarray:
    """The Remark 2 form, P_h − V_h."""
    return violation_probability_gradient(mdp, logits, costs, baseline=True)


def check_identity(
    estimator: Estimator = theorem_2_estimator, *, n_instances: int = 40, n_finite_difference: int = 10, seed: int = 0
) -> dict:
    """Largest discrepancies between ``estimator`` and the independent derivatives over random instances.

    Markov softmax policies use ``estimator``; cost-augmented softmax policies use the Theorem 2 / Remark 2
    formula on the layered MDP (both forms), compared with autograd.
    """
    rng = np.random.default_rng(seed)
    worst_autograd = worst_remark = worst_difference = worst_augmented = largest_gradient = 0.0
    instances_with_ties = 0
    for instance in range(n_instances):
        mdp, costs = random_problem(rng)
        logits = rng.normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions))
        estimate = np.asarray(estimator(mdp, logits, costs))
        autograd = violation_probability_gradient_autograd(mdp, logits, costs)
        worst_autograd = max(worst_autograd, float(np.max(np.abs(estimate - autograd))))
        worst_remark = max(worst_remark, float(np.max(np.abs(remark_2_estimator(mdp, logits, costs) - autograd))))
        largest_gradient = max(largest_gradient, float(np.max(np.abs(autograd))))
        if instance < n_finite_difference:
            numeric = central_difference(lambda z, m=mdp, c=costs: violation_probability(m, softmax(z), c), logits)
            worst_difference = max(worst_difference, float(np.max(np.abs(estimate - numeric))))
        layered = build_layered_mdp(mdp, costs, collapse=False)
        final = layered.layers[-1]
        instances_with_ties += bool(np.any(np.any(final.cumulative == costs.integer_thresholds, axis=1)))
        tables = [rng.normal(size=(n, mdp.n_actions)) for n in layered.layer_sizes[:-1]]
        reference = augmented_violation_probability_gradient_autograd(layered, tables)
        for baseline in (False, True):
            formula = augmented_violation_probability_gradient(layered, tables, baseline=baseline)
            worst_augmented = max(
                worst_augmented, max(float(np.max(np.abs(f - r))) for f, r in zip(formula, reference))
            )
    return {
        "instances": n_instances,
        "finite_difference_instances": min(n_finite_difference, n_instances),
        "instances_with_exact_ties": instances_with_ties,
        "max_abs_error_vs_autograd": worst_autograd,
        "max_abs_error_remark_2_vs_autograd": worst_remark,
        "max_abs_error_vs_finite_differences": worst_difference,
        "max_abs_error_cost_augmented_vs_autograd": worst_augmented,
        "largest_gradient_entry": largest_gradient,
    }


def decide(numbers: dict) -> str:
    """The verdict from the discrepancies: the identity holds iff every discrepancy is at rounding level."""
    if numbers["largest_gradient_entry"] < 1e-6:
        return "inconclusive"  # every gradient vanished: nothing was tested
    holds = (
        numbers["max_abs_error_vs_autograd"] <= AUTOGRAD_TOLERANCE
        and numbers["max_abs_error_remark_2_vs_autograd"] <= AUTOGRAD_TOLERANCE
        and numbers["max_abs_error_cost_augmented_vs_autograd"] <= AUTOGRAD_TOLERANCE
        and numbers["max_abs_error_vs_finite_differences"] <= FINITE_DIFFERENCE_TOLERANCE
    )
    return "confirmed" if holds else "refuted"


def run(config: CheckConfig, estimator: Estimator = theorem_2_estimator) -> ClaimResult:
    numbers = check_identity(
        estimator,
        n_instances=400 if config.full else 40,
        n_finite_difference=60 if config.full else 10,
        seed=config.seed,
    )
    verdict = decide(numbers)
    evidence = (
        f"{numbers['instances']} random MDPs (S≤4, A≤3, H≤5, N≤3, {numbers['instances_with_exact_ties']} with exact ties): "
        f"max |formula − autograd| = {numbers['max_abs_error_vs_autograd']:.1e}, "
        f"|Remark 2 − autograd| = {numbers['max_abs_error_remark_2_vs_autograd']:.1e}, "
        f"cost-augmented {numbers['max_abs_error_cost_augmented_vs_autograd']:.1e}, "
        f"|formula − finite diff.| = {numbers['max_abs_error_vs_finite_differences']:.1e}"
    )
    details = (
        "The expectation Σ_h E[P_h ∇ ln π_h] is computed exactly over the nodes (h, s, C_h) of the cost-augmented "
        "layered MDP (P_h by backward induction, the node distribution by forward induction, cumulative costs in exact "
        "integer arithmetic so that ν = 0 counts as safe). It is compared with torch autograd through the exact forward "
        f"pass (tolerance {AUTOGRAD_TOLERANCE:g}) and with central finite differences, step 1e-6 (tolerance "
        f"{FINITE_DIFFERENCE_TOLERANCE:g}). Policies are softmax over logits; the cost-augmented policies have one logit "
        "row per node (s, C_h)."
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers)
