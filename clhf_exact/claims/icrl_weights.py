"""Section 6.2: ICRL's importance weight ω(τ) = Π_h ω(s_h, a_h) "diverged" at the long horizon H = 200.

ICRL (Malik et al., 2021; :mod:`clhf_exact.learning.icrl`) reweights rollouts of the learner's policy towards the
distribution its constraint model assigns to the expert; at the fixed point that distribution is the expert's, so
the weight it estimates is the likelihood ratio of the demonstrator against the learner, in which the transition
probabilities cancel:

    ω(τ) = p_E(τ) / p_L(τ) = Π_h ω(s_h, a_h),   ω(s, a) = π_E,h(a | s) / π_L,h(a | s),   τ ~ π_L.

E_L[ω] = 1 whatever H, but E_L[ω²] (1 + the variance) grows geometrically in H, and with it the number of rollouts
importance sampling needs: the effective sample size of n rollouts is about n / E_L[ω²] (Kong's approximation,
E[ω] = 1). Computed exactly on the package's lakes (the paper's 5×5 FrozenLake and the 8×8 lake of
:func:`clhf_exact.envs.lakes.lake`), not by sampling:

* E_L[ω²] by a forward pass over the states with the per-step factor Σ_a π_E(a | s)² / π_L(a | s) (kept in log scale:
  it overflows float64 long before H = 200), and E_L[ω] by the same pass with the factor π_E (must be 1);
* log max ω and log min ω over the valid trajectories of π_L by a max-plus (min-plus) backward pass: ω itself
  overflows float64 once log max ω > log(1.80e308) = 709.78, and underflows to 0 below −745.1;
* the effective sample size n / E_L[ω²] of the paper's batch: 23,000 demonstration steps (Section 6.2), i.e.
  n = ⌊23000 / H⌋ trajectories, the rollout count ICRL takes (as many rollouts as expert trajectories).

The pairing: the demonstrator is the pipeline's (:mod:`clhf_exact.experiments.pipeline`), the reward-optimal policy
of horizon H softened to 0.8·π* + 0.2·uniform; the learner is (a) a freshly initialised softmax policy (uniform,
ICRL's first rollouts) and (b) a learner half-way to the same optimum, 0.5·π* + 0.5·uniform. "Numerically unusable"
at H: the effective sample size is below 1 (one rollout carries all the weight), or ω overflows float64.

Verdict: confirmed if every pairing is unusable at some H ≤ 200 on every lake; refuted if every pairing is still
usable at H = 200; inconclusive otherwise. A learner equal to the demonstrator (ω ≡ 1) must refute.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any, Literal, cast

import numpy as np

from clhf_exact.claims.base import CheckConfig, ClaimResult
from clhf_exact.envs.frozen_lake import frozen_lake
from clhf_exact.envs.lakes import lake
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy
from clhf_exact.solvers.optimal import solve_unconstrained

CLAIM = "Section 6.2 (ICRL importance weights)"
STATEMENT = (
    "Section 6.2: ICRL must compute the importance weight ω(τ) = Π_{h=1}^H ω(s_h, a_h), and this value diverged with "
    "the long horizon H = 200, so its policy and cost function could not be learned."
)

PAPER_HORIZON = 200
#: Section 6.2's 23,000 expert steps; ICRL samples as many rollouts as expert trajectories, ⌊23000 / H⌋.
PAPER_STEPS = 23_000
DEMONSTRATOR_EXPLORATION = 0.2
#: The learners: name → ε of (1 − ε)·π* + ε·uniform (ε = 1: uniform).
LEARNERS = {"uniform (fresh learner)": 1.0, "0.5·π* + 0.5·uniform": 0.5}
#: log of the largest float64.
LOG_FLOAT_MAX = math.log(np.finfo(np.float64).max)
LOG_FLOAT_TINY = math.log(np.finfo(np.float64).smallest_subnormal)


def soft_optimal(mdp: FiniteMDP, exploration: float) -> np.ndarray:
    """(1 − ε)·π* + ε·uniform, π* the first-maximiser reward-optimal Markov policy of ``mdp``'s horizon; ``(H, S, A)``."""
    # Backward induction returns a Markov policy; the result type declares only ``object``.
    optimal = cast(MarkovPolicy, solve_unconstrained(mdp).policy).probs
    return (1.0 - exploration) * optimal + exploration / mdp.n_actions


