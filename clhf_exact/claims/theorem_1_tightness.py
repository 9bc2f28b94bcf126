"""Theorem 1 for M > 1 and for the printed class ĉ ∈ [−H, H]^M, with the bound's slack measured exactly.

Three computations (the "Theorem 1" row checks the M = 1 bound on data and each proof step; this row adds):

1. **Covering exponent for M heads.** ℋ_M = {τ ↦ max_m Σ_h ĉ_m(s_h, a_h, s_{h+1}) : ĉ ∈ [−b, b]^{M×n}}, n = |S×A×S|.
   Upper bound: rounding every entry of every head to the grid of :func:`clhf_exact.learning.bounds.cover_grid` moves d by at
   most α on every trajectory (|max_m x_m − max_m y_m| ≤ max_m |x_m − y_m|), so log 𝒩_α ≤ M·n·log⌈bH/α⌉ — checked
   exactly on all of 𝒯 for random tables. Lower bound: near a table without ties in the max, d is linear in the
   M·n entries with Jacobian J (rows τ ∈ 𝒯: the triple counts of τ in the columns of its active head); the image of a
   small box is then an r-dimensional parallelotope, r = rank J, whose α-covering number grows like (1/α)^r. The
   printed exponent |S×A×S| = n is wrong for M = 2 as soon as r > n (rank by SVD; exactly with sympy in the full run).
2. **The printed class gives B = H².** With ĉ ∈ [−H, H], d ranges over [−H², H²], but the printed L, σ and d* are
   those of [−H, H]. On one trajectory (S = A = 1, H = 2) with logistic feedback of log-odds 3.5 > H, d* (printed) =
   H while the ERM reaches 3.5, so R_D(d*) − R_D(d̂) tends to a positive constant and the printed bound (→ 0 like
   log K / K) fails with probability → 1; with B = H² (d* over [−H², H²], L and σ of that interval) it holds. Exact:
   the number k of positive labels is Binomial(K, ρ), and the left side's supremum over d ∈ ℋ is computed for every k
   (1-D, dense grid refined by golden-section search), so the failure probability P(sup_d LHS > RHS) is a finite
   sum, not a Monte-Carlo estimate.
3. **How tight is the corrected bound?** On the same one-trajectory class (b = 1, H = 1, B = 1), logistic and squared
   losses, K from 1 to 50, and d* over a grid (the worst-case ρ), the exact failure probability at the best α
   (corrected slope L + 2σB, cover ⌈bH/α⌉) and the ratio X = RHS / (the exact (1 − δ)-quantile of sup_d LHS). The
   bound must hold (failure probability ≤ δ) everywhere; a multiplicative error of the bound by a factor f is caught
   by this experiment iff f > X_min. The proof's Hoeffding step alone loses 4L²/R² ≥ 4 for the logistic loss
   (Theorem 1 row), so X_min > 2 is expected: a 2× error of the constant is then visible to the proof-step checks
   only, which the row says.

Verdict: refuted if the corrected bound fails somewhere (exact failure probability > δ); confirmed-with-correction if
it holds and both corrections (exponent M·n, B = H²) are verified; inconclusive otherwise. ``bound_scale`` multiplies
the corrected bound (below 1/X_min it must refute).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np
import sympy as sp
from scipy.stats import binom

from clhf_exact.claims.base import CheckConfig, ClaimResult, Correction
from clhf_exact.engine.trajectories import enumerate_trajectories
from clhf_exact.learning.bounds import cover_grid
from clhf_exact.learning.losses import LogisticLoss, SquaredLoss, get_loss
from clhf_exact.testing.random import random_mdp

CLAIM = "Theorem 1 (M > 1 and the printed class)"
STATEMENT = (
    "Section 4.1–4.2: with M heads ĉ_w : S×A×S → [−H, H]^M, Theorem 1's bound R_D(d*) − R_D(d) ≤ αL + (L²/(σK)) "
    "log(𝒩_α/δ) − (σ/2)L_{2,K}(d, d*) holds with the covering number of the class (the special case: exponent "
    "|S×A×S|) and with L, σ of Assumption 2 on [−H, H]."
)

DELTA = 0.1
#: Probability mass of k ~ Binomial(K, ρ) left out of the exact sums (the far tails); added to the failure probability.
TAIL = 1e-12
#: Grid of d for the supremum of the left side (refined around the best point).
D_GRID = 2001


def _lhs_sup(loss, rho_hat: np.ndarray, d_star: float, sigma: float, bound: float) -> np.ndarray:
    """sup over d ∈ [−bound, bound] of R_D(d*) − R_D(d) + (σ/2)(d − d*)² for empirical label frequencies ``rho_hat``
    ``(G,)`` on one trajectory (R_D(d) = ρ̂ ℓ(d) + (1 − ρ̂) ℓ(−d)): a dense grid, then a vectorised golden-section
    refinement on the two grid cells around each row's best point (where the function is concave)."""
    rho_hat = np.asarray(rho_hat, dtype=float)
    risk_star = rho_hat * loss(d_star) + (1 - rho_hat) * loss(-d_star)

    def objective(d):
        d = np.asarray(d, dtype=float)
        p = rho_hat.reshape((-1,) + (1,) * (d.ndim - 1))
        star = risk_star.reshape(p.shape)
        return star - (p * loss(d) + (1 - p) * loss(-d)) + sigma / 2 * (d - d_star) ** 2

    grid = np.linspace(-bound, bound, D_GRID)
    values = objective(np.broadcast_to(grid, (len(rho_hat), D_GRID)))
    best = values.argmax(axis=1)
    result = values[np.arange(len(rho_hat)), best]
    step = grid[1] - grid[0]
    low, high = np.maximum(-bound, grid[best] - step), np.minimum(bound, grid[best] + step)
    ratio = (math.sqrt(5) - 1) / 2
    for _ in range(60):
        left, right = high - ratio * (high - low), low + ratio * (high - low)
        keep_left = objective(left) >= objective(right)
        high = np.where(keep_left, right, high)
        low = np.where(keep_left, low, left)
    return np.maximum(result, objective((low + high) / 2))


