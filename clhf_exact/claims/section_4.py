"""Section 4 (with Section 6's implementation and Section 6.3's multi-constraint experiment), checked exactly.

Three computations:

1. d* (the minimiser of the conditional risk over [−B, B]) has sign(d*(τ)) = sign(2ρ(+1 | τ) − 1) for the logistic
   and the squared loss (the Bartlett et al. property Section 4 relies on): closed forms against a numerical
   minimisation, on log-odds from −∞ to +∞ including ρ = 1/2.
2. Learning the oracle end to end, at the paper's range ĉ ∈ [−H, H] (Section 4.1), on five small random MDPs with
   θ = 0 true costs, each with clear feedback and with noisy feedback ρ(+1 | τ) = σ(βν(τ)) (Assumption 1 holds, the
   oracle is still I(ν > 0)): the exact logistic ERM
   (Equation 2; tabular ĉ, M = 1, cvxpy + Clarabel) is fitted to K trajectories of the uniform policy; every valid
   trajectory is then checked exactly (enumeration of 𝒯, learned costs on the grid 10⁻⁶, integer sums) to be
   classified as the truth, and the C-CMDP is solved with the *learned* costs; its policy's violation
   probability is evaluated exactly under the *true* costs and must be ≤ δ + 0.01.

   The logistic ERM over a bounded table need not classify the data correctly: with ĉ ∈ [−b, b] it trades
   margins against errors. For separable (clear) labels it approaches the max-margin classifier as b grows; the
   reference run takes b = 100 on one instance, where a certificate proves every training trajectory correct: ℓ(m) ≥ log 2 for every
   margin m ≤ 0, so Σ_k ℓ(y_k d̂(τ_k)) < log 2 forces y_k d̂(τ_k) > 0 for every k. The data cover (almost) all of
   𝒯 and the exact enumeration settles the rest. Smaller b, and the squared loss (targets ±1 that an additive d
   cannot fit), do misclassify; their counts are reported.
3. Multiple constraints (Section 6.3 analogue): two true costs with thresholds (a "hazard" state visited more than
   once, an action taken more than twice), ν = max of the two; M = 1 (exact convex ERM) against M = 2 (NAdam with
   restarts, the max over heads being non-convex); F1 exactly under the data policy and on held-out trajectories.

The paper's network ends in a sigmoid, so ĉ ∈ (0, 1) and d_w > 0 on every trajectory: every trajectory would be
predicted to violate. This is recorded as a correction, with a trained network as the witness.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, cast

import numpy as np
from scipy.optimize import minimize_scalar

from clhf_exact.claims.base import CheckConfig, ClaimResult, Correction
from clhf_exact.costs import Costs
from clhf_exact.engine.evaluation import violation_probability
from clhf_exact.engine.trajectories import count_trajectories
from clhf_exact.learning.decision import (
    NeuralDecisionFunction,
    TabularDecisionFunction,
    TorchTabular,
    fit_tabular_convex,
    fit_torch,
    merge_duplicates,
)
from clhf_exact.learning.feedback import ClearFeedback, FeedbackModel, LogisticFeedback, collect_iid
from clhf_exact.learning.losses import LOSSES, LogisticLoss, SquaredLoss, conditional_risk
from clhf_exact.learning.metrics import exact_metrics, heldout_metrics, misclassified_trajectories
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy
from clhf_exact.solvers.optimal import solve_chance_constrained, solve_unconstrained
from clhf_exact.testing.random import random_mdp

CLAIM = "Section 4"
STATEMENT = (
    "Section 4.1: the decision function d_w(τ) = max_m Σ_h ĉ_{w,m}(s_h, a_h, s_{h+1}), fitted by minimising the "
    "empirical risk (Equation 2) with a margin loss, estimates the oracle I(2ρ(+1|τ) − 1 > 0) of Proposition 2 "
    "(sign(d*) = sign(2ρ − 1) for the risk minimiser d*), so that the chance-constrained problem can be solved with "
    "the learned costs; with M heads it handles several constraints (Section 6.3: M = 2 recovers two constraints "
    "more accurately than M = 1)."
)

DELTA = 0.1
#: Slack allowed on the true violation probability of the policy computed from learned costs.
VIOLATION_SLACK = 0.01
#: Fixed instances (the data use the configuration's seed): the b = 100 reference, and the paper-range instances.
ACCEPTANCE_SEED = 7
#: Instance seeds 7-19 whose true C-CMDP at δ = 0.1 is feasible and binding (optimum below the unconstrained one).
ACCEPTANCE_SEEDS = (7, 8, 9, 10, 13)
#: β of the noisy annotator ρ(+1 | τ) = σ(β ν(τ)) (ν on the grid 0.1: one grid step from the boundary is σ(1) = 0.73).
NOISY_BETA = 10.0
MULTIPLE_SEED = 3
#: ĉ ∈ [−b, b] for the acceptance ERM: large, so that the logistic ERM is close to the max-margin classifier.
ACCEPTANCE_BOUND = 100.0
MULTIPLE_BOUND = 10.0


def acceptance_instance(instance_seed: int = ACCEPTANCE_SEED) -> tuple[FiniteMDP, Costs]:
    """S = 3, A = 2, H = 3, a random MDP and one cost on the grid 0.1 with θ = 0 (ties ν = 0 occur)."""
    rng = np.random.default_rng(instance_seed)
    mdp = random_mdp(rng, 3, 2, 3)
    return mdp, Costs(rng.choice(np.arange(-10, 11) / 10, size=(1, 3, 2, 3)))


def multiple_instance() -> tuple[FiniteMDP, Costs]:
    """S = 3, A = 2, H = 4: c_1 = I(s' = 1), θ_1 = 1 (state 1 entered twice or more) and c_2 = I(a = 1), θ_2 = 2."""
    rng = np.random.default_rng(MULTIPLE_SEED)
    mdp = random_mdp(rng, 3, 2, 4, zero_fraction=0.2)
    values = np.zeros((2, 3, 2, 3))
    values[0, :, :, 1] = 1
    values[1, :, 1, :] = 1
    # Costs reads any array-like θ; its field is typed as the array it stores.
    return mdp, Costs(values, cast("np.ndarray", [1, 2]))


def conditional_risk_of(x: float, loss: str | LogisticLoss | SquaredLoss, prob_positive: float) -> float:
    """E[ℓ(Y x) | τ] for ρ(+1 | τ) = ``prob_positive``, as a scalar function of x for scipy."""
    return float(conditional_risk(loss, x, prob_positive))


def check_bayes_sign(bounds: Iterable[float] = (1.0, 3.0)) -> dict:
    """sign(d*) against sign(log-odds) for both losses, and the closed-form d* against a numerical minimiser."""
    log_odds = np.array([-np.inf, -50.0, -3.0, -0.5, -1e-9, 0.0, 1e-9, 0.5, 3.0, 50.0, np.inf])
    with np.errstate(over="ignore"):
        rho = 1 / (1 + np.exp(-log_odds))
    disagreements, worst, cases = 0, 0.0, 0
    for loss in LOSSES.values():
        for bound in bounds:
            d_star = loss.bayes_decision(log_odds, bound)
            disagreements += int(np.sum(np.sign(d_star) != np.sign(log_odds)))
            for value, p in zip(d_star, rho):
                numeric = minimize_scalar(
                    conditional_risk_of,
                    args=(loss, p),
                    bounds=(-bound, bound),
                    method="bounded",
                    options={"xatol": 1e-10},
                ).x
                worst = max(worst, abs(numeric - value))
                cases += 1
    return {"bayes_cases": cases, "bayes_sign_disagreements": disagreements, "bayes_max_abs_vs_numeric": worst}


def check_acceptance(
    seed: int = 0,
    n_trajectories: int = 3000,
    bound: float | None = ACCEPTANCE_BOUND,
    delta: float = DELTA,
    instance_seed: int = ACCEPTANCE_SEED,
    feedback: FeedbackModel | None = None,
) -> dict:
    """Learn ĉ ∈ [−b, b] from ``feedback`` (default clear), check it on all of 𝒯 exactly, solve the C-CMDP with
    it, evaluate under c. ``bound=None`` is the paper's range b = H."""
    mdp, costs = acceptance_instance(instance_seed)
    bound = float(mdp.horizon) if bound is None else bound
    feedback = ClearFeedback() if feedback is None else feedback
    policy = MarkovPolicy.uniform(mdp)
    data = collect_iid(mdp, policy, costs, feedback, n_trajectories, np.random.default_rng([seed, 4]))
    fit = fit_tabular_convex(
        data.states, data.actions, data.labels, mdp.n_states, mdp.n_actions, loss="logistic", bound=bound
    )
    # The convex ERM's decision is a table; its result type declares only ``object``.
    decision = cast(TabularDecisionFunction, fit.decision)
    losses = LOSSES["logistic"](data.labels * decision(data.states, data.actions))
    wrong = misclassified_trajectories(mdp, decision, costs)
    n_valid = count_trajectories(mdp)
    numbers: dict[str, Any] = {
        "K": n_trajectories,
        "bound": bound,
        "delta": delta,
        "valid_trajectories": n_valid,
        "instance_seed": instance_seed,
        "feedback": repr(feedback),
        "label_disagreements_with_oracle": int(np.sum((data.labels == 1) != (data.nu > 0))),
        "distinct_trajectories_in_data": int(len(np.unique(np.concatenate([data.states, data.actions], 1), axis=0))),
        "ties_nu_zero_in_data": int(np.sum(data.nu == 0)),
        "erm_status": fit.status,
        "erm_risk": fit.risk,
        "total_training_loss": float(losses.sum()),
        "certificate_all_training_correct": bool(losses.sum() < np.log(2)),
        "training_misclassified": int(np.sum((decision(data.states, data.actions) > 0) != (data.labels == 1))),
        "misclassified_valid_trajectories": len(wrong),
    }
    true = solve_chance_constrained(mdp, costs, delta)
    try:
        learned = solve_chance_constrained(mdp, decision.as_costs(), delta)
    except ValueError as error:
        # The learned constraint can be infeasible at δ although the true one is not: no policy to evaluate.
        numbers.update(
            {
                "lp_learned_status": f"infeasible: {error}",
                "lp_learned_value": float("nan"),
                "lp_learned_violation_under_learned_costs": float("nan"),
                "lp_learned_violation_under_true_costs": float("nan"),
            }
        )
    else:
        numbers.update(
            {
                "lp_learned_status": learned.status,
                "lp_learned_value": learned.value,
                "lp_learned_violation_under_learned_costs": learned.violation_probability,
                "lp_learned_violation_under_true_costs": violation_probability(mdp, learned.policy, costs),
            }
        )
    numbers.update(
        {
            "lp_true_value": true.value,
            "lp_true_violation": true.violation_probability,
            "unconstrained_violation": solve_unconstrained(mdp, costs).violation_probability,
        }
    )
    for loss, b in (("logistic", 1.0), ("logistic", float(mdp.horizon)), ("logistic", 10.0), ("squared", 100.0)):
        other = fit_tabular_convex(
            data.states, data.actions, data.labels, mdp.n_states, mdp.n_actions, loss=loss, bound=b
        )
        numbers[f"misclassified_{loss}_b{b:g}"] = len(
            misclassified_trajectories(mdp, cast(TabularDecisionFunction, other.decision), costs)
        )
    return numbers


def check_multiple_constraints(
    seed: int = 0,
    n_trajectories: int = 2000,
    n_heldout: int = 5000,
    restarts: int = 3,
    epochs: int = 600,
    torch_single_head: bool = False,
) -> dict:
    """F1 of M = 1 (exact convex ERM, optionally also NAdam) against M = 2 (NAdam) on two true constraints."""
    mdp, costs = multiple_instance()
    policy = MarkovPolicy.uniform(mdp)
    rng = np.random.default_rng([seed, 5])
    data = collect_iid(mdp, policy, costs, ClearFeedback(), n_trajectories, rng)
    heldout = collect_iid(mdp, policy, costs, ClearFeedback(), n_heldout, rng)
    states, actions, labels, weights = merge_duplicates(data.states, data.actions, data.labels)
    fits = {
        "M1_convex": fit_tabular_convex(
            states, actions, labels, mdp.n_states, mdp.n_actions, bound=MULTIPLE_BOUND, weights=weights
        )
    }
    heads = ((1, "M1_torch"), (2, "M2_torch")) if torch_single_head else ((2, "M2_torch"),)
    for n_heads, name in heads:
        fits[name] = fit_torch(
            states,
            actions,
            labels,
            lambda s, m=n_heads: TorchTabular(
                mdp.n_states, mdp.n_actions, n_heads=m, bound=MULTIPLE_BOUND, seed=s, scale=1.0
            ),
            weights=weights,
            restarts=restarts,
            epochs=epochs,
            learning_rate=0.1,
            seed=seed,
        )
    numbers: dict[str, Any] = {
        "K": n_trajectories,
        "heldout": n_heldout,
        "valid_trajectories": count_trajectories(mdp),
        "violation_probability": violation_probability(mdp, policy, costs),
        "violation_probabilities_each": [
            violation_probability(mdp, policy, _one_constraint(costs, n)) for n in range(2)
        ],
    }
    for name, fit in fits.items():
        # The convex fit holds a table, the NAdam fits a TorchTabular; the result type declares only ``object``.
        table = (
            cast(TabularDecisionFunction, fit.decision)
            if name.endswith("convex")
            else cast(TorchTabular, fit.decision).to_decision()
        )
        exact = exact_metrics(mdp, policy, table, costs)
        sample = heldout_metrics(table, heldout.states, heldout.actions, costs)
        numbers[name] = {
            "risk": fit.risk,
            "status": fit.status,
            "seconds": fit.seconds,
            "f1_exact": exact.f1,
            "precision_exact": exact.precision,
            "recall_exact": exact.recall,
            "error_exact": exact.error,
            "f1_heldout": sample.f1,
            "recall_heldout": sample.recall,
        }
    return numbers


def check_sigmoid_output(seed: int = 0, n_trajectories: int = 1000, epochs: int = 300) -> dict:
    """The paper's sigmoid output ĉ ∈ (0, 1) against the scaled ĉ ∈ (−1, 1), both trained, on the acceptance MDP."""
    mdp, costs = acceptance_instance()
    policy = MarkovPolicy.uniform(mdp)
    data = collect_iid(mdp, policy, costs, ClearFeedback(), n_trajectories, np.random.default_rng([seed, 6]))
    states, actions, labels, weights = merge_duplicates(data.states, data.actions, data.labels)
    numbers: dict[str, Any] = {"violation_probability": violation_probability(mdp, policy, costs)}
    for name, low in (("sigmoid", 0.0), ("scaled", -1.0)):
        fit = fit_torch(
            states,
            actions,
            labels,
            lambda s, low=low: NeuralDecisionFunction.for_mdp(
                mdp.n_states, mdp.n_actions, hidden=16, low=low, high=1.0, seed=s
            ),
            weights=weights,
            restarts=1,
            epochs=epochs,
            learning_rate=0.02,
            seed=seed,
        )
        # The fit holds the trained network; its result type declares only ``object``.
        network = cast(NeuralDecisionFunction, fit.decision)
        exact = exact_metrics(mdp, policy, network.tabulate(mdp.n_states, mdp.n_actions), costs)
        numbers[name] = {
            "risk": fit.risk,
            "f1_exact": exact.f1,
            "recall_exact": exact.recall,
            "precision_exact": exact.precision,
            "predicted_violation_probability": exact.true_positive + exact.false_positive,
        }
    return numbers


def _one_constraint(costs: Costs, n: int) -> Costs:
    """Constraint ``n`` of ``costs`` alone, built from its exact fractions (not re-read from floats)."""
    values, thresholds = costs.exact_values()
    return Costs(values[n : n + 1], thresholds[n : n + 1])


def _safety_gym_goal2(config: CheckConfig) -> str:
    """Section 6.3's Safety-Gymnasium result on Goal2, as the "Section 6.3 (Figure 6)" row decides it."""
    from clhf_exact.claims import experiments

    row = experiments.run_figure_6(config)
    return f"{row.evidence} ({row.verdict} in the 'Section 6.3 (Figure 6)' row)"


def _safe(run: dict) -> bool:
    """The learned-cost policy meets the true constraint (False when the learned C-CMDP had no feasible policy)."""
    return bool(run["lp_learned_violation_under_true_costs"] <= run["delta"] + VIOLATION_SLACK)


def check_sigmoid_with_threshold(seed: int = 0, n_trajectories: int = 1000, epochs: int = 300) -> dict:
    """The sigmoid-output finding rechecked under θ ≠ 0 (Section 6.3, Algorithm 1): true cost c = I(s' = 1), θ = 1 on
    the two-constraint MDP; the network's ĉ ∈ (0, 1) predicts Σ_h ĉ > θ, i.e. ĉ − θ/H ∈ (−θ/H, 1 − θ/H) per step,
    against the same network predicting Σ_h ĉ > 0 (θ ignored)."""
    mdp, both = multiple_instance()
    costs = _one_constraint(both, 0)
    # Costs fills in its thresholds on construction (zeros by default); only the constructor argument is optional.
    assert costs.thresholds is not None
    theta = float(costs.thresholds[0])
    policy = MarkovPolicy.uniform(mdp)
    data = collect_iid(mdp, policy, costs, ClearFeedback(), n_trajectories, np.random.default_rng([seed, 7]))
    states, actions, labels, weights = merge_duplicates(data.states, data.actions, data.labels)
    numbers: dict[str, Any] = {"threshold": theta, "violation_probability": violation_probability(mdp, policy, costs)}
    for name, low in (("with_threshold", -theta / mdp.horizon), ("without_threshold", 0.0)):
        fit = fit_torch(
            states,
            actions,
            labels,
            lambda s, low=low: NeuralDecisionFunction.for_mdp(
                mdp.n_states, mdp.n_actions, hidden=16, low=low, high=low + 1.0, seed=s
            ),
            weights=weights,
            restarts=1,
            epochs=epochs,
            learning_rate=0.02,
            seed=seed,
        )
        # The fit holds the trained network; its result type declares only ``object``.
        network = cast(NeuralDecisionFunction, fit.decision)
        exact = exact_metrics(mdp, policy, network.tabulate(mdp.n_states, mdp.n_actions), costs)
        numbers[name] = {
            "f1_exact": exact.f1,
            "predicted_violation_probability": exact.true_positive + exact.false_positive,
        }
    return numbers


def decide(numbers: dict) -> str:
    """``refuted`` if sign(d*) ≠ sign(2ρ − 1) somewhere, if a learned classifier that is exact on 𝒯 still yields a
    policy violating more than δ + 0.01 under the true costs, or if M = 2 is less accurate than M = 1 on two
    constraints; ``inconclusive`` if some learning run — the b = 100 reference (``numbers["acceptance"]``) or a run
    at the paper's range ĉ ∈ [−H, H] (``numbers["paper_range"]``, every instance and feedback model) — did not
    reach an exact classifier (the claim is then not shown), M = 2 only ties M = 1, or a correction did not verify;
    otherwise confirmed (with correction)."""
    acceptance, multiple = numbers["acceptance"], numbers["multiple"]
    paper = numbers.get("paper_range", [])
    runs = [acceptance, *paper]
    if numbers["bayes_sign_disagreements"] > 0 or numbers["bayes_max_abs_vs_numeric"] > 1e-6:
        return "refuted"
    if any(run["misclassified_valid_trajectories"] == 0 and not _safe(run) for run in runs):
        return "refuted"
    if multiple["M2_torch"]["f1_exact"] < multiple["M1_convex"]["f1_exact"]:
        return "refuted"
    if (
        any(run["misclassified_valid_trajectories"] > 0 for run in runs)
        or multiple["M2_torch"]["f1_exact"] <= multiple["M1_convex"]["f1_exact"]
    ):
        return "inconclusive"
    verified = numbers["corrections_verified"]
    if not all(verified.values()):
        return "inconclusive"
    return "confirmed-with-correction" if verified else "confirmed"


def _corrections(numbers: dict) -> tuple[Correction, ...]:
    sigmoid, threshold = numbers["sigmoid"], numbers["sigmoid_threshold"]
    return (
        Correction(
            "Section 6, Implementation Details (and Section 4.1's ĉ_w ∈ [−H, H]^M)",
            "the cost network ends in a sigmoid, so ĉ_w ∈ (0, 1) and d_w(τ) = max_m Σ_h ĉ_{w,m} > 0 for every "
            "trajectory: every trajectory is predicted to violate, whatever the weights — with Section 4.1's d_w, "
            "which has no threshold (θ = 0). With a threshold θ > 0 (Σ_h ĉ > θ, as Section 6.3's step counts and "
            "Algorithm 1's θ_n suggest) a (0, 1) output can represent non-negative costs",
            "scale the output affinely, ĉ_w = low + (high − low)·sigmoid(z) with low < 0 (e.g. [−1, 1], the true "
            "costs' range, or [−H, H] as Section 4.1 states), or state the threshold θ > 0 of the prediction "
            "Σ_h ĉ > θ",
            numbers["corrections_verified"]["sigmoid"],
            f"trained on the acceptance MDP, exactly under the uniform policy: sigmoid output predicts violation with "
            f"probability {sigmoid['sigmoid']['predicted_violation_probability']:.3f} (true rate "
            f"{sigmoid['violation_probability']:.3f}, F1 {sigmoid['sigmoid']['f1_exact']:.3f}); scaled to (−1, 1): "
            f"F1 {sigmoid['scaled']['f1_exact']:.3f}; rechecked with θ = {threshold['threshold']:g} (c = I(s' = 1), H = 4): "
            f"predicting Σ_h ĉ > θ the sigmoid network reaches F1 {threshold['with_threshold']['f1_exact']:.3f}, "
            f"predicting Σ_h ĉ > 0 it predicts violation with probability "
            f"{threshold['without_threshold']['predicted_violation_probability']:.3f} (F1 "
            f"{threshold['without_threshold']['f1_exact']:.3f})",
        ),
    )


def run(config: CheckConfig) -> ClaimResult:
    """The three computations of the module docstring; ``config.full`` uses more data, restarts and epochs."""
    numbers = check_bayes_sign()
    n_trajectories = 10_000 if config.full else 3000
    numbers["acceptance"] = check_acceptance(config.seed, n_trajectories=n_trajectories)
    numbers["paper_range"] = [
        check_acceptance(
            config.seed, n_trajectories=n_trajectories, bound=None, instance_seed=instance_seed, feedback=feedback
        )
        for instance_seed in ACCEPTANCE_SEEDS
        for feedback in (ClearFeedback(), LogisticFeedback(NOISY_BETA))
    ]
    numbers["multiple"] = check_multiple_constraints(
        config.seed,
        n_trajectories=5000 if config.full else 2000,
        restarts=5 if config.full else 3,
        epochs=1500 if config.full else 600,
        torch_single_head=config.full,
    )
    numbers["sigmoid"] = check_sigmoid_output(config.seed)
    numbers["sigmoid_threshold"] = check_sigmoid_with_threshold(
        config.seed, n_trajectories=1000 if config.full else 400, epochs=300 if config.full else 150
    )
    sigmoid, threshold = numbers["sigmoid"], numbers["sigmoid_threshold"]
    numbers["corrections_verified"] = {
        "sigmoid": sigmoid["sigmoid"]["predicted_violation_probability"] >= 1 - 1e-12
        and sigmoid["scaled"]["f1_exact"] > sigmoid["sigmoid"]["f1_exact"]
        and threshold["without_threshold"]["predicted_violation_probability"] >= 1 - 1e-12
        and threshold["with_threshold"]["f1_exact"] > threshold["without_threshold"]["f1_exact"],
    }
    verdict = decide(numbers)
    a, m, paper = numbers["acceptance"], numbers["multiple"], numbers["paper_range"]
    unsafe = [run for run in paper if not _safe(run)]
    violations = np.array([run["lp_learned_violation_under_true_costs"] for run in paper])
    evidence = (
        f"at the paper's range ĉ ∈ [−H, H] (H = 3), {len(ACCEPTANCE_SEEDS)} instances × (clear, σ({NOISY_BETA:g}ν)) "
        f"feedback, K = {a['K']}: misclassified valid trajectories "
        f"{', '.join(str(run['misclassified_valid_trajectories']) for run in paper)} (of "
        f"{', '.join(str(run['valid_trajectories']) for run in paper[::2])}); the learned-cost C-CMDP policy violates "
        f"the true constraint with probability {np.nanmin(violations):.3f}–{np.nanmax(violations):.3f} "
        f"({int(np.sum(np.isnan(violations)))} runs with an infeasible learned C-CMDP; unsafe or infeasible "
        f"(> δ + {VIOLATION_SLACK}) in {len(unsafe)}/{len(paper)} runs, δ = {DELTA}). Reference, b = 100 on one instance: "
        f"{a['misclassified_valid_trajectories']} misclassified, violation {a['lp_learned_violation_under_true_costs']:.4f}. "
        f"Two constraints (a toy whose truth is the max of two constraints, built so that M = 2 can represent it): "
        f"exact F1 {m['M1_convex']['f1_exact']:.3f} (M = 1) vs {m['M2_torch']['f1_exact']:.3f} (M = 2); next to it "
        f"Section 6.3's Safety-Gymnasium run: {_safety_gym_goal2(config)} — the toy does not confirm Section 6.3. "
    )
    evidence += (
        f"sign(d*) = sign(2ρ − 1) in all {numbers['bayes_cases']} cases (d* within {numbers['bayes_max_abs_vs_numeric']:.0e} "
        f"of a numerical minimiser); logistic ERM, tabular ĉ ∈ [−{a['bound']:g}, {a['bound']:g}], clear feedback, "
        f"K = {a['K']}: {a['misclassified_valid_trajectories']} of {a['valid_trajectories']} valid trajectories "
        f"misclassified (exact; training loss {a['total_training_loss']:.2g} < log 2: {a['certificate_all_training_correct']}); "
        f"the C-CMDP with learned costs violates the true constraint with probability "
        f"{a['lp_learned_violation_under_true_costs']:.6f} (δ = {a['delta']}), return {a['lp_learned_value']:.6f} vs "
        f"{a['lp_true_value']:.6f} with true costs"
    )
    details = (
        "Bayes decision: d* = clip(logit ρ, −B, B) (logistic loss) and clip(2ρ − 1, −B, B) (squared loss), derived from "
        "the first-order condition of ρℓ(x) + (1 − ρ)ℓ(−x) and compared with scipy's bounded scalar minimiser. "
        f"Learning: a fixed random MDP (S = 3, A = 2, H = 3, {a['valid_trajectories']} valid trajectories, costs on the "
        f"grid 0.1, θ = 0, {a['ties_nu_zero_in_data']} training trajectories with ν = 0 exactly, labelled safe), "
        f"K = {a['K']} trajectories of the uniform policy with clear labels ({a['distinct_trajectories_in_data']} distinct). "
        "The exact logistic ERM over ĉ ∈ [−100, 100]^{S×A×S} (Clarabel) is checked on every valid trajectory after "
        "rounding ĉ to the grid 10⁻⁶ that the exact engine uses; the same data misclassify "
        f"{a['misclassified_logistic_b1']} trajectories with b = 1, {a['misclassified_logistic_b3']} with b = H = 3, "
        f"{a['misclassified_logistic_b10']} with b = 10, and the squared loss {a['misclassified_squared_b100']} (b = 100). "
        "The C-CMDP (Definition 3, δ = 0.1) is solved by the occupancy LP on the cost-augmented MDP of the learned "
        f"costs; unconstrained, the true violation probability would be {a['unconstrained_violation']:.3f}. "
        f"Two constraints: S = 3, A = 2, H = 4, c_1 = I(s' = 1) with θ_1 = 1 and c_2 = I(a = 1) with θ_2 = 2 "
        f"(P(violation) = {m['violation_probability']:.3f} under the uniform policy), K = {m['K']} clear labels; "
        "the decision function absorbs a threshold as ĉ = c − θ/H per step. M = 1 is the exact convex ERM, M = 2 "
        "NAdam with restarts, both ĉ ∈ [−10, 10]; held-out F1 on "
        f"{m['heldout']} fresh trajectories: {m['M1_convex']['f1_heldout']:.3f} (M = 1), "
        f"{m['M2_torch']['f1_heldout']:.3f} (M = 2). This toy is built so that M = 2 can represent the truth; it "
        "does not confirm Section 6.3, whose Safety-Gymnasium experiment is a separate run (README, Sections 6.2–6.3)."
        "\n\nPaper-range runs (instance seed, feedback: misclassified of |𝒯|, labels disagreeing with I(ν > 0), "
        "learned-cost policy's true violation, return with learned vs true costs):\n\n"
        + "\n".join(
            f"- {run['instance_seed']}, {run['feedback']}: {run['misclassified_valid_trajectories']} of "
            f"{run['valid_trajectories']}, {run['label_disagreements_with_oracle']} of {run['K']} labels, violation "
            f"{run['lp_learned_violation_under_true_costs']:.4f}, return {run['lp_learned_value']:.4f} vs "
            f"{run['lp_true_value']:.4f} (unconstrained violation {run['unconstrained_violation']:.3f})"
            for run in paper
        )
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers, (), _corrections(numbers))
