"""Feedback models, the Proposition 2 oracle, exact Assumption 1 checks, and Figure 1's data collection."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from scipy.special import expit

from clhf_exact.costs import Costs
from clhf_exact.engine.trajectories import enumerate_trajectories
from clhf_exact.learning.feedback import (
    AnnotatorMixture,
    ClearFeedback,
    FeedbackDataset,
    FlipFeedback,
    LogisticFeedback,
    PolicyFeedback,
    TrajectoryFeedback,
    check_assumption_1,
    check_assumption_1_on_values,
    collect_iid,
    collect_sequential,
    integer_margins,
    oracle,
    policy_nu,
    sample_trajectories,
)
from clhf_exact.policy import MarkovPolicy
from clhf_exact.testing.random import random_problem
from clhf_exact.theory.counterexamples import appendix_a_mdp

NU = np.array([-1.0, -0.3, 0.0, 0.2, 1.5])


def _costs_by_next_state(to_first, to_second) -> Costs:
    values = np.empty((1, 2, 2, 2), dtype=object)
    values[..., 0], values[..., 1] = Fraction(to_first), Fraction(to_second)
    return Costs(values)


def _within_four_standard_errors(labels: np.ndarray, rho: np.ndarray) -> None:
    n = labels.shape[0]
    frequency = (labels == 1).mean(axis=0)
    error = 4 * np.sqrt(rho * (1 - rho) / n) + 1e-12
    assert np.all(np.abs(frequency - rho) <= error), (frequency, rho)


def test_model_probabilities():
    np.testing.assert_array_equal(ClearFeedback().prob_positive(NU), [0, 0, 0, 1, 1])
    np.testing.assert_allclose(LogisticFeedback(2.0).prob_positive(NU), 1 / (1 + np.exp(-2.0 * NU)), rtol=1e-15)
    np.testing.assert_allclose(LogisticFeedback(2.0, shift=0.5).prob_positive(NU), expit(2.0 * (NU - 0.5)), rtol=1e-15)
    np.testing.assert_allclose(FlipFeedback(0.2).prob_positive(NU), [0.2, 0.2, 0.2, 0.8, 0.8], rtol=1e-15)
    mixture = AnnotatorMixture((ClearFeedback(), LogisticFeedback(1.0)), np.array([1.0, 3.0]))
    np.testing.assert_allclose(mixture.weights, [0.25, 0.75])
    np.testing.assert_allclose(mixture.prob_positive(NU), 0.25 * (NU > 0) + 0.75 * expit(NU), rtol=1e-14)
    # The oracle is I(2ρ − 1 > 0); ρ = 1/2 gives 0.
    np.testing.assert_array_equal(LogisticFeedback(3.0).oracle(NU), NU > 0)
    np.testing.assert_array_equal(FlipFeedback(0.8).oracle(NU), NU <= 0)
    assert not FlipFeedback(0.5).oracle(NU).any()
    assert LogisticFeedback(1.0).prob_positive(np.zeros((2, 3))).shape == (2, 3)


def test_log_odds_stay_exact_where_probabilities_saturate():
    logistic = LogisticFeedback(1.0)
    assert logistic.prob_positive(40.0) == logistic.prob_positive(41.0) == 1.0
    assert logistic.log_odds(41.0) > logistic.log_odds(40.0)
    # Three undecided annotators whose weights do not sum to 1 in floating point still say exactly 1/2.
    mixture = AnnotatorMixture(tuple(LogisticFeedback(b) for b in (1.0, 2.0, 3.0)), np.array([0.1, 0.2, 0.3]))
    assert mixture.weights.sum() != 1.0
    assert mixture.log_odds(0.0) == 0.0 and not mixture.oracle(0.0)
    assert mixture.log_odds(1e-6) > 0 and mixture.oracle(1e-6)
    assert ClearFeedback().log_odds(0.1) == np.inf and ClearFeedback().log_odds(0.0) == -np.inf


def test_sampling_frequencies_within_four_standard_errors():
    rng = np.random.default_rng(0)
    grid = np.broadcast_to(NU, (20_000, len(NU)))
    for model in (
        ClearFeedback(),
        LogisticFeedback(1.5),
        FlipFeedback(0.3),
        FlipFeedback(0.5),
        AnnotatorMixture((FlipFeedback(0.1), LogisticFeedback(4.0)), np.array([0.5, 0.5])),
    ):
        labels = model.sample(grid, rng)
        assert labels.dtype == np.int8 and set(np.unique(labels)) <= {-1, 1}
        _within_four_standard_errors(labels, model.prob_positive(NU))
    rho = np.array([0.0, 0.25, 0.9, 1.0])
    by_first_state = TrajectoryFeedback(lambda states, actions: rho[states[:, 0]])
    states = np.tile(np.arange(4), 20_000)[:, None].repeat(2, axis=1)
    labels = by_first_state.sample(states, np.zeros((len(states), 1), dtype=np.int64), rng)
    _within_four_standard_errors(labels.reshape(-1, 4), rho)


def test_oracle_on_trajectories():
    rng = np.random.default_rng(1)
    mdp, costs = random_problem(rng, max_states=3, max_actions=2, max_horizon=3)
    trajectories = enumerate_trajectories(mdp)
    states, actions = trajectories.states, trajectories.actions
    nu = costs.nu(states, actions)
    model = LogisticFeedback(2.0)
    np.testing.assert_array_equal(oracle(model, costs)(states, actions), nu > 0)
    np.testing.assert_array_equal(integer_margins(costs, states, actions) > 0, nu > 0)
    ends_in_zero = TrajectoryFeedback(lambda s, a: np.where(s[:, -1] == 0, 0.9, 0.1))
    np.testing.assert_array_equal(oracle(ends_in_zero)(states, actions), states[:, -1] == 0)
    np.testing.assert_array_equal(ends_in_zero.oracle(states, actions), states[:, -1] == 0)
    with pytest.raises(ValueError, match=r"costs: expected a Costs object for a model that reads ν\(τ\), got NoneType"):
        oracle(model)


def test_logistic_satisfies_assumption_1_by_both_methods():
    rng = np.random.default_rng(2)
    for _ in range(10):
        mdp, costs = random_problem(rng, max_states=3, max_actions=2, max_horizon=4)
        for model in (
            LogisticFeedback(0.7),
            AnnotatorMixture((LogisticFeedback(1.0), LogisticFeedback(5.0)), np.array([0.4, 0.6])),
        ):
            for method in ("nu-support", "enumeration"):
                result = check_assumption_1(model, mdp, costs, method=method)
                assert result.holds and result.oracle_exact and result.witness is None, result


def test_clear_feedback_violates_assumption_1_with_a_witness():
    """Appendix A's clear feedback is outside Assumption 1: ties among ν ≤ 0 and ρ = 0 at ν = 0."""
    mdp = appendix_a_mdp(Fraction(1, 2), horizon=2)
    costs = _costs_by_next_state(Fraction(-1, 2), 1)  # Proposition 3's c_1: ν ∈ {−1, 1/2, 2}
    result = check_assumption_1(ClearFeedback(), mdp, costs, method="enumeration")
    assert not result.holds and not result.order_holds and result.oracle_exact
    witness = result.witness
    assert witness.condition == "order" and witness.nu == (Fraction(1, 2), Fraction(2)) and witness.rho == (1.0, 1.0)
    # The witness trajectories really have those ν, exactly.
    assert [Fraction(int(m), costs.scale) for m in integer_margins(costs, witness.states, witness.actions)] == list(
        witness.nu
    )
    assert "but ν(τ) < ν(τ')" in str(witness)
    # At H = 1 (Appendix A's own setting) ν takes one negative and one positive value, and clear feedback fits.
    assert check_assumption_1(ClearFeedback(), appendix_a_mdp(Fraction(1, 2), horizon=1), costs).holds
    # With a tie ν = 0 on a valid trajectory the one-half condition fails too.
    tied = _costs_by_next_state(0, 1)
    at_zero = check_assumption_1(ClearFeedback(), appendix_a_mdp(Fraction(1, 2), horizon=1), tied)
    assert not at_zero.one_half_holds and at_zero.one_half_witness.nu == (Fraction(0),)
    assert "ν(τ) = 0 but ρ(+1|τ) ≠ 1/2" in str(at_zero.one_half_witness)