def _bound(
    loss,
    size: int,
    lipschitz: float,
    sigma: float,
    slope: float,
    cover_scale: float,
    exponent: int,
    delta: float = DELTA,
) -> tuple[float, float]:
    """min over α of slope·α + (L²/(σK))(exponent·log⌈cover_scale/α⌉ + log(1/δ)), and the minimising α."""
    alphas = np.append(np.geomspace(1e-6 * cover_scale, cover_scale, 4001), cover_scale)
    values = slope * alphas + lipschitz**2 / (sigma * size) * (
        exponent * np.log(np.ceil(cover_scale / alphas)) + math.log(1 / delta)
    )
    best = int(np.argmin(values))
    return float(values[best]), float(alphas[best])


def failure_probability(
    loss: LogisticLoss | SquaredLoss, size: int, rho: float, d_star: float, sigma: float, d_range: float, bound: float
) -> tuple[float, float]:
    """P(sup_d LHS > bound) exactly under k ~ Binomial(K, ρ), and the exact (1 − δ)-quantile of sup_d LHS."""
    ks = np.arange(size + 1)
    pmf = binom.pmf(ks, size, rho)
    keep = pmf > TAIL / (size + 1)
    ks, pmf = ks[keep], pmf[keep]
    lhs = _lhs_sup(loss, ks / size, d_star, sigma, d_range)
    failure = min(1.0, float(pmf[lhs > bound].sum()) + TAIL)
    order = np.argsort(lhs)
    cumulative = np.cumsum(pmf[order])
    quantile = float(lhs[order][min(int(np.searchsorted(cumulative, 1 - DELTA)), len(order) - 1)])
    return failure, quantile


