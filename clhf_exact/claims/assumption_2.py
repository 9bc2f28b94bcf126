"""Assumption 2 (Section 4.1) as its own row: the logistic and squared losses are L-Lipschitz and σ-strongly convex.

The paper's form, over [−B, B] (B = H as printed):

    ℓ(x) − (x − x')ℓ'(x') − σ(x − x')² ≥ ℓ(x')   for all x, x' ∈ [−B, B],

with σ, not σ/2, in front of (x − x')²: the largest valid σ is half the usual modulus, min_{[−B, B]} ℓ''/2, because
the left side minus ℓ(x') is (x − x')² ∫_0^1 (1 − t) ℓ''(x' + t(x − x')) dt ≥ (x − x')² min ℓ'' / 2 with equality
approached as x → x' at the minimiser of ℓ''. L = max_{[−B, B]} |ℓ'|.

Computed, for each loss and B: the best constants on a dense grid of pairs (x, x') — σ_grid = min over x ≠ x' of
[ℓ(x) − ℓ(x') − (x − x')ℓ'(x')] / (x − x')² and L_grid = max |ℓ'| — against the closed forms of
:mod:`clhf_exact.learning.losses` (logistic σ = e^{−B}/(2(1 + e^{−B})²), L = 1/(1 + e^{−B}); squared σ = 1, L = 2(1 + B)); the
inequality itself on the grid with the closed-form σ (holds: smallest slack ≥ −round-off) and with σ·(1 + 1%) (must
fail: the closed form is the best constant), and with the usual modulus min ℓ'' (twice the paper's σ, must fail —
the convention matters). A loss that is not strongly convex (the hinge loss max(0, 1 − x), σ_grid = 0) or a σ
scaled up (``sigma_scale``) fails the check and refutes the row.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from clhf_exact.claims.base import CheckConfig, ClaimResult
from clhf_exact.learning.losses import LogisticLoss, SquaredLoss, get_loss

CLAIM = "Assumption 2"
STATEMENT = (
    "Assumption 2: ℓ has a derivative ℓ', is L-Lipschitz and σ-strongly convex over [−H, H] in the form "
    "ℓ(x) − (x − x')ℓ'(x') − σ(x − x')² ≥ ℓ(x') for all x, x' ∈ [−H, H]; it is satisfied by the logistic and the "
    "squared loss."
)

#: Half-widths B of the interval checked on the grid (float round-off of the slack stays far below σ up to B = 10).
GRID_BOUNDS = (1.0, 2.0, 5.0, 10.0)
#: Further B checked by the closed form only (σ(50) ≈ 1e-22 is below the grid's round-off).
CLOSED_FORM_BOUNDS = (50.0,)
#: Relative agreement required between the grid's best constants and the closed forms (the grid's best σ exceeds the
#: infimum min ℓ''/2 by O(grid spacing): its closest pairs are one spacing apart).
AGREEMENT = 0.02
#: σ scaled by this must make the inequality fail somewhere on the grid (the closed form is the best constant).
OVERSHOOT = 1.05


@dataclasses.dataclass(frozen=True)
class HingeLoss:
    """ℓ(x) = max(0, 1 − x), ℓ'(x) = −I(x < 1) (a subgradient at 1): Lipschitz, convex, not strongly convex."""

    name: str = "hinge"

    def __call__(self, margin: npt.ArrayLike) -> np.ndarray:
        return np.maximum(0.0, 1.0 - np.asarray(margin, dtype=float))

    def derivative(self, margin: npt.ArrayLike) -> np.ndarray:
        return -(np.asarray(margin, dtype=float) < 1.0).astype(float)


def _grid(bound: float, points: int) -> np.ndarray:
    return np.linspace(-bound, bound, points)


