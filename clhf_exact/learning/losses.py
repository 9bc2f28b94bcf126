"""Margin losses ℓ(y d(τ)) for the empirical risk (Equation 2), their constants of Assumption 2, and d*.

Assumption 2 asks that ℓ be L-Lipschitz and σ-strongly convex over an interval [−B, B] in the paper's convention

    ℓ(x) − (x − x') ℓ'(x') − σ (x − x')² ≥ ℓ(x')   for all x, x' ∈ [−B, B],

so σ is *half* the usual modulus: by Taylor's theorem the left side minus ℓ(x') is ℓ''(ξ)(x − x')²/2, hence the
largest valid σ is min_{[−B, B]} ℓ'' / 2 (approached as x → x' at the minimiser of ℓ''). L = max_{[−B, B]} |ℓ'|.
The paper states B = H; Theorem 1's proof needs [−B, B] to contain the range of every decision function in ℋ
(see :mod:`clhf_exact.learning.bounds`), which is why every constant here takes the interval's half-width ``bound``.

The minimiser of the conditional risk, d*(τ) = argmin_{x ∈ [−B, B]} E[ℓ(Y x) | T = τ] (Theorem 1), depends on τ
only through ρ = ρ(+1 | τ); it is given in closed form from the log-odds log ρ − log(1 − ρ), which the feedback
models of :mod:`clhf_exact.learning.feedback` compute exactly (±inf for clear feedback).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt
from scipy.special import expit

from clhf_exact._validation import check_positive_number


def _log_odds(log_odds: npt.ArrayLike) -> np.ndarray:
    values = np.asarray(log_odds, dtype=float)
    if np.any(np.isnan(values)):
        raise ValueError("log_odds: expected numbers or ±inf (log ρ − log(1 − ρ)), got nan")
    return values


@dataclasses.dataclass(frozen=True)
class LogisticLoss:
    """ℓ(x) = log(1 + e^{−x}); ℓ'(x) = −1 / (1 + e^{x}); ℓ''(x) = s(x)(1 − s(x)) with s the logistic sigmoid."""

    name: str = "logistic"

    def __call__(self, margin: npt.ArrayLike) -> np.ndarray:
        return np.logaddexp(0.0, -np.asarray(margin, dtype=float))

    def derivative(self, margin: npt.ArrayLike) -> np.ndarray:
        return -expit(-np.asarray(margin, dtype=float))

    def second_derivative(self, margin: npt.ArrayLike) -> np.ndarray:
        margin = np.asarray(margin, dtype=float)
        # σ(m)·σ(−m), not σ(m)·(1 − σ(m)): past m ≈ 37 σ(m) rounds to 1 and the difference to 0, while e^{−m} is
        # still a normal float.
        return expit(margin) * expit(-margin)

    def lipschitz(self, bound: float) -> float:
        """L = |ℓ'(−B)| = 1 / (1 + e^{−B}): |ℓ'| decreases on ℝ."""
        bound = check_positive_number("bound", bound, "the B of [−B, B]")
        return 1.0 / (1.0 + math.exp(-bound))

    def strong_convexity(self, bound: float) -> float:
        """σ = ℓ''(B) / 2 = e^{−B} / (2 (1 + e^{−B})²): ℓ'' is even and smallest at the ends of [−B, B]."""
        bound = check_positive_number("bound", bound, "the B of [−B, B]")
        return math.exp(-bound) / (2.0 * (1.0 + math.exp(-bound)) ** 2)

    def bayes_decision(self, log_odds: npt.ArrayLike, bound: float) -> np.ndarray:
        """d* = clip(log ρ/(1 − ρ), −B, B), the shape of ``log_odds``.

        The conditional risk g(x) = ρ ℓ(x) + (1 − ρ) ℓ(−x) has g'(x) = s(x) − ρ, zero at x = logit ρ; g is
        strictly convex, so its minimiser over [−B, B] is that root clipped.
        """
        bound = check_positive_number("bound", bound, "the B of [−B, B]")
        return np.clip(_log_odds(log_odds), -bound, bound)


@dataclasses.dataclass(frozen=True)
class SquaredLoss:
    """ℓ(x) = (1 − x)²; ℓ'(x) = −2(1 − x); ℓ'' = 2."""

    name: str = "squared"

    def __call__(self, margin: npt.ArrayLike) -> np.ndarray:
        return (1.0 - np.asarray(margin, dtype=float)) ** 2

    def derivative(self, margin: npt.ArrayLike) -> np.ndarray:
        return -2.0 * (1.0 - np.asarray(margin, dtype=float))

    def second_derivative(self, margin: npt.ArrayLike) -> np.ndarray:
        return np.full(np.shape(margin), 2.0)

    def lipschitz(self, bound: float) -> float:
        """L = |ℓ'(−B)| = 2 (1 + B)."""
        return 2.0 * (1.0 + check_positive_number("bound", bound, "the B of [−B, B]"))

    def strong_convexity(self, bound: float) -> float:
        """σ = ℓ'' / 2 = 1, whatever B."""
        check_positive_number("bound", bound, "the B of [−B, B]")
        return 1.0

    def bayes_decision(self, log_odds: npt.ArrayLike, bound: float) -> np.ndarray:
        """d* = clip(2ρ − 1, −B, B) = clip(tanh(logit ρ / 2), −B, B), the shape of ``log_odds``.

        g(x) = ρ (1 − x)² + (1 − ρ)(1 + x)² has g'(x) = 2(x − (2ρ − 1)); 2ρ − 1 ∈ [−1, 1].
        """
        bound = check_positive_number("bound", bound, "the B of [−B, B]")
        return np.clip(np.tanh(_log_odds(log_odds) / 2.0), -bound, bound)


def conditional_risk(
    loss: str | LogisticLoss | SquaredLoss, x: npt.ArrayLike, prob_positive: npt.ArrayLike
) -> np.ndarray:
    """E[ℓ(Y x) | T = τ] = ρ ℓ(x) + (1 − ρ) ℓ(−x), broadcast over ``x`` and ``prob_positive`` (ρ = ρ(+1 | τ))."""
    loss = get_loss(loss)
    rho = np.asarray(prob_positive, dtype=float)
    if np.any((rho < 0) | (rho > 1)):
        raise ValueError("prob_positive: expected probabilities in [0, 1], got a value outside")
    return rho * loss(x) + (1.0 - rho) * loss(-np.asarray(x, dtype=float))


LOSSES: dict[str, LogisticLoss | SquaredLoss] = {"logistic": LogisticLoss(), "squared": SquaredLoss()}


def get_loss(loss: str | LogisticLoss | SquaredLoss) -> LogisticLoss | SquaredLoss:
    """A loss object from its name (``"logistic"``, ``"squared"``) or the object itself."""
    if isinstance(loss, (LogisticLoss, SquaredLoss)):
        return loss
    if not isinstance(loss, str) or loss not in LOSSES:
        raise ValueError(f"loss: expected one of {sorted(LOSSES)} or a loss object, got {loss!r}")
    return LOSSES[loss]


__all__ = ["LOSSES", "LogisticLoss", "SquaredLoss", "conditional_risk", "get_loss"]