def weight_moments(mdp: FiniteMDP, target: np.ndarray, behaviour: np.ndarray) -> dict:
    """log E_b[ω], log E_b[ω²], log max ω and log min ω over valid trajectories of ``behaviour``, ω = Π target/behaviour.

    Args:
        mdp: the MDP (P_1, P; its horizon is that of the policies).
        target, behaviour: Markov policies ``(H, S, A)``; ``behaviour`` generates the trajectories.

    An action the target plays and the behaviour never does makes E_b[ω] < 1 (its trajectories are never
    sampled); the moments are then still those of the sampled trajectories.
    """
    horizon, n_states, n_actions = target.shape
    if behaviour.shape != target.shape or mdp.n_states != n_states or mdp.n_actions != n_actions:
        raise ValueError(
            f"target, behaviour: expected two (H, S, A) policies of the MDP, got {target.shape} and {behaviour.shape}"
        )
    sampled = behaviour > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(sampled, target / np.where(sampled, behaviour, 1.0), 0.0)
        log_ratio = np.where(sampled & (target > 0), np.log(np.where(sampled & (target > 0), ratio, 1.0)), -np.inf)
    logs = {}
    for name, factor in (("first", target * sampled), ("second", ratio**2 * behaviour)):
        mass, log_scale = np.asarray(mdp.initial, dtype=np.float64), 0.0
        for h in range(horizon):
            mass = np.einsum("s,sa,sat->t", mass, factor[h], mdp.transition)
            total = float(mass.sum())
            if total == 0.0:
                log_scale = -math.inf
                break
            log_scale += math.log(total)
            mass = mass / total
        logs[name] = log_scale
    valid = mdp.transition > 0
    high = np.zeros(n_states)
    low = np.zeros(n_states)
    for h in range(horizon - 1, -1, -1):
        step_high = np.where(valid, log_ratio[h][:, :, None] + high[None, None, :], -np.inf)
        finite = np.isfinite(log_ratio[h])[:, :, None] & valid
        step_low = np.where(finite, log_ratio[h][:, :, None] + low[None, None, :], np.inf)
        high, low = step_high.max(axis=(1, 2)), step_low.min(axis=(1, 2))
    start = mdp.initial > 0
    return {
        "log_mean": logs["first"],
        "log_second_moment": logs["second"],
        "log_max": float(high[start].max()),
        "log_min": float(low[start].min()),
    }


def lakes() -> dict[str, FiniteMDP]:
    """The lakes the weights are computed on: name → MDP (costs play no part in ω)."""
    return {"FrozenLake 5×5": frozen_lake().mdp, "lake 8×8": lake(8).mdp}


def check_lake(
    mdp: FiniteMDP,
    horizons: Iterable[int],
    learners: Mapping[str, float | Literal["demonstrator"]] | None = None,
    demonstrator_exploration: float = DEMONSTRATOR_EXPLORATION,
) -> list[dict]:
    """Per learner, the weight moments for each H in ``horizons`` and the first H at which the weights are unusable.

    ``learners`` maps a name to ε of (1 − ε)π* + ε·uniform, or to ``"demonstrator"`` (the learner is the demonstrator).
    """
    learners = LEARNERS if learners is None else learners
    rows = []
    for name, exploration in learners.items():
        curve = []
        for horizon in horizons:
            episode = mdp.with_horizon(horizon)
            target = soft_optimal(episode, demonstrator_exploration)
            behaviour = target if exploration == "demonstrator" else soft_optimal(episode, exploration)
            moments = weight_moments(episode, target, behaviour)
            # Both policies mix the same deterministic π* with uniform, so Σ_a π_E²/π_L is the same constant c in
            # every (h, s) and E_L[ω²] = c^H: a closed form for the forward pass to agree with.
            per_step = float(np.sum(target[0, 0] ** 2 / behaviour[0, 0]))
            moments["closed_form_error"] = abs(moments["log_second_moment"] - horizon * math.log(per_step))
            batch = PAPER_STEPS // horizon
            log_ess = math.log(batch) - moments["log_second_moment"]
            curve.append(
                {
                    "H": horizon,
                    "batch": batch,
                    **moments,
                    "log10_second_moment": moments["log_second_moment"] / math.log(10),
                    "log10_ess": log_ess / math.log(10),
                    "overflow": moments["log_max"] > LOG_FLOAT_MAX,
                    "unusable": bool(log_ess < 0 or moments["log_max"] > LOG_FLOAT_MAX),
                }
            )
        first = next((row["H"] for row in curve if row["unusable"]), None)
        overflow = next((row["H"] for row in curve if row["overflow"]), None)
        rows.append(
            {
                "learner": name,
                "curve": curve,
                "first_unusable_H": first,
                "first_overflow_H": overflow,
                "per_step_growth": math.exp(
                    (curve[-1]["log_second_moment"] - curve[0]["log_second_moment"])
                    / max(1, curve[-1]["H"] - curve[0]["H"])
                ),
                "max_abs_log_mean": max(abs(row["log_mean"]) for row in curve),
                "max_closed_form_error": max(row["closed_form_error"] for row in curve),
            }
        )
    return rows


