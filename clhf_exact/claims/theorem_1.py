"""Theorem 1 (Section 4.2, proof in Appendix B), checked by repeated experiments on a tabular class.

The inequality must hold, with probability ≥ 1 − δ, simultaneously for every d ∈ ℋ and every K; the test
function is the ERM d̂ on each prefix D_K of a dataset (the natural data-dependent d). On a small MDP with
logistic feedback ρ(+1 | τ) = σ(βν(τ)) and the logistic loss, d* = clip(βν, −B, B) is exact and lies in the class
(β = 1, |c| ≤ 1 = b), d̂ is the exact cvxpy/Clarabel ERM, and both sides are computed for R independent datasets,
i.i.d. and sequentially collected (a generator that avoids actions seen in violating trajectories). The failure
frequency over datasets gets a Clopper–Pearson interval; verdict: ``refuted`` if its lower limit exceeds δ,
``confirmed`` (``-with-correction``) if the frequency is ≤ δ, ``inconclusive`` otherwise.

Also checked: the special case's covering number and α-optimised bound (a closed form, compared with a numerical
minimisation over α), the consistency of the intervals (ĉ ∈ [−H, H] gives d ∈ [−H², H²] while Assumption 2 and d*
use [−H, H]), a term the proof's union-bound step drops, and the realisability the special case's "0 ≤" needs.
See :mod:`clhf_exact.bounds` for the formulas.
"""

from __future__ import annotations

import math

import numpy as np

from clhf_exact.bounds import (
    BoundConstants,
    closed_form_alpha,
    closed_form_bound,
    corrected_slope,
    coverage_experiment,
    failure_frequency,
    l2_radius,
    label_driven_policy,
    numeric_optimal_bound,
    printed_special_case_bound,
    theorem_1_rhs,
)
from clhf_exact.claims.base import CheckConfig, ClaimResult, Correction
from clhf_exact.costs import Costs
from clhf_exact.decision import ConvexTabularERM
from clhf_exact.feedback import LogisticFeedback
from clhf_exact.losses import LogisticLoss, get_loss
from clhf_exact.policy import MarkovPolicy
from clhf_exact.testing.random import random_mdp
from clhf_exact.trajectories import enumerate_trajectories

CLAIM = "Theorem 1"
STATEMENT = (
    "For any δ ∈ (0, 1) and α > 0, with probability ≥ 1 − δ, for all (d, K) ∈ ℋ × ℕ: R_D(d*) − R_D(d) ≤ αL + "
    "(L²/(σK)) log(𝒩_α/δ) − (σ/2) L_{2,K}(d, d*); for ℋ = all maps S×A×S → [−H, H], 𝒩_α = (2H/α)^{|S×A×S|} and, "
    "optimised over α, 0 ≤ R_D(d*) − R_D(d̂*) ≤ (L²|S×A×S|/(σK)) log(2σHL/(δL|S×A×S|)) − (σ/2) L_{2,K}(d̂*, d*)."
)

#: δ of the check.
DELTA = 0.1
#: Seed of the fixed instance (the data use the configuration's seed).
INSTANCE_SEED = 0
#: Logistic feedback sharpness: d* = βν stays inside the class ĉ ∈ [−1, 1].
BETA = 1.0
#: Logistic-feedback sharpness for the squared-loss witness: tanh(βν/2) is then far from additive.
SQUARED_BETA = 4.0
#: Relative agreement required between the closed-form α optimum and the numerical minimisation.
CLOSED_FORM_TOLERANCE = 1e-6


def instance(seed: int = INSTANCE_SEED):
    """The check's MDP (S = 2, A = 2, H = 2, every transition possible) and one cost function on the grid 0.1."""
    rng = np.random.default_rng(seed)
    mdp = random_mdp(rng, 2, 2, 2, zero_fraction=0.0)
    costs = Costs(rng.choice(np.arange(-10, 11) / 10, size=(1, 2, 2, 2)))
    return mdp, costs


