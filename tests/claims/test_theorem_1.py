"""Theorem 1: covering numbers, the bound and its α optimisation, the coverage experiment, the verdict."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clhf_exact.claims import theorem_1
from clhf_exact.engine.trajectories import enumerate_trajectories
from clhf_exact.experiments.coverage import coverage_experiment
from clhf_exact.learning.bounds import (
    BoundConstants,
    closed_form_alpha,
    closed_form_bound,
    collect_in_rounds,
    corrected_slope,
    cover_grid,
    failure_frequency,
    label_driven_policy,
    numeric_optimal_bound,
    printed_special_case_bound,
    tabular_log_covering_number,
    theorem_1_rhs,
)
from clhf_exact.learning.decision import fit_tabular_convex
from clhf_exact.learning.feedback import LogisticFeedback, collect_iid
from clhf_exact.learning.losses import LogisticLoss
from clhf_exact.policy import MarkovPolicy

SIZES = np.array([25, 50, 100, 200, 400, 800, 1600])


@pytest.fixture(scope="module")
def constants():
    return BoundConstants.for_tabular("logistic", 2, 1.0, 8, 0.1)


@pytest.mark.parametrize("alpha, cost_bound, horizon", [(0.3, 1.0, 2), (0.7, 2.0, 3), (5.0, 1.0, 2)])
def test_cover_grid_is_an_alpha_cover_of_the_decision_functions(alpha, cost_bound, horizon):
    grid = cover_grid(alpha, cost_bound, horizon)
    assert len(grid) == math.ceil(cost_bound * horizon / alpha)
    assert np.all(np.abs(grid) <= cost_bound)
    rng = np.random.default_rng(0)
    tables = rng.uniform(-cost_bound, cost_bound, size=(2000, 2))
    tables[:2] = [[cost_bound, -cost_bound], [-cost_bound, cost_bound]]
    nearest = grid[np.abs(tables[..., None] - grid).argmin(axis=-1)]
    # Two triples visited (k, H − k) times: d − d_α = k·e_1 + (H − k)·e_2, |d − d_α| ≤ H·|e|_∞ ≤ α.
    for k in range(horizon + 1):
        assert (
            np.max(np.abs(k * (tables[:, 0] - nearest[:, 0]) + (horizon - k) * (tables[:, 1] - nearest[:, 1])))
            <= alpha + 1e-12
        )
    assert tabular_log_covering_number(alpha, 2, cost_bound, horizon) == pytest.approx(2 * math.log(len(grid)))


def test_range_witnesses_for_the_printed_class():
    """ĉ ∈ [−H, H] gives d ∈ [−H², H²]; the proof's steps need d in the interval of Assumption 2."""
    numbers = theorem_1.check_ranges(horizon=2, log_odds=3.0)
    assert numbers["range_first_order_term_at_d_H2"] > 0  # Lemma 2's E[Y(d* − d)ℓ'(Yd*)] ≤ 0 fails
    assert (
        numbers["range_strong_convexity_min_gap_outside"]
        < 0
        <= numbers["range_strong_convexity_min_gap_inside"] + 1e-12
    )
    assert numbers["cover_table_distance_alpha_gives_d_distance"] == 2
    assert numbers["lemma_2_f_min"] < 0


def test_closed_form_alpha_optimum_matches_numerical_minimisation(constants):
    for slope in (constants.lipschitz, corrected_slope(constants)):
        closed = closed_form_bound(SIZES, constants, slope)
        relaxed, alphas = numeric_optimal_bound(SIZES, constants, slope, relaxed=True)
        valid = closed_form_alpha(SIZES, constants, slope) <= 2 * constants.cost_bound * constants.horizon
        assert valid[1:].all()
        assert np.allclose(closed[valid], relaxed[valid], rtol=1e-6)
        assert np.allclose(closed_form_alpha(SIZES, constants, slope)[valid], alphas[valid], rtol=2e-3)
        exact, _ = numeric_optimal_bound(SIZES, constants, slope)
        assert np.all(closed >= exact * (1 - 1e-9))  # the exact cover ⌈bH/α⌉ ≤ 2bH/α only helps
        # Each value is Theorem 1's right side at some α.
        for size, value, alpha in zip(SIZES[valid], closed[valid], closed_form_alpha(SIZES, constants, slope)[valid]):
            assert theorem_1_rhs([size], alpha, constants, slope=slope)[0] <= value + 1e-9


def test_printed_special_case_has_no_k_in_its_log_and_is_negative_here(constants):
    printed = printed_special_case_bound(SIZES, constants)
    assert np.allclose(printed * SIZES, printed[0] * SIZES[0])  # (const/K): the log term does not grow with K
    assert np.all(printed < 0)
    corrected = closed_form_bound(SIZES, constants) * SIZES
    assert np.all(np.diff(corrected[1:]) > 0)  # K × bound grows like log K


