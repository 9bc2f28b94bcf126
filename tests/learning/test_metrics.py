"""Precision, recall, F1 on samples and exactly under P^π; misclassified trajectories; L_2 and cost errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clhf_exact.costs import Costs
from clhf_exact.engine.trajectories import enumerate_trajectories
from clhf_exact.learning.decision import TabularDecisionFunction
from clhf_exact.learning.feedback import sample_trajectories
from clhf_exact.learning.metrics import (
    classification_metrics,
    exact_l2_error,
    exact_metrics,
    exact_metrics_by_enumeration,
    heldout_metrics,
    l2_error,
    misclassified_trajectories,
    recovered_cost_error,
)
from clhf_exact.policy import MarkovPolicy
from clhf_exact.testing.random import random_mdp

DYADIC = np.array([-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0])


def _instance(seed, n_constraints=1, n_heads=1):
    rng = np.random.default_rng(seed)
    mdp = random_mdp(rng, 3, 2, 3)
    costs = Costs(rng.choice(DYADIC, size=(n_constraints, 3, 2, 3)), rng.choice([-0.5, 0.0, 0.5], size=n_constraints))
    learned = TabularDecisionFunction(rng.choice(DYADIC, size=(n_heads, 3, 2, 3)))
    policy = MarkovPolicy(rng.dirichlet(np.ones(2), size=(3, 3)))
    return mdp, costs, learned, policy


def test_confusion_table_and_conventions():
    table = classification_metrics([1, 1, 0, 0, 1], [1, 0, 1, 0, 1])
    assert (table.true_positive, table.false_positive, table.false_negative, table.true_negative) == (2, 1, 1, 1)
    assert table.precision == pytest.approx(2 / 3) and table.recall == pytest.approx(2 / 3)
    assert table.f1 == pytest.approx(2 / 3) and table.accuracy == pytest.approx(0.6)
    nothing = classification_metrics([False, False], [False, False])
    assert math.isnan(nothing.precision) and math.isnan(nothing.recall) and nothing.f1 == 1.0
    weighted = classification_metrics([True, False], [True, True], weights=[3.0, 1.0])
    assert weighted.recall == pytest.approx(0.75)
    with pytest.raises(ValueError, match="predicted, actual: expected two arrays of the same shape"):
        classification_metrics([True], [True, False])
    with pytest.raises(ValueError, match="weights: expected finite non-negative weights"):
        classification_metrics([True], [True], weights=[-1.0])


@pytest.mark.parametrize("seed, n_constraints, n_heads", [(0, 1, 1), (1, 1, 2), (2, 2, 1), (3, 2, 2)])
def test_exact_metrics_equal_enumeration(seed, n_constraints, n_heads):
    mdp, costs, learned, policy = _instance(seed, n_constraints, n_heads)
    engine = exact_metrics(mdp, policy, learned, costs)
    brute = exact_metrics_by_enumeration(mdp, policy, learned, costs)
    for name in ("true_positive", "false_positive", "false_negative", "true_negative"):
        assert getattr(engine, name) == pytest.approx(getattr(brute, name), abs=1e-12)
    assert engine.total == pytest.approx(1.0)


def test_heldout_metrics_estimate_the_exact_ones():
    mdp, costs, learned, policy = _instance(4)
    exact = exact_metrics(mdp, policy, learned, costs)
    sample = sample_trajectories(mdp, policy, 20_000, np.random.default_rng(5))
    estimate = heldout_metrics(learned, sample.states, sample.actions, costs)
    assert estimate.true_positive / estimate.total == pytest.approx(exact.true_positive, abs=0.02)
    assert estimate.false_negative / estimate.total == pytest.approx(exact.false_negative, abs=0.02)


def test_true_costs_are_never_misclassified_and_wrong_ones_are_found():
    mdp, costs, _, _ = _instance(6)
    truth = TabularDecisionFunction.from_costs(costs, mdp.horizon)
    # θ/H = −1/6 is off every decimal grid: rounded, the ties ν = 0 flip; read exactly, nothing is misclassified.
    assert costs.thresholds[0] / mdp.horizon == pytest.approx(-1 / 6)
    assert len(misclassified_trajectories(mdp, truth, costs)) > 0
    assert len(misclassified_trajectories(mdp, truth, costs, denominator=None)) == 0
    flipped = TabularDecisionFunction(-truth.costs)
    wrong = misclassified_trajectories(mdp, flipped, costs, denominator=None)
    trajectories = enumerate_trajectories(mdp)
    nu = costs.nu(trajectories.states, trajectories.actions)
    assert len(wrong) == int(np.sum(nu != 0))  # −ν > 0 ⟺ ν < 0: only the ties ν = 0 agree


def test_l2_errors():
    mdp, costs, learned, policy = _instance(7)
    trajectories = enumerate_trajectories(mdp)
    states, actions = trajectories.states, trajectories.actions
    reference = lambda s, a: costs.nu(s, a)  # noqa: E731
    probabilities = trajectories.probabilities(mdp, policy)
    expected = probabilities @ (learned(states, actions) - costs.nu(states, actions)) ** 2
    assert exact_l2_error(mdp, policy, learned, reference) == pytest.approx(expected)
    assert l2_error(learned, costs.nu(states, actions), states, actions) == pytest.approx(
        np.mean((learned(states, actions) - costs.nu(states, actions)) ** 2)
    )
    with pytest.raises(ValueError, match="reference: expected d"):
        l2_error(learned, np.zeros(2), states, actions)


def test_recovered_cost_error_matches_heads_and_scales():
    mdp, costs, _, _ = _instance(8, n_constraints=2)
    truth = TabularDecisionFunction.from_costs(costs, mdp.horizon).costs
    swapped = TabularDecisionFunction(np.stack([3.0 * truth[1], 3.0 * truth[0], np.zeros_like(truth[0])]))
    error = recovered_cost_error(swapped, costs, mdp.horizon, mask=mdp.valid, fit_scale=True)
    assert error.head.tolist() == [1, 0]
    assert np.allclose(error.scale, 1 / 3) and np.allclose(error.max_abs, 0.0)
    unscaled = recovered_cost_error(swapped, costs, mdp.horizon)
    assert np.all(unscaled.max_abs > 0) and unscaled.n_triples == truth[0].size
    with pytest.raises(ValueError, match="mask: expected a non-empty bool array"):
        recovered_cost_error(swapped, costs, mdp.horizon, mask=np.zeros((3, 2, 3), bool))