def _bounds(sizes, constants: BoundConstants, alpha: float) -> dict[str, np.ndarray]:
    slope = corrected_slope(constants)
    return {
        "theorem_printed": theorem_1_rhs(sizes, alpha, constants),
        "theorem_corrected": theorem_1_rhs(sizes, alpha, constants, slope=slope),
        "special_case_printed": printed_special_case_bound(sizes, constants),
        "special_case_corrected": closed_form_bound(sizes, constants, slope),
    }


def check_coverage(*, n_runs: int = 40, sizes=(25, 50, 100, 200, 400, 800), n_runs_squared: int = 10,
                   round_size: int = 10, seed: int = 0, bound_scale: float = 1.0) -> tuple[dict, dict]:
    """Failure frequencies of Theorem 1's inequality and of the special case, i.i.d. and sequential.

    The general statement uses one fixed α (the special case's α* at the largest K) and fails on a dataset if it
    fails at some K (the theorem holds simultaneously in K); the special case has its own α* per K and fails
    per K, the worst K is reported. ``bound_scale`` multiplies every bound (a deliberately too small bound must
    be refuted).

    Returns:
        (numbers, curves): JSON-ready numbers, and arrays for the figure.
    """
    mdp, costs = instance()
    sizes = np.asarray(sizes)
    n_triples = mdp.n_states * mdp.n_actions * mdp.n_states
    constants = BoundConstants.for_tabular("logistic", mdp.horizon, 1.0, n_triples, DELTA)
    alpha = float(closed_form_alpha(sizes[-1:], constants)[0])
    bounds = {name: bound_scale * value for name, value in _bounds(sizes, constants, alpha).items()}
    model = LogisticFeedback(BETA)
    numbers = {"delta": DELTA, "beta": BETA, "S": mdp.n_states, "A": mdp.n_actions, "H": mdp.horizon,
               "n_triples": n_triples, "cost_bound": 1.0, "interval_B": constants.interval,
               "L": constants.lipschitz, "sigma": constants.strong_convexity, "alpha_fixed": alpha,
               "sizes": sizes.tolist(), "runs": n_runs, "bound_scale": bound_scale,
               "bounds": {name: value.tolist() for name, value in bounds.items()}}
    curves = {"sizes": sizes, "bounds": bounds, "constants": constants}
    for mode in ("iid", "sequential"):
        if mode == "iid":
            result = coverage_experiment(mdp, costs, model, sizes=sizes, n_runs=n_runs, policy=MarkovPolicy.uniform(mdp),
                                         seed=seed)
        else:
            result = coverage_experiment(mdp, costs, model, sizes=sizes, n_runs=n_runs,
                                         next_policy=label_driven_policy(mdp), round_size=round_size, seed=seed + 1)
        curves[mode] = result
        entry = {"erm_status": list(result.erm_status),
                 "lhs_max": result.lhs.max(axis=0).tolist(), "lhs_median": np.median(result.lhs, axis=0).tolist(),
                 "l2_median": np.median(result.l2, axis=0).tolist(), "risk_gap_min": result.risk_gap.min(axis=0).tolist()}
        for name, bound in bounds.items():
            failed = result.failures(bound)
            if name.startswith("theorem"):
                frequency = failure_frequency(failed.any(axis=1))
            else:
                per_size = [failure_frequency(failed[:, g]) for g in range(len(sizes))]
                frequency = max(per_size, key=lambda f: (f.failures, -f.trials))
            entry[name] = {"failures": frequency.failures, "trials": frequency.trials, "frequency": frequency.frequency,
                           "cp_lower": frequency.lower, "cp_upper": frequency.upper}
        entry["slack_ratio_min"] = float(np.min(bounds["theorem_corrected"][None, :] / result.lhs.max(axis=0)))
        numbers[mode] = entry
    sharp = LogisticFeedback(SQUARED_BETA)
    squared = coverage_experiment(mdp, costs, sharp, loss="squared", sizes=sizes[-1:], n_runs=n_runs_squared,
                                  policy=MarkovPolicy.uniform(mdp), seed=seed + 2)
    numbers["squared_beta"] = SQUARED_BETA
    numbers["squared_runs"] = n_runs_squared
    numbers["squared_negative_risk_gap_runs"] = int((squared.risk_gap[:, -1] < 0).sum())
    numbers["squared_risk_gap_min"] = float(squared.risk_gap.min())
    numbers["squared_population_risk_gap"] = population_risk_gap(mdp, costs, sharp, "squared")
    numbers["logistic_population_risk_gap"] = population_risk_gap(mdp, costs, model, "logistic")
    return numbers, curves