def check_cover(seed: int, tables: int = 20, exact_rank: bool = False) -> dict:
    """Covering exponent for M = 1, 2 on a fixed small MDP (module docstring, 1); ranks by SVD, or exactly (sympy)
    with ``exact_rank``."""
    rng = np.random.default_rng([seed, 61])
    mdp = random_mdp(rng, 2, 2, 3, zero_fraction=0.0)
    support = enumerate_trajectories(mdp)
    n_triples = mdp.n_states * mdp.n_actions * mdp.n_states
    flat = (support.states[:, :-1] * mdp.n_actions + support.actions) * mdp.n_states + support.states[:, 1:]
    counts = np.zeros((len(support), n_triples), dtype=np.int64)
    np.add.at(counts, (np.repeat(np.arange(len(support)), mdp.horizon), flat.ravel()), 1)
    bound, alpha = 1.0, 0.3
    grid = cover_grid(alpha, bound, mdp.horizon)
    numbers: dict[str, Any] = {
        "S": mdp.n_states,
        "A": mdp.n_actions,
        "H": mdp.horizon,
        "n_triples": n_triples,
        "valid_trajectories": len(support),
        "alpha": alpha,
        "cost_bound": bound,
    }
    for heads in (1, 2):
        worst, ranks = 0.0, []
        for _ in range(tables):
            table = rng.uniform(-bound, bound, size=(heads, n_triples))
            rounded = grid[np.abs(table[..., None] - grid).argmin(axis=-1)]
            d = (counts @ table.T).max(axis=1)
            d_alpha = (counts @ rounded.T).max(axis=1)
            worst = max(worst, float(np.max(np.abs(d - d_alpha))))
            sums = counts @ table.T
            active = sums.argmax(axis=1)
            if heads > 1 and np.min(np.abs(np.diff(np.sort(sums, axis=1), axis=1))) < 1e-9:
                continue  # a tie in the max: d is not differentiable there
            jacobian = np.zeros((len(support), heads * n_triples), dtype=np.int64)
            for m in range(heads):
                jacobian[active == m, m * n_triples : (m + 1) * n_triples] = counts[active == m]
            ranks.append(int(sp.Matrix(jacobian).rank()) if exact_rank else int(np.linalg.matrix_rank(jacobian)))
        numbers[f"M{heads}"] = {
            "cover_max_deviation": worst,
            "cover_holds": bool(worst <= alpha + 1e-12),
            "log_cover_exponent": heads * n_triples,
            "max_local_rank": max(ranks),
            "tables": tables,
        }
    return numbers


def check_printed_class(sizes: Iterable[int] = (100, 1_000, 10_000), log_odds: float = 3.5, horizon: int = 2) -> dict:
    """The printed class ĉ ∈ [−H, H] on one trajectory (S = A = 1): printed constants vs B = H² (module docstring, 2)."""
    loss = get_loss("logistic")
    rho = 1 / (1 + math.exp(-log_odds))
    rows = []
    for size in sizes:
        row: dict[str, Any] = {"K": int(size)}
        for name, interval in (("printed", float(horizon)), ("corrected", float(horizon**2))):
            lipschitz, sigma = loss.lipschitz(interval), loss.strong_convexity(interval)
            slope = lipschitz if name == "printed" else lipschitz + 2 * sigma * interval
            d_star = float(np.clip(log_odds, -interval, interval))
            value, alpha = _bound(loss, size, lipschitz, sigma, slope, float(horizon**2), 1)
            failure, quantile = failure_probability(loss, size, rho, d_star, sigma, float(horizon**2), value)
            row[name] = {
                "B": interval,
                "L": lipschitz,
                "sigma": sigma,
                "d_star": d_star,
                "bound": value,
                "alpha": alpha,
                "failure_probability": failure,
                "lhs_quantile": quantile,
            }
        rows.append(row)
    return {"H": horizon, "log_odds": log_odds, "rho": rho, "rows": rows}


