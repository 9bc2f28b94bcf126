"""Figure 4 / Section 6.1: "the proposed method also has an advantage in learning stability" over ICRL.

Input (documented, so that shipped runs and computed ones are judged alike): per method (``"ccpg-pc"``, the proposed
method, and ``"icrl"``), a list of per-seed learning curves ``{"seed": int, "return": [...], "violation": [...]}`` —
the exact return and the exact violation probability under the *true* costs of the policy at each iterate (CCPG
iteration for PC, alternation for ICRL), as :func:`clhf_exact.experiments.pipeline.point_curve` returns them
(``"return"`` and ``"true_violation"``).

The measure: **reversal over the last half**, Σ_t |x_{t+1} − x_t| − |x_end − x_start| over the second half of a curve,
i.e. the total variation beyond monotone progress (0 for a curve that only rises or only falls, however fast; it
counts oscillation, not learning). It does not depend on how finely a monotone stretch is sampled, so curves with
different numbers of iterates (30 CCPG iterations against 5 ICRL alternations) are comparable for steady progress;
oscillation, though, shows only at the resolution a curve is sampled at, so every curve is first resampled at the
coarser method's number of evenly spaced iterates. Per method, the mean over seeds, for the return and for the
violation.

Verdict: confirmed if the proposed method's mean reversal is below ICRL's for both the return and the violation;
refuted if it is at least ICRL's for both; inconclusive if they split, if nothing moved (every reversal 0), or if the
budget is too small to decide (fewer than 2 seeds per method, or fewer than 3 points in a curve's last half).

Evidence: saved FrozenLake runs read as the experiment rows read them (:mod:`clhf_exact.claims.evidence`: the shipped
evidence and ``--results`` folders; provenance, not a smoke run, :data:`MINIMUM`), their summaries' ``"curves"``
at the largest size with both methods; otherwise this row computes the curves itself on the binding lake at a
small stated budget (``ExperimentConfig.quick``: H = 10, 30 CCPG iterations, 5 ICRL alternations, tabular learner,
200 demonstration steps, 2 seeds; the full run 5 seeds and longer curves), which is not the paper's H = 50.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from clhf_exact.claims.base import CheckConfig, ClaimResult
from clhf_exact.claims.evidence import Minimum, gather

CLAIM = "Figure 4 (learning stability)"
STATEMENT = (
    "Section 6.1, Figure 4: the learning curves of ICRL and the proposed method in FrozenLake show that the proposed "
    "method also has an advantage in learning stability."
)

PROPOSED, BASELINE = "ccpg-pc", "icrl"
MIN_SEEDS = 2
MIN_HALF_POINTS = 3
QUANTITIES = ("return", "violation")


def reversal(values: npt.ArrayLike) -> float:
    """Σ |Δx| − |x_end − x_start| over the second half of the curve (the points from ⌊T/2⌋ on)."""
    values = np.asarray(values, dtype=float)
    half = values[len(values) // 2 :]
    if len(half) < 2:
        return 0.0
    return float(np.sum(np.abs(np.diff(half))) - abs(half[-1] - half[0]))


def check_curves(curves: dict) -> dict:
    """The measures of :func:`reversal` per method and quantity, and the budget they rest on.

    Args:
        curves: ``{method: [{"seed": int, "return": [...], "violation": [...]}, ...]}`` for both methods.

    Raises:
        ValueError: if a method is missing or a curve lacks a quantity.
    """
    numbers = {}
    for method in (PROPOSED, BASELINE):
        if method not in curves:
            raise ValueError(f"curves: expected the methods {PROPOSED!r} and {BASELINE!r}, got {sorted(curves)}")
        for run in curves[method]:
            for quantity in QUANTITIES:
                if quantity not in run:
                    raise ValueError(f"curves[{method!r}]: expected {QUANTITIES} in every curve, got {sorted(run)}")
    # Oscillation shows only at the resolution a curve is sampled at: both methods are compared at the coarser one
    # (every curve resampled at the same number of evenly spaced iterates).
    points = min((len(run["return"]) for method in (PROPOSED, BASELINE) for run in curves[method]), default=0)
    for method in (PROPOSED, BASELINE):
        runs = [{quantity: _resample(run[quantity], points) for quantity in QUANTITIES} for run in curves[method]]
        entry: dict[str, Any] = {
            "seeds": len(runs),
            "points_compared": points,
            "min_half_points": min((len(run["return"]) - len(run["return"]) // 2 for run in runs), default=0),
        }
        for quantity in QUANTITIES:
            values = [reversal(run[quantity]) for run in runs]
            entry[f"{quantity}_reversal"] = values
            entry[f"{quantity}_reversal_mean"] = float(np.mean(values)) if values else float("nan")
        numbers[method] = entry
    return numbers


def _resample(values, points: int) -> list[float]:
    """``points`` evenly spaced entries of ``values``, first and last included."""
    values = list(values)
    if points <= 0 or len(values) <= points:
        return values
    return [values[i] for i in np.linspace(0, len(values) - 1, points).round().astype(int)]


def decide(numbers: dict) -> str:
    """Module docstring's rule."""
    proposed, baseline = numbers[PROPOSED], numbers[BASELINE]
    if (
        min(proposed["seeds"], baseline["seeds"]) < MIN_SEEDS
        or min(proposed["min_half_points"], baseline["min_half_points"]) < MIN_HALF_POINTS
    ):
        return "inconclusive"
    means = [(proposed[f"{q}_reversal_mean"], baseline[f"{q}_reversal_mean"]) for q in QUANTITIES]
    if max(max(pair) for pair in means) <= 1e-12:
        return "inconclusive"
    if all(ours < theirs for ours, theirs in means):
        return "confirmed"
    if all(ours >= theirs for ours, theirs in means):
        return "refuted"
    return "inconclusive"