def decide(numbers: dict) -> str:
    """Confirmed if every (lake, learner) is unusable by H = 200, refuted if none is, inconclusive otherwise; a mean
    weight E_L[ω] ≠ 1 (the pass is wrong, or the learner misses the demonstrator's support) is inconclusive."""
    rows = [row for lake_rows in numbers["lakes"].values() for row in lake_rows]
    if any(row["max_abs_log_mean"] > 1e-9 or row["max_closed_form_error"] > 1e-9 for row in rows):
        return "inconclusive"
    unusable = [row["first_unusable_H"] is not None and row["first_unusable_H"] <= PAPER_HORIZON for row in rows]
    if all(unusable):
        return "confirmed"
    if not any(unusable):
        return "refuted"
    return "inconclusive"


def run(config: CheckConfig, learners: Mapping[str, float | Literal["demonstrator"]] | None = None) -> ClaimResult:
    """The check; ``learners`` as in :func:`check_lake` (``{"same": "demonstrator"}`` must refute)."""
    learners = LEARNERS if learners is None else learners
    dense = (
        tuple(range(1, PAPER_HORIZON + 1))
        if config.full
        else (1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 75, 100, 150, 200)
    )
    coarse = (1, 5, 10, 20, 50, 100, 200)
    numbers: dict[str, Any] = {
        "lakes": {
            name: check_lake(mdp, dense if name.startswith("FrozenLake") else coarse, learners)
            for name, mdp in lakes().items()
        },
        "paper_steps": PAPER_STEPS,
        "paper_horizon": PAPER_HORIZON,
        "demonstrator_exploration": DEMONSTRATOR_EXPLORATION,
        "log_float_max": LOG_FLOAT_MAX,
    }
    verdict = decide(numbers)

    def describe(row) -> str:
        last = row["curve"][-1]
        unusable = (
            f"unusable from H = {row['first_unusable_H']}"
            if row["first_unusable_H"] is not None
            else f"usable up to H = {last['H']}"
        )
        overflow = (
            f"ω overflows float64 from H = {row['first_overflow_H']}"
            if row["first_overflow_H"] is not None
            else f"ω does not overflow float64 up to H = {last['H']}"
        )
        return (
            f"{row['learner']}: {unusable} (ESS of ⌊23000/H⌋ rollouts < 1), {overflow}; at H = {last['H']}: "
            f"log10 E[ω²] = "
            f"{last['log10_second_moment']:.1f}, ESS of {last['batch']} rollouts 10^{last['log10_ess']:.1f}, "
            f"log max ω = {last['log_max']:.0f}, log min ω = {last['log_min']:.0f}; E[ω²] grows ×"
            f"{row['per_step_growth']:.3f} per step"
        )

    evidence = (
        "exact forward passes (E_L[ω] = 1 and E_L[ω²] = c^H to 1e-9), demonstrator 0.8·π* + 0.2·uniform: "
        + "; ".join(f"{name}: " + "; ".join(describe(row) for row in rows) for name, rows in numbers["lakes"].items())
    )
    details = (
        "For each horizon H the demonstrator and the learners are recomputed for that horizon (π* by backward "
        "induction). E_L[ω²] = Σ_τ p_L(τ) ω(τ)² is one forward pass over states with factor Σ_a π_E²/π_L per step, "
        "normalised every step (the log of the normaliser accumulates). Effective sample size: n / E_L[ω²] for the "
        "n = ⌊23000/H⌋ rollouts of the paper's budget. The maximum and minimum of log ω over the valid trajectories of "
        "the learner are a max-plus and a min-plus backward pass over (state, action, next state) with P > 0. Because "
        "demonstrator and learners all mix the same deterministic π* with the uniform policy, the per-step factor "
        "c = Σ_a π_E(a|s)²/π_L(a|s) is the same in every state, E_L[ω²] = c^H (checked against the pass) and the two "
        "lakes give the same numbers; ω's own range stays inside float64 up to H = 200 here (log max ω ≈ 287), so "
        "what diverges is the variance: the effective sample size collapses. The "
        "overflow test is against float64's largest value (log 709.78), which a product of H per-step weights computed "
        "directly (as in Malik et al.'s code) passes once log max ω does; the package's own ICRL works with log ω and "
        "self-normalised weights (:mod:`clhf_exact.learning.icrl`), which avoids overflow but not the collapse of the "
        "effective sample size. The lake grid is coarser (H in "
        "1, 5, 10, 20, 50, 100, 200), so its first unusable H is a grid value. At FrozenLake's own horizon H = 50 "
        "(Section 6.1) both learners are already past the point where ⌊23000/H⌋ rollouts have an effective sample "
        "size of 1, so by this measure the collapse is not specific to Safety-Gymnasium's H = 200."
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers)