def population_risk_gap(mdp, costs, model, loss, cost_bound: float = 1.0) -> float:
    """R(d*) − min_{d ∈ ℋ_b} R(d) under the uniform policy, exactly (R the risk, not the empirical risk).

    The population ERM is the convex ERM with weights P^π(τ) ρ(+1 | τ) and P^π(τ) ρ(−1 | τ) on 𝒯; it is 0 iff
    d* ∈ ℋ_b on the support, and < 0 means the special case's "0 ≤ R_D(d*) − R_D(d̂*)" fails for large K.
    """
    loss = get_loss(loss)
    support = enumerate_trajectories(mdp)
    probability = support.probabilities(mdp, MarkovPolicy.uniform(mdp))
    rho = model.trajectory_prob_positive(support.states, support.actions, costs)
    d_star = loss.bayes_decision(model.trajectory_log_odds(support.states, support.actions, costs),
                                 cost_bound * mdp.horizon)
    result = ConvexTabularERM(support.states, support.actions, mdp.n_states, mdp.n_actions, loss=loss,
                              bound=cost_bound).fit(probability * rho, probability * (1 - rho))
    risk_star = float(probability @ (rho * loss(d_star) + (1 - rho) * loss(-d_star)))
    return risk_star - result.risk


def check_special_case_algebra(constants: BoundConstants | None = None, sizes=(25, 50, 100, 200, 400, 800, 1600, 3200)
                               ) -> dict:
    """The closed-form α optimum against numerical minimisation, and the printed special case against it."""
    if constants is None:
        mdp, _ = instance()
        constants = BoundConstants.for_tabular("logistic", mdp.horizon, 1.0, mdp.n_states ** 2 * mdp.n_actions, DELTA)
    sizes = np.asarray(sizes)
    numbers = {}
    for name, slope in (("printed_slope", constants.lipschitz), ("corrected_slope", corrected_slope(constants))):
        closed = closed_form_bound(sizes, constants, slope)
        relaxed, relaxed_alpha = numeric_optimal_bound(sizes, constants, slope, relaxed=True)
        exact, _ = numeric_optimal_bound(sizes, constants, slope)
        valid = closed_form_alpha(sizes, constants, slope) <= 2 * constants.cost_bound * constants.horizon
        numbers[name] = {
            "slope": slope,
            "sizes_closed_form_valid": sizes[valid].tolist(),
            "max_relative_gap_closed_vs_numeric": float(np.max(np.abs(closed[valid] - relaxed[valid]) / relaxed[valid]))
            if valid.any() else float("nan"),
            "max_relative_alpha_gap": float(np.max(np.abs(closed_form_alpha(sizes, constants, slope)[valid]
                                                         - relaxed_alpha[valid]) / relaxed_alpha[valid]))
            if valid.any() else float("nan"),
            "closed_form_dominates_exact_cover_optimum": bool(np.all(closed >= exact * (1 - 1e-9))),
        }
    printed = printed_special_case_bound(sizes, constants)
    exact, _ = numeric_optimal_bound(sizes, constants)
    numbers["printed_special_case"] = printed.tolist()
    numbers["printed_below_valid_optimum"] = bool(np.all(printed < exact))
    numbers["printed_times_K"] = (printed * sizes).tolist()
    numbers["corrected_times_K"] = (closed_form_bound(sizes, constants, corrected_slope(constants)) * sizes).tolist()
    return numbers


