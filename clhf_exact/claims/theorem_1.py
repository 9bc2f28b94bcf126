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
See :mod:`clhf_exact.learning.bounds` for the formulas.

The bound is far from tight on any instance small enough to enumerate (the experiment only sees errors of ~26× or
more), so its constants are checked step by step (:func:`proof_steps`): the σ of Assumption 2 is the largest modulus
for which the strong-convexity inequality holds on [−B, B], L the smallest Lipschitz constant, Lemma 2's first-order
term is ≤ 0 with equality at an interior d*, Hoeffding's step ψ_k(λ) ≤ λ²L²Δ²/2 is evaluated exactly for the
two-point law of Y, and the choice λ = σ/L² is verified symbolically. A 2× error in σ or in L (a 2× error of the
bound's L²/σ factor) breaks the first or second step. Hoeffding's step is loose by 4L²/R², R = max |ℓ'(x) + ℓ'(−x)|
(the range of Y(d* − d)ℓ'(Yd*) is R|d* − d|, not 2L|d* − d|); the practical-vacuity numbers (:func:`vacuity`) are
given with the printed factor L²/σ and with the sharpened R²/(4σ).

Longer than 600 lines because the claim is checked three ways (the bound on data, each proof step, the
special case and its practical vacuity) and draws its figure.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import sympy as sp

from clhf_exact.claims.base import CheckConfig, ClaimResult, Correction
from clhf_exact.costs import Costs
from clhf_exact.engine.trajectories import enumerate_trajectories
from clhf_exact.experiments.coverage import coverage_experiment
from clhf_exact.figures import FigureOptions, check_figure_options, figure_legend, figure_style, pyplot, save_figure
from clhf_exact.learning.bounds import (
    BoundConstants,
    closed_form_alpha,
    closed_form_bound,
    corrected_slope,
    failure_frequency,
    l2_radius,
    label_driven_policy,
    numeric_optimal_bound,
    printed_special_case_bound,
    theorem_1_rhs,
)
from clhf_exact.learning.decision import ConvexTabularERM
from clhf_exact.learning.feedback import FeedbackModel, LogisticFeedback
from clhf_exact.learning.losses import LogisticLoss, SquaredLoss, get_loss
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy
from clhf_exact.testing.random import random_mdp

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
#: Grid points on [−B, B] for the stepwise checks, and the relative tolerance of "holds" and "tight" on it.
STEP_GRID = 801
STEP_TOLERANCE = 1e-2
#: The practical-vacuity setting: FrozenLake's |S×A×S| = 25·5·25, H = 50, δ = 0.1, ĉ ∈ [−1, 1] (B = H), and the
#: L_{2,K} radius (mean squared error of d̂ on the data) the squared loss is asked to reach.
VACUITY_TRIPLES = 25 * 5 * 25
VACUITY_HORIZON = 50
VACUITY_RADIUS = 1.0


def instance(seed: int = INSTANCE_SEED) -> tuple[FiniteMDP, Costs]:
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


def check_coverage(
    *,
    n_runs: int = 40,
    sizes: npt.ArrayLike = (25, 50, 100, 200, 400, 800),
    n_runs_squared: int = 10,
    round_size: int = 10,
    seed: int = 0,
    bound_scale: float = 1.0,
) -> tuple[dict, dict]:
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
    numbers = {
        "delta": DELTA,
        "beta": BETA,
        "S": mdp.n_states,
        "A": mdp.n_actions,
        "H": mdp.horizon,
        "n_triples": n_triples,
        "cost_bound": 1.0,
        "interval_B": constants.interval,
        "L": constants.lipschitz,
        "sigma": constants.strong_convexity,
        "alpha_fixed": alpha,
        "sizes": sizes.tolist(),
        "runs": n_runs,
        "bound_scale": bound_scale,
        "bounds": {name: value.tolist() for name, value in bounds.items()},
    }
    curves = {"sizes": sizes, "bounds": bounds, "constants": constants}
    for mode in ("iid", "sequential"):
        if mode == "iid":
            result = coverage_experiment(
                mdp, costs, model, sizes=sizes, n_runs=n_runs, policy=MarkovPolicy.uniform(mdp), seed=seed
            )
        else:
            result = coverage_experiment(
                mdp,
                costs,
                model,
                sizes=sizes,
                n_runs=n_runs,
                next_policy=label_driven_policy(mdp),
                round_size=round_size,
                seed=seed + 1,
            )
        curves[mode] = result
        entry = {
            "erm_status": list(result.erm_status),
            "lhs_max": result.lhs.max(axis=0).tolist(),
            "lhs_median": np.median(result.lhs, axis=0).tolist(),
            "l2_median": np.median(result.l2, axis=0).tolist(),
            "risk_gap_min": result.risk_gap.min(axis=0).tolist(),
        }
        for name, bound in bounds.items():
            failed = result.failures(bound)
            if name.startswith("theorem"):
                frequency = failure_frequency(failed.any(axis=1))
            else:
                per_size = [failure_frequency(failed[:, g]) for g in range(len(sizes))]
                frequency = max(per_size, key=lambda f: (f.failures, -f.trials))
            entry[name] = {
                "failures": frequency.failures,
                "trials": frequency.trials,
                "frequency": frequency.frequency,
                "cp_lower": frequency.lower,
                "cp_upper": frequency.upper,
            }
        entry["slack_ratio_min"] = float(np.min(bounds["theorem_corrected"][None, :] / result.lhs.max(axis=0)))
        numbers[mode] = entry
    sharp = LogisticFeedback(SQUARED_BETA)
    squared = coverage_experiment(
        mdp,
        costs,
        sharp,
        loss="squared",
        sizes=sizes[-1:],
        n_runs=n_runs_squared,
        policy=MarkovPolicy.uniform(mdp),
        seed=seed + 2,
    )
    numbers["squared_beta"] = SQUARED_BETA
    numbers["squared_runs"] = n_runs_squared
    numbers["squared_negative_risk_gap_runs"] = int((squared.risk_gap[:, -1] < 0).sum())
    numbers["squared_risk_gap_min"] = float(squared.risk_gap.min())
    numbers["squared_population_risk_gap"] = population_risk_gap(mdp, costs, sharp, "squared")
    numbers["logistic_population_risk_gap"] = population_risk_gap(mdp, costs, model, "logistic")
    return numbers, curves


def population_risk_gap(
    mdp: FiniteMDP,
    costs: Costs,
    model: FeedbackModel,
    loss: str | LogisticLoss | SquaredLoss,
    cost_bound: float = 1.0,
) -> float:
    """R(d*) − min_{d ∈ ℋ_b} R(d) under the uniform policy, exactly (R the risk, not the empirical risk).

    The population ERM is the convex ERM with weights P^π(τ) ρ(+1 | τ) and P^π(τ) ρ(−1 | τ) on 𝒯; it is 0 iff
    d* ∈ ℋ_b on the support, and < 0 means the special case's "0 ≤ R_D(d*) − R_D(d̂*)" fails for large K.
    """
    loss = get_loss(loss)
    support = enumerate_trajectories(mdp)
    probability = support.probabilities(mdp, MarkovPolicy.uniform(mdp))
    rho = model.trajectory_prob_positive(support.states, support.actions, costs)
    d_star = loss.bayes_decision(
        model.trajectory_log_odds(support.states, support.actions, costs), cost_bound * mdp.horizon
    )
    result = ConvexTabularERM(
        support.states, support.actions, mdp.n_states, mdp.n_actions, loss=loss, bound=cost_bound
    ).fit(probability * rho, probability * (1 - rho))
    risk_star = float(probability @ (rho * loss(d_star) + (1 - rho) * loss(-d_star)))
    return risk_star - result.risk


def check_special_case_algebra(
    constants: BoundConstants | None = None, sizes: npt.ArrayLike = (25, 50, 100, 200, 400, 800, 1600, 3200)
) -> dict:
    """The closed-form α optimum against numerical minimisation, and the printed special case against it."""
    if constants is None:
        mdp, _ = instance()
        constants = BoundConstants.for_tabular("logistic", mdp.horizon, 1.0, mdp.n_states**2 * mdp.n_actions, DELTA)
    sizes = np.asarray(sizes)
    numbers: dict[str, Any] = {}
    for name, slope in (("printed_slope", constants.lipschitz), ("corrected_slope", corrected_slope(constants))):
        closed = closed_form_bound(sizes, constants, slope)
        relaxed, relaxed_alpha = numeric_optimal_bound(sizes, constants, slope, relaxed=True)
        exact, _ = numeric_optimal_bound(sizes, constants, slope)
        valid = closed_form_alpha(sizes, constants, slope) <= 2 * constants.cost_bound * constants.horizon
        numbers[name] = {
            "slope": slope,
            "sizes_closed_form_valid": sizes[valid].tolist(),
            "max_relative_gap_closed_vs_numeric": float(np.max(np.abs(closed[valid] - relaxed[valid]) / relaxed[valid]))
            if valid.any()
            else float("nan"),
            "max_relative_alpha_gap": float(
                np.max(
                    np.abs(closed_form_alpha(sizes, constants, slope)[valid] - relaxed_alpha[valid])
                    / relaxed_alpha[valid]
                )
            )
            if valid.any()
            else float("nan"),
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
    d = float(horizon**2)
    first_order = (d_star - d) * (rho * loss.derivative(d_star) - (1 - rho) * loss.derivative(-d_star))
    grid = np.linspace(-(horizon**2), horizon**2, 401)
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


def proof_steps(constants: BoundConstants, *, sigma_scale: float = 1.0, lipschitz_scale: float = 1.0) -> dict:
    """Appendix B's steps checked with the constants they use, σ·``sigma_scale`` and L·``lipschitz_scale``, on [−B, B].

    * Assumption 2, strong convexity: the smallest ratio [ℓ(x) − ℓ(x') − (x − x')ℓ'(x')] / (x − x')² over a grid
      ``(STEP_GRID, STEP_GRID)`` must be ≥ σ (``sigma_ratio`` = that ratio / σ; holds iff ≥ 1, tight iff ≈ 1);
    * Assumption 2, Lipschitz: max |ℓ'| on the grid ≤ L (``lipschitz_ratio`` = max |ℓ'| / L);
    * Lemma 2 / μ_k: (d* − x)(ρℓ'(d*) − (1 − ρ)ℓ'(−d*)) ≤ 0 for x on the grid and ρ on (0, 1), max reported;
    * Hoeffding (ψ_k): for Δ = d* − d = 1 w.l.o.g. (ψ depends on λΔ), ψ(λ) = log E exp(λ(X − EX)) of the two-point
      X ∈ {ℓ'(d*), −ℓ'(−d*)} with P(first) = ρ, exactly, over ρ and λ grids; ``hoeffding_ratio`` = max ψ / (λ²L²/2)
      (holds iff ≤ 1); the range factor R = max |ℓ'(x) + ℓ'(−x)| gives Hoeffding's lemma's λ²R²/8;
    * λ = σ/L²: x/(λK) + (λL²/(2K) − σ/K) S = (L²/(σK)) x − (σ/(2K)) S, an exact sympy identity.
    """
    loss = get_loss(constants.loss)
    bound = constants.interval
    sigma = constants.strong_convexity * sigma_scale
    lipschitz = constants.lipschitz * lipschitz_scale
    grid = np.linspace(-bound, bound, STEP_GRID)
    x, x_prime = np.meshgrid(grid, grid, indexing="ij")
    apart = x != x_prime
    gaps = (loss(x) - loss(x_prime) - (x - x_prime) * loss.derivative(x_prime))[apart] / (x - x_prime)[apart] ** 2
    rho = np.linspace(0.001, 0.999, 199)
    d_star = loss.bayes_decision(np.log(rho / (1 - rho)), bound)
    first_order = (d_star[:, None] - grid[None, :]) * (
        rho * loss.derivative(d_star) - (1 - rho) * loss.derivative(-d_star)
    )[:, None]
    high, low = loss.derivative(d_star), -loss.derivative(-d_star)
    mean = rho * high + (1 - rho) * low
    lam = np.geomspace(1e-4, 10.0 / max(float(np.max(np.abs(high - low))), 1e-12), 200)
    psi = np.logaddexp(
        np.log(rho)[:, None] + lam[None, :] * (high - mean)[:, None],
        np.log1p(-rho)[:, None] + lam[None, :] * (low - mean)[:, None],
    )
    hoeffding_ratio = float(np.max(psi / (lam[None, :] ** 2 * lipschitz**2 / 2)))
    range_factor = float(np.max(np.abs(loss.derivative(grid) + loss.derivative(-grid))))
    k, x_s, s_s, lam_s, sig_s, lip_s = sp.symbols("K x S lambda sigma L", positive=True)
    chosen = (x_s / (lam_s * k) + (lam_s * lip_s**2 / (2 * k) - sig_s / k) * s_s).subs(lam_s, sig_s / lip_s**2)
    numbers: dict[str, Any] = {
        "loss": constants.loss,
        "interval_B": bound,
        "sigma": sigma,
        "L": lipschitz,
        "sigma_ratio": float(gaps.min() / sigma),
        "lipschitz_ratio": float(np.max(np.abs(loss.derivative(grid))) / lipschitz),
        "lemma_2_max": float(first_order.max()),
        "hoeffding_ratio": hoeffding_ratio,
        "range_factor_R": range_factor,
        "hoeffding_slack": 4 * lipschitz**2 / range_factor**2,
        "lambda_identity": bool(sp.simplify(chosen - (lip_s**2 / (sig_s * k) * x_s - sig_s / (2 * k) * s_s)) == 0),
    }
    numbers["holds"] = bool(
        numbers["sigma_ratio"] >= 1 - 1e-9
        and numbers["lipschitz_ratio"] <= 1 + 1e-9
        and numbers["lemma_2_max"] <= 1e-12
        and hoeffding_ratio <= 1 + 1e-9
        and numbers["lambda_identity"]
    )
    numbers["tight"] = bool(
        numbers["sigma_ratio"] <= 1 + STEP_TOLERANCE
        and numbers["lipschitz_ratio"] >= 1 - 1e-9
        and numbers["lemma_2_max"] >= -1e-12
    )
    return numbers


def special_case_bound(
    sizes: npt.ArrayLike, factor: float, slope: float, n_triples: int, cover_width: float, delta: float
) -> np.ndarray:
    """min over α of slope·α + (factor/K)(n log(c/α) + log(1/δ)) in closed form, ``(G,)`` for K in ``sizes``.

    ``factor`` is L²/σ as printed (then this is :func:`clhf_exact.learning.bounds.closed_form_bound`) or R²/(4σ) with
    Hoeffding's step sharpened; ``cover_width`` c = 2bH. α* = factor·n/(K·slope), valid while α* ≤ c (else α = c/2).
    """
    sizes = np.asarray(sizes, dtype=float)
    alpha = factor * n_triples / (sizes * slope)
    relaxed = (
        factor
        * n_triples
        / sizes
        * (1 + np.log(cover_width * sizes * slope / (factor * n_triples)) + math.log(1 / delta) / n_triples)
    )
    return np.where(alpha <= cover_width, relaxed, slope * cover_width / 2 + factor / sizes * math.log(1 / delta))


def trajectories_needed(factor: float, constants: BoundConstants, radius: float = VACUITY_RADIUS) -> int:
    """The smallest K whose α-optimised special-case bound gives L_{2,K}(d̂*, d*) ≤ ``radius`` (2·bound/σ ≤ radius),
    by bisection on K (the bound decreases in K once α* ≤ c)."""
    cover_width = 2 * constants.cost_bound * constants.horizon

    def radius_at(size: int) -> float:
        value = special_case_bound(
            [size], factor, constants.lipschitz, constants.n_triples, cover_width, constants.delta
        )[0]
        return 2 * value / constants.strong_convexity

    low, high = 1, 2
    while radius_at(high) > radius:
        low, high = high, high * 2
    while high - low > 1:
        middle = (low + high) // 2
        low, high = (middle, high) if radius_at(middle) > radius else (low, middle)
    return high


def vacuity() -> dict:
    """Practical vacuity at FrozenLake's size: σ of the logistic loss on [−H, H] at H = 50, and the K the squared
    loss needs for L_{2,K} ≤ :data:`VACUITY_RADIUS` at |S×A×S| = 3125, δ = 0.1 (ĉ ∈ [−1, 1], B = H), with the printed
    factor L²/σ and with Hoeffding's step sharpened to R²/(4σ)."""
    logistic = BoundConstants.for_tabular("logistic", VACUITY_HORIZON, 1.0, VACUITY_TRIPLES, DELTA)
    squared = BoundConstants.for_tabular("squared", VACUITY_HORIZON, 1.0, VACUITY_TRIPLES, DELTA)
    steps = proof_steps(squared)
    printed = squared.lipschitz**2 / squared.strong_convexity
    sharpened = steps["range_factor_R"] ** 2 / (4 * squared.strong_convexity)
    return {
        "vacuity_H": VACUITY_HORIZON,
        "vacuity_triples": VACUITY_TRIPLES,
        "vacuity_radius": VACUITY_RADIUS,
        "logistic_sigma_at_H": logistic.strong_convexity,
        "logistic_L_at_H": logistic.lipschitz,
        "logistic_factor_L2_over_sigma_at_H": logistic.lipschitz**2 / logistic.strong_convexity,
        "squared_L_at_H": squared.lipschitz,
        "squared_sigma": squared.strong_convexity,
        "squared_K_needed_printed": trajectories_needed(printed, squared),
        "squared_K_needed_sharpened": trajectories_needed(sharpened, squared),
    }


def decide(numbers: dict) -> str:
    """The verdict from the failure frequencies, the proof's steps (:func:`proof_steps`, for both losses: a constant
    that breaks its own step makes the check's bound unfounded, ``inconclusive``) and the corrections' checks."""
    delta = numbers["delta"]
    frequencies = [
        numbers[mode][name] for mode in ("iid", "sequential") for name in ("theorem_printed", "theorem_corrected")
    ]
    if any(f["cp_lower"] > delta for f in frequencies):
        return "refuted"
    if any(f["frequency"] > delta for f in frequencies):
        return "inconclusive"
    if not all(steps["holds"] for steps in numbers["proof_steps"].values()):
        return "inconclusive"
    verified = numbers["corrections_verified"]
    if not all(verified.values()):
        return "inconclusive"
    return "confirmed-with-correction" if verified else "confirmed"


def _verified(numbers: dict) -> dict[str, bool]:
    delta = numbers["delta"]
    algebra = numbers["algebra"]
    return {
        "range": numbers["range_first_order_term_at_d_H2"] > 0
        and numbers["range_strong_convexity_min_gap_outside"]
        < 0
        <= numbers["range_strong_convexity_min_gap_inside"] + 1e-12,
        "proof_term": all(numbers[m]["theorem_corrected"]["frequency"] <= delta for m in ("iid", "sequential")),
        "cover": numbers["cover_table_distance_alpha_gives_d_distance"] > 1,
        "special_case": all(
            algebra[s]["max_relative_gap_closed_vs_numeric"] <= CLOSED_FORM_TOLERANCE
            and algebra[s]["closed_form_dominates_exact_cover_optimum"]
            for s in ("printed_slope", "corrected_slope")
        )
        and algebra["printed_below_valid_optimum"]
        and all(numbers[m]["special_case_corrected"]["frequency"] <= delta for m in ("iid", "sequential")),
        "realisability": numbers["squared_negative_risk_gap_runs"] > 0
        and numbers["squared_population_risk_gap"] < 0
        and abs(numbers["logistic_population_risk_gap"]) < 1e-6,
        "lemma_2": numbers["lemma_2_f_min"] < 0,
        "lemma_1_mean": numbers["lemma_1_psi_as_printed"]
        > numbers["lemma_1_hoeffding"]
        >= numbers["lemma_1_psi_centred"],
        "trajectory_count": all(
            row["log10_trajectories"] <= row["log10_chained_bound"] + 1e-9
            and row["log10_chained_bound"] < row["log10_triples_power_H"]
            for row in numbers["trajectory_counts"]
        ),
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
        Correction(
            "Appendix B, Lemma 1: μ_k",
            "μ_k := E[exp(λU_k) | F_{k−1}] is used as a conditional mean: ψ_k centres U_k at μ_k, the proof bounds "
            "μ_k ≤ −σ(d − d*)² by Lemma 2 and ψ_k by Hoeffding's lemma, both statements about E[U_k | ·]",
            "μ_k := E[U_k | F_{k−1}] (as in Russo and Van Roy's Lemma 4)",
            verified["lemma_1_mean"],
            f"U ∈ {{{n['lemma_1_values'][0]:g}, {n['lemma_1_values'][1]:g}}} with probability 1/2 each, λ = "
            f"{n['lemma_1_lambda']:g}: centred at E[exp(λU)] = {n['lemma_1_mu_as_printed']:.3f}, ψ = "
            f"{n['lemma_1_psi_as_printed']:.3f} exceeds Hoeffding's λ²(b − a)²/8 = {n['lemma_1_hoeffding']:.3f}; centred at "
            f"E[U] = {n['lemma_1_mean']:g}, ψ = {n['lemma_1_psi_centred']:.3f} ≤ it",
        ),
        Correction(
            "Appendix B, Lemma 1: filtrations",
            "Lemma 1 conditions μ_k on F_{k−1} and ψ_k on H_{k−1}; H_{k−1} is defined only later, in Theorem 1's proof, as "
            "σ(τ_1, y_1, …, τ_{k−1}, y_{k−1}, τ_k), and Z_k, U_k are to be adapted to F_k",
            "one filtration: F_{k−1} := σ(τ_1, y_1, …, τ_{k−1}, y_{k−1}, τ_k) in Lemma 1 and the proof (τ_k is known "
            "before y_k is drawn, which is what the conditional expectations over y_k need)",
            True,
            "textual comparison: 'μ_k := E[exp(λU_k) | F_{k−1}]' and 'ψ_k(λ) := log E[exp{λ(U_k − μ_k)} | H_{k−1}]' in "
            "Lemma 1; 'setting H_{k−1} to be the σ-algebra generated by (τ_1, y_1, …, τ_{k−1}, y_{k−1}, τ_k)' in the proof",
        ),
        Correction(
            "Section 4.2, after the special case: |𝒯| ≈ |S×A×S|^H",
            "the comparison counts every triple sequence; valid trajectories chain triples (s_{h+1} of one is s_h of the "
            "next) and need P > 0, so |𝒯| ≤ |S|·(max_s #valid (a, s'))^H, far below |S×A×S|^H",
            "|𝒯| ≤ |S|·(max_s #{(a, s') : P(s'|s, a) > 0})^H (still exponential in H, so the point stands)",
            verified["trajectory_count"],
            "; ".join(
                f"{row['name']}: |S×A×S| = {row['triples']}, valid {row['valid_triples']}, log10 |𝒯| = "
                f"{row['log10_trajectories']:.1f} vs H·log10|S×A×S| = {row['log10_triples_power_H']:.1f}"
                for row in n["trajectory_counts"]
            ),
        ),
    )


#: Lemma 1's witness: a two-point U (probability 1/2 each) and λ.
LEMMA_1_VALUES = (10.0, 30.0)
LEMMA_1_LAMBDA = 0.1


def check_lemma_1_mean(values: tuple[float, float] = LEMMA_1_VALUES, lam: float = LEMMA_1_LAMBDA) -> dict:
    """ψ(λ) = log E exp(λ(U − μ)) with μ = E[exp(λU)] (as printed) and μ = E[U], against Hoeffding's λ²(b − a)²/8."""
    low, high = values
    mean = (low + high) / 2
    printed_mu = (math.exp(lam * low) + math.exp(lam * high)) / 2

    def psi(mu: float) -> float:
        return math.log((math.exp(lam * (low - mu)) + math.exp(lam * (high - mu))) / 2)

    return {
        "lemma_1_values": list(values),
        "lemma_1_lambda": lam,
        "lemma_1_mean": mean,
        "lemma_1_mu_as_printed": printed_mu,
        "lemma_1_psi_as_printed": psi(printed_mu),
        "lemma_1_psi_centred": psi(mean),
        "lemma_1_hoeffding": lam**2 * (high - low) ** 2 / 8,
    }


def trajectory_counts() -> list[dict]:
    """|S×A×S|, the valid triples and |𝒯| (exact, :func:`count_trajectories`) on the check's instance and FrozenLake."""
    from clhf_exact.engine.trajectories import count_trajectories
    from clhf_exact.envs.frozen_lake import frozen_lake

    rows = []
    for name, mdp in (
        ("Theorem 1 instance (S = A = H = 2)", instance()[0]),
        ("FrozenLake (H = 50)", frozen_lake().mdp),
    ):
        triples = mdp.n_states * mdp.n_actions * mdp.n_states
        count = count_trajectories(mdp)
        per_state = int(mdp.valid.reshape(mdp.n_states, -1).sum(axis=1).max())
        rows.append(
            {
                "name": name,
                "triples": triples,
                "valid_triples": int(mdp.valid.sum()),
                "log10_trajectories": math.log10(count),
                "log10_triples_power_H": mdp.horizon * math.log10(triples),
                "log10_chained_bound": math.log10(mdp.n_states) + mdp.horizon * math.log10(per_state),
            }
        )
    return rows


def _figure(curves: dict, path, options: FigureOptions | None = None) -> Path:
    """L_{2,K}(d̂, d*) against K, i.i.d. and sequential data side by side: the 10–90% band, median and maximum over
    datasets, the bound (2/σ) × the corrected special case and the trivial bound (2B)²; one legend under both."""
    import matplotlib.ticker

    options = check_figure_options(options)
    sizes, constants = curves["sizes"], curves["constants"]
    radius = l2_radius(curves["bounds"]["special_case_corrected"], constants)
    trivial = (2 * constants.interval) ** 2
    with figure_style():
        figure, axes = pyplot().subplots(1, 2, figsize=options.size(0.45), sharey=True)
        for axis, mode in zip(axes, ("iid", "sequential")):
            l2 = curves[mode].l2
            axis.fill_between(
                sizes,
                np.quantile(l2, 0.1, axis=0),
                np.quantile(l2, 0.9, axis=0),
                alpha=0.3,
                linewidth=0,
                label="10–90% of datasets",
            )
            axis.plot(sizes, np.median(l2, axis=0), marker="o", label="median")
            axis.plot(sizes, l2.max(axis=0), linestyle=":", color="black", label="maximum")
            axis.plot(sizes, radius, color="tab:red", label=r"bound: $(2/\sigma)\,\times$ corrected special case")
            axis.axhline(trivial, color="gray", linestyle="--", label=r"$(2B)^2$, the trivial bound")
            axis.set_xscale("log")
            axis.set_yscale("log")
            axis.set_xticks(sizes, [str(k) for k in sizes])
            axis.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            axis.set_xlabel(r"$K$")
            axis.set_title("i.i.d. data" if mode == "iid" else "sequential data")
        axes[0].set_ylabel(r"$L_{2,K}(\hat d, d^*)$")
        figure_legend(figure, axes[:1], ncols=3)
        return save_figure(figure, path, options)


def run(config: CheckConfig, bound_scale: float = 1.0) -> ClaimResult:
    """The check; ``bound_scale`` multiplies every bound (1 for the paper's; a small value must be refuted)."""
    sizes = (25, 50, 100, 200, 400, 800, 1600, 3200) if config.full else (25, 50, 100, 200, 400, 800)
    numbers, curves = check_coverage(
        n_runs=400 if config.full else 40,
        sizes=sizes,
        n_runs_squared=40 if config.full else 10,
        round_size=5 if config.full else 10,
        seed=config.seed,
        bound_scale=bound_scale,
    )
    numbers["algebra"] = check_special_case_algebra(curves["constants"])
    numbers.update(check_ranges())
    numbers["proof_steps"] = {
        name: proof_steps(
            BoundConstants.for_tabular(
                name, curves["constants"].horizon, curves["constants"].cost_bound, curves["constants"].n_triples, DELTA
            )
        )
        for name in ("logistic", "squared")
    }
    numbers.update(vacuity())
    numbers.update(check_lemma_1_mean())
    numbers["trajectory_counts"] = trajectory_counts()
    numbers["corrections_verified"] = _verified(numbers)
    verdict = decide(numbers)
    figures: tuple[str, ...] = ()
    path = config.figure_path("theorem_1_l2_vs_K.png")
    if path is not None:
        _figure(curves, path, config.figures)
        figures = (f"figures/{path.name}",)
    n, iid, seq, steps = numbers, numbers["iid"], numbers["sequential"], numbers["proof_steps"]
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
        + f"; proof steps with the bound's σ, L (B = {steps['logistic']['interval_B']:g}): "
        + ", ".join(
            f"{name} (Assumption 2 with L = {s['L']:.4g}, σ = {s['sigma']:.4g}) "
            f"{'hold' if s['holds'] else 'FAIL'}{' and are tight' if s['tight'] else ''} "
            f"(σ/modulus {1 / s['sigma_ratio']:.4f}, L/max|ℓ'| {1 / s['lipschitz_ratio']:.4f}; Hoeffding "
            f"loose by {s['hoeffding_slack']:.3g}×)"
            for name, s in steps.items()
        )
        + f" — a 2× error in σ or L breaks a step; practically vacuous at FrozenLake's size (H = {n['vacuity_H']}, "
        f"|S×A×S| = {n['vacuity_triples']}, δ = {DELTA}): logistic σ on [−H, H] = {n['logistic_sigma_at_H']:.2e} "
        f"(L²/σ = {n['logistic_factor_L2_over_sigma_at_H']:.2e}); squared loss (L = {n['squared_L_at_H']:g}, σ = "
        f"{n['squared_sigma']:g}) needs K = {n['squared_K_needed_printed']:.2e} trajectories for L_2,K ≤ "
        f"{n['vacuity_radius']:g} ({n['squared_K_needed_sharpened']:.2e} with Hoeffding's step sharpened)"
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
        "The corrections' algebra is checked numerically: the closed-form α optimum against a 20 001-point α grid. "
        "Because the experiment cannot see a 2× error, the proof is also checked step by step (proof_steps): each "
        "constant is the tightest its step allows (σ = min modulus of strong convexity on [−B, B], L = max |ℓ'|), so "
        "σ doubled or L halved breaks Assumption 2 (tests/claims/test_theorem_1.py). Hoeffding's step bounds the range of "
        "Y(d* − d)ℓ'(Yd*) by 2L|d* − d|; it is R|d* − d| with R = max |ℓ'(x) + ℓ'(−x)| (logistic R = 1, squared R = 4), so "
        "L²/σ could be R²/(4σ) — a sharpening, not an error. Vacuity: with the printed factor the squared loss needs "
        f"{n['squared_K_needed_printed']:,} trajectories to guarantee L_2,K ≤ {n['vacuity_radius']:g} on FrozenLake's "
        f"{n['vacuity_triples']} triples (H = {n['vacuity_H']}), {n['squared_K_needed_sharpened']:,} with R²/(4σ); "
        f"the logistic loss on [−{n['vacuity_H']}, {n['vacuity_H']}] has σ = {n['logistic_sigma_at_H']:.3e}, so its "
        f"L²/σ = {n['logistic_factor_L2_over_sigma_at_H']:.3e}."
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers, figures, _corrections(numbers))