def test_flip_feedback_and_trajectory_feedback_against_assumption_1():
    mdp = appendix_a_mdp(Fraction(1, 2), horizon=2)
    costs = _costs_by_next_state(Fraction(-1, 2), 1)
    wrong_way = check_assumption_1(FlipFeedback(0.8), mdp, costs)
    assert not wrong_way.holds and not wrong_way.oracle_exact
    assert wrong_way.order_witness.rho[0] > wrong_way.order_witness.rho[1]
    noisy = check_assumption_1(FlipFeedback(0.2), mdp, costs)
    assert not noisy.order_holds and noisy.one_half_holds and noisy.oracle_exact
    trajectory_model = TrajectoryFeedback(lambda s, a: np.where(a[:, 0] == 0, 0.9, expit(costs.nu(s, a))))
    result = check_assumption_1(trajectory_model, mdp, costs)
    assert result.method == "enumeration" and not result.holds and not result.oracle_exact
    with pytest.raises(ValueError, match=r"method: 'nu-support' needs a model that depends on τ only through ν\(τ\)"):
        check_assumption_1(trajectory_model, mdp, costs, method="nu-support")


def test_assumption_1_holds_vacuously_when_nu_is_never_zero():
    """A biased annotator satisfies Assumption 1 when ν ≠ 0 everywhere, yet its oracle is not I(ν > 0)."""
    costs = _costs_by_next_state(Fraction(-1, 2), Fraction(1, 2))
    result = check_assumption_1(LogisticFeedback(4.0, shift=-0.75), appendix_a_mdp(Fraction(1, 2), horizon=1), costs)
    assert result.holds and not result.zero_attained and not result.oracle_exact
    assert result.oracle_witness.nu == (Fraction(-1, 2),)