def check_tightness(
    sizes: Iterable[int] = (1, 2, 3, 5, 10, 20, 50), n_d_star: int = 41, bound_scale: float = 1.0
) -> dict:
    """The corrected bound on the one-trajectory class b = H = 1 (B = 1) against the exact quantile of sup_d LHS,
    over d* (worst-case ρ), K and the two losses (module docstring, 3)."""
    interval = 1.0
    rows = []
    for name in ("logistic", "squared"):
        loss = get_loss(name)
        lipschitz, sigma = loss.lipschitz(interval), loss.strong_convexity(interval)
        slope = lipschitz + 2 * sigma * interval
        for size in sizes:
            value, alpha = _bound(loss, size, lipschitz, sigma, slope, interval, 1)
            value *= bound_scale
            worst: dict[str, float] | None = None
            for d_star in np.linspace(-interval, interval, n_d_star)[1:-1]:
                # ρ whose risk minimiser over [−B, B] is d*: logistic d* = logit ρ, squared d* = 2ρ − 1.
                rho = 1 / (1 + math.exp(-d_star)) if name == "logistic" else (1 + d_star) / 2
                failure, quantile = failure_probability(loss, size, rho, float(d_star), sigma, interval, value)
                ratio = value / quantile if quantile > 0 else math.inf
                if worst is None or ratio < worst["ratio"]:
                    worst = {
                        "d_star": float(d_star),
                        "rho": rho,
                        "quantile": quantile,
                        "ratio": ratio,
                        "failure_probability": failure,
                    }
                worst["max_failure_probability"] = max(worst.get("max_failure_probability", 0.0), failure)
            # Every caller passes n_d_star ≥ 3, which leaves an interior d*: the loop above ran.
            assert worst is not None
            rows.append(
                {"loss": name, "K": int(size), "bound": value, "alpha": alpha, "L": lipschitz, "sigma": sigma, **worst}
            )
    return {"rows": rows, "B": interval, "bound_scale": bound_scale, "delta": DELTA}


def _probability(value: float) -> str:
    """A failure probability for the evidence; at most :data:`TAIL` (the tails left out) shows as "< 1e-12"."""
    return f"< {TAIL:g}" if value <= TAIL * (1 + 1e-9) else f"{value:.3g}"


def decide(numbers: dict) -> str:
    """Module docstring's rule."""
    tight = numbers["tightness"]["rows"]
    corrected = [row["corrected"] for row in numbers["printed_class"]["rows"]]
    if any(row["max_failure_probability"] > DELTA for row in tight) or any(
        row["failure_probability"] > DELTA for row in corrected
    ):
        return "refuted"
    if all(numbers["corrections_verified"].values()):
        return "confirmed-with-correction"
    return "inconclusive"


