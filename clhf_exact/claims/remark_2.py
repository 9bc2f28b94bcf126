"""Remark 2 (Section 5): the baseline V_h(s, c) := Σ_a π(a | s) P_h(s, a, c) "for any (s, c) ∈ S × ℝ".

P_h(s, a, c) (Theorem 2) conditions on C_h = c = (C_{1,h}, …, C_{N,h}) ∈ ℝ^N, so V_h is a function on S × ℝ^N; for
N ≥ 2 the printed domain S × ℝ is ill-typed. What is *not* at stake is unbiasedness: any baseline b(h, s, ·) that
does not depend on the action keeps Σ_h E[(P_h − b) ∇ ln π_h(A_h | S_h)] equal to the gradient, because
Σ_a π(a | s) ∇ ln π(a | s) = 0 — so a baseline of a scalar summary of C_h (C_1 alone, max_n C_n) is unbiased too; it
is just not the V_h the remark defines.

Computed, on random MDPs with N = 2 costs, exactly on the uncollapsed cost-augmented layered MDP (nodes (h, s, C_h),
C_h the full vector; :func:`clhf_exact.engine.evaluation.violation_values`):

1. the witness that V_h genuinely depends on both coordinates: two nodes at the same (h, s) with the same C_1 (and,
   separately, the same max_n C_n) and different V_h — V_h is then no function of (s, c) with c ∈ ℝ a coordinate or
   that summary;
2. the gradient with the full-vector baseline V_h(s, C_h), and with a C_1-only baseline (V_h averaged over the nodes
   sharing (h, s, C_1)), both against torch autograd through the exact forward pass (must agree to 1e-10).

Verdict: confirmed-with-correction (domain S × ℝ^N) if a witness exists for N = 2 and both gradients agree;
confirmed (no correction) if no witness exists (N = 1: c is a scalar); refuted if the corrected baseline's gradient
disagrees with autograd.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from clhf_exact.claims.base import CheckConfig, ClaimResult, Correction
from clhf_exact.costs import Costs
from clhf_exact.engine.augmented import build_layered_mdp
from clhf_exact.engine.evaluation import node_distribution, violation_values
from clhf_exact.engine.gradients import violation_probability_gradient_autograd
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy, softmax
from clhf_exact.testing.random import COST_GRID, random_mdp

CLAIM = "Remark 2 (V_h's domain)"
STATEMENT = (
    "Remark 2: Theorem 2 holds with P_h − V_h in place of P_h, where V_h(s, c) := Σ_a π(a | s) P_h(s, a, c) for any "
    "(s, c) ∈ S × ℝ."
)

#: |gradient − autograd| allowed (float round-off of the exact passes).
TOLERANCE = 1e-10
#: Two V values count as different above this.
DIFFERENCE = 1e-9


def instance(seed: int, n_constraints: int = 2) -> tuple[FiniteMDP, Costs, np.ndarray]:
    """S = 3, A = 2, H = 4, a random MDP and ``n_constraints`` random costs on :data:`COST_GRID`, θ = 0."""
    rng = np.random.default_rng([seed, 21])
    mdp = random_mdp(rng, 3, 2, 4)
    costs = Costs(rng.choice(COST_GRID, size=(n_constraints, 3, 2, 3)), np.zeros(n_constraints))
    return mdp, costs, rng.normal(size=(4, 3, 2))


def _group_spread(keys: np.ndarray, values: np.ndarray) -> tuple[float, int, int]:
    """Largest spread of ``values`` within a group of equal ``keys`` rows, and the nodes of its smallest and largest
    value (−1, −1 when every group has one node)."""
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    order = np.lexsort((values, inverse))
    starts = np.flatnonzero(np.r_[True, np.diff(inverse[order]) != 0])
    ends = np.r_[starts[1:], len(order)] - 1
    spreads = values[order[ends]] - values[order[starts]]
    best = int(np.argmax(spreads))
    if spreads[best] <= 0:
        return 0.0, -1, -1
    return float(spreads[best]), int(order[starts[best]]), int(order[ends[best]])


def _baseline_gradient(layered, policy: MarkovPolicy, baselines: list[np.ndarray]) -> np.ndarray:
    """Σ_h E[(P_h − b_h) ∇_v ln π_h(A_h | S_h)] for softmax parameters v ``(H, S, A)``, exactly over the nodes."""
    mdp = layered.mdp
    action_values, _ = violation_values(layered, policy)
    occupancy = node_distribution(layered, policy)
    gradient = np.zeros((mdp.horizon, mdp.n_states, mdp.n_actions))
    eye = np.eye(mdp.n_actions)
    for h in range(mdp.horizon):
        probs = policy.layer_probs(layered, h)
        weights = action_values[h] - baselines[h][:, None]
        score = eye[None, :, :] - probs[:, None, :]
        node_gradient = np.einsum("x,xa,xa,xab->xb", occupancy[h], probs, weights, score)
        np.add.at(gradient[h], layered.layers[h].states, node_gradient)
    return gradient


def check_instance(seed: int, n_constraints: int = 2) -> dict:
    """The witness search and the two baselines' gradients on one instance (module docstring)."""
    mdp, costs, logits = instance(seed, n_constraints)
    layered = build_layered_mdp(mdp, costs, collapse=False)
    policy = MarkovPolicy(softmax(logits))
    _, values = violation_values(layered, policy)
    witness: dict[str, Any] = {"spread_same_C1": 0.0, "spread_same_max": 0.0}
    c1_baselines = []
    for h in range(mdp.horizon):
        layer = layered.layers[h]
        cumulative = layer.cumulative / costs.scale
        for name, summary in (("C1", cumulative[:, :1]), ("max", cumulative.max(axis=1, keepdims=True))):
            spread, low, high = _group_spread(np.column_stack([layer.states, summary]), values[h])
            key = f"spread_same_{name if name == 'max' else 'C1'}"
            if spread > witness[key]:
                witness[key] = spread
                witness[f"witness_{name}"] = {
                    "h": h + 1,
                    "s": int(layer.states[low]),
                    "C_low": cumulative[low].tolist(),
                    "V_low": float(values[h][low]),
                    "C_high": cumulative[high].tolist(),
                    "V_high": float(values[h][high]),
                }
        # The C_1-only baseline: V_h averaged over the nodes sharing (s, C_1), weighted by their probability.
        keys = np.column_stack([layer.states, layer.cumulative[:, :1]])
        _, inverse = np.unique(keys, axis=0, return_inverse=True)
        inverse = inverse.ravel()
        mass = node_distribution(layered, policy)[h] + 1e-300
        c1_baselines.append((np.bincount(inverse, mass * values[h]) / np.bincount(inverse, mass))[inverse])
    reference = violation_probability_gradient_autograd(mdp, logits, costs)
    full = _baseline_gradient(layered, policy, values[:-1])
    c1_only = _baseline_gradient(layered, policy, c1_baselines)
    plain = _baseline_gradient(layered, policy, [np.zeros(n) for n in layered.layer_sizes[:-1]])
    return {
        "seed": seed,
        "N": n_constraints,
        "nodes": layered.n_nodes,
        **witness,
        "error_full_vector_baseline": float(np.max(np.abs(full - reference))),
        "error_C1_baseline": float(np.max(np.abs(c1_only - reference))),
        "error_no_baseline": float(np.max(np.abs(plain - reference))),
        "largest_gradient_entry": float(np.max(np.abs(reference))),
    }