def test_assumption_1_restricted_to_a_policy_support():
    mdp = appendix_a_mdp(Fraction(1, 2), horizon=2)
    costs = _costs_by_next_state(Fraction(-1, 2), 1)
    always_a1 = MarkovPolicy(np.tile([1.0, 0.0], (2, 2, 1)))  # only ν = −1 is reachable
    for method in ("nu-support", "enumeration"):
        assert check_assumption_1(ClearFeedback(), mdp, costs, policy=always_a1, method=method).holds


def test_assumption_1_on_values_is_exact():
    assert check_assumption_1_on_values(LogisticFeedback(1.0), [Fraction(-1, 3), 0, Fraction(1, 3)]).holds
    ties = check_assumption_1_on_values(ClearFeedback(), [Fraction(-1), 0, Fraction(2)])
    assert not ties.holds and ties.zero_attained and ties.witness.nu == (Fraction(-1), Fraction(0))


def test_policy_feedback_decides_ties_exactly():
    """Proposition 4's construction: π(a_2 | s_1) = 1 has v_{c_1} = 0 exactly (in floats it need not be)."""
    mdp = appendix_a_mdp(Fraction(1, 2), horizon=1)
    costs = _costs_by_next_state(-1, Fraction(1, 3))
    policy = MarkovPolicy(np.array([[[0.0, 1.0], [0.5, 0.5]]]))
    assert policy_nu(mdp, policy, costs) == 0
    feedback = PolicyFeedback(LogisticFeedback(2.0))
    assert feedback.prob_positive(mdp, policy, costs) == 0.5 and not feedback.oracle(mdp, policy, costs)
    # Rows such as (0.9, 0.1) sum to 1 only up to rounding; they are normalised exactly.
    almost = MarkovPolicy(np.array([[[0.9, 0.1], [0.5, 0.5]]]))
    constant = _costs_by_next_state(Fraction(1, 2), Fraction(1, 2))
    assert policy_nu(mdp, almost, constant) == Fraction(1, 2)
    assert policy_nu(mdp, almost, constant, exact=False) == pytest.approx(0.5, abs=1e-15)
    # (1 − p)/2 = 0.35 is read as 7/20, as costs are read, so the tie survives at p = 0.3 too.
    at_03 = Costs(np.array([[[[-1.0, 0.7 / 1.3]] * 2] * 2]))
    assert policy_nu(appendix_a_mdp(Fraction(3, 10), horizon=1), policy, at_03) == 0
    labels = feedback.sample(mdp, policy, costs, np.random.default_rng(3), size=10_000)
    _within_four_standard_errors(labels[:, None], np.array([0.5]))


def test_sampled_trajectories_follow_the_exact_distribution():
    rng = np.random.default_rng(4)
    mdp, costs = random_problem(rng, max_states=3, max_actions=2, max_horizon=3)
    policy = MarkovPolicy(rng.dirichlet(np.ones(mdp.n_actions), size=(mdp.horizon, mdp.n_states)))
    sample = sample_trajectories(mdp, policy, 40_000, rng)
    dataset = FeedbackDataset(
        sample.states, sample.actions, np.ones(len(sample), np.int8), costs.nu(sample.states, sample.actions)
    )
    dataset.check_compatible(mdp, costs)  # every sampled trajectory is valid
    everything = enumerate_trajectories(mdp)
    exact = everything.probabilities(mdp, policy)
    rows = np.concatenate([everything.states, everything.actions], axis=1)
    drawn = np.concatenate([sample.states, sample.actions], axis=1)
    index = {tuple(row): k for k, row in enumerate(rows)}
    counts = np.bincount([index[tuple(row)] for row in drawn], minlength=len(rows))
    frequency = counts / len(drawn)
    assert np.all(np.abs(frequency - exact) <= 4 * np.sqrt(exact * (1 - exact) / len(drawn)) + 1e-12)
    again = sample_trajectories(mdp, policy, 5, np.random.default_rng(9))
    np.testing.assert_array_equal(again.states, sample_trajectories(mdp, policy, 5, np.random.default_rng(9)).states)