def check_ranges(horizon: int = 2, log_odds: float = 3.0) -> dict:
    """Witnesses that [−H, H] is too small for ĉ ∈ [−H, H] (d ∈ [−H², H²]), with the logistic loss.

    - Lemma 2's first-order step: E[Y (d* − d) ℓ'(Y d*) | τ] ≤ 0 fails for d = H² when logit ρ > H (d* = H);
    - strong convexity with σ of [−H, H] fails somewhere on [−H², H²];
    - a table within α of another in sup norm gives decision functions H·α apart.
    """
    loss = LogisticLoss()
    sigma = loss.strong_convexity(horizon)
    rho = 1 / (1 + math.exp(-log_odds))
    d_star = float(loss.bayes_decision(log_odds, horizon))
    d = float(horizon ** 2)
    first_order = (d_star - d) * (rho * loss.derivative(d_star) - (1 - rho) * loss.derivative(-d_star))
    grid = np.linspace(-horizon ** 2, horizon ** 2, 401)
    x, x_prime = np.meshgrid(grid, grid, indexing="ij")
    gap = loss(x) - loss(x_prime) - loss.derivative(x_prime) * (x - x_prime) - sigma * (x - x_prime) ** 2
    inside = (np.abs(x) <= horizon) & (np.abs(x_prime) <= horizon)
    lemma_2_f = rho * loss.derivative(grid) - (1 - rho) * loss.derivative(-grid)
    return {
        "range_H": horizon,
        "range_first_order_term_at_d_H2": float(first_order),
        "range_strong_convexity_min_gap_outside": float(gap[~inside].min()),
        "range_strong_convexity_min_gap_inside": float(gap[inside].min()),
        "cover_table_distance_alpha_gives_d_distance": float(horizon),
        "lemma_2_f_min": float(lemma_2_f.min()),
    }


def decide(numbers: dict) -> str:
    """The verdict from the failure frequencies and the corrections' checks (module docstring)."""
    delta = numbers["delta"]
    frequencies = [numbers[mode][name] for mode in ("iid", "sequential") for name in ("theorem_printed", "theorem_corrected")]
    if any(f["cp_lower"] > delta for f in frequencies):
        return "refuted"
    if any(f["frequency"] > delta for f in frequencies):
        return "inconclusive"
    verified = numbers["corrections_verified"]
    if not all(verified.values()):
        return "inconclusive"
    return "confirmed-with-correction" if verified else "confirmed"


def _verified(numbers: dict) -> dict[str, bool]:
    delta = numbers["delta"]
    algebra = numbers["algebra"]
    return {
        "range": numbers["range_first_order_term_at_d_H2"] > 0 and numbers["range_strong_convexity_min_gap_outside"] < 0
        <= numbers["range_strong_convexity_min_gap_inside"] + 1e-12,
        "proof_term": all(numbers[m]["theorem_corrected"]["frequency"] <= delta for m in ("iid", "sequential")),
        "cover": numbers["cover_table_distance_alpha_gives_d_distance"] > 1,
        "special_case": all(algebra[s]["max_relative_gap_closed_vs_numeric"] <= CLOSED_FORM_TOLERANCE
                            and algebra[s]["closed_form_dominates_exact_cover_optimum"]
                            for s in ("printed_slope", "corrected_slope"))
        and algebra["printed_below_valid_optimum"]
        and all(numbers[m]["special_case_corrected"]["frequency"] <= delta for m in ("iid", "sequential")),
        "realisability": numbers["squared_negative_risk_gap_runs"] > 0 and numbers["squared_population_risk_gap"] < 0
        and abs(numbers["logistic_population_risk_gap"]) < 1e-6,
        "lemma_2": numbers["lemma_2_f_min"] < 0,
    }


