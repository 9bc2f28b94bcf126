"""Algorithm 1 (CCPG, Section 5) as two rows: the iteration as printed, and CCPG as Section 6 ran it.

Section 5 proposes CCPG as "a primal–dual method" on the Lagrangian (3) and leaves its analysis out of scope ("proposing
and analyzing a new algorithm for chance-constrained RL problems goes beyond the scope of our paper"), so neither row
judges a convergence guarantee the paper does not give.

* "Algorithm 1 as printed (plain-gradient primal–dual, exact q and P)" (:func:`run`): what the paper does claim of
  the iteration, computed with exact q and P (the targets Q_h, P_h of lines 13–14 by backward induction, the sampled
  P of line 10 by the exact violation probability): (i) in expectation line 15's step is the gradient of L(π, λ) =
  v_r^π + λ (δ − P^π(ν > 0)) in the policy parameters (Theorem 2) and lines 17/19 descend L in η — checked by
  central differences (:func:`gradient_identity`); (ii) so its fixed points are the Lagrangian's saddle points, and
  a primal–dual iteration with exact information and these fixed points reaches the exact C-CMDP optimum (1) — the
  natural-gradient twin (the step divided per node by the softmax Fisher information, :func:`primal_dual` with
  ``gradient="natural"``, the library's :func:`clhf_exact.learning.ccpg.ccpg_exact`) run with line 17 as printed; (iii)
  strong duality of (3) over π(a | s, C_h) (:func:`duality_gap`). Beside it, the plain softmax gradient of line 15 over
  an α × iterations sweep (:data:`SWEEP`, :data:`FULL_SWEEP`), whose slow convergence is reported as a finding:
  where the start violates with probability ≈ 1, P_h(s, a, C_h) ≈ 1 for every action and the violation part of the
  step, μ_h π_h (P_h − V_h), all but vanishes; with large α the policy saturates and the step, ∝ π(1 − π), vanishes
  too.
* "CCPG as run in Section 6 (PPO)" (:func:`run_section_6`): the sampled CCPG integrated into PPO with the true
  costs (Figure 3's "CCPG w/ TC"), decided from saved runs of ``clhf-exact frozenlake --optimizer sampled`` that meet
  :data:`SECTION_6_MINIMUM` (shipped evidence or the user's ``--results``, :mod:`clhf_exact.claims.evidence`).

Measured beyond ``--full`` (α ∈ {10³, 10⁴, 10⁵, 10⁶} × up to 3,000 iterations, α_λ = 2): on the moving-constraint
lake no iterate meets P ≤ δ at any α (the least violation 0.575, λ up to 4,700); on the one-hole lake the best gap stays
2.8–24%; on the binding FrozenLake α = 10⁴ meets the criterion at 200 iterations (1.7%) and α = 10³ at 1,500 (1.8%),
while α = 10⁵ and 10⁶ saturate at 3.8% and 8.9%.

Default cost of :func:`run`: 8.3 s of CPU (measured; the previous single row took 12.6 s): two instances, α ∈ {10³,
10⁴} × 150 iterations, the twin on the cheapest instance. ``--full`` runs the three instances, α ∈ {10³, …, 10⁶} up to
1,500 iterations, the twin everywhere (400 iterations) and the FrozenLake-sized LPs (not measured yet; its parts
estimate 8–9 minutes on 2 cores).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from fractions import Fraction
from typing import Any

import numpy as np

from clhf_exact._validation import ROUND_OFF
from clhf_exact.claims import evidence as saved_runs
from clhf_exact.claims.base import CheckConfig, ClaimResult, Correction
from clhf_exact.costs import Costs
from clhf_exact.engine.augmented import LayeredMDP, layered_mdp
from clhf_exact.engine.evaluation import node_distribution, return_values, violation_values
from clhf_exact.envs.frozen_lake import frozen_lake_variant
from clhf_exact.envs.lakes import lake
from clhf_exact.learning.ccpg import ccpg_exact, dual_step, softplus
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy
from clhf_exact.solvers.optimal import solve_chance_constrained, solve_unconstrained

CLAIM = "Algorithm 1 as printed (plain-gradient primal–dual, exact q and P)"
STATEMENT = (
    "Algorithm 1 is a primal–dual method on Lagrangian (3): with exact q and P, line 15's expected step is the policy "
    "gradient of L(π, λ) (Theorem 2, Remark 2's baseline) and lines 17/19 descend L in η (λ = softplus(η)), so its "
    "fixed points are the Lagrangian's saddle points, which solve the C-CMDP (1). (Section 5 states no convergence "
    "guarantee or rate.)"
)
SECTION_6 = "CCPG as run in Section 6 (PPO)"
SECTION_6_STATEMENT = (
    "CCPG integrated into PPO, with the true constraint (Figure 3's 'CCPG w/ TC', FrozenLake, δ = 0.1, five seeds), "
    "obtains policies that meet the chance constraint with a return close to the C-CMDP optimum."
)

DELTA = 0.1
#: The criterion: relative gap to the exact C-CMDP optimum, and slack on the exact violation probability.
GAP_TOLERANCE = 0.02
VIOLATION_SLACK = 0.005
#: An outright failure: the best constraint-meeting iterate is this far below the optimum (or there is none).
FAIL_GAP = 0.25
#: Line 15 / line 17 are the gradient of L when the central differences agree to this relative error.
IDENTITY_TOLERANCE = 1e-4
#: Strong duality holds when |dual − primal| is below this (HiGHS's tolerance is ~1e-7).
DUALITY_TOLERANCE = 1e-6
#: The natural-gradient twin's step sizes (:func:`clhf_exact.learning.ccpg.ccpg_exact`'s defaults).
LEARNING_RATE = 0.5
DUAL_LEARNING_RATE = 20.0
#: The plain gradient's α_λ (line 19 writes one α for both steps; the rewards are O(H) and the violation O(1), so the
#: sweep varies α of the policy step with α_λ fixed).
PLAIN_DUAL_LEARNING_RATE = 2.0
#: The α × iterations sweep of the plain gradient: the instances (indices into :func:`instances`), α values and the
#: iterations at which the best iterate so far is read (one run per α and instance up to the last); the instances
#: the natural-gradient twin runs on, and its iterations (the moving-constraint lake needs ~400: ``--full`` only).
SWEEP: dict[str, Any] = {
    "instances": (1, 2),
    "alphas": (1e3, 1e4),
    "checkpoints": (50, 100, 150),
    "twin_instances": (2,),
    "twin_iterations": 200,
}
FULL_SWEEP: dict[str, Any] = {
    "instances": (0, 1, 2),
    "alphas": (1e3, 1e4, 1e5, 1e6),
    "checkpoints": (100, 200, 400, 800, 1500),
    "twin_instances": (0, 1, 2),
    "twin_iterations": 400,
}
#: Iterations of the runs that verify the errata (the twin on the cheapest instance, with and without each fix).
ERRATA_ITERATIONS = 100
#: The mini-batch size N_B of the Section 6 runs (``clhf-exact frozenlake --optimizer sampled``: 128 episodes).
BATCH_EPISODES = 128

#: A dual step η ↦ η' from (η, violation P, δ, α_λ); line 17 with line 19 is :func:`clhf_exact.learning.ccpg.dual_step`.
DualStep = Callable[[float, float, float, float], float]
#: Line 15's expected step per layer from (μ_h ``(n_h,)``, π_h ``(n_h, A)``, L_h = Q_h − λP_h ``(n_h, A)``).
PolicyStep = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def plain_step(reached: np.ndarray, probs: np.ndarray, lagrangian: np.ndarray) -> np.ndarray:
    """Line 15 in expectation over the batch, per node x of layer h: E[(q − λP)(x, a) ∇ ln π(a | x)] on the logits =
    μ_h(x) π_h(· | x) (L_h(x, ·) − Σ_b π_h(b | x) L_h(x, b)) (Theorem 2; Remark 2's baseline leaves it unchanged)."""
    return reached[:, None] * probs * (lagrangian - np.sum(probs * lagrangian, axis=1, keepdims=True))


def natural_step(reached: np.ndarray, probs: np.ndarray, lagrangian: np.ndarray) -> np.ndarray:
    """:func:`plain_step` divided per node by the softmax Fisher information μ_h(x) (diag π − ππᵀ) (on its range):
    L_h(x, ·) − Σ_b π_h(b | x) L_h(x, b), the step of :func:`clhf_exact.learning.ccpg.ccpg_exact`."""
    return lagrangian - np.sum(probs * lagrangian, axis=1, keepdims=True)


GRADIENTS: dict[str, PolicyStep] = {"plain": plain_step, "natural": natural_step}


@dataclasses.dataclass(frozen=True, eq=False)
class Instance:
    """A named C-CMDP instance: the MDP, its exact costs (with θ) and δ."""

    name: str
    mdp: FiniteMDP
    costs: Costs
    delta: float = DELTA


def instances() -> tuple[Instance, ...]:
    """The instances of the check, each with a binding chance constraint (C-CMDP optimum below the unconstrained
    one, checked in :func:`check_instance`): the binding FrozenLake (N = 1, H = 50); a 5×5 lake with the hole's
    constraint and a moving constraint (N = 2, H = 30; the uniform start violates with probability ≈ 1); a 5×5
    lake with one hole and safe-step cost −1/50 (N = 1, H = 20)."""
    moving = lake(5, constraints="moving", safe_cost=Fraction(-1, 50), horizon=30)
    short = lake(5, constraints="one", safe_cost=Fraction(-1, 50), horizon=20)
    binding = frozen_lake_variant("binding")
    return (
        Instance("binding FrozenLake (N = 1, H = 50)", binding.mdp, binding.costs),
        Instance("5×5 lake, hole + moving constraint (N = 2, H = 30)", moving.mdp, moving.costs),
        Instance("5×5 lake, one hole, safe cost −1/50 (N = 1, H = 20)", short.mdp, short.costs),
    )


def _evaluate(layered: LayeredMDP, logits: list[np.ndarray]) -> tuple:
    """(policy, Q, P, μ, v, P(ν > 0)) of the softmax policy of ``logits`` (one ``(n_h, A)`` row per layer)."""
    policy = AugmentedPolicy.from_logits(layered, logits)
    q_values, values = return_values(layered, policy)
    p_values, _ = violation_values(layered, policy)
    reached = node_distribution(layered, policy)
    return (
        policy,
        q_values,
        p_values,
        reached,
        float(layered.initial @ values[0]),
        float(reached[-1][layered.violated].sum()),
    )


def primal_dual(
    mdp: FiniteMDP,
    costs: Costs,
    delta: float,
    *,
    iterations: int,
    gradient: str = "plain",
    learning_rate: float = 1e3,
    dual_learning_rate: float = PLAIN_DUAL_LEARNING_RATE,
    dual: DualStep = dual_step,
    reset: bool = True,
    dual_scale: float = 1.0,
    checkpoints: tuple[int, ...] = (),
) -> dict[str, Any]:
    """Algorithm 1 in expectation (exact q, P and violation probability), lines 1–19.

    The policy is softmax over one logit row ``(n_h, A)`` per layer of the collapsed cost-augmented layered MDP
    (π_h(a | s, C_h), line 6), uniform at the start, η = 0 (line 1). Per iteration: Q_h ``(n_h, A)`` and P_h
    ``(n_h, A)`` by backward induction (the targets of lines 13–14), the node distribution μ_h ``(n_h,)``, then the
    logits move by α times ``gradient``'s step of L_h = Q_h − λP_h (``"plain"``: :func:`plain_step`, line 15;
    ``"natural"``: :func:`natural_step`, the twin) and η by ``dual``(η, P, δ, α_λ) with the exact P (lines 10, 17, 19).

    Args:
        reset: the accumulators Δ_π, Δ_η start each iteration at 0 (the reading; the printed algorithm initialises
            and resets them nowhere). ``False``: they keep summing, so iteration k steps by the sum of all k steps.
        dual_scale: the η step multiplied by this: line 19's α Δ_η, with Δ_η summing N_B terms of line 17 and not
            divided by N_B (unlike Δ_q, Δ_P, Δ_π), is ``dual_scale = N_B`` times line 17's mean step.
        checkpoints: iterations at which the selected iterate so far is recorded.

    Returns the numbers: the selected iterate (Section 6's rule: the best with exact P ≤ δ, else the least violating)
    ``value``, ``violation_probability``, ``feasible``, ``selected_iteration``; ``final_value``, ``final_violation``,
    ``final_multiplier``; ``start_violation`` (the uniform policy's); ``start_violation_step`` and
    ``start_natural_violation_step`` (the largest |entry| of the plain and natural steps of −P at the start);
    ``checkpoints`` (list of the selection at each checkpoint).
    """
    step = GRADIENTS[gradient]
    layered = layered_mdp(mdp, costs)
    logits = [np.zeros((size, mdp.n_actions)) for size in layered.layer_sizes[:-1]]
    accumulated = [np.zeros_like(table) for table in logits]
    eta, accumulated_eta = 0.0, 0.0
    best: tuple[float, float, int] | None = None
    safest: tuple[float, float, int] = (float("nan"), float("inf"), -1)  # replaced at k = 0
    start: dict[str, float] = {}
    recorded = []
    for k in range(iterations + 1):
        policy, q_values, p_values, reached, value, violation = _evaluate(layered, logits)
        if k == 0:
            start = {
                "start_violation": violation,
                "start_violation_step": max(
                    float(np.abs(plain_step(reached[h], policy.probs[h], p_values[h])).max())
                    for h in range(mdp.horizon)
                ),
                "start_natural_violation_step": max(
                    float(
                        np.abs(natural_step(reached[h], policy.probs[h], p_values[h])[reached[h] > 0]).max(initial=0.0)
                    )
                    for h in range(mdp.horizon)
                ),
            }
        if violation <= delta + ROUND_OFF and (best is None or value > best[0]):
            best = (value, violation, k)
        if violation < safest[1]:
            safest = (value, violation, k)
        if k in checkpoints:
            so_far = best if best is not None else safest
            recorded.append(
                {
                    "iteration": k,
                    "value": so_far[0],
                    "violation_probability": so_far[1],
                    "feasible": best is not None,
                    "multiplier": softplus(eta),
                }
            )
        if k == iterations:
            break
        lam = softplus(eta)
        for h in range(mdp.horizon):
            direction = step(reached[h], policy.probs[h], q_values[h] - lam * p_values[h])
            accumulated[h] = direction + (0.0 if reset else accumulated[h])
            logits[h] = logits[h] + learning_rate * accumulated[h]
        increment = dual_scale * (dual(eta, violation, delta, dual_learning_rate) - eta)
        accumulated_eta = increment + (0.0 if reset else accumulated_eta)
        eta = eta + accumulated_eta
    chosen = best if best is not None else safest
    return {
        "value": chosen[0],
        "violation_probability": chosen[1],
        "feasible": best is not None,
        "selected_iteration": chosen[2],
        "final_value": value,
        "final_violation": violation,
        "final_multiplier": softplus(eta),
        **start,
        "checkpoints": recorded,
    }


def outcome(gap: float, violation: float, delta: float, feasible: bool) -> str:
    """``"met"`` (gap ≤ :data:`GAP_TOLERANCE`, violation ≤ δ + slack), ``"failed"`` (no constraint-meeting iterate,
    or gap > :data:`FAIL_GAP`), else ``"missed"``."""
    if not feasible or violation > delta + VIOLATION_SLACK or gap > FAIL_GAP:
        return "failed"
    return "met" if gap <= GAP_TOLERANCE else "missed"


def _judged(run: Mapping[str, Any], optimum: float, delta: float) -> dict[str, Any]:
    gap = (optimum - run["value"]) / abs(optimum)
    return {**run, "relative_gap": gap, "outcome": outcome(gap, run["violation_probability"], delta, run["feasible"])}


def check_instance(
    instance: Instance,
    alphas: tuple[float, ...] = SWEEP["alphas"],
    checkpoints: tuple[int, ...] = SWEEP["checkpoints"],
    twin_iterations: int | None = SWEEP["twin_iterations"],
    dual: DualStep = dual_step,
) -> dict[str, Any]:
    """On ``instance``: the exact C-CMDP and unconstrained optima, the plain gradient for each α in ``alphas`` up to
    the last of ``checkpoints`` (each checkpoint judged by :func:`outcome`), and the natural-gradient twin for
    ``twin_iterations`` (``None``: not run, its entry ``None``); line 17 is ``dual`` in both."""
    optimum = solve_chance_constrained(instance.mdp, instance.costs, instance.delta, solver="DUAL").value
    unconstrained = solve_unconstrained(instance.mdp, instance.costs).value
    sweep = []
    for alpha in alphas:
        run = primal_dual(
            instance.mdp,
            instance.costs,
            instance.delta,
            iterations=max(checkpoints),
            learning_rate=alpha,
            dual=dual,
            checkpoints=tuple(checkpoints),
        )
        run["checkpoints"] = [_judged(point, optimum, instance.delta) for point in run["checkpoints"]]
        sweep.append({"alpha": alpha, **_judged(run, optimum, instance.delta)})
    twin = None
    if twin_iterations is not None:
        twin = primal_dual(
            instance.mdp,
            instance.costs,
            instance.delta,
            iterations=twin_iterations,
            gradient="natural",
            learning_rate=LEARNING_RATE,
            dual_learning_rate=DUAL_LEARNING_RATE,
            dual=dual,
        )
        twin.pop("checkpoints")
        twin = {"iterations": twin_iterations, **_judged(twin, optimum, instance.delta)}
    return {
        "instance": instance.name,
        "delta": instance.delta,
        "optimum": optimum,
        "unconstrained_optimum": unconstrained,
        "binding": unconstrained > optimum * (1 + 1e-9),
        "plain": sweep,
        "twin": twin,
    }


def gradient_identity(
    instance: Instance,
    rng: np.random.Generator,
    step: PolicyStep = plain_step,
    dual: DualStep = dual_step,
    epsilon: float = 1e-5,
) -> dict[str, float]:
    """Lines 15 and 17 against central differences of L(w, η) = v_r + softplus(η) (δ − P(ν > 0)) at random logits w
    (standard normal, one ``(n_h, A)`` row per layer) and a random η.

    Policy part: g = ``step`` per layer; the derivative of L along u = g/‖g‖, (L(w + εu) − L(w − εu)) / 2ε, equals ‖g‖
    iff g is the gradient's component along itself (and any other vector is not the gradient: ‖g‖ > ∂_u L unless
    g ∝ ∇L). Dual part: line 17's step with α_λ = 1, ``dual``(η, P, δ, 1) − η, against −∂L/∂η. Returns both relative
    errors and ‖g‖."""
    layered = layered_mdp(instance.mdp, instance.costs)
    logits = [rng.standard_normal((size, instance.mdp.n_actions)) for size in layered.layer_sizes[:-1]]
    eta = float(rng.normal())
    lam = softplus(eta)
    policy, q_values, p_values, reached, value, violation = _evaluate(layered, logits)
    direction = [
        step(reached[h], policy.probs[h], q_values[h] - lam * p_values[h]) for h in range(instance.mdp.horizon)
    ]
    norm = float(np.sqrt(sum(float(np.sum(d * d)) for d in direction)))

    def lagrangian(shift: float) -> float:
        *_, v, p = _evaluate(layered, [w + shift * d / norm for w, d in zip(logits, direction)])
        return v + lam * (instance.delta - p)

    along = (lagrangian(epsilon) - lagrangian(-epsilon)) / (2 * epsilon)
    d_eta = (softplus(eta + epsilon) - softplus(eta - epsilon)) / (2 * epsilon) * (instance.delta - violation)
    dual_move = dual(eta, violation, instance.delta, 1.0) - eta
    return {
        "instance": instance.name,
        "gradient_norm": norm,
        "directional_derivative": along,
        "policy_relative_error": abs(along - norm) / max(abs(along), 1e-300),
        "dual_step": dual_move,
        "minus_dL_deta": -d_eta,
        "dual_relative_error": abs(dual_move + d_eta) / max(abs(d_eta), 1e-300),
    }


#: Instances whose occupancy LP is solved in the default run (the FrozenLake-sized LPs take 0.5–2 min: ``--full``).
DEFAULT_LP_INSTANCES = (2,)


def duality_gap(mdp: FiniteMDP, costs: Costs, delta: float) -> dict:
    """Strong duality of the Lagrangian (3) over cost-augmented policies: the dual value min_λ max_π L(π, λ) from the
    exact dual path (:func:`clhf_exact.solvers.lagrangian.solve_dual`) against the primal optimum of the occupancy LP (scipy HiGHS),
    and the exact return of the dual path's (mixed) policy; gap = dual − primal (≥ 0 by weak duality)."""
    dual = solve_chance_constrained(mdp, costs, delta, solver="DUAL")
    primal = solve_chance_constrained(mdp, costs, delta, solver="SCIPY")
    return {
        "dual_value": dual.lp_value,
        "primal_lp_value": primal.lp_value,
        "dual_policy_value": dual.value,
        "dual_policy_violation": dual.violation_probability,
        "gap": dual.lp_value - primal.lp_value,
    }


def section_4_instances() -> tuple[Instance, ...]:
    """The five small random MDPs of the Section 4 row, with their true costs (duality is checked there too)."""
    from clhf_exact.claims.section_4 import ACCEPTANCE_SEEDS, acceptance_instance

    return tuple(
        Instance(f"Section 4 instance {seed} (S = 3, A = 2, H = 3)", *acceptance_instance(seed))
        for seed in ACCEPTANCE_SEEDS
    )


def check_algorithm_1(iterations: int, instance: Instance | None = None) -> dict:
    """The library's exact twin (:func:`clhf_exact.learning.ccpg.ccpg_exact`) on ``instance`` (default: the binding FrozenLake
    at δ = 0.1), with its numbers — the reference :func:`primal_dual` with ``gradient="natural"`` reproduces."""
    if instance is None:
        instance = instances()[0]
    result = ccpg_exact(
        instance.mdp,
        instance.costs,
        instance.delta,
        iterations=iterations,
        learning_rate=LEARNING_RATE,
        dual_learning_rate=DUAL_LEARNING_RATE,
    )
    return {
        "delta": instance.delta,
        "iterations": iterations,
        "lp_optimum": result.optimum,
        "value": result.value,
        "violation_probability": result.violation_probability,
        "feasible": result.status == "feasible",
        "relative_gap": result.relative_gap,
        "selected_iteration": result.selected_iteration,
        "multiplier": result.multiplier,
    }


def _final(run: Mapping[str, Any]) -> Mapping[str, Any]:
    """The plain run's judgement at its last checkpoint (its whole budget)."""
    return run["checkpoints"][-1] if run["checkpoints"] else run


def decide(numbers: dict) -> str:
    """The verdict on what the paper claims of the iteration (not on a convergence rate it does not claim).

    * ``refuted``: line 15's expected step or line 17's is not the gradient of L (relative error above
      :data:`IDENTITY_TOLERANCE`), or strong duality fails (gap above :data:`DUALITY_TOLERANCE`: the saddle points are
      not the C-CMDP optimum), or on a binding instance the natural-gradient twin — exact information, line 17 as
      printed, the same fixed points — fails outright (:func:`outcome`: no constraint-meeting iterate, or a gap above
      :data:`FAIL_GAP`), i.e. the primal–dual iteration settles where the C-CMDP optimum is not;
    * ``confirmed``: none of that, the twin ran and meets the criterion on every instance, and the plain gradient as
      printed meets it on every instance of :func:`instances` for some α of the sweep within its iterations (so the
      default run, which runs neither everywhere, cannot confirm);
    * otherwise ``inconclusive``: the fixed points are right but the plain gradient, as printed, does not reach them
      within the sweep's budget on some instance (the finding the row names), or the twin misses narrowly.
    """
    identity = numbers["identity"]
    rows = numbers["instances"]
    if (
        identity["policy_relative_error"] > IDENTITY_TOLERANCE
        or identity["dual_relative_error"] > IDENTITY_TOLERANCE
        or numbers["max_abs_duality_gap"] > DUALITY_TOLERANCE
        or any(row["binding"] and (row["twin"] or {}).get("outcome") == "failed" for row in rows)
    ):
        return "refuted"
    plain_met = {row["instance"] for row in rows if any(_final(run)["outcome"] == "met" for run in row["plain"])}
    if all((row["twin"] or {}).get("outcome") == "met" for row in rows) and plain_met >= {i.name for i in instances()}:
        return "confirmed"
    return "inconclusive"


def finding(numbers: dict) -> str:
    """The plain gradient's behaviour over the sweep, in words: where it does not reach the criterion, and why."""
    parts = []
    for row in numbers["instances"]:
        unmet = [run for run in row["plain"] if _final(run)["outcome"] != "met"]
        if not unmet:
            continue
        first = row["plain"][0]
        iterations = _final(first)["iteration"] if first["checkpoints"] else first["selected_iteration"]
        ratio = first["start_natural_violation_step"] / max(first["start_violation_step"], 1e-300)
        alphas = ", ".join(f"{run['alpha']:g}" for run in unmet)
        parts.append(
            f"the plain softmax gradient does not reach the criterion within {iterations} iterations for α ∈ "
            f"{{{alphas}}} on {row['instance']} (uniform start violating "
            f"with probability {first['start_violation']:.5f}; the violation part of its first step, μπ(P_h − V_h), is "
            f"at most {first['start_violation_step']:.2g}, {ratio:.2g}× smaller than the natural gradient's; best "
            + ", ".join(
                f"α = {run['alpha']:g}: gap {100 * _final(run)['relative_gap']:.1f}% at violation "
                f"{_final(run)['violation_probability']:.4f}{'' if _final(run)['feasible'] else ' (none ≤ δ)'}"
                for run in unmet
            )
            + ")"
        )
    return "; ".join(parts)


#: Algorithm 1 as printed (the paper's text), for the textual errata.
INPUT = (
    r"Input: Cost functions $(c_n)_{n=1}^N$, thresholds $(\theta_n)_{n=1}^N$, admissible violation probability "
    r"$\delta \in [0, 1)$, mini-batch size N_B , learning rate α ."
)
DEFINITION_3 = r"and a scalar $\delta \in (0, 1)$, which determines an admissible constraint violation probability"
LINE_1 = r"Initialize η to 0, and neural network parameters \mathbf{w}_q , \mathbf{w}_P , and \mathbf{w}_π to arbitrary vectors"
LINE_6 = r"Sample and execute an action $a_h \sim \pi_{\mathbf{w}_\pi, h}(\cdot | s_h, c_h)$"
LINE_10 = r"Let $P = \mathbb{I}(\sum_{h=1}^H c_{n,h} > \theta_n \text{ for some } n \in [N])$"
LINE_15 = (
    r"$\Delta_\pi \leftarrow \Delta_\pi + (q_{\mathbf{w}_q, h}(s_h, a_h, C_h) - \lambda P_{\mathbf{w}_P, h}(s_h, a_h, C_h)) "
    r"\nabla_{\mathbf{w}_\pi} \ln \pi_{\mathbf{w}_\pi, h}(a_h | s_h, C_h)$"
)
LINE_19 = (
    r"$\mathbf{w}_q \leftarrow \mathbf{w}_q - \frac{\alpha \Delta_q}{HN_B}$, $\mathbf{w}_P \leftarrow \mathbf{w}_P - "
    r"\frac{\alpha \Delta_P}{HN_B}$, $\mathbf{w}_\pi \leftarrow \mathbf{w}_\pi + \frac{\alpha \Delta_\pi}{N_B}$, and "
    r"$\eta \leftarrow \eta - \alpha \Delta_\eta$"
)
RELATED_WORK = "we propose a method that ... is theoretically guaranteed to yield the optimal policy"
SECTION_5 = (
    "While it is unclear if the strong duality holds, we propose to solve it using a primal-dual method ... "
    "proposing and analyzing a new algorithm for chance-constrained RL problems goes beyond the scope of our paper"
)


def check_errata(instance: Instance, iterations: int = ERRATA_ITERATIONS) -> dict[str, Any]:
    """The runs that verify the errata, on ``instance`` with the natural-gradient twin (it converges in
    ``iterations``, so any difference is the erratum's): the accumulators reset each iteration (the reading) or never
    (as printed); the η step as line 17's mean (the reading) or line 19's α Δ_η with Δ_η summing N_B =
    :data:`BATCH_EPISODES` terms; and δ = 0 (allowed by the input line, not by Definition 3), where η never
    decreases."""
    optimum = solve_chance_constrained(instance.mdp, instance.costs, instance.delta, solver="DUAL").value
    settings: dict[str, Any] = {
        "iterations": iterations,
        "gradient": "natural",
        "learning_rate": LEARNING_RATE,
        "dual_learning_rate": DUAL_LEARNING_RATE,
    }
    reading = _judged(primal_dual(instance.mdp, instance.costs, instance.delta, **settings), optimum, instance.delta)
    with np.errstate(over="ignore"):  # η → −∞ in both: softplus'(η) = 1/(1 + e^{−η}) → 0 is right
        no_reset = _judged(
            primal_dual(instance.mdp, instance.costs, instance.delta, reset=False, **settings), optimum, instance.delta
        )
        summed = _judged(
            primal_dual(instance.mdp, instance.costs, instance.delta, dual_scale=BATCH_EPISODES, **settings),
            optimum,
            instance.delta,
        )
    etas = []

    def recording(eta, violation, delta, rate):
        etas.append(eta)
        return dual_step(eta, violation, delta, rate)

    zero = primal_dual(instance.mdp, instance.costs, 0.0, dual=recording, **{**settings, "iterations": 30})
    return {
        "instance": instance.name,
        "iterations": iterations,
        "optimum": optimum,
        "reading": reading,
        "no_reset": no_reset,
        "eta_summed": summed,
        "batch_episodes": BATCH_EPISODES,
        "delta_zero": {
            "eta_never_decreases": bool(np.all(np.diff(etas) >= 0)),
            "final_multiplier": zero["final_multiplier"],
            "final_violation": zero["final_violation"],
        },
    }


def _differs(run: Mapping[str, Any], reading: Mapping[str, Any]) -> bool:
    """The run ends elsewhere than the reading: a different outcome, or return/violation off by more than 1e-3."""
    return (
        run["outcome"] != reading["outcome"]
        or abs(run["value"] - reading["value"]) > 1e-3 * abs(reading["value"])
        or abs(run["violation_probability"] - reading["violation_probability"]) > 1e-3
    )


def _run_text(run: Mapping[str, Any]) -> str:
    return (
        f"{run['value']:.4f} at violation {run['violation_probability']:.4f} (gap {100 * run['relative_gap']:.2f}%, "
        f"{run['outcome']}; last iterate {run['final_value']:.4f} at {run['final_violation']:.4f}, λ = "
        f"{run['final_multiplier']:.3g})"
    )


def _corrections(numbers: dict) -> tuple[Correction, ...]:
    errata = numbers["errata"]
    reading, no_reset, summed = errata["reading"], errata["no_reset"], errata["eta_summed"]
    unmet = [
        row["instance"]
        for row in numbers["instances"]
        if not any(_final(run)["outcome"] == "met" for run in row["plain"])
    ]
    return (
        Correction(
            "Algorithm 1, lines 1–19 (the accumulators)",
            "Δ_q, Δ_P, Δ_π and Δ_η are accumulated (lines 13–15, 17) but never initialised (line 1: "
            f"'{LINE_1}') nor reset between iterations k, so read literally iteration k steps by the sum of every "
            "earlier batch's gradient",
            "set Δ_q = Δ_P = Δ_π = Δ_η = 0 at the start of each iteration k (before line 3)",
            reading["outcome"] == "met" and _differs(no_reset, reading),
            f"computed on {errata['instance']}, natural-gradient twin, {errata['iterations']} iterations: reset each "
            f"iteration {_run_text(reading)}; never reset {_run_text(no_reset)}",
        ),
        Correction(
            "Algorithm 1, line 19 (the η step)",
            f"line 19 '{LINE_19}' divides Δ_q and Δ_P by H·N_B and Δ_π by N_B, but not Δ_η, which sums N_B terms of "
            "line 17: the η step grows with the batch size",
            "η ← η − α Δ_η / N_B (the batch mean of line 17, as clhf_exact.learning.ccpg.ccpg uses)",
            reading["outcome"] == "met" and _differs(summed, reading),
            f"computed on {errata['instance']}, natural-gradient twin, {errata['iterations']} iterations: η step "
            f"α Δ_η / N_B {_run_text(reading)}; α Δ_η at N_B = {errata['batch_episodes']} (Section 6's batch) "
            f"{_run_text(summed)}",
        ),
        Correction(
            "Algorithm 1, input line, against Definition 3",
            f"the input '{INPUT}' allows δ = 0; Definition 3 '{DEFINITION_3}' requires δ > 0",
            "admissible violation probability δ ∈ (0, 1), as in Definition 3",
            "[0, 1)" in INPUT and "(0, 1)" in DEFINITION_3 and errata["delta_zero"]["eta_never_decreases"],
            "textual comparison; at δ = 0 line 17's δ − P ≤ 0 for every batch, so η never decreases and λ only grows: "
            f"computed over 30 twin iterations on {errata['instance']} (η non-decreasing: "
            f"{errata['delta_zero']['eta_never_decreases']}; λ = {errata['delta_zero']['final_multiplier']:.3g} at "
            f"violation {errata['delta_zero']['final_violation']:.3g}) — a penalty method, not a search for the saddle "
            "point where P = δ",
        ),
        Correction(
            "Algorithm 1, lines 6 and 10",
            "line 6 samples a_h ~ π(· | s_h, c_h) and line 10 tests Σ_h c_{n,h} > θ_n, but no c_h or c_{n,h} is defined: "
            "line 8 defines the cumulative costs C_{n,h+1} = C_{n,h} + c_n(s_h, a_h, s_{h+1}), and lines 12–15 use "
            "π(a_h | s_h, C_h)",
            "line 6: a_h ~ π_{w_π,h}(· | s_h, C_h); line 10: P = I(C_{n,H+1} > θ_n for some n)",
            "c_h)" in LINE_6 and "C_h)" in LINE_15 and "c_{n,h}" in LINE_10,
            f"textual comparison: line 6 '{LINE_6}' against line 15 '… ln π(a_h | s_h, C_h)'; this check's policy is "
            "π(a | s, C_h) on the cost-augmented states",
        ),
        Correction(
            "Section 7 (Related Work) against Section 5",
            f"Related Work: '{RELATED_WORK}'; Section 5: '{SECTION_5}' — no guarantee is stated or proved for CCPG",
            "'… a primal–dual method for chance-constrained RL, without a convergence guarantee'",
            "beyond the scope" in SECTION_5 and "guaranteed" in RELATED_WORK,
            (
                "textual comparison; computed: the plain gradient as printed (exact q and P, no sampling) does not reach "
                "the criterion within the sweep on "
                + (", ".join(unmet) if unmet else "none of the instances")
                + "; the Lagrangian (3) over cost-augmented policies has duality gap "
                f"{numbers['max_abs_duality_gap']:.1e} on {len(numbers['duality'])} instances (strong duality holds on "
                "finite MDPs when π may depend on C_h, the question Section 5 leaves open)"
            ),
        ),
    )


def _describe(row: dict) -> str:
    twin = row["twin"]
    twin_text = (
        "natural-gradient twin not run (--full runs it everywhere)"
        if twin is None
        else f"natural-gradient twin ({twin['iterations']} it.) {_run_text(twin)}"
    )
    sweep = "; ".join(
        f"α = {run['alpha']:g}: "
        + ", ".join(
            f"{point['iteration']} it. gap {100 * point['relative_gap']:.1f}% at {point['violation_probability']:.4f}"
            f" ({point['outcome']})"
            for point in run["checkpoints"]
        )
        + f", last iterate violation {run['final_violation']:.4f}, λ = {run['final_multiplier']:.1f}"
        for run in row["plain"]
    )
    return (
        f"{row['instance']}: optimum {row['optimum']:.4f} (unconstrained {row['unconstrained_optimum']:.4f}); "
        f"uniform start violation {row['plain'][0]['start_violation']:.5f}; plain gradient {sweep}; {twin_text}"
    )


def run(
    config: CheckConfig,
    dual: DualStep = dual_step,
    step: PolicyStep = plain_step,
    sweep: Mapping[str, Any] | None = None,
) -> ClaimResult:
    """The row "Algorithm 1 as printed": ``dual`` is line 17 and ``step`` line 15's expected step in the identity
    check (both perturbable, for the tests); the twin and the sweep use ``dual`` too. ``sweep``: the settings of
    :data:`SWEEP` (default; :data:`FULL_SWEEP` with ``config.full``)."""
    if sweep is None:
        sweep = FULL_SWEEP if config.full else SWEEP
    sweep = dict(sweep)
    rows = [
        check_instance(
            instances()[k],
            sweep["alphas"],
            sweep["checkpoints"],
            sweep["twin_iterations"] if k in sweep["twin_instances"] else None,
            dual,
        )
        for k in sweep["instances"]
    ]
    identity = gradient_identity(instances()[2], np.random.default_rng(config.seed), step=step, dual=dual)
    lp_instances = [instance for k, instance in enumerate(instances()) if config.full or k in DEFAULT_LP_INSTANCES]
    duality = [
        {"instance": instance.name, **duality_gap(instance.mdp, instance.costs, instance.delta)}
        for instance in lp_instances + list(section_4_instances())
    ]
    numbers = {
        "sweep": sweep,
        "gap_tolerance": GAP_TOLERANCE,
        "violation_slack": VIOLATION_SLACK,
        "fail_gap": FAIL_GAP,
        "plain_dual_learning_rate": PLAIN_DUAL_LEARNING_RATE,
        "twin_learning_rates": [LEARNING_RATE, DUAL_LEARNING_RATE],
        "instances": rows,
        "identity": identity,
        "duality": duality,
        "max_abs_duality_gap": max(abs(row["gap"]) for row in duality),
        "errata": check_errata(instances()[2]),
    }
    verdict = decide(numbers)
    numbers["finding"] = finding(numbers)
    twins = [row["twin"] for row in rows if row["twin"] is not None]
    twins_met = sum(twin["outcome"] == "met" for twin in twins)
    alphas = ", ".join(f"{alpha:g}" for alpha in sweep["alphas"])
    evidence = (
        f"line 15's expected step is ∇L (central difference, relative error {identity['policy_relative_error']:.1e}) "
        f"and line 17's is −∂L/∂η ({identity['dual_relative_error']:.1e}); strong duality of (3) over π(a | s, C_h): "
        f"|dual − primal| ≤ {numbers['max_abs_duality_gap']:.1e} on {len(duality)} instances; the natural-gradient twin "
        f"(same fixed points, line 17 as printed) meets the criterion (gap ≤ {100 * GAP_TOLERANCE:g}%, violation ≤ δ + "
        f"{VIOLATION_SLACK}) on {twins_met}/{len(twins)} binding instances run; plain gradient, α ∈ {{{alphas}}} × "
        f"{max(sweep['checkpoints'])} iterations: "
        + (f"finding: {numbers['finding']}" if numbers["finding"] else "meets the criterion on every instance run")
    )
    details = "\n".join(
        [
            "Per instance (exact returns and violation probabilities; the optimum is the exact C-CMDP LP value; each "
            "checkpoint reads the best iterate so far by Section 6's rule):",
            "",
            *(f"- {_describe(row)}" for row in rows),
            "",
            "As printed: softmax over the nodes (h, s, C_h) of the collapsed layered MDP, uniform start, η = 0; the step is "
            "the exact expectation of line 15's Δπ/N_B, the plain gradient μ_h π_h (Q − λP − baseline), and line 17's η "
            f"step with α_λ = {PLAIN_DUAL_LEARNING_RATE:g} (line 19 writes one α for both; the sweep varies α of the policy "
            "step). The twin (clhf_exact.learning.ccpg.ccpg_exact) divides the step by the per-node Fisher information (natural "
            f"gradient, α = {LEARNING_RATE:g}, α_λ = {DUAL_LEARNING_RATE:g}); it has the plain gradient's fixed points "
            "(both vanish exactly where the advantage of L vanishes on the reached nodes). Both select the best iterate "
            "with exact P ≤ δ (Section 6's rule), an oracle a real run would replace by held-out rollouts. The plain "
            "gradient's slow convergence is the softmax's: where the start violates with probability ≈ 1, P_h(s, a, C_h) ≈ "
            "1 for every action, so the violation part of the step μ_h π_h (P_h − V_h) nearly vanishes and λ grows without "
            "moving the policy; with a large α the policy saturates and the step, ∝ π(1 − π), vanishes too. "
            f"Identity check on {identity['instance']} at random logits (seed {config.seed}): ‖g‖ = "
            f"{identity['gradient_norm']:.6g}, ∂_u L = {identity['directional_derivative']:.6g}; line 17's step "
            f"{identity['dual_step']:.6g} against −∂L/∂η = {identity['minus_dL_deta']:.6g}. "
            "Rule: `clhf_exact.claims.algorithm_1.decide`.",
            "",
            "Strong duality (Section 5: 'it is unclear if the strong duality holds'): on finite MDPs with policies of "
            "(h, s, C_h), the Lagrangian (3) is linear in the occupancy measure of the cost-augmented MDP, so LP duality "
            "applies; computed as the dual path's D(λ*) = min_λ max_π L(π, λ) against the occupancy LP's primal optimum "
            "(scipy linprog, HiGHS; the FrozenLake-sized LPs only with --full): "
            + "; ".join(
                f"{row['instance']}: dual {row['dual_value']:.6f}, primal {row['primal_lp_value']:.6f}, gap {row['gap']:.1e}"
                for row in duality
            )
            + ". Over Markov policies π(a | s) that ignore C_h (the policy class of Theorem 2's "
            "statement) the question stays open; Algorithm 1 and this check use C_h (Remark 2).",
        ]
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers, corrections=_corrections(numbers))


# ----------------------------------------------------------------------------------------------------------------
# CCPG as run in Section 6 (PPO), from saved runs

SECTION_6_MINIMUM = saved_runs.Minimum(
    "frozenlake",
    at_least={"min_seeds": 5, "iterations": 200},
    equal={"horizon": 50, "optimizer": "sampled"},
    contains={"variants": "binding", "methods": "ccpg-tc"},
    reading="Section 6: CCPG integrated into PPO (the sampled optimizer), H = 50, five seeds; 200 iterations × 128 "
    "episodes, the experiment's default; the binding variant, because as specified the constraint never binds "
    "(row 'Section 6.1 (constraint)')",
)
#: "Close to the optimum": the largest mean relative gap of the TC return to the exact C-CMDP optimum.
SECTION_6_GAP = 0.15
#: "Meets the chance constraint": at least this fraction of seeds with exact violation ≤ δ (the summary's
#: ``compliant``), and a mean violation ≤ δ + :data:`SECTION_6_SLACK`.
SECTION_6_COMPLIANT = 0.8
SECTION_6_SLACK = 0.02
#: Refuted when fewer than this fraction of seeds comply and the mean violation exceeds δ + slack.
SECTION_6_FAIL = 0.5


def section_6_rows(summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The TC rows (``method == "ccpg-tc"``) of the binding variant of one ``summary_sampled.json``, each with its
    ``compliant_fraction`` and :func:`section_6_outcome`."""
    rows = [
        row for row in summary.get("rows", []) if row.get("variant") == "binding" and row.get("method") == "ccpg-tc"
    ]
    return [
        {
            **row,
            "compliant_fraction": row["compliant"] / row["seeds"] if row.get("seeds") else 0.0,
            "outcome": section_6_outcome(row),
        }
        for row in rows
    ]


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and bool(np.isfinite(value))


def section_6_outcome(row: Mapping[str, Any]) -> str:
    """``"met"``: ≥ :data:`SECTION_6_COMPLIANT` of the seeds comply, mean violation ≤ δ + slack and mean gap ≤
    :data:`SECTION_6_GAP`; ``"failed"``: fewer than :data:`SECTION_6_FAIL` comply and the mean violation exceeds
    δ + slack; else ``"missed"``."""
    seeds = row.get("seeds") or 0
    fraction = row.get("compliant", 0) / seeds if seeds else 0.0
    violation = float(row["violation_mean"]) if _finite(row.get("violation_mean")) else float("inf")
    gap = float(row["gap_mean"]) if _finite(row.get("gap_mean")) else float("inf")
    over = violation > DELTA + SECTION_6_SLACK
    if fraction < SECTION_6_FAIL and over:
        return "failed"
    return "met" if fraction >= SECTION_6_COMPLIANT and not over and gap <= SECTION_6_GAP else "missed"


def decide_section_6(summary: Mapping[str, Any]) -> str:
    """One sampled summary's verdict from its TC rows (:func:`section_6_rows`): ``not-checked`` without any,
    ``refuted`` if every one failed, ``confirmed`` if every one met, otherwise ``inconclusive``."""
    outcomes = [row["outcome"] for row in section_6_rows(summary)]
    if not outcomes:
        return "not-checked"
    if all(kind == "failed" for kind in outcomes):
        return "refuted"
    return "confirmed" if all(kind == "met" for kind in outcomes) else "inconclusive"


def _section_6_text(summary: Mapping[str, Any]) -> str:
    def show(row, key, digits):
        mean, se = row.get(f"{key}_mean"), row.get(f"{key}_se")
        if not _finite(mean):
            return "—"
        return f"{mean:.{digits}f}" + (f" ± {se:.{digits}f}" if _finite(se) else "")

    return "; ".join(
        f"TC return {show(row, 'return', 3)} (optimum {row.get('optimum', float('nan')):.4f}, gap "
        f"{100 * row['gap_mean']:.1f}%), true violation {show(row, 'violation', 4)}, "
        f"{row['compliant']}/{row['seeds']} seeds ≤ δ ({row['outcome']})"
        for row in section_6_rows(summary)
    )


def run_section_6(config: CheckConfig) -> ClaimResult:
    """The row "CCPG as run in Section 6 (PPO)", decided by a saved sampled FrozenLake summary meeting
    :data:`SECTION_6_MINIMUM` (the rule :func:`decide_section_6`)."""
    from clhf_exact.claims.experiments import (
        provenance_numbers,
        provenance_paragraph,
        results_folders,
        undecided_result,
    )

    minimum = SECTION_6_MINIMUM
    gathered = saved_runs.gather(
        minimum,
        results_folders(config),
        shipped=config.shipped_evidence,
        accept=lambda content: bool(section_6_rows(content)),
    )
    decision = saved_runs.decide(gathered, decide_section_6)
    if decision.decided_by is None:
        return undecided_result(
            SECTION_6,
            SECTION_6_STATEMENT,
            decision,
            minimum,
            config,
            "clhf-exact frozenlake --variant binding --methods ccpg-tc --optimizer sampled (≈ 5 min per seed and core)",
        )
    summary = decision.decided_by.content
    evidence = f"sampled CCPG (PPO), binding FrozenLake, δ = {DELTA}: {_section_6_text(summary)} ({decision.decided_by.source})"
    others = [f"{run.source}: {_section_6_text(run.content)} → {verdict}" for run, verdict in decision.verdicts[1:]]
    details = (
        "Rule (`clhf_exact.claims.algorithm_1.decide_section_6`), per TC row of the binding variant: met if ≥ "
        f"{SECTION_6_COMPLIANT:.0%} of the seeds have exact violation ≤ δ, the mean violation is ≤ δ + {SECTION_6_SLACK} "
        f"and the mean gap to the exact C-CMDP optimum is ≤ {SECTION_6_GAP:.0%}; failed if fewer than "
        f"{SECTION_6_FAIL:.0%} comply and the mean violation exceeds δ + {SECTION_6_SLACK}; refuted if every TC row "
        "failed, confirmed if every one met, otherwise inconclusive. The paper gives no number for 'close to the "
        "optimum' (Figure 3 shows TC at the compliant edge); the gap bound is this row's reading. Returns and "
        "violations are exact (the learned policy tabulated on the cost-augmented states and evaluated exactly). "
        + ("Other runs meeting the minimum: " + "; ".join(others) + ". " if others else "")
        + provenance_paragraph(decision, minimum, config)
    )
    numbers = {
        "rows": {
            run.source: {"verdict": verdict, "tc": section_6_rows(run.content)} for run, verdict in decision.verdicts
        },
        "gap_bound": SECTION_6_GAP,
        "compliant_fraction": SECTION_6_COMPLIANT,
        "slack": SECTION_6_SLACK,
        "provenance": provenance_numbers(decision, minimum),
    }
    return ClaimResult(SECTION_6, SECTION_6_STATEMENT, decision.verdict, evidence, details, numbers)