def test_failure_frequency_clopper_pearson():
    none = failure_frequency(np.zeros(40, bool))
    assert none.lower == 0.0 and none.upper == pytest.approx(1 - 0.025 ** (1 / 40))
    every = failure_frequency(np.ones(40, bool))
    assert every.upper == 1.0 and every.lower == pytest.approx(0.025 ** (1 / 40))
    some = failure_frequency(np.arange(20) < 5)
    assert some.lower < 0.25 < some.upper and some.frequency == 0.25
    with pytest.raises(ValueError, match="failed: expected a non-empty 1-D array"):
        failure_frequency(np.zeros((2, 2), bool))


def test_coverage_experiment_uses_the_exact_erm_and_bayes_decision():
    mdp, costs = theorem_1.instance()
    model = LogisticFeedback(1.0)
    result = coverage_experiment(mdp, costs, model, sizes=(30, 120), n_runs=3, policy=MarkovPolicy.uniform(mdp), seed=5)
    assert result.risk_gap.shape == (3, 2) and np.all(result.risk_gap >= -1e-7)  # d* ∈ ℋ, d̂ minimises over ℋ
    data = collect_iid(mdp, MarkovPolicy.uniform(mdp), costs, model, 120, np.random.default_rng([5, 0]))
    fit = fit_tabular_convex(data.states, data.actions, data.labels, 2, 2, bound=1.0)
    loss = LogisticLoss()
    d_star = loss.bayes_decision(model.trajectory_log_odds(data.states, data.actions, costs), 2.0)
    risk_star = np.mean(loss(data.labels * d_star))
    assert result.risk_gap[0, 1] == pytest.approx(risk_star - fit.risk, abs=1e-7)
    l2 = np.mean((fit.decision(data.states, data.actions) - d_star) ** 2)
    assert result.l2[0, 1] == pytest.approx(l2, abs=1e-4)
    assert np.array_equal(result.failures(np.inf), np.zeros((3, 2), bool))


def test_sequential_collection_adapts_to_labels():
    mdp, costs = theorem_1.instance()
    next_policy = label_driven_policy(mdp, strength=5.0)
    data = collect_in_rounds(mdp, costs, LogisticFeedback(1.0), 60, next_policy, np.random.default_rng(1), round_size=7)
    data.check_compatible(mdp, costs)
    assert len(data) == 60
    assert not np.allclose(next_policy(data).probs, 0.5)
    assert np.allclose(next_policy(data.__class__.empty(mdp.horizon)).probs, 0.5)


def _numbers(bound_scale: float) -> dict:
    numbers, curves = theorem_1.check_coverage(
        n_runs=12, sizes=(25, 100, 400), n_runs_squared=3, seed=0, bound_scale=bound_scale
    )
    numbers["algebra"] = theorem_1.check_special_case_algebra(curves["constants"])
    numbers.update(theorem_1.check_ranges())
    numbers["proof_steps"] = {
        name: theorem_1.proof_steps(BoundConstants.for_tabular(name, 2, 1.0, 8, 0.1))
        for name in ("logistic", "squared")
    }
    numbers.update(theorem_1.check_lemma_1_mean())
    numbers["trajectory_counts"] = theorem_1.trajectory_counts()
    numbers["corrections_verified"] = theorem_1._verified(numbers)
    return numbers


def test_theorem_1_holds_with_corrections_and_a_too_small_bound_is_refuted():
    numbers = _numbers(1.0)
    assert (
        numbers["iid"]["theorem_printed"]["failures"] == 0
        and numbers["sequential"]["theorem_corrected"]["failures"] == 0
    )
    assert numbers["iid"]["special_case_printed"]["frequency"] == 1.0
    assert all(numbers["corrections_verified"].values())
    assert theorem_1.decide(numbers) == "confirmed-with-correction"
    too_small = _numbers(1e-3)
    assert too_small["iid"]["theorem_printed"]["cp_lower"] > too_small["delta"]
    assert theorem_1.decide(too_small) == "refuted"


def test_theorem_1_is_inconclusive_when_failures_exceed_delta_within_the_interval():
    numbers = _numbers(1.0)
    borderline = {"failures": 2, "trials": 12, "frequency": 2 / 12, "cp_lower": 0.02, "cp_upper": 0.48}
    numbers["iid"] = dict(numbers["iid"], theorem_corrected=borderline)
    assert theorem_1.decide(numbers) == "inconclusive"