def run(config: CheckConfig, bound_scale: float = 1.0) -> ClaimResult:
    """The check; ``bound_scale`` multiplies the corrected bound of computation 3."""
    cover = check_cover(config.seed, tables=40 if config.full else 10, exact_rank=config.full)
    printed = check_printed_class((100, 1_000, 10_000, 100_000) if config.full else (100, 1_000, 10_000))
    tightness = check_tightness(
        n_d_star=81 if config.full else 21,
        bound_scale=bound_scale,
        sizes=(1, 2, 3, 5, 10, 20, 50, 100) if config.full else (1, 2, 5, 10, 50),
    )
    last = printed["rows"][-1]
    numbers: dict[str, Any] = {"cover": cover, "printed_class": printed, "tightness": tightness}
    numbers["corrections_verified"] = {
        "exponent": cover["M1"]["cover_holds"]
        and cover["M2"]["cover_holds"]
        and cover["M2"]["max_local_rank"] > cover["n_triples"] >= cover["M1"]["max_local_rank"],
        "interval": last["printed"]["failure_probability"] > DELTA
        and last["corrected"]["failure_probability"] <= DELTA,
    }
    verdict = decide(numbers)
    rows = tightness["rows"]
    tightest = min(rows, key=lambda row: row["ratio"])
    numbers["tightness_ratio"] = tightest["ratio"]
    numbers["two_fold_error_caught"] = bool(tightest["ratio"] < 2)
    evidence = (
        f"M heads (S = A = 2, H = 3, n = |S×A×S| = {cover['n_triples']}, |𝒯| = {cover['valid_trajectories']}): the "
        f"grid cover moves d by ≤ {max(cover['M1']['cover_max_deviation'], cover['M2']['cover_max_deviation']):.3f} "
        f"≤ α = {cover['alpha']} for M = 1, 2 (exponent M·n); local rank of d in the table: {cover['M1']['max_local_rank']} "
        f"(M = 1) and {cover['M2']['max_local_rank']} (M = 2) > n, so the printed exponent |S×A×S| is too small for "
        f"M = 2; printed class ĉ ∈ [−H, H] (H = {printed['H']}, one trajectory, log-odds {printed['log_odds']}): "
        f"the bound with [−H, H]'s L, σ, d* fails with exact probability "
        + ", ".join(_probability(row["printed"]["failure_probability"]) for row in printed["rows"])
        + f" at K = {', '.join(str(row['K']) for row in printed['rows'])}, with B = H² "
        + ", ".join(_probability(row["corrected"]["failure_probability"]) for row in printed["rows"])
        + f"; tightness (exact Binomial sums, worst ρ, K = {rows[0]['K']}..{rows[-1]['K']}, logistic and squared, "
        f"B = 1): corrected bound / (1 − δ)-quantile of sup_d LHS ≥ {tightest['ratio']:.2f} ({tightest['loss']}, K = "
        f"{tightest['K']}, d* = {tightest['d_star']:.2f}), largest failure probability "
        f"{_probability(max(row['max_failure_probability'] for row in rows))} (δ = {DELTA}); a 2× error of the bound is "
        + (
            "caught by this experiment"
            if numbers["two_fold_error_caught"]
            else f"NOT visible to any experiment here (only errors above {tightest['ratio']:.1f}× are); the Theorem 1 row's "
            "proof-step checks catch it"
        )
        + (f" [bound scaled by {bound_scale:g}]" if bound_scale != 1.0 else "")
    )
    details = (
        "Cover: random tables in [−1, 1]^{M×n}, every entry rounded to the nearest point of the α-grid of "
        "clhf_exact.learning.bounds.cover_grid; the deviation max_τ |d(τ) − d_α(τ)| is computed on every valid trajectory. "
        "Local rank: rank (SVD; exact, by sympy, in the full run) of the Jacobian of (d(τ))_τ in the M·n table entries at random tables with "
        "no ties in the max over heads. Printed class and tightness: one trajectory, so the data are the labels and "
        "sup_{d ∈ ℋ} of the left side depends only on the number k of positive labels; it is computed for every k "
        f"with Binomial(K, ρ) probability above {TAIL:g}/(K + 1) (the rest, ≤ {TAIL:g}, is counted as failure), on a "
        f"{D_GRID}-point grid of d refined by golden-section search on the cells next to the best grid point. The bound is minimised over 4001 values of α "
        "(each fixed α is a valid statement, so the best one may be chosen knowing the instance). The tightness ratio "
        "is measured at single K, which is weaker than the theorem's simultaneous-in-K event (a failure at one K is a "
        "failure of the theorem's event), so the ratio is an upper bound on the slack of the event as a whole."
    )
    corrections = (
        Correction(
            "Section 4.2, special case, for M > 1 heads",
            "the covering number (2H/α)^{|S×A×S|} is stated for one head; with M heads d = max_m Σ_h ĉ_m has M·|S×A×S| "
            "parameters and, locally, up to that many directions",
            "log 𝒩_α ≤ M·|S×A×S|·log⌈bH/α⌉ for ĉ ∈ [−b, b]^{M×S×A×S} (max over heads is 1-Lipschitz in sup norm); the "
            "bound's |S×A×S| becomes M·|S×A×S|",
            numbers["corrections_verified"]["exponent"],
            f"cover deviation ≤ α on all {cover['valid_trajectories']} trajectories; local rank {cover['M2']['max_local_rank']} "
            f"> n = {cover['n_triples']} for M = 2",
        ),
        Correction(
            "Section 4.1 (ĉ_w ∈ [−H, H]^M) with Assumption 2 and d* on [−H, H]",
            "the printed class reaches d ∈ [−H², H²]; with L, σ and d* of [−H, H] the bound fails on data, not only in "
            "the proof",
            "B = H² (or ĉ ∈ [−1, 1]^M, B = H): L, σ of [−B, B] and d* = argmin over [−B, B]",
            numbers["corrections_verified"]["interval"],
            f"one trajectory, H = {printed['H']}, log-odds {printed['log_odds']}: printed failure probability "
            f"{last['printed']['failure_probability']:.3f} at K = {last['K']}, corrected "
            f"{_probability(last['corrected']['failure_probability'])}",
        ),
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers, (), corrections)
