"""Algorithm 1 (CCPG), checked as written on several instances, and against its exact twin and the sampled CCPG.

Three runs share one criterion (the selected iterate's return within :data:`GAP_TOLERANCE` of the exact C-CMDP
optimum, exact violation ≤ δ + :data:`VIOLATION_SLACK`):

* **as written** (:func:`algorithm_1_as_written`): lines 1–19 with the q and P networks replaced by their exact
  targets Q_h and P_h and the sampled P of line 10 by the exact violation probability, so the expected step of
  line 15, the *plain* policy gradient ∂/∂logit = μ_h(x) π(a|x) (Q_h − λP_h − baseline)(x, a) (Theorem 2 with
  Remark 2's baseline), and λ = softplus(η) by line 17 — on every instance of :func:`instances`;
* **exact twin** (:func:`clhf_exact.ccpg.ccpg_exact`): the same iteration with the per-node natural gradient (the
  plain gradient divided by the Fisher information μ_h(x)(diag π − ππᵀ)), a reference that tells a failure of line
  15's step from an instance no primal–dual method with exact information solves at this budget;
* **sampled** (:func:`clhf_exact.ccpg.ccpg`, PPO-integrated as the paper ran it): ``--full`` only (250 × 128 episodes
  took 383 s for one seed at load 6 on 2 cores, and reached 26.66 at violation 0.095: 8.2% below the optimum).

``--full`` also runs 1500 iterations, the twin everywhere and the occupancy LPs of the FrozenLake-sized instances
(43 s and 249 s at load 6): about 20 minutes for this row.

The verdict (:func:`decide`) can come out either way: ``refuted`` if on some instance Algorithm 1 as written fails
outright (no iterate meets the chance constraint, or the best one is more than :data:`FAIL_GAP` below the optimum)
while the exact twin meets the criterion there; ``confirmed`` only if every run meets it, the sampled one included.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from fractions import Fraction

import numpy as np

from clhf_exact.augmented import layered_mdp
from clhf_exact.ccpg import FEASIBILITY_TOLERANCE, ccpg, ccpg_exact, dual_step, softplus
from clhf_exact.claims.base import CheckConfig, ClaimResult, Correction
from clhf_exact.costs import Costs
from clhf_exact.envs.frozen_lake import frozen_lake_variant
from clhf_exact.envs.lakes import lake
from clhf_exact.evaluation import node_distribution, return_values, violation_values
from clhf_exact.mdp import FiniteMDP
from clhf_exact.optimal import solve_chance_constrained, solve_unconstrained
from clhf_exact.policy import AugmentedPolicy

CLAIM = "Algorithm 1"
STATEMENT = (
    "CCPG, the primal–dual method on Lagrangian (3) with λ = softplus(η), the Theorem 2 policy gradient "
    "(q − λP) ∇ ln π(a_h | s_h, C_h) (line 15) and the dual step (δ − P) ∇_η softplus(η) (line 17), finds a policy "
    "that meets the chance constraint with a return close to the C-CMDP optimum (1)."
)

DELTA = 0.1
#: The criterion: relative gap to the exact C-CMDP optimum, and slack on the exact violation probability.
GAP_TOLERANCE = 0.02
VIOLATION_SLACK = 0.005
#: An outright failure: the best constraint-meeting iterate is this far below the optimum (or there is none).
FAIL_GAP = 0.25
#: The exact twin's step sizes (natural gradient, :func:`clhf_exact.ccpg.ccpg_exact`).
LEARNING_RATE = 0.5
DUAL_LEARNING_RATE = 20.0
#: Algorithm 1 as written: α of the plain policy-gradient step and α_λ of the η step (line 19 writes one α for
#: both; the rewards are O(H) and the violation O(1), so one α cannot suit both).
PLAIN_LEARNING_RATE = 1000.0
PLAIN_DUAL_LEARNING_RATE = 2.0
#: Sampled CCPG (``--full``): PPO, the budget of benchmarks/ccpg.py.
SAMPLED = {"iterations": 250, "batch_episodes": 128, "ppo": True, "learning_rate": 1e-3, "eval_every": 10}

#: A dual step η ↦ η' from (η, violation P, δ, α_λ); line 17 is :func:`clhf_exact.ccpg.dual_step`.
DualStep = Callable[[float, float, float, float], float]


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


def algorithm_1_as_written(mdp: FiniteMDP, costs: Costs, delta: float, *, iterations: int,
                           learning_rate: float = PLAIN_LEARNING_RATE,
                           dual_learning_rate: float = PLAIN_DUAL_LEARNING_RATE,
                           dual: DualStep = dual_step) -> dict:
    """Algorithm 1 in expectation: the plain policy gradient of line 15 and λ by line 17, exactly.

    The policy is softmax over one logit row ``(n_h, A)`` per layer of the collapsed cost-augmented layered MDP
    (π_h(a | s, C_h), line 6), uniform at the start, η = 0 (line 1). Per iteration: Q_h ``(n_h, A)`` and P_h
    ``(n_h, A)`` by backward induction (the targets of lines 13–14), the node distribution μ_h ``(n_h,)``, then
    logits[h] += α μ_h π_h (L_h − Σ_b π_h(b) L_h(b)) with L_h = Q_h − λP_h — the expectation of line 15's Δπ/N_B
    (Theorem 2, Remark 2's baseline) — and η ← ``dual``(η, P, δ, α_λ) with the exact P (lines 10, 17, 19).
    Selection as Section 6: the best iterate with exact P ≤ δ, else the least violating.

    Returns the numbers: ``value``, ``violation_probability``, ``feasible``, ``selected_iteration``,
    ``final_value``, ``final_violation``, ``final_multiplier``, ``start_violation`` (the uniform policy's).
    """
    layered = layered_mdp(mdp, costs)
    logits = [np.zeros((size, mdp.n_actions)) for size in layered.layer_sizes[:-1]]
    eta = 0.0
    best = safest = None
    start_violation = None
    for k in range(iterations + 1):
        policy = AugmentedPolicy.from_logits(layered, logits)
        q_values, values = return_values(layered, policy)
        p_values, _ = violation_values(layered, policy)
        reached = node_distribution(layered, policy)
        value = float(layered.initial @ values[0])
        violation = float(reached[-1][layered.violated].sum())
        start_violation = violation if start_violation is None else start_violation
        if violation <= delta + FEASIBILITY_TOLERANCE and (best is None or value > best[0]):
            best = (value, violation, k)
        if safest is None or violation < safest[1]:
            safest = (value, violation, k)
        if k == iterations:
            break
        lam = softplus(eta)
        for h in range(mdp.horizon):
            lagrangian = q_values[h] - lam * p_values[h]
            advantage = lagrangian - np.sum(policy.probs[h] * lagrangian, axis=1, keepdims=True)
            logits[h] = logits[h] + learning_rate * reached[h][:, None] * policy.probs[h] * advantage
        eta = dual(eta, violation, delta, dual_learning_rate)
    chosen = best if best is not None else safest
    return {"value": chosen[0], "violation_probability": chosen[1], "feasible": best is not None,
            "selected_iteration": chosen[2], "final_value": value, "final_violation": violation,
            "final_multiplier": softplus(eta), "start_violation": start_violation}


def outcome(gap: float, violation: float, delta: float, feasible: bool) -> str:
    """``"met"`` (gap ≤ :data:`GAP_TOLERANCE`, violation ≤ δ + slack), ``"failed"`` (no constraint-meeting iterate,
    or gap > :data:`FAIL_GAP`), else ``"missed"``."""
    if not feasible or violation > delta + VIOLATION_SLACK or gap > FAIL_GAP:
        return "failed"
    return "met" if gap <= GAP_TOLERANCE else "missed"


def check_instance(instance: Instance, iterations: int, dual: DualStep = dual_step, twin: bool | None = None) -> dict:
    """Algorithm 1 as written (with ``dual`` as its line 17) and the exact twin (the library's line 17) on
    ``instance``, with the exact C-CMDP optimum, the unconstrained optimum and each run's :func:`outcome`.

    The twin only attributes an outright failure (:func:`decide`), so by default (``twin=None``) it runs only where
    Algorithm 1 as written failed; ``twin=True`` always runs it, ``False`` never (its entry is then ``None``)."""
    optimum = solve_chance_constrained(instance.mdp, instance.costs, instance.delta, solver="DUAL").value
    unconstrained = solve_unconstrained(instance.mdp, instance.costs).value
    written = algorithm_1_as_written(instance.mdp, instance.costs, instance.delta, iterations=iterations, dual=dual)
    written_gap = (optimum - written["value"]) / abs(optimum)
    written_outcome = outcome(written_gap, written["violation_probability"], instance.delta, written["feasible"])
    reference = None
    if twin or (twin is None and written_outcome == "failed"):
        reference = check_algorithm_1(iterations=iterations, instance=instance)
        reference["outcome"] = outcome(reference["relative_gap"], reference["violation_probability"], instance.delta,
                                       reference["feasible"])
    return {
        "instance": instance.name,
        "delta": instance.delta,
        "optimum": optimum,
        "unconstrained_optimum": unconstrained,
        "binding": unconstrained > optimum * (1 + 1e-9),
        "as_written": {**written, "relative_gap": written_gap, "outcome": written_outcome},
        "twin": reference,
    }


#: Instances whose occupancy LP is solved in the default run (the FrozenLake-sized LPs take 0.5–2 min: ``--full``).
DEFAULT_LP_INSTANCES = (2,)


def duality_gap(mdp: FiniteMDP, costs: Costs, delta: float) -> dict:
    """Strong duality of the Lagrangian (3) over cost-augmented policies: the dual value min_λ max_π L(π, λ) from the
    exact dual path (:func:`clhf_exact.lagrangian.solve_dual`) against the primal optimum of the occupancy LP (scipy HiGHS),
    and the exact return of the dual path's (mixed) policy; gap = dual − primal (≥ 0 by weak duality)."""
    dual = solve_chance_constrained(mdp, costs, delta, solver="DUAL")
    primal = solve_chance_constrained(mdp, costs, delta, solver="SCIPY")
    return {"dual_value": dual.lp_value, "primal_lp_value": primal.lp_value, "dual_policy_value": dual.value,
            "dual_policy_violation": dual.violation_probability, "gap": dual.lp_value - primal.lp_value}


def section_4_instances() -> tuple[Instance, ...]:
    """The five small random MDPs of the Section 4 row, with their true costs (duality is checked there too)."""
    from clhf_exact.claims.section_4 import ACCEPTANCE_SEEDS, acceptance_instance

    return tuple(Instance(f"Section 4 instance {seed} (S = 3, A = 2, H = 3)", *acceptance_instance(seed))
                 for seed in ACCEPTANCE_SEEDS)


def check_sampled(instance: Instance, seeds: tuple[int, ...]) -> list[dict]:
    """Sampled CCPG (:data:`SAMPLED`) on ``instance`` per seed: exact return, violation, gap and :func:`outcome`."""
    runs = []
    for seed in seeds:
        result = ccpg(instance.mdp, instance.costs, instance.delta, seed=seed, **SAMPLED)
        feasible = result.status == "feasible"
        runs.append({"seed": seed, "value": result.value, "violation_probability": result.violation_probability,
                     "relative_gap": result.relative_gap, "episodes": result.episodes,
                     "wall_time_seconds": result.wall_time,
                     "outcome": outcome(result.relative_gap, result.violation_probability, instance.delta, feasible)})
    return runs


def check_algorithm_1(iterations: int, instance: Instance | None = None) -> dict:
    """The exact twin (natural-gradient primal–dual, :func:`clhf_exact.ccpg.ccpg_exact`) on ``instance`` (default:
    the binding FrozenLake at δ = 0.1), with its numbers."""
    if instance is None:
        instance = instances()[0]
    result = ccpg_exact(instance.mdp, instance.costs, instance.delta, iterations=iterations,
                        learning_rate=LEARNING_RATE, dual_learning_rate=DUAL_LEARNING_RATE)
    return {
        "delta": instance.delta,
        "iterations": iterations,
        "learning_rate": LEARNING_RATE,
        "dual_learning_rate": DUAL_LEARNING_RATE,
        "lp_optimum": result.optimum,
        "value": result.value,
        "violation_probability": result.violation_probability,
        "feasible": result.status == "feasible",
        "relative_gap": result.relative_gap,
        "selected_iteration": result.selected_iteration,
        "final_iterate_value": float(result.history["value"][-1]),
        "final_iterate_violation": float(result.history["violation_probability"][-1]),
        "multiplier": result.multiplier,
        "wall_time_seconds": result.wall_time,
    }


def decide(numbers: dict) -> str:
    """The verdict from the runs' outcomes (:func:`outcome`).

    * ``refuted``: on some binding instance Algorithm 1 as written fails outright while the exact twin meets the
      criterion there (the instance is solvable by a primal–dual method with exact information at this budget, so
      the failure is line 15's step or line 17's multiplier), or every sampled seed fails outright;
    * ``confirmed``: every instance binds, every as-written run and every sampled seed meets the criterion (without
      sampled runs, as in the default run, the row cannot be confirmed);
    * otherwise ``inconclusive`` (a miss may be the step sizes or the budget: the paper states no convergence
      guarantee).
    """
    rows = numbers["instances"]
    sampled = numbers.get("sampled") or []
    if any(row["binding"] and row["as_written"]["outcome"] == "failed" and (row["twin"] or {}).get("outcome") == "met"
           for row in rows) or (sampled and all(run["outcome"] == "failed" for run in sampled)):
        return "refuted"
    if sampled and all(row["binding"] and row["as_written"]["outcome"] == "met" for row in rows) \
            and all(run["outcome"] == "met" for run in sampled):
        return "confirmed"
    return "inconclusive"


#: Algorithm 1 as printed (the paper's text), for the textual errata.
LINE_6 = r"Sample and execute an action $a_h \sim \pi_{\mathbf{w}_\pi, h}(\cdot | s_h, c_h)$"
LINE_10 = r"Let $P = \mathbb{I}(\sum_{h=1}^H c_{n,h} > \theta_n \text{ for some } n \in [N])$"
LINE_15 = (r"$\Delta_\pi \leftarrow \Delta_\pi + (q_{\mathbf{w}_q, h}(s_h, a_h, C_h) - \lambda P_{\mathbf{w}_P, h}(s_h, a_h, C_h)) "
           r"\nabla_{\mathbf{w}_\pi} \ln \pi_{\mathbf{w}_\pi, h}(a_h | s_h, C_h)$")
RELATED_WORK = "we propose a method that ... is theoretically guaranteed to yield the optimal policy"
SECTION_5 = ("While it is unclear if the strong duality holds, we propose to solve it using a primal-dual method ... "
             "proposing and analyzing a new algorithm for chance-constrained RL problems goes beyond the scope of our paper")


def _corrections(numbers: dict) -> tuple[Correction, ...]:
    rows = numbers["instances"]
    failed = [row["instance"] for row in rows if row["as_written"]["outcome"] == "failed"]
    return (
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
            bool(failed),
            ("computed: Algorithm 1 as written (exact gradients, no sampling) fails outright on "
             + (", ".join(failed) if failed else "none of the instances")
             + f" at {numbers['iterations']} iterations, so the iteration itself carries no optimality guarantee; "
             "the Lagrangian (3) over cost-augmented policies has duality gap "
             f"{numbers.get('max_abs_duality_gap', float('nan')):.1e} on these instances (strong duality holds on "
             "finite MDPs when π may depend on C_h, the question Section 5 leaves open)"),
        ),
    )


def _describe(row: dict) -> str:
    written, twin = row["as_written"], row["twin"]
    reference = ("twin not run (needed only to attribute a failure)" if twin is None else
                 f"twin {twin['value']:.4f} at {twin['violation_probability']:.4f} (gap "
                 f"{100 * twin['relative_gap']:.2f}%, {twin['outcome']})")
    return (f"{row['instance']}: optimum {row['optimum']:.4f} (unconstrained {row['unconstrained_optimum']:.4f}); "
            f"as written {written['value']:.4f} at violation {written['violation_probability']:.4f} "
            f"(gap {100 * written['relative_gap']:.1f}%, {written['outcome']}; uniform start violation "
            f"{written['start_violation']:.5f}"
            f"{'' if written['feasible'] else ', no iterate meets P ≤ δ'}; last iterate violation "
            f"{written['final_violation']:.4f}, λ = {written['final_multiplier']:.1f}); {reference}")


def run(config: CheckConfig) -> ClaimResult:
    iterations = 1500 if config.full else 400
    rows = [check_instance(instance, iterations, twin=True if config.full else None) for instance in instances()]
    lp_instances = [instance for k, instance in enumerate(instances()) if config.full or k in DEFAULT_LP_INSTANCES]
    duality = [{"instance": instance.name, **duality_gap(instance.mdp, instance.costs, instance.delta)}
               for instance in lp_instances + list(section_4_instances())]
    sampled = check_sampled(instances()[0], (config.seed, config.seed + 1)) if config.full else []
    numbers = {"iterations": iterations, "gap_tolerance": GAP_TOLERANCE, "violation_slack": VIOLATION_SLACK,
               "fail_gap": FAIL_GAP, "plain_learning_rate": PLAIN_LEARNING_RATE,
               "plain_dual_learning_rate": PLAIN_DUAL_LEARNING_RATE, "instances": rows, "sampled": sampled,
               "sampled_settings": SAMPLED, "duality": duality,
               "max_abs_duality_gap": max(abs(row["gap"]) for row in duality)}
    verdict = decide(numbers)
    counts = {kind: sum(row["as_written"]["outcome"] == kind for row in rows) for kind in ("met", "missed", "failed")}
    sampled_text = (f"sampled CCPG (PPO, {SAMPLED['iterations']} × {SAMPLED['batch_episodes']} episodes) on "
                    f"{instances()[0].name}: " + "; ".join(
                        f"seed {run_['seed']} {run_['value']:.3f} at {run_['violation_probability']:.4f} "
                        f"(gap {100 * run_['relative_gap']:.1f}%, {run_['outcome']})" for run_ in sampled)
                    if sampled else "sampled CCPG not run (≈ 6 min per seed measured at load 6 on 2 cores; `--full` runs "
                    "2 seeds and every duality LP, ≈ 20 min for this row)")
    evidence = (
        f"Algorithm 1 as written (plain gradient of line 15, λ by line 17, exact q and P), {iterations} iterations on "
        f"{len(rows)} binding instances: {counts['met']} met, {counts['missed']} missed, {counts['failed']} failed "
        f"(criterion: gap ≤ {100 * GAP_TOLERANCE:g}%, violation ≤ δ + {VIOLATION_SLACK}; failed: no feasible iterate "
        f"or gap > {100 * FAIL_GAP:g}%); the natural-gradient twin, run where it failed"
        f"{' (and everywhere with --full)' if not config.full else ''}, met it on "
        f"{sum((row['twin'] or {}).get('outcome') == 'met' for row in rows)}/"
        f"{sum(row['twin'] is not None for row in rows)}; step sizes α = {PLAIN_LEARNING_RATE:g}, "
        f"α_λ = {PLAIN_DUAL_LEARNING_RATE:g} (a verdict at this tuning and budget, not over all tunings); {sampled_text}; "
        f"strong duality of (3) over π(a | s, C_h): |dual − primal LP| ≤ {numbers['max_abs_duality_gap']:.1e} on "
        f"{len(duality)} instances"
    )
    details = "\n".join([
        "Per instance (exact returns and violation probabilities; the optimum is the exact C-CMDP LP value):", "",
        *(f"- {_describe(row)}" for row in rows), "",
        f"As written: softmax over the nodes (h, s, C_h) of the collapsed layered MDP, uniform start, η = 0; the step is "
        f"the exact expectation of line 15's Δπ/N_B (the plain gradient μ_h π_h (Q − λP − baseline)), α = "
        f"{PLAIN_LEARNING_RATE:g}, and line 17's η step with α_λ = {PLAIN_DUAL_LEARNING_RATE:g} (line 19 writes one α "
        "for both). The twin (clhf_exact.ccpg.ccpg_exact) divides the step by the per-node Fisher information "
        f"(natural gradient, α = {LEARNING_RATE:g}, α_λ = {DUAL_LEARNING_RATE:g}, the same K). Both select "
        "the best iterate with exact P ≤ δ (Section 6's rule), an oracle a real run would replace by held-out rollouts. "
        "Where the uniform start violates with probability ≈ 1, P_h(s, a, C_h) ≈ 1 for every action, so the plain "
        "gradient of P vanishes and λ grows without moving the policy (the natural gradient does not have this "
        "plateau). " + sampled_text + ". Rule: see `clhf_exact.claims.algorithm_1.decide`.", "",
        "Strong duality (Section 5: 'it is unclear if the strong duality holds'): on finite MDPs with policies of "
        "(h, s, C_h), the Lagrangian (3) is linear in the occupancy measure of the cost-augmented MDP, so LP duality "
        "applies; computed as the dual path's D(λ*) = min_λ max_π L(π, λ) against the occupancy LP's primal optimum "
        "(scipy linprog, HiGHS; the FrozenLake-sized LPs only with --full): " + "; ".join(
            f"{row['instance']}: dual {row['dual_value']:.6f}, primal {row['primal_lp_value']:.6f}, gap {row['gap']:.1e}"
            for row in duality) + ". Over Markov policies π(a | s) that ignore C_h (the policy class of Theorem 2's "
        "statement) the question stays open; Algorithm 1 and this check use C_h (Remark 2).",
    ])
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers, corrections=_corrections(numbers))