def test_bad_arguments_are_clear_errors(constants):
    with pytest.raises(ValueError, match="sizes: expected a non-empty 1-D array of integers"):
        theorem_1_rhs([0.5], 0.1, constants)
    with pytest.raises(ValueError, match="alpha: expected a positive finite number"):
        theorem_1_rhs([10], -1.0, constants)
    mdp, costs = theorem_1.instance()
    with pytest.raises(ValueError, match="policy, next_policy: expected exactly one of them"):
        coverage_experiment(mdp, costs, LogisticFeedback(1.0), n_runs=1)
    with pytest.raises(ValueError, match="sizes: expected increasing K values"):
        coverage_experiment(mdp, costs, LogisticFeedback(1.0), sizes=(50, 20), policy=MarkovPolicy.uniform(mdp))
    assert cover_grid(1.0, 1.0, 1).tolist() == [0.0]


@pytest.mark.parametrize("loss", ["logistic", "squared"])
def test_proof_steps_hold_tightly_and_catch_a_factor_of_two(loss):
    """σ is the largest strong-convexity modulus and L the smallest Lipschitz constant on [−B, B]: the bound's
    factor L²/σ made 2× smaller either way breaks Assumption 2, which the coverage experiment (slack ≥ 26×) cannot see."""
    constants = BoundConstants.for_tabular(loss, 2, 1.0, 8, 0.1)
    steps = theorem_1.proof_steps(constants)
    assert steps["holds"] and steps["tight"]
    assert steps["lambda_identity"]
    assert steps["hoeffding_ratio"] <= 1 and steps["hoeffding_slack"] > 1  # Hoeffding's step is loose, not wrong
    assert not theorem_1.proof_steps(constants, sigma_scale=2.0)["holds"]
    assert not theorem_1.proof_steps(constants, lipschitz_scale=1 / math.sqrt(2))["holds"]
    assert (
        theorem_1.proof_steps(constants, sigma_scale=0.5)["holds"]
        and not theorem_1.proof_steps(constants, sigma_scale=0.5)["tight"]
    )


def test_a_twice_too_optimistic_sigma_makes_the_verdict_inconclusive():
    numbers = _numbers(1.0)
    assert theorem_1.decide(numbers) == "confirmed-with-correction"
    numbers["proof_steps"] = dict(
        numbers["proof_steps"],
        logistic=theorem_1.proof_steps(BoundConstants.for_tabular("logistic", 2, 1.0, 8, 0.1), sigma_scale=2.0),
    )
    assert theorem_1.decide(numbers) == "inconclusive"


def test_special_case_bound_is_the_closed_form_and_vacuity_numbers_follow_from_it(constants):
    factor = constants.lipschitz**2 / constants.strong_convexity
    mine = theorem_1.special_case_bound(
        SIZES,
        factor,
        constants.lipschitz,
        constants.n_triples,
        2 * constants.cost_bound * constants.horizon,
        constants.delta,
    )
    assert np.allclose(mine, closed_form_bound(SIZES, constants), rtol=1e-12)
    numbers = theorem_1.vacuity()
    assert numbers["logistic_sigma_at_H"] == pytest.approx(math.exp(-50) / 2, rel=1e-12)
    squared = BoundConstants.for_tabular("squared", 50, 1.0, 3125, 0.1)
    needed = numbers["squared_K_needed_printed"]
    assert 2 * closed_form_bound([needed], squared)[0] / squared.strong_convexity <= 1.0
    assert 2 * closed_form_bound([needed - 1], squared)[0] / squared.strong_convexity > 1.0
    assert numbers["squared_K_needed_sharpened"] < needed / 100


def test_lemma_1_needs_the_conditional_mean():
    numbers = theorem_1.check_lemma_1_mean()
    assert numbers["lemma_1_psi_as_printed"] > numbers["lemma_1_hoeffding"] >= numbers["lemma_1_psi_centred"]
    # ψ(λ) + λμ = log E exp(λU) for any μ: only the proof's bounds on μ and ψ separately need μ = E[U].
    lam, (low, high) = numbers["lemma_1_lambda"], numbers["lemma_1_values"]
    for mu in (numbers["lemma_1_mean"], numbers["lemma_1_mu_as_printed"]):
        psi = math.log((math.exp(lam * (low - mu)) + math.exp(lam * (high - mu))) / 2)
        assert psi + lam * mu == pytest.approx(math.log((math.exp(lam * low) + math.exp(lam * high)) / 2))


def test_trajectory_counts_are_exact_and_below_the_power():
    rows = {row["name"]: row for row in theorem_1.trajectory_counts()}
    small = rows["Theorem 1 instance (S = A = H = 2)"]
    mdp, _ = theorem_1.instance()
    assert 10 ** small["log10_trajectories"] == pytest.approx(len(enumerate_trajectories(mdp).states))
    lake = rows["FrozenLake (H = 50)"]
    assert lake["triples"] == 3125 and lake["log10_trajectories"] < lake["log10_triples_power_H"]