def check_loss(
    loss: LogisticLoss | SquaredLoss | HingeLoss,
    bound: float,
    *,
    points: int = 801,
    sigma: float | None = None,
    lipschitz: float | None = None,
    sigma_scale: float = 1.0,
) -> dict:
    """The best constants of ``loss`` on [−B, B] from a ``(points, points)`` grid of pairs, and the inequality.

    ``sigma`` and ``lipschitz`` are the constants the paper's Assumption 2 is checked with (default: the closed forms
    of :mod:`clhf_exact.learning.losses`, for losses that have them), σ multiplied by ``sigma_scale``.
    """
    if not (isinstance(points, int) and points >= 3):
        raise ValueError(f"points: expected an integer >= 3, got {points!r}")
    if not (np.isfinite(bound) and bound > 0):
        raise ValueError(f"bound: expected a positive finite B, got {bound!r}")
    grid = _grid(bound, points)
    x, x_prime = np.meshgrid(grid, grid, indexing="ij")
    apart = x != x_prime
    slack0 = loss(x) - loss(x_prime) - (x - x_prime) * loss.derivative(x_prime)
    ratio = slack0[apart] / (x - x_prime)[apart] ** 2
    sigma_grid = float(ratio.min())
    lipschitz_grid = float(np.max(np.abs(loss.derivative(grid))))
    closed = hasattr(loss, "strong_convexity")
    # Read only when closed: the losses of clhf_exact.learning.losses have closed forms, the hinge loss has none.
    with_closed_form = cast("LogisticLoss | SquaredLoss", loss)
    sigma_closed = with_closed_form.strong_convexity(bound) if closed else float("nan")
    lipschitz_closed = with_closed_form.lipschitz(bound) if closed else float("nan")
    sigma = (sigma_closed if sigma is None else float(sigma)) * sigma_scale
    lipschitz = lipschitz_closed if lipschitz is None else float(lipschitz)
    # Round-off of ℓ(x) − ℓ(x') − (x − x')ℓ'(x') relative to the terms' size (ℓ up to ~B).
    round_off = 64 * np.finfo(float).eps * (1.0 + float(np.max(np.abs(loss(grid)))) + bound * lipschitz_grid)

    def smallest_slack(s: float) -> float:
        return float(np.min(slack0 - s * (x - x_prime) ** 2)) if np.isfinite(s) else float("nan")

    usual_modulus = (
        float(np.min(loss.second_derivative(grid))) if hasattr(loss, "second_derivative") else sigma_grid * 2
    )
    numbers: dict[str, Any] = {
        "loss": loss.name,
        "B": bound,
        "grid_points": points,
        "sigma_grid": sigma_grid,
        "sigma_closed_form": sigma_closed,
        "sigma_checked": sigma,
        "lipschitz_grid": lipschitz_grid,
        "lipschitz_closed_form": lipschitz_closed,
        "lipschitz_checked": lipschitz,
        "round_off": round_off,
        "smallest_slack": smallest_slack(sigma),
        "smallest_slack_overshoot": smallest_slack(sigma * OVERSHOOT),
        "usual_modulus": usual_modulus,
        "smallest_slack_usual_modulus": smallest_slack(usual_modulus),
        "lipschitz_violation": float(np.max(np.abs(np.diff(loss(grid))) / np.diff(grid)) - lipschitz)
        if np.isfinite(lipschitz)
        else float("nan"),
    }
    numbers["holds"] = bool(
        sigma > 0
        and np.isfinite(lipschitz)
        and numbers["smallest_slack"] >= -round_off
        and numbers["lipschitz_violation"] <= 1e-12 * max(1.0, lipschitz)
    )
    numbers["best"] = bool(numbers["smallest_slack_overshoot"] < -round_off)
    numbers["agrees_with_closed_form"] = bool(
        closed
        and sigma_closed <= sigma_grid * (1 + 1e-9)
        and sigma_grid - sigma_closed <= AGREEMENT * sigma_closed
        and abs(lipschitz_grid - lipschitz_closed) <= AGREEMENT * lipschitz_closed
    )
    numbers["usual_modulus_fails"] = bool(numbers["smallest_slack_usual_modulus"] < -round_off)
    return numbers


def check_closed_form(loss: LogisticLoss | SquaredLoss, bound: float) -> dict:
    """σ and L in closed form at a B too large for the grid, and the Taylor bound that makes σ valid: min ℓ''/2 on
    a fine grid of [−B, B] against the closed-form σ."""
    grid = _grid(bound, 200_001)
    half_min_second = float(np.min(loss.second_derivative(grid))) / 2
    sigma = loss.strong_convexity(bound)
    return {
        "loss": loss.name,
        "B": bound,
        "sigma_closed_form": sigma,
        "half_min_second_derivative": half_min_second,
        "lipschitz_closed_form": loss.lipschitz(bound),
        "agrees": bool(sigma > 0 and abs(half_min_second - sigma) <= AGREEMENT * sigma),
    }


def decide(numbers: dict) -> str:
    """Refuted if some claimed loss fails the inequality with its constants at some B (or has σ ≤ 0); confirmed
    if every one holds, its σ is the best (σ·1.01 fails) and agrees with the closed form; inconclusive otherwise."""
    grid = numbers["grid"]
    if not all(row["holds"] for row in grid):
        return "refuted"
    if all(row["best"] and row["agrees_with_closed_form"] for row in grid) and all(
        row["agrees"] for row in numbers["closed_form"]
    ):
        return "confirmed"
    return "inconclusive"


