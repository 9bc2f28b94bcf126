"""Margin losses: derivatives, the constants L and σ of Assumption 2 (paper's convention), and d*."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from clhf_exact.learning.losses import LogisticLoss, SquaredLoss, conditional_risk, get_loss

LOSSES = (LogisticLoss(), SquaredLoss())
BOUNDS = (0.5, 2.0, 5.0)


@pytest.mark.parametrize("loss", LOSSES, ids=lambda loss: loss.name)
def test_derivatives_match_finite_differences(loss):
    x = np.linspace(-6, 6, 101)
    step = 1e-5
    assert np.allclose(loss.derivative(x), (loss(x + step) - loss(x - step)) / (2 * step), atol=1e-8)
    assert np.allclose(
        loss.second_derivative(x), (loss.derivative(x + step) - loss.derivative(x - step)) / (2 * step), atol=1e-7
    )


def test_logistic_second_derivative_keeps_its_relative_accuracy_in_the_tails():
    # ℓ''(m) = e^{−m} / (1 + e^{−m})², a normal float up to m ≈ 708; σ(m)(1 − σ(m)) rounds to 0 from m ≈ 37.
    margin = np.array([-700.0, -60.0, -40.0, 0.0, 40.0, 60.0, 700.0])
    exact = np.exp(-np.abs(margin)) / (1.0 + np.exp(-np.abs(margin))) ** 2
    np.testing.assert_allclose(LogisticLoss().second_derivative(margin), exact, rtol=1e-14, atol=0)


@pytest.mark.parametrize("loss", LOSSES, ids=lambda loss: loss.name)
@pytest.mark.parametrize("bound", BOUNDS)
def test_lipschitz_constant_is_the_largest_slope_on_the_interval(loss, bound):
    x = np.linspace(-bound, bound, 2001)
    slopes = np.abs(np.diff(loss(x)) / np.diff(x))
    assert slopes.max() <= loss.lipschitz(bound) + 1e-12
    assert np.abs(loss.derivative(x)).max() == pytest.approx(loss.lipschitz(bound), rel=1e-12)


@pytest.mark.parametrize("loss", LOSSES, ids=lambda loss: loss.name)
@pytest.mark.parametrize("bound", BOUNDS)
def test_strong_convexity_is_assumption_2_with_half_the_modulus_and_tight(loss, bound):
    grid = np.linspace(-bound, bound, 301)
    x, x_prime = np.meshgrid(grid, grid, indexing="ij")
    sigma = loss.strong_convexity(bound)
    gap = loss(x) - (x - x_prime) * loss.derivative(x_prime) - sigma * (x - x_prime) ** 2 - loss(x_prime)
    assert gap.min() >= -1e-12
    assert sigma == pytest.approx(loss.second_derivative(grid).min() / 2, rel=1e-12)
    # Tight: a slightly larger σ fails near the end of the interval, where ℓ'' is smallest.
    near = np.array([bound - 1e-3]), np.array([bound])
    larger = 1.01 * sigma
    assert (
        loss(near[0])
        - (near[0] - near[1]) * loss.derivative(near[1])
        - larger * (near[0] - near[1]) ** 2
        - loss(near[1])
    )[0] < 0


@pytest.mark.parametrize("loss", LOSSES, ids=lambda loss: loss.name)
@pytest.mark.parametrize("bound", BOUNDS)
def test_bayes_decision_minimises_the_conditional_risk(loss, bound):
    rng = np.random.default_rng(0)
    rho = np.concatenate([rng.random(20), [0.0, 0.5, 1.0]])
    with np.errstate(divide="ignore"):
        log_odds = np.log(rho) - np.log1p(-rho)
    d_star = loss.bayes_decision(log_odds, bound)
    for value, p in zip(d_star, rho):
        numeric = minimize_scalar(
            lambda t, p=p: float(conditional_risk(loss, t, p)),
            bounds=(-bound, bound),
            method="bounded",
            options={"xatol": 1e-11},
        ).x
        assert value == pytest.approx(numeric, abs=1e-6)
    assert np.all(np.sign(d_star) == np.sign(2 * rho - 1))


def test_bayes_decisions_in_closed_form():
    assert LogisticLoss().bayes_decision([np.inf, -np.inf, 1.5, 0.0], 2.0).tolist() == [2.0, -2.0, 1.5, 0.0]
    assert SquaredLoss().bayes_decision([np.inf, -np.inf, 0.0], 3.0).tolist() == [1.0, -1.0, 0.0]
    rho = 0.8
    assert SquaredLoss().bayes_decision(np.log(rho / (1 - rho)), 3.0) == pytest.approx(2 * rho - 1)


def test_constants_in_closed_form():
    assert LogisticLoss().lipschitz(3.0) == pytest.approx(1 / (1 + np.exp(-3)))
    assert LogisticLoss().strong_convexity(3.0) == pytest.approx(np.exp(-3) / (2 * (1 + np.exp(-3)) ** 2))
    assert SquaredLoss().lipschitz(3.0) == 8.0
    assert SquaredLoss().strong_convexity(3.0) == 1.0


def test_bad_arguments_are_clear_errors():
    for bad in (0, -1.0, float("inf"), True, "2"):
        with pytest.raises(ValueError, match="bound: expected a positive finite number"):
            LogisticLoss().lipschitz(bad)
    with pytest.raises(ValueError, match=r"loss: expected one of \['logistic', 'squared'\]"):
        get_loss("hinge")
    with pytest.raises(ValueError, match="log_odds: expected numbers"):
        LogisticLoss().bayes_decision([np.nan], 1.0)
    with pytest.raises(ValueError, match="prob_positive: expected probabilities in"):
        conditional_risk("logistic", 0.0, 1.5)
    assert get_loss("squared") is get_loss(get_loss("squared"))
