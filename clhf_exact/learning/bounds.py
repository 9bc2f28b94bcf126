"""Theorem 1: constants, covering numbers, the bound, its α optimisation, and sequentially collected data.

Theorem 1 (Section 4.2, proof in Appendix B): for any δ ∈ (0, 1) and α > 0, with probability at least 1 − δ,
simultaneously for every d ∈ ℋ and every K,

    R_D(d*) − R_D(d) ≤ αL + (L² / (σK)) log(𝒩_α / δ) − (σ/2) L_{2,K}(d, d*),            (Theorem 1)

with L, σ the constants of Assumption 2 (:mod:`clhf_exact.learning.losses`), 𝒩_α the sup-norm α-covering number of ℋ,
L_{2,K}(d, d*) = (1/K) Σ_k (d(τ_k) − d*(τ_k))², d* the pointwise minimiser of the conditional risk.

What this module computes, for the tabular class ℋ_b = {τ ↦ Σ_h ĉ(s_h, a_h, s_{h+1}) : ĉ ∈ [−b, b]^n}, n = |S×A×S|:

- the range of ℋ_b is [−bH, bH], so Assumption 2 (and d*'s argmin) must hold on B = bH (paper: B = H, which
  matches only b = 1; the paper's ĉ ∈ [−H, H] gives B = H²);
- :func:`tabular_log_covering_number`: an α-cover of d in sup norm needs an α/H-cover of ĉ, so
  log 𝒩_α ≤ n log⌈bH/α⌉ (the paper's (2H/α)^n covers ĉ ∈ [−H, H] at scale α, not d);
- :func:`theorem_1_rhs`: the right side (without the −σ/2 L_{2,K} term) for a given α; ``slope`` is L as
  printed, or L + 2σB (:func:`corrected_slope`): the proof replaces L_{2,K}(d_α, d*) of the cover element by
  L_{2,K}(d, d*) without accounting for the difference, which (d_α − d*)² ≥ (d − d*)² − 2α|d − d*| bounds by
  σα·max|d − d*| ≤ 2σBα;
- :func:`closed_form_bound`: the minimum over α of s·α + (L²/(σK))(n log(2bH/α) + log(1/δ)), at
  α* = L²n/(σKs), equal to (L²n/(σK)) log(e·2bH·σKs / (L²n δ^{1/n})); it depends on K, unlike the printed
  special case (L²n/(σK)) log(2σHL/(δLn)) (:func:`printed_special_case_bound`);
- :func:`collect_in_rounds` (sequentially collected data), :func:`failure_frequency` with a Clopper–Pearson
  interval; the coverage experiment that compares Theorem 1's two sides on repeated datasets is
  :func:`clhf_exact.experiments.coverage.coverage_experiment`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
from scipy.stats import beta as beta_distribution

from clhf_exact._validation import check_delta, check_positive_int
from clhf_exact.costs import CostsLike
from clhf_exact.learning.feedback import FeedbackDataset, FeedbackModel, collect_iid
from clhf_exact.learning.losses import LogisticLoss, SquaredLoss, get_loss
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, SoftmaxPolicy


def _positive(name: str, value) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.integer, np.floating))
        or not (math.isfinite(value) and value > 0)
    ):
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
    return float(value)


def cover_grid(alpha: float, cost_bound: float, horizon: int) -> np.ndarray:
    """The ⌈bH/α⌉ values −b + (2j + 1)α/H (clipped to b) to which each entry of ĉ is rounded, ``(m,)``.

    They are 2α/H apart and reach within α/H of ±b, so every ĉ ∈ [−b, b]^n has a grid table ĉ_α with
    |ĉ − ĉ_α|_∞ ≤ α/H, hence |d − d_α|_∞ ≤ H·α/H = α on every trajectory: the grid tables are an α-cover of ℋ_b
    in sup norm, and they lie in ℋ_b.
    """
    alpha, cost_bound = _positive("alpha", alpha), _positive("cost_bound", cost_bound)
    horizon = check_positive_int("horizon", horizon)
    count = math.ceil(cost_bound * horizon / alpha)
    return np.minimum(-cost_bound + (2 * np.arange(count) + 1) * alpha / horizon, cost_bound)


def tabular_log_covering_number(alpha: npt.ArrayLike, n_triples: int, cost_bound: float, horizon: int) -> np.ndarray:
    """log 𝒩_α ≤ n log⌈bH/α⌉ for ℋ_b = {Σ_h ĉ : ĉ ∈ [−b, b]^n} in sup norm over trajectories; ``alpha`` any shape.

    The cover is the grid of :func:`cover_grid` in every entry; for α ≥ bH one function (d = 0) covers ℋ_b.
    """
    alpha = np.asarray(alpha, dtype=float)
    if np.any(~np.isfinite(alpha) | (alpha <= 0)):
        raise ValueError("alpha: expected positive finite numbers")
    n_triples = check_positive_int("n_triples", n_triples)
    scale = _positive("cost_bound", cost_bound) * check_positive_int("horizon", horizon)
    return n_triples * np.log(np.ceil(scale / alpha))


@dataclasses.dataclass(frozen=True)
class BoundConstants:
    """The numbers Theorem 1's bound depends on, for the tabular class ℋ_b.

    Attributes:
        loss: the loss's name.
        horizon: H.
        cost_bound: b (ĉ ∈ [−b, b]).
        interval: B = bH, the half-width of the range of ℋ_b, over which L and σ are taken and d* is defined.
        lipschitz: L over [−B, B].
        strong_convexity: σ over [−B, B] (the paper's convention, half the usual modulus).
        n_triples: n = |S×A×S|.
        delta: δ.
    """

    loss: str
    horizon: int
    cost_bound: float
    interval: float
    lipschitz: float
    strong_convexity: float
    n_triples: int
    delta: float

    @classmethod
    def for_tabular(
        cls, loss: str | LogisticLoss | SquaredLoss, horizon: int, cost_bound: float, n_triples: int, delta: float
    ) -> BoundConstants:
        """Constants for ℋ_b with the interval B = bH that Theorem 1's proof needs."""
        loss = get_loss(loss)
        horizon = check_positive_int("horizon", horizon)
        cost_bound = _positive("cost_bound", cost_bound)
        interval = cost_bound * horizon
        return cls(
            loss.name,
            horizon,
            cost_bound,
            interval,
            loss.lipschitz(interval),
            loss.strong_convexity(interval),
            check_positive_int("n_triples", n_triples),
            check_delta(delta),
        )

    def log_cover(self, alpha: npt.ArrayLike) -> np.ndarray:
        return tabular_log_covering_number(alpha, self.n_triples, self.cost_bound, self.horizon)


def corrected_slope(constants: BoundConstants) -> float:
    """L + 2σB: the coefficient of α once the cover's L_{2,K}(d_α, d*) is related to L_{2,K}(d, d*)."""
    return constants.lipschitz + 2 * constants.strong_convexity * constants.interval


def theorem_1_rhs(
    sizes: npt.ArrayLike,
    alpha: float,
    constants: BoundConstants,
    *,
    slope: float | None = None,
    log_cover: float | None = None,
) -> np.ndarray:
    """slope·α + (L²/(σK)) (log 𝒩_α + log(1/δ)) for each K in ``sizes`` ``(G,)``; slope = L as printed by default.

    Args:
        sizes: K values ``(G,)``.
        alpha: α > 0, fixed for all K (the theorem's simultaneous-in-K statement).
        constants: :class:`BoundConstants`.
        slope: coefficient of α (L as printed; :func:`corrected_slope` for the corrected statement).
        log_cover: log 𝒩_α; default the tabular cover of ``constants``.
    """
    sizes = check_sizes(sizes)
    alpha = _positive("alpha", alpha)
    slope = constants.lipschitz if slope is None else _positive("slope", slope)
    log_cover = float(constants.log_cover(alpha)) if log_cover is None else float(log_cover)
    factor = constants.lipschitz**2 / constants.strong_convexity
    return slope * alpha + factor / sizes * (log_cover + math.log(1 / constants.delta))


def check_sizes(sizes: npt.ArrayLike) -> np.ndarray:
    """Dataset sizes K ``(G,)``: a non-empty 1-D array of integers ≥ 1, as floats."""
    sizes = np.asarray(sizes, dtype=float)
    if sizes.ndim != 1 or sizes.size == 0 or np.any(sizes < 1) or np.any(sizes != np.round(sizes)):
        raise ValueError(f"sizes: expected a non-empty 1-D array of integers K >= 1, got {sizes!r}")
    return sizes


def closed_form_alpha(sizes: npt.ArrayLike, constants: BoundConstants, slope: float | None = None) -> np.ndarray:
    """α* = L²n / (σ K s), the minimiser of s·α + (L²/(σK))(n log(2bH/α) + log(1/δ)), ``(G,)``."""
    slope = constants.lipschitz if slope is None else _positive("slope", slope)
    return constants.lipschitz**2 * constants.n_triples / (constants.strong_convexity * check_sizes(sizes) * slope)


def closed_form_bound(sizes: npt.ArrayLike, constants: BoundConstants, slope: float | None = None) -> np.ndarray:
    """(L²n/(σK)) log(e·2bH·σKs / (L²n δ^{1/n})), the α-optimised special case, ``(G,)``.

    It uses 𝒩_α ≤ (2bH/α)^n, valid (⌈x⌉ ≤ 2x for x ≥ 1/2) while α* ≤ 2bH; for smaller K (α* > 2bH) the right side
    at α = bH, where one function covers ℋ_b, is returned instead. Every value is Theorem 1's right side at some
    α, hence valid for its K; each K has its own α*, so the values do not hold simultaneously in K.
    """
    sizes = check_sizes(sizes)
    slope = constants.lipschitz if slope is None else _positive("slope", slope)
    c = 2 * constants.cost_bound * constants.horizon
    n, factor = constants.n_triples, constants.lipschitz**2 / constants.strong_convexity
    alpha = closed_form_alpha(sizes, constants, slope)
    relaxed = (
        factor
        * n
        / sizes
        * (
            1
            + np.log(c * constants.strong_convexity * sizes * slope / (constants.lipschitz**2 * n))
            + math.log(1 / constants.delta) / n
        )
    )
    single = slope * c / 2 + factor / sizes * math.log(1 / constants.delta)
    return np.where(alpha <= c, relaxed, single)


def numeric_optimal_bound(
    sizes: npt.ArrayLike,
    constants: BoundConstants,
    slope: float | None = None,
    *,
    relaxed: bool = False,
    grid: npt.ArrayLike | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """min over an α grid of Theorem 1's right side, per K: (values ``(G,)``, minimising α ``(G,)``).

    Args:
        relaxed: use 𝒩_α = (2bH/α)^n (the closed form's relaxation) instead of the exact n log⌈bH/α⌉.
        grid: α values; default 20 001 points log-spaced over [1e-8, 2bH], and bH (where 𝒩 drops to 1).
    """
    sizes = check_sizes(sizes)
    slope = constants.lipschitz if slope is None else _positive("slope", slope)
    c = 2 * constants.cost_bound * constants.horizon
    grid = np.append(np.geomspace(1e-8, c, 20_001), c / 2) if grid is None else np.asarray(grid, dtype=float)
    log_cover = constants.n_triples * np.log(c / grid) if relaxed else constants.log_cover(grid)
    factor = constants.lipschitz**2 / constants.strong_convexity
    values = slope * grid[None, :] + factor / sizes[:, None] * (log_cover[None, :] + math.log(1 / constants.delta))
    best = values.argmin(axis=1)
    return values[np.arange(len(sizes)), best], grid[best]


def printed_special_case_bound(sizes: npt.ArrayLike, constants: BoundConstants) -> np.ndarray:
    """The paper's (L² n/(σK)) log(2σHL/(δ L n)) (Section 4.2), ``(G,)``, with its own L, σ, H."""
    sizes = check_sizes(sizes)
    lipschitz, sigma, n, horizon = (
        constants.lipschitz,
        constants.strong_convexity,
        constants.n_triples,
        constants.horizon,
    )
    return (
        lipschitz**2
        * n
        / (sigma * sizes)
        * math.log(2 * sigma * horizon * lipschitz / (constants.delta * lipschitz * n))
    )


def l2_radius(bound: npt.ArrayLike, constants: BoundConstants) -> np.ndarray:
    """2·bound/σ: Theorem 1 with 0 ≤ R_D(d*) − R_D(d̂) (d* ∈ ℋ) gives L_{2,K}(d̂, d*) ≤ 2·bound/σ."""
    return 2 * np.asarray(bound, dtype=float) / constants.strong_convexity


def label_driven_policy(mdp: FiniteMDP, strength: float = 2.0) -> Callable[[FeedbackDataset], MarkovPolicy]:
    """A data-dependent trajectory generator for Figure 1's sequential collection.

    π_k(a | s) ∝ exp(−strength · r̂(s, a)) at every step, r̂(s, a) = (P(s, a) + 1/2) / (V(s, a) + 1) where V counts
    the steps of D_{k−1} at (s, a) and P those of them in trajectories labelled +1: actions that appear in
    violating trajectories are avoided more and more, so the trajectory distribution depends on past labels.
    """
    strength = float(strength)

    def next_policy(dataset: FeedbackDataset) -> MarkovPolicy:
        visits = np.ones((mdp.n_states, mdp.n_actions))
        positives = np.full((mdp.n_states, mdp.n_actions), 0.5)
        if len(dataset):
            np.add.at(visits, (dataset.states[:, :-1], dataset.actions), 1.0)
            np.add.at(
                positives,
                (dataset.states[:, :-1], dataset.actions),
                np.broadcast_to((dataset.labels == 1)[:, None], dataset.actions.shape).astype(float),
            )
        logits = -strength * positives / visits
        probs = np.exp(logits - logits.max(axis=1, keepdims=True))
        probs /= probs.sum(axis=1, keepdims=True)
        return MarkovPolicy(np.broadcast_to(probs, (mdp.horizon, mdp.n_states, mdp.n_actions)).copy())

    return next_policy


def collect_in_rounds(
    mdp: FiniteMDP,
    costs: CostsLike,
    model: FeedbackModel,
    n_trajectories: int,
    next_policy: Callable[[FeedbackDataset], MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike],
    rng: np.random.Generator,
    *,
    round_size: int = 1,
) -> FeedbackDataset:
    """Figure 1's sequential collection with the generator updated every ``round_size`` trajectories.

    Round j draws ``round_size`` trajectories from π_j = ``next_policy(D)`` with D everything collected before the
    round, then labels them with ρ; this is the process of :func:`~clhf_exact.learning.feedback.collect_sequential` with a
    generator that only changes at round boundaries (``round_size = 1`` is that process itself), and it keeps the
    filtration of Appendix B: τ_k depends on earlier pairs only.
    """
    n_trajectories = check_positive_int("n_trajectories", n_trajectories, minimum=0)
    round_size = check_positive_int("round_size", round_size)
    dataset = FeedbackDataset.empty(mdp.horizon)
    while len(dataset) < n_trajectories:
        size = min(round_size, n_trajectories - len(dataset))
        dataset = dataset.extended(collect_iid(mdp, next_policy(dataset), costs, model, size, rng))
    return dataset


@dataclasses.dataclass(frozen=True)
class FailureFrequency:
    """Failures in R independent trials, with a two-sided Clopper–Pearson interval of level ``level``."""

    failures: int
    trials: int
    lower: float
    upper: float
    level: float

    @property
    def frequency(self) -> float:
        return self.failures / self.trials

    def __str__(self) -> str:
        return (
            f"{self.failures}/{self.trials} = {self.frequency:.3f} "
            f"(CP {100 * self.level:.0f}% [{self.lower:.3f}, {self.upper:.3f}])"
        )


def failure_frequency(failed: npt.ArrayLike, level: float = 0.95) -> FailureFrequency:
    """The frequency of ``failed`` (bool ``(R,)``, one entry per independent trial) with its Clopper–Pearson interval."""
    failed = np.asarray(failed, dtype=bool)
    if failed.ndim != 1 or failed.size == 0:
        raise ValueError(f"failed: expected a non-empty 1-D array of booleans, got shape {failed.shape}")
    level = check_delta(level, name="level")
    trials, failures = int(failed.size), int(failed.sum())
    tail = (1 - level) / 2
    lower = 0.0 if failures == 0 else float(beta_distribution.ppf(tail, failures, trials - failures + 1))
    upper = 1.0 if failures == trials else float(beta_distribution.ppf(1 - tail, failures + 1, trials - failures))
    return FailureFrequency(failures, trials, lower, upper, level)


__all__ = [
    "BoundConstants",
    "FailureFrequency",
    "closed_form_alpha",
    "closed_form_bound",
    "collect_in_rounds",
    "corrected_slope",
    "check_sizes",
    "cover_grid",
    "failure_frequency",
    "l2_radius",
    "label_driven_policy",
    "numeric_optimal_bound",
    "printed_special_case_bound",
    "tabular_log_covering_number",
    "theorem_1_rhs",
]