def run(
    config: CheckConfig,
    losses: Iterable[str | LogisticLoss | SquaredLoss | HingeLoss] = ("logistic", "squared"),
    sigma_scale: float = 1.0,
) -> ClaimResult:
    """The check; ``losses`` are names or loss objects (a :class:`HingeLoss` must refute), ``sigma_scale``
    multiplies the σ checked (a σ above the best constant must refute)."""
    points = 1601 if config.full else 801
    objects = [
        HingeLoss() if loss == "hinge" else (loss if not isinstance(loss, str) else get_loss(loss)) for loss in losses
    ]
    grid = []
    for loss in objects:
        for bound in GRID_BOUNDS:
            if hasattr(loss, "strong_convexity"):
                grid.append(check_loss(loss, bound, points=points, sigma_scale=sigma_scale))
            else:
                # No closed form: the best constants are what the grid gives (σ = 0 for the hinge loss).
                row = check_loss(loss, bound, points=points, sigma=0.0, lipschitz=1.0)
                row["sigma_checked"] = row["sigma_grid"]
                grid.append(row)
    closed = [
        # The filter below keeps the losses with closed forms.
        check_closed_form(cast("LogisticLoss | SquaredLoss", loss), bound)
        for loss in objects
        if hasattr(loss, "strong_convexity")
        for bound in CLOSED_FORM_BOUNDS
    ]
    numbers = {"grid": grid, "closed_form": closed, "sigma_scale": sigma_scale}
    verdict = decide(numbers)
    failing = [
        f"{row['loss']} at B = {row['B']:g} (σ checked {row['sigma_checked']:.3g}, smallest slack "
        f"{row['smallest_slack']:.2e})"
        for row in grid
        if not row["holds"]
    ]
    summary = "; ".join(
        f"{row['loss']} B = {row['B']:g}: σ_grid = {row['sigma_grid']:.4g} vs closed form {row['sigma_closed_form']:.4g}, "
        f"L_grid = {row['lipschitz_grid']:.4g} vs {row['lipschitz_closed_form']:.4g}"
        for row in grid
        if row["B"] in (1.0, 10.0)
    )
    evidence = (
        f"dense grid ({points}² pairs) on [−B, B], B ∈ {list(GRID_BOUNDS)}: "
        + summary
        + f"; the inequality holds with the closed-form σ in {sum(r['holds'] for r in grid)}/{len(grid)} cases, fails "
        f"with σ·{OVERSHOOT} in {sum(r['best'] for r in grid)}/{len(grid)} (σ is the best constant) and with the usual "
        f"modulus min ℓ'' = 2σ in {sum(r['usual_modulus_fails'] for r in grid)}/{len(grid)} (the paper's σ is half the "
        f"usual modulus); closed form at B = {CLOSED_FORM_BOUNDS[0]:g}: "
        + ", ".join(f"{row['loss']} σ = {row['sigma_closed_form']:.3g}" for row in closed)
        + (f"; FAILS: {'; '.join(failing)}" if failing else "")
        + (f" [σ scaled by {sigma_scale:g}]" if sigma_scale != 1.0 else "")
    )
    details = (
        "For each loss and B, the slack ℓ(x) − ℓ(x') − (x − x')ℓ'(x') − σ(x − x')² is evaluated on every pair of a "
        f"{points}-point grid of [−B, B] (round-off allowance 64 ε times the terms' size). The grid's best σ is the "
        "smallest ratio of the first three terms to (x − x')², the grid's L the largest |ℓ'|; both are compared with "
        f"the closed forms (the closed form must be ≤ the grid's and within {AGREEMENT:.0%} of it). At B = 50 (the FrozenLake horizon) the logistic σ ≈ 1e-22 is "
        "below the grid's round-off, so it is compared with min ℓ''/2 on a 200 001-point grid instead (the Taylor "
        "argument of the module docstring). Consequence of the convention: anyone reading 'σ-strongly convex' as "
        "ℓ'' ≥ σ and plugging that σ into the paper's displayed inequality gets a false inequality (checked: it fails "
        "on every grid); Theorem 1's proof uses the displayed form, so the paper's σ is the right one for the proof. "
        "Which interval Assumption 2 must hold on (B = H as printed, B = H² for ĉ ∈ [−H, H]) is the Theorem 1 row's "
        "correction."
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers)