def _corrections(numbers: dict) -> tuple[Correction, ...]:
    n, verified = numbers, numbers["corrections_verified"]
    algebra = n["algebra"]
    iid, seq = n["iid"], n["sequential"]
    return (
        Correction(
            "Section 4.1 (ĉ_w range), Assumption 2, Theorem 1 (d*)",
            "ĉ_w ∈ [−H, H] makes d_w(τ) ∈ [−H², H²], but Assumption 2 (L, σ) and d* = argmin over [−H, H] use "
            "[−H, H]; the proof applies strong convexity between y d(τ) and y d*(τ) and Lemma 2's first-order "
            "condition (d − d*) f_τ(d*) ≥ 0, both of which need d(τ) ∈ [−H, H]",
            "take one interval [−B, B] ⊇ {d(τ) : d ∈ ℋ, τ ∈ 𝒯} in Assumption 2 and in the definition of d* (B = H² for "
            "ĉ ∈ [−H, H]; or restrict ĉ to [−1, 1], the true costs' range, so that B = H); L and σ are then those of "
            "[−B, B]",
            verified["range"],
            f"H = {n['range_H']}, logit ρ = 3: d* = H, d = H² gives E[Y(d* − d)ℓ'(Yd*)] = "
            f"{n['range_first_order_term_at_d_H2']:+.3f} > 0 (the step μ_k ≤ −σ(d − d*)² fails); the logistic loss with "
            f"σ of [−H, H] violates Assumption 2's inequality on [−H², H²] by {-n['range_strong_convexity_min_gap_outside']:.3f}",
        ),
        Correction(
            "Appendix B, proof of Theorem 1 (union bound over the α-cover)",
            "the fixed-d inequality is applied to the cover element d_α, which yields −(σ/2) L_{2,K}(d_α, d*), and "
            "it is then stated with −(σ/2) L_{2,K}(d, d*) without accounting for the difference",
            "since (d_α − d*)² ≥ (d − d*)² − 2α|d − d*| and |d − d*| ≤ 2B: R_D(d*) − R_D(d) ≤ α(L + 2σB) + "
            "(L²/(σK)) log(𝒩_α/δ) − (σ/2) L_{2,K}(d, d*)",
            verified["proof_term"],
            f"corrected bound: failure frequency {iid['theorem_corrected']['frequency']:.3f} (i.i.d.) and "
            f"{seq['theorem_corrected']['frequency']:.3f} (sequential) over {n['runs']} datasets each; the printed one "
            f"{iid['theorem_printed']['frequency']:.3f} and {seq['theorem_printed']['frequency']:.3f} (the extra term "
            f"is small here: 2σB = {2 * n['sigma'] * n['interval_B']:.3f} vs L = {n['L']:.3f})",
        ),
        Correction(
            "Section 4.2, special case: covering number",
            "(2H/α)^{|S×A×S|} counts an α-cover of the tables ĉ ∈ [−H, H]^{S×A×S}, but 𝒩_α is the sup-norm cover "
            "of d = Σ_h ĉ: tables α apart give decision functions H·α apart",
            "𝒩_α ≤ ⌈bH/α⌉^{|S×A×S|} ≤ (2bH/α)^{|S×A×S|} for ĉ ∈ [−b, b] (b = H as printed: (2H²/α)^{|S×A×S|})",
            verified["cover"],
            f"ĉ' = ĉ + α gives |ĉ' − ĉ|_∞ = α and |d' − d|_∞ = {n['cover_table_distance_alpha_gives_d_distance']:g}·α "
            "(H = 2); the grid of ⌈bH/α⌉ values per triple, spacing 2α/H, is an α-cover of d",
        ),
        Correction(
            "Section 4.2, special case: α-optimised bound and the L_{2,K} display",
            "minimising αL + (L²/(σK))(n log(c/α) + log(1/δ)) gives α* = Ln/(σK) and a log term that grows with K; "
            "the printed log(2σHL/(δL|S×A×S|)) has no K (the L/L looks like a misprint of K/L), δ in place of "
            "δ^{1/n} and no factor e; here it is negative, so the printed display fails on every dataset",
            "with n = |S×A×S| and c = 2bH: R_D(d*) − R_D(d̂*) ≤ (L²n/(σK)) log(e·c·σK/(L n δ^{1/n})) − (σ/2) "
            "L_{2,K}(d̂*, d*) (with the proof's extra term, slope s = L + 2σB: α* = L²n/(σKs) and "
            "(L²n/(σK)) log(e·c·σKs/(L²n δ^{1/n}))), valid while α* ≤ c; L_{2,K}(d̂*, d*) ≤ 2/σ times that. Each K "
            "uses its own α*, so these hold for each K with probability 1 − δ, not simultaneously in K",
            verified["special_case"],
            f"closed form vs numerical minimisation over α: relative gap ≤ "
            f"{max(algebra['printed_slope']['max_relative_gap_closed_vs_numeric'], algebra['corrected_slope']['max_relative_gap_closed_vs_numeric']):.1e}; "
            f"printed value {algebra['printed_special_case'][0]:.3f} at K = 25 (negative): fails on "
            f"{iid['special_case_printed']['frequency']:.0%} (i.i.d.) / {seq['special_case_printed']['frequency']:.0%} "
            f"(sequential) of datasets at the worst K; corrected: {iid['special_case_corrected']['frequency']:.3f} / "
            f"{seq['special_case_corrected']['frequency']:.3f}",
        ),
        Correction(
            "Section 4.2, special case: 0 ≤ R_D(d*) − R_D(d̂*)",
            "holds only if d* ∈ ℋ (realisability); d* = argmin of the conditional risk need not be additive over steps",
            "assume d* ∈ ℋ (e.g. logistic loss with ρ = σ(βν), β|c| ≤ b, |βν| ≤ B); otherwise L_{2,K}(d̂*, d*) ≤ "
            "(2/σ)(bound + R_D(d̂*) − R_D(d*))",
            verified["realisability"],
            f"squared loss with ρ = σ({n['squared_beta']:g}ν), d* = 2ρ − 1 ∉ ℋ: R_D(d*) − R_D(d̂*) < 0 on "
            f"{n['squared_negative_risk_gap_runs']} of {n['squared_runs']} datasets at K = {n['sizes'][-1]} (min "
            f"{n['squared_risk_gap_min']:.4f}); exactly, R(d*) − min_ℋ R = {n['squared_population_risk_gap']:.4f} "
            f"(logistic loss, realisable: {n['logistic_population_risk_gap']:.1e})",
        ),
        Correction(
            "Appendix B, Lemma 2",
            "f_τ is declared [−H, H] → [0, ∞), but f_τ(x) = ρ(+1|τ)ℓ'(x) − ρ(−1|τ)ℓ'(−x) is the derivative of the "
            "conditional risk and changes sign at its minimiser",
            "f_τ : [−H, H] → ℝ; the proof uses (x − d*(τ)) f_τ(d*(τ)) ≥ 0 for x ∈ [−H, H], the first-order condition",
            verified["lemma_2"],
            f"logistic loss, logit ρ = 3, H = 2: min f_τ = {n['lemma_2_f_min']:.3f} < 0",
        ),
    )


