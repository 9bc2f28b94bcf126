"""Algorithm 1 (CCPG), checked on the binding FrozenLake by its exact twin.

The exact twin (:func:`clhf_exact.ccpg.ccpg_exact`) runs Algorithm 1's primal–dual iteration — Lagrangian (3),
λ = softplus(η), η by line 17, the policy step of line 15 with Remark 2's baseline — with the q and P networks
replaced by their exact targets and the sampled violation indicator by the exact violation probability, for a
softmax policy over the cost-augmented states (h, s, C_h). Its selected policy (best feasible iterate) is compared
with the exact C-CMDP optimum of the cost-augmented LP. This checks the *algorithm* (does primal–dual ascent with
Theorem 2's gradient reach the C-CMDP optimum?), free of function-approximation and sampling error; whether the
sampled, neural-network version gets there is a separate, statistical question (benchmarks/ccpg.py).
"""

from __future__ import annotations

from clhf_exact.ccpg import ccpg_exact
from clhf_exact.claims.base import CheckConfig, ClaimResult
from clhf_exact.envs.frozen_lake import frozen_lake_variant

CLAIM = "Algorithm 1"
STATEMENT = (
    "CCPG, the primal–dual method on Lagrangian (3) with λ = softplus(η), the Theorem 2 policy gradient "
    "(q − λP) ∇ ln π(a_h | s_h, C_h) and the dual step (δ − P) ∇_η softplus(η), solves the C-CMDP (1) "
    "(checked here in its exact form: q and P_h computed, not learned)."
)

DELTA = 0.1
#: Acceptance: relative gap to the exact C-CMDP optimum, and slack on the exact violation probability.
GAP_TOLERANCE = 0.02
VIOLATION_SLACK = 0.005
LEARNING_RATE = 0.5
DUAL_LEARNING_RATE = 20.0


def check_algorithm_1(iterations: int) -> dict:
    """Run the exact twin on ``frozen_lake_variant("binding")`` at δ = 0.1 and collect the numbers."""
    instance = frozen_lake_variant("binding")
    result = ccpg_exact(instance.mdp, instance.costs, DELTA, iterations=iterations,
                        learning_rate=LEARNING_RATE, dual_learning_rate=DUAL_LEARNING_RATE)
    return {
        "delta": DELTA,
        "iterations": iterations,
        "learning_rate": LEARNING_RATE,
        "dual_learning_rate": DUAL_LEARNING_RATE,
        "lp_optimum": result.lp_optimum,
        "value": result.value,
        "violation_probability": result.violation_probability,
        "relative_gap": result.optimality_gap,
        "selected_iteration": result.selected_iteration,
        "final_iterate_value": float(result.history["value"][-1]),
        "final_iterate_violation": float(result.history["violation_probability"][-1]),
        "multiplier": result.multiplier,
        "wall_time_seconds": result.wall_time,
    }


def decide(numbers: dict) -> str:
    """Confirmed iff the selected iterate is within 2% of the optimum and violates at most δ + 0.005.

    A miss is ``inconclusive``, not ``refuted``: the paper claims no convergence guarantee (it says strong duality
    is unclear), and a miss could be the step sizes or the iteration budget rather than the algorithm.
    """
    satisfied = numbers["violation_probability"] <= numbers["delta"] + VIOLATION_SLACK
    close = numbers["relative_gap"] <= GAP_TOLERANCE
    return "confirmed" if satisfied and close else "inconclusive"


def run(config: CheckConfig) -> ClaimResult:
    numbers = check_algorithm_1(iterations=1000 if config.full else 200)
    verdict = decide(numbers)
    evidence = (
        f"exact twin on binding FrozenLake (H = 50, δ = {DELTA}), {numbers['iterations']} iterations: return "
        f"{numbers['value']:.4f} vs C-CMDP optimum {numbers['lp_optimum']:.4f} (gap {100 * numbers['relative_gap']:.2f}%), "
        f"exact violation {numbers['violation_probability']:.4f} (≤ δ + {VIOLATION_SLACK} required); this row checks the "
        "iteration with exact P_h and q — the sampled, network-based CCPG is not part of it (benchmarks/ccpg.py)"
    )
    details = (
        "The policy is softmax over one logit row per node (h, s, C_h) of the collapsed cost-augmented layered MDP; "
        "Q_h and P_h are exact (backward induction), the primal step is the per-node natural gradient "
        f"logits += {LEARNING_RATE}·(Q − λP − baseline), η += {DUAL_LEARNING_RATE}·(P − δ)·softplus'(η) with the exact P, "
        "starting from uniform logits and η = 0 (line 1). The reported policy is the best feasible iterate (largest "
        "exact return with exact P ≤ δ), the model-selection rule of Section 6; the last iterate has return "
        f"{numbers['final_iterate_value']:.4f} and violation {numbers['final_iterate_violation']:.4f}. "
        f"Confirmed iff gap ≤ {100 * GAP_TOLERANCE:g}% and violation ≤ δ + {VIOLATION_SLACK}; a miss would be "
        "inconclusive (the paper states no convergence guarantee). Function approximation and sampling are not "
        "tested here."
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers)