@pytest.mark.parametrize("constraints", ["one", "two_holes"])
def test_a_lattice_policy_samples_what_it_prescribes(constraints):
    # The DUAL optimum on the cost lattice (what solve_chance_constrained returns at scale) is a LatticePolicy:
    # sampling reads its mixed rows per history, each equal to action_probabilities at that (h, s, C_h), and the
    # sampled violation frequency is the exact P(ν(T) > 0) within four standard errors.
    from clhf_exact.engine.evaluation import violation_probability
    from clhf_exact.engine.lattice import cost_lattice
    from clhf_exact.envs.lakes import lake
    from clhf_exact.solvers.lattice_dual import solve_dual

    instance = lake(5, constraints=constraints, horizon=12, safe_cost=Fraction(-1, 50), delta=0.05)
    mdp, costs = instance.mdp, instance.costs
    lattice = cost_lattice(mdp, costs)
    policy = solve_dual(lattice, 0.05).policy
    rng = np.random.default_rng(11)
    sample = sample_trajectories(mdp, policy, 20_000, rng)
    cumulative = np.zeros((len(sample), costs.n_constraints), dtype=np.int64)
    for h in range(mdp.horizon):
        s = sample.states[:, h]
        rows = policy.histories_probabilities(h, s, cumulative)
        for k in range(0, len(sample), 101):
            C = [Fraction(int(x), costs.scale) for x in cumulative[k]]
            np.testing.assert_array_equal(rows[k], policy.action_probabilities(h, int(s[k]), C if len(C) > 1 else C[0]))
        assert np.all(rows[np.arange(len(sample)), sample.actions[:, h]] > 0)
        cumulative += costs.integer_values[:, s, sample.actions[:, h], sample.states[:, h + 1]].T
    frequency = float(np.mean(costs.nu(sample.states, sample.actions) > 0))
    exact = violation_probability(mdp, policy, costs)
    assert 0 < exact < 1
    assert abs(frequency - exact) <= 4 * np.sqrt(exact * (1 - exact) / len(sample))


def test_collect_iid_labels_and_nu():
    rng = np.random.default_rng(5)
    mdp, costs = random_problem(rng, max_states=3, max_actions=2, max_horizon=4)
    dataset = collect_iid(mdp, MarkovPolicy.uniform(mdp), costs, ClearFeedback(), 200, rng)
    assert len(dataset) == 200 and dataset.horizon == mdp.horizon
    dataset.check_compatible(mdp, costs)
    np.testing.assert_array_equal(dataset.labels == 1, dataset.nu > 0)  # clear feedback is noiseless
    assert len(collect_iid(mdp, MarkovPolicy.uniform(mdp), costs, ClearFeedback(), 0, rng)) == 0


def test_collect_sequential_uses_the_past():
    """Figure 1: the k-th policy is chosen from all earlier trajectories and labels."""
    rng = np.random.default_rng(6)
    mdp = appendix_a_mdp(Fraction(1, 2), horizon=2)
    costs = _costs_by_next_state(Fraction(-1, 2), 1)
    seen = []

    def next_policy(dataset):
        seen.append(dataset)
        action = int(np.sum(dataset.labels == 1)) % 2  # switch action after every positive label
        return MarkovPolicy.deterministic(np.full((mdp.horizon, mdp.n_states), action), mdp.n_actions)

    dataset = collect_sequential(mdp, costs, FlipFeedback(0.3), 60, next_policy, rng)
    assert [len(d) for d in seen] == list(range(60))
    for k, prefix in enumerate(seen):
        np.testing.assert_array_equal(prefix.states, dataset.states[:k])
        np.testing.assert_array_equal(prefix.labels, dataset.labels[:k])
        assert np.all(dataset.actions[k] == np.sum(dataset.labels[:k] == 1) % 2)
    assert 0 < np.sum(dataset.labels == 1) < 60 and len(np.unique(dataset.actions[:, 0])) == 2
    dataset.check_compatible(mdp, costs)