def _figure(curves: dict, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    sizes, constants = curves["sizes"], curves["constants"]
    figure, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    radius = l2_radius(curves["bounds"]["special_case_corrected"], constants)
    trivial = (2 * constants.interval) ** 2
    for axis, mode in zip(axes, ("iid", "sequential")):
        l2 = curves[mode].l2
        axis.fill_between(sizes, np.quantile(l2, 0.1, axis=0), np.quantile(l2, 0.9, axis=0), alpha=0.3,
                          label=r"$L_{2,K}(\hat d, d^*)$, 10–90% of datasets")
        axis.plot(sizes, np.median(l2, axis=0), marker="o", label="median")
        axis.plot(sizes, l2.max(axis=0), linestyle=":", color="black", label="max")
        axis.plot(sizes, radius, color="tab:red", label="bound: (2/σ) × corrected special case")
        axis.axhline(trivial, color="gray", linestyle="--", label="(2B)², the trivial bound")
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.set_xticks(sizes, [str(k) for k in sizes])
        axis.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        axis.set_xlabel("K")
        axis.set_title(f"{mode} data")
    axes[0].set_ylabel(r"$L_{2,K}(\hat d, d^*)$")
    axes[0].legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def run(config: CheckConfig, bound_scale: float = 1.0) -> ClaimResult:
    """The check; ``bound_scale`` multiplies every bound (1 for the paper's; a small value must be refuted)."""
    sizes = (25, 50, 100, 200, 400, 800, 1600, 3200) if config.full else (25, 50, 100, 200, 400, 800)
    numbers, curves = check_coverage(n_runs=400 if config.full else 40, sizes=sizes,
                                     n_runs_squared=40 if config.full else 10, round_size=5 if config.full else 10,
                                     seed=config.seed, bound_scale=bound_scale)
    numbers["algebra"] = check_special_case_algebra(curves["constants"])
    numbers.update(check_ranges())
    numbers["corrections_verified"] = _verified(numbers)
    verdict = decide(numbers)
    figures = ()
    path = config.figure_path("theorem_1_l2_vs_K.png")
    if path is not None:
        _figure(curves, path)
        figures = (f"figures/{path.name}",)
    n, iid, seq = numbers, numbers["iid"], numbers["sequential"]
    evidence = (
        f"tabular ĉ ∈ [−1, 1]^8 (S = A = H = 2), logistic loss and feedback σ(ν), exact ERM on every prefix, "
        f"K = {sizes[0]}..{sizes[-1]}, δ = {DELTA}: the inequality (fixed α = {n['alpha_fixed']:.3f}, all K at once) fails on "
        f"{iid['theorem_printed']['failures']}/{n['runs']} i.i.d. datasets (CP 95% upper "
        f"{iid['theorem_printed']['cp_upper']:.3f}) and {seq['theorem_printed']['failures']}/{n['runs']} sequential "
        f"(upper {seq['theorem_printed']['cp_upper']:.3f}); with the corrections {iid['theorem_corrected']['failures']} "
        f"and {seq['theorem_corrected']['failures']}; the bound exceeds the worst left side by ≥ "
        f"{min(iid['slack_ratio_min'], seq['slack_ratio_min']):.3g}×; the printed special case fails on "
        f"{iid['special_case_printed']['frequency']:.0%} of datasets (its log term is negative), the corrected one on "
        f"{max(iid['special_case_corrected']['frequency'], seq['special_case_corrected']['frequency']):.0%}"
        + (f" [bounds scaled by {bound_scale:g}]" if bound_scale != 1.0 else "")
    )
    details = (
        "Instance: a fixed random MDP with S = A = H = 2, all transitions positive, one true cost on the grid 0.1, "
        "θ = 0; labels from ρ(+1|τ) = σ(ν(τ)) (β = 1), so with the logistic loss d* = clip(ν, −2, 2) = ν exactly, in "
        "the class ℋ_1 = {Σ_h ĉ : ĉ ∈ [−1, 1]^8} whose range [−bH, bH] = [−2, 2] is the interval of Assumption 2 "
        f"(L = {n['L']:.4f}, σ = {n['sigma']:.4f}, the paper's half-modulus convention). For each dataset (i.i.d. from "
        "the uniform policy, or sequential: every 10 trajectories (5 in the full run) the generator switches to "
        "π(a|s) ∝ exp(−2·r̂(s, a)), r̂ the smoothed fraction of violating-labelled trajectories through (s, a)), the "
        "exact ERM d̂ (cvxpy + Clarabel, exponential cones) is computed on every prefix D_K, and the left side "
        "R_D(d*) − R_D(d̂) + (σ/2) L_{2,K}(d̂, d*) is compared with the bounds: Theorem 1 as printed at a fixed α (the "
        "cover 𝒩_α = ⌈bH/α⌉^8 of ℋ_1), the corrected slope L + 2σB, the printed special case, and the corrected "
        "α-optimised special case (per K). Failure frequencies over datasets carry two-sided 95% Clopper–Pearson "
        "intervals. The bounds are far from tight on this instance, so the experiment can only detect gross errors: "
        "the printed special case is one (negative), and a bound scaled down by a large factor is refuted (tests). "
        "The corrections' algebra is checked numerically: the closed-form α optimum against a 20 001-point α grid."
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers, figures, _corrections(numbers))