def curves_from_points(points: Iterable[Mapping[str, Any]]) -> dict:
    """The documented input from :func:`~clhf_exact.experiments.pipeline.run_point` results carrying ``"method"`` and
    ``"seed"`` (the true-cost violation curve as ``"violation"``)."""
    from clhf_exact.experiments.pipeline import point_curve

    curves: dict[str, list[dict[str, Any]]] = {PROPOSED: [], BASELINE: []}
    for point in points:
        if point.get("method") in curves:
            curve = point_curve(point)
            violation = curve["true_violation"] if len(curve["true_violation"]) else curve["violation"]
            curves[point["method"]].append(
                {"seed": point.get("seed"), "return": curve["return"].tolist(), "violation": violation.tolist()}
            )
    return curves


#: The FrozenLake runs whose learning curves may decide this row: the paper's H = 50, both methods, ≥ 2 seeds.
MINIMUM = Minimum(
    "frozenlake",
    at_least={"min_seeds": MIN_SEEDS},
    equal={"horizon": 50},
    contains={"methods": BASELINE},
    reading="Section 6.1's H = 50; ICRL and CCPG-PC curves of one run, as Figure 4 plots them",
)


def curves_from_summary(content: Mapping[str, Any]) -> dict:
    """The documented input from a FrozenLake summary's ``"curves"`` (``clhf-exact frozenlake``'s
    ``summary_<optimizer>.json``), at its largest demonstration size with both methods."""
    runs = [curve for curve in content.get("curves", []) if curve.get("method") in (PROPOSED, BASELINE)]
    both = {curve["steps"] for curve in runs if curve["method"] == PROPOSED} & {
        curve["steps"] for curve in runs if curve["method"] == BASELINE
    }
    curves: dict = {PROPOSED: [], BASELINE: []}
    if not both:
        return curves
    steps = max(both)
    for curve in runs:
        if curve["steps"] == steps:
            violation = curve["true_violation"] if curve.get("true_violation") else curve["violation"]
            curves[curve["method"]].append({"seed": curve["seed"], "return": curve["return"], "violation": violation})
    return curves