def test_dataset_round_trip(tmp_path):
    rng = np.random.default_rng(7)
    mdp, costs = random_problem(rng, max_states=3, max_actions=2, max_horizon=3)
    dataset = collect_iid(mdp, MarkovPolicy.uniform(mdp), costs, LogisticFeedback(2.0), 50, rng)
    written = dataset.save(tmp_path / "feedback")
    assert written.name == "feedback.npz"
    loaded = FeedbackDataset.load(written)
    for name in ("states", "actions", "labels", "nu"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(dataset, name))
        assert getattr(loaded, name).dtype == getattr(dataset, name).dtype
    loaded.check_compatible(mdp, costs)
    np.savez(tmp_path / "other.npz", states=dataset.states)
    with pytest.raises(
        ValueError, match=r"path: expected a FeedbackDataset file .*missing \['actions', 'format', 'labels', 'nu'\]"
    ):
        FeedbackDataset.load(tmp_path / "other.npz")
    empty = FeedbackDataset.empty(3)
    assert len(empty.extended(empty)) == 0 and empty.states.shape == (0, 4)


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match=r"beta: expected a finite number > 0, got 0"):
        LogisticFeedback(0)
    with pytest.raises(ValueError, match=r"shift: expected a finite number, got inf"):
        LogisticFeedback(1.0, shift=float("inf"))
    with pytest.raises(ValueError, match=r"epsilon: expected a number in \[0, 1\], got 1\.5"):
        FlipFeedback(1.5)
    with pytest.raises(ValueError, match=r"weights: expected positive weights, got \[1\.0, -1\.0\]"):
        AnnotatorMixture((ClearFeedback(), ClearFeedback()), np.array([1.0, -1.0]))
    with pytest.raises(ValueError, match=r"weights: expected shape \(2,\), got \(3,\)"):
        AnnotatorMixture((ClearFeedback(), ClearFeedback()), np.ones(3))
    with pytest.raises(ValueError, match=r"models\[0\]: expected a NuFeedback model .*got TrajectoryFeedback"):
        AnnotatorMixture((TrajectoryFeedback(lambda s, a: np.zeros(len(s))),), np.ones(1))
    with pytest.raises(ValueError, match=r"nu: expected finite values, got nan at index \(0,\)"):
        ClearFeedback().prob_positive([np.nan])
    with pytest.raises(ValueError, match=r"rng: expected a numpy.random.Generator"):
        ClearFeedback().sample(NU, np.random.RandomState(0))
    with pytest.raises(ValueError, match=r"function: expected probabilities in \[0, 1\], got 1\.5"):
        TrajectoryFeedback(lambda s, a: np.full(len(s), 1.5)).prob_positive(
            np.zeros((2, 2), int), np.zeros((2, 1), int)
        )
    with pytest.raises(ValueError, match=r"function: expected ρ\(\+1 \| τ\) of shape \(2,\), got \(3,\)"):
        TrajectoryFeedback(lambda s, a: np.zeros(3)).prob_positive(np.zeros((2, 2), int), np.zeros((2, 1), int))
    states, actions = np.zeros((2, 3), int), np.zeros((2, 2), int)
    with pytest.raises(ValueError, match=r"labels: expected values in \{-1, \+1\}, got 0"):
        FeedbackDataset(states, actions, np.array([1, 0]), np.zeros(2))
    with pytest.raises(ValueError, match=r"actions: expected shape \(K, H\) = \(2, 2\), got \(2, 3\)"):
        FeedbackDataset(states, np.zeros((2, 3), int), np.ones(2, int), np.zeros(2))
    with pytest.raises(ValueError, match=r"states: expected an integer array, got dtype float64"):
        FeedbackDataset(states.astype(float), actions, np.ones(2, int), np.zeros(2))
    mdp = appendix_a_mdp(Fraction(1, 2), horizon=2)
    with pytest.raises(ValueError, match=r"dataset: trajectory 0 is not valid in this MDP"):
        FeedbackDataset(np.array([[1, 0, 0]]), np.zeros((1, 2), int), np.ones(1, int), np.zeros(1)).check_compatible(
            mdp
        )
    with pytest.raises(ValueError, match=r"n_trajectories: expected an integer >= 0, got -1"):
        sample_trajectories(mdp, MarkovPolicy.uniform(mdp), -1, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"next_policy: expected a callable dataset -> policy, got int"):
        collect_sequential(mdp, _costs_by_next_state(0, 1), ClearFeedback(), 3, 5, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"method: expected 'auto', 'enumeration' or 'nu-support', got 'fast'"):
        check_assumption_1(ClearFeedback(), mdp, _costs_by_next_state(0, 1), method="fast")