def decide(numbers: dict) -> str:
    """Module docstring's rule over the instances."""
    rows = numbers["instances"]
    if max(row["largest_gradient_entry"] for row in rows) < 1e-8:
        return "inconclusive"  # nothing to test
    if any(row["error_full_vector_baseline"] > TOLERANCE for row in rows):
        return "refuted"
    if any(row["error_C1_baseline"] > TOLERANCE for row in rows):
        return "inconclusive"  # the unbiasedness argument of the docstring would be wrong: look again
    witnessed = any(row["spread_same_C1"] > DIFFERENCE for row in rows)
    return "confirmed-with-correction" if witnessed else "confirmed"


def run(config: CheckConfig, n_constraints: int = 2) -> ClaimResult:
    """The check with N = ``n_constraints`` (2 by default; N = 1 has no witness and confirms without correction)."""
    seeds = range(config.seed, config.seed + (20 if config.full else 5))
    rows = [check_instance(seed, n_constraints) for seed in seeds]
    numbers = {"instances": rows, "N": n_constraints, "tolerance": TOLERANCE}
    verdict = decide(numbers)
    best = max(rows, key=lambda row: row["spread_same_C1"])
    witness = best.get("witness_C1")
    worst = {
        key: max(row[key] for row in rows)
        for key in ("error_full_vector_baseline", "error_C1_baseline", "error_no_baseline")
    }
    shown = (
        (
            f"witness (seed {best['seed']}): at h = {witness['h']}, s = {witness['s']}, C_h = {witness['C_low']} "
            f"gives V_h = {witness['V_low']:.4f} and C_h = {witness['C_high']} gives V_h = {witness['V_high']:.4f} "
            "(same C_1)"
        )
        if witness and best["spread_same_C1"] > DIFFERENCE
        else "no two nodes with the same (h, s, C_1) differ in V_h"
    )
    max_spread = max(row["spread_same_max"] for row in rows)
    evidence = (
        f"{len(rows)} random MDPs (S = 3, A = 2, H = 4, N = {n_constraints}), exact on the uncollapsed layered MDP: "
        f"{shown}; largest V_h spread at equal (h, s, C_1) {best['spread_same_C1']:.4f}, at equal (h, s, max_n C_n) "
        f"{max_spread:.4f}; gradient errors vs autograd: full-vector baseline {worst['error_full_vector_baseline']:.1e}, "
        f"C_1-only baseline {worst['error_C1_baseline']:.1e}, none {worst['error_no_baseline']:.1e} (every action-"
        "independent baseline is unbiased; the remark's V_h needs the full vector)"
    )
    details = (
        "P_h^π(s, a, c) and V_h(s, c) = Σ_a π(a | s) P_h(s, a, c) are computed by backward induction on the nodes "
        "(h, s, C_h) of the uncollapsed layered MDP, C_h the exact vector of cumulative costs; nodes are grouped by "
        "(h, s, C_1) and by (h, s, max_n C_n), and the largest spread of V_h within a group is reported. The gradient "
        "Σ_h E[(P_h − b_h) ∇ ln π_h] with b_h = V_h(s, C_h), with b_h = E[V_h | h, s, C_1] (probability-weighted) and "
        "with b_h = 0 is compared with torch autograd of the exact violation probability for softmax Markov "
        "policies."
    )
    corrections: tuple[Correction, ...] = ()
    if verdict == "confirmed-with-correction":
        corrections = (
            Correction(
                "Remark 2: the domain of V_h",
                "V_h(s, c) := Σ_a π_v(a|s) P_h(s, a, c) is declared 'for any (s, c) ∈ S × ℝ', but P_h conditions on "
                "C_h ∈ ℝ^N, and for N ≥ 2 V_h depends on every coordinate",
                "V_h(s, c) := Σ_a π_v(a | s) P_h(s, a, c) for (s, c) ∈ S × ℝ^N (for a policy of C_h, Σ_a π_v(a | s, c) "
                "P_h(s, a, c)); unbiasedness holds for any action-independent baseline b(h, s, c)",
                True,
                shown + f"; full-vector baseline gradient within {worst['error_full_vector_baseline']:.1e} of autograd",
            ),
        )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers, (), corrections)