def shipped_curves(config: CheckConfig) -> tuple[dict | None, str]:
    """Curves from saved FrozenLake runs meeting :data:`MINIMUM` (the shipped evidence and ``config.results``, as
    the experiment rows read them), and where they came from (or why none)."""
    from clhf_exact.claims.experiments import results_folders

    gathered = gather(
        MINIMUM,
        results_folders(config),
        shipped=config.shipped_evidence,
        accept=lambda content: all(curves_from_summary(content).values()),
    )
    if gathered.evidence:
        run = gathered.evidence[0]
        return curves_from_summary(dict(run.content)), run.describe(MINIMUM)
    listing = gathered.listing(MINIMUM)
    return None, "no saved FrozenLake run with ICRL and CCPG-PC curves meets the minimum" + (
        f" ({listing})" if listing else ""
    )


def compute_curves(config: CheckConfig) -> tuple[dict, str]:
    """Curves computed on the binding lake at the small budget of the module docstring."""
    from clhf_exact.experiments.frozen_lake import frozen_lake_point
    from clhf_exact.experiments.pipeline import ExperimentConfig

    settings = ExperimentConfig.quick(
        learner="tabular", **({"iterations": 100, "icrl_iterations": 12} if config.full else {})
    )
    seeds = range(config.seed, config.seed + (5 if config.full else 2))
    steps = 200
    points = [
        dict(
            frozen_lake_point(variant="binding", seed=seed, steps=steps, method=method, **settings.params()),
            method=method,
            seed=seed,
        )
        for method in (PROPOSED, BASELINE)
        for seed in seeds
    ]
    budget = (
        f"computed here: binding lake, H = {settings.horizon}, {settings.iterations} CCPG iterations, "
        f"{settings.icrl_iterations} ICRL alternations, tabular learner, {steps} demonstration steps, "
        f"{len(seeds)} seeds (not the paper's H = 50)"
    )
    return curves_from_points(points), budget


def run(config: CheckConfig, curves: dict | None = None) -> ClaimResult:
    """The check on ``curves`` (the documented input) if given, else on the shipped evidence, else computed."""
    source = "given curves"
    if curves is None:
        curves, source = shipped_curves(config)
        if curves is None:
            curves, budget = compute_curves(config)
            source = f"{source}; {budget}"
    numbers = check_curves(curves)
    numbers["source"] = source
    verdict = decide(numbers)
    ours, theirs = numbers[PROPOSED], numbers[BASELINE]
    evidence = (
        f"reversal over the last half (total variation beyond monotone progress), mean over seeds, proposed (CCPG-PC) "
        f"vs ICRL: return {ours['return_reversal_mean']:.4f} vs {theirs['return_reversal_mean']:.4f}, true violation "
        f"{ours['violation_reversal_mean']:.4f} vs {theirs['violation_reversal_mean']:.4f} ({ours['seeds']} and "
        f"{theirs['seeds']} seeds; ≥ {ours['min_half_points']} and ≥ {theirs['min_half_points']} points per last "
        f"half); source: {source}"
    )
    details = (
        "Per seed, the reversal of the second half of each curve is Σ|Δx| − |net change|; the means over seeds are "
        "compared for the exact return and the exact violation probability under the true costs. A learning curve "
        "that moves monotonically scores 0 however fast it moves, so the measure separates 'still improving' from "
        "'unstable'. The CCPG-PC curve has one point per CCPG iteration, ICRL's one per alternation (each a full CCPG "
        "run on the current learned cost), as in the package's pipeline; the paper's Figure 4 plots moving averages "
        f"(window 5) whose x-axes it does not state. Minimum budget to decide: {MIN_SEEDS} seeds per method and "
        f"{MIN_HALF_POINTS} points in each curve's last half."
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers)
