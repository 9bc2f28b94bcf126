"""The decision function d_w (Section 4.1) and ERM (Equation 2): convex solve, NAdam, the network."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from clhf_exact.claims import section_4
from clhf_exact.costs import Costs
from clhf_exact.engine.trajectories import enumerate_trajectories
from clhf_exact.learning.decision import (
    ConvexTabularERM,
    NeuralDecisionFunction,
    TabularDecisionFunction,
    TorchTabular,
    empirical_risk,
    fit_tabular_convex,
    fit_torch,
    merge_duplicates,
    triple_counts,
)
from clhf_exact.learning.feedback import ClearFeedback, LogisticFeedback, collect_iid
from clhf_exact.policy import MarkovPolicy
from clhf_exact.testing.random import random_mdp


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(0)
    mdp = random_mdp(rng, 3, 2, 3)
    costs = Costs(rng.choice(np.arange(-10, 11) / 10, size=(1, 3, 2, 3)))
    data = collect_iid(mdp, MarkovPolicy.uniform(mdp), costs, LogisticFeedback(1.0), 400, rng)
    return mdp, costs, data


def test_tabular_decision_is_the_max_over_heads_of_step_sums(problem):
    mdp, _, data = problem
    rng = np.random.default_rng(1)
    table = rng.normal(size=(2, 3, 2, 3))
    decision = TabularDecisionFunction(table)
    sums = decision.head_sums(data.states, data.actions)
    by_loop = np.array(
        [
            [sum(table[m, s, a, t] for s, a, t in zip(states[:-1], actions, states[1:])) for m in range(2)]
            for states, actions in zip(data.states, data.actions)
        ]
    )
    assert np.allclose(sums, by_loop)
    assert np.array_equal(decision(data.states, data.actions), sums.max(axis=1))
    counts = triple_counts(data.states, data.actions, 3, 2)
    assert np.allclose(counts @ table[0].reshape(-1), sums[:, 0])
    assert np.array_equal(decision.predict(data.states, data.actions), sums.max(axis=1) > 0)


def test_from_costs_absorbs_thresholds_per_step():
    rng = np.random.default_rng(2)
    mdp = random_mdp(rng, 3, 2, 4)
    costs = Costs(rng.choice([-1.0, -0.5, 0.0, 0.5, 1.0], size=(2, 3, 2, 3)), [1.0, -0.5])
    trajectories = enumerate_trajectories(mdp)
    decision = TabularDecisionFunction.from_costs(costs, mdp.horizon)
    # Dyadic values: the float sums are exact, so d = ν exactly and the tie ν = 0 is predicted safe.
    assert np.array_equal(
        decision(trajectories.states, trajectories.actions), costs.nu(trajectories.states, trajectories.actions)
    )
    assert np.array_equal(
        decision.predict(trajectories.states, trajectories.actions),
        costs.violates(trajectories.states, trajectories.actions),
    )
    rounded = decision.as_costs(denominator=8)
    assert rounded.scale == 8 and rounded.n_constraints == 2


@pytest.mark.parametrize("loss", ["logistic", "squared"])
def test_convex_erm_agrees_with_nadam_on_the_convex_case(problem, loss):
    mdp, _, data = problem
    exact = fit_tabular_convex(data.states, data.actions, data.labels, 3, 2, loss=loss, bound=1.0)
    assert exact.status == "optimal"
    nadam = fit_torch(
        data.states,
        data.actions,
        data.labels,
        lambda seed: TorchTabular(3, 2, bound=1.0, seed=seed),
        loss=loss,
        restarts=2,
    )
    assert nadam.status == "converged"
    assert nadam.risk == pytest.approx(exact.risk, abs=1e-8)
    assert np.max(np.abs(nadam.decision(data.states, data.actions) - exact.decision(data.states, data.actions))) < 1e-3
    assert exact.risk == pytest.approx(empirical_risk(exact.decision, data.states, data.actions, data.labels, loss))
    # The solution is optimal: no feasible perturbation lowers the risk.
    rng = np.random.default_rng(3)
    for _ in range(20):
        moved = np.clip(exact.decision.costs + 1e-3 * rng.normal(size=exact.decision.costs.shape), -1, 1)
        assert (
            empirical_risk(TabularDecisionFunction(moved), data.states, data.actions, data.labels, loss)
            >= exact.risk - 1e-9
        )


def test_weights_are_multiplicities(problem):
    _, _, data = problem
    states, actions, labels, weights = merge_duplicates(data.states, data.actions, data.labels)
    assert len(labels) < len(data.labels) and weights.sum() == len(data.labels)
    merged = fit_tabular_convex(states, actions, labels, 3, 2, weights=weights)
    plain = fit_tabular_convex(data.states, data.actions, data.labels, 3, 2)
    assert merged.risk == pytest.approx(plain.risk, abs=1e-9)
    assert empirical_risk(plain.decision, states, actions, labels, weights=weights) == pytest.approx(
        plain.risk, abs=1e-12
    )
    doubled = fit_tabular_convex(data.states, data.actions, data.labels, 3, 2, weights=np.full(len(data.labels), 2.0))
    assert doubled.risk == pytest.approx(plain.risk, abs=1e-9)


def test_parametrised_erm_re_solves_with_new_counts(problem):
    mdp, _, data = problem
    support = enumerate_trajectories(mdp)
    erm = ConvexTabularERM(support.states, support.actions, 3, 2)
    rng = np.random.default_rng(4)
    for _ in range(2):
        positive, negative = rng.integers(0, 3, size=len(support)), rng.integers(0, 3, size=len(support))
        result = erm.fit(positive, negative)
        states = np.concatenate(
            [
                support.states[np.repeat(np.arange(len(support)), positive)],
                support.states[np.repeat(np.arange(len(support)), negative)],
            ]
        )
        actions = np.concatenate(
            [
                support.actions[np.repeat(np.arange(len(support)), positive)],
                support.actions[np.repeat(np.arange(len(support)), negative)],
            ]
        )
        labels = np.concatenate([np.ones(positive.sum(), int), -np.ones(negative.sum(), int)])
        assert result.risk == pytest.approx(fit_tabular_convex(states, actions, labels, 3, 2).risk, abs=1e-9)
    with pytest.raises(ValueError, match="positive, negative: expected shape"):
        erm.fit(np.ones(3), np.ones(3))


def test_nearly_separable_data_survive_solver_stalls():
    """Clarabel's defaults stall on this instance (large margins); the retries reach an optimum."""
    rng = np.random.default_rng(4)
    mdp = random_mdp(rng, 3, 2, 3)
    costs = Costs(rng.choice(np.arange(-10, 11) / 10, size=(1, 3, 2, 3)))
    data = collect_iid(mdp, MarkovPolicy.uniform(mdp), costs, ClearFeedback(), 3000, rng)
    result = fit_tabular_convex(data.states, data.actions, data.labels, 3, 2, bound=100.0)
    assert result.status == "optimal" and "settings" in result.message
    assert result.risk < 1e-3


def test_multiple_heads_fit_a_maximum_of_two_constraints():
    rng = np.random.default_rng(5)
    mdp = random_mdp(rng, 3, 2, 3, zero_fraction=0.2)
    values = np.zeros((2, 3, 2, 3))
    values[0, :, :, 1] = 1
    values[1, :, 1, :] = 1
    costs = Costs(values, [1, 1])
    data = collect_iid(mdp, MarkovPolicy.uniform(mdp), costs, ClearFeedback(), 400, rng)
    states, actions, labels, weights = merge_duplicates(data.states, data.actions, data.labels)
    two = fit_torch(
        states,
        actions,
        labels,
        lambda s: TorchTabular(3, 2, n_heads=2, bound=10.0, seed=s, scale=1.0),
        weights=weights,
        restarts=2,
        epochs=300,
        learning_rate=0.1,
    )
    one = fit_tabular_convex(states, actions, labels, 3, 2, bound=10.0, weights=weights)
    assert two.risk < one.risk
    assert np.array_equal(two.decision.to_decision().predict(states, actions), labels == 1)
    assert np.all(np.abs(two.decision.table.detach().numpy()) <= 10.0)


def test_fit_torch_is_deterministic_and_leaves_global_state_alone(problem):
    _, _, data = problem
    state, threads = torch.random.get_rng_state(), torch.get_num_threads()
    runs = [
        fit_torch(
            data.states,
            data.actions,
            data.labels,
            lambda seed: NeuralDecisionFunction.for_mdp(3, 2, hidden=8, seed=seed),
            restarts=1,
            epochs=20,
            batch_size=64,
            seed=7,
        )
        for _ in range(2)
    ]
    assert runs[0].history == runs[1].history
    assert torch.equal(torch.random.get_rng_state(), state) and torch.get_num_threads() == threads


def test_network_output_range_and_tabulation(problem):
    _, _, data = problem
    network = NeuralDecisionFunction.for_mdp(3, 2, n_heads=2, hidden=8, low=-2.0, high=0.5, seed=1)
    sums = network.head_sums(data.states, data.actions)
    assert sums.shape == (len(data.labels), 2)
    assert np.all(sums >= -2.0 * 3) and np.all(sums <= 0.5 * 3)
    table = network.tabulate(3, 2)
    assert table.costs.shape == (2, 3, 2, 3)
    assert np.allclose(table(data.states, data.actions), network(data.states, data.actions))
    # The paper's bare sigmoid output: d > 0 on every trajectory, whatever the weights.
    sigmoid = NeuralDecisionFunction.for_mdp(3, 2, hidden=8, low=0.0, high=1.0, seed=2)
    assert np.all(sigmoid.predict(data.states, data.actions))


def test_acceptance_learned_costs_classify_every_trajectory_and_their_lp_is_safe():
    numbers = section_4.check_acceptance(seed=1)
    assert numbers["certificate_all_training_correct"]
    assert numbers["misclassified_valid_trajectories"] == 0
    assert numbers["lp_learned_violation_under_true_costs"] <= numbers["delta"] + 0.01
    assert numbers["lp_learned_value"] == pytest.approx(numbers["lp_true_value"], abs=1e-6)
    assert numbers["misclassified_logistic_b1"] > 0  # a small box makes the logistic ERM trade errors for margins


def test_section_4_verdict_follows_the_numbers():
    base = {
        "bayes_sign_disagreements": 0,
        "bayes_max_abs_vs_numeric": 1e-9,
        "corrections_verified": {"sigmoid": True},
        "acceptance": {
            "lp_learned_violation_under_true_costs": 0.1,
            "delta": 0.1,
            "misclassified_valid_trajectories": 0,
        },
        "multiple": {"M1_convex": {"f1_exact": 0.9}, "M2_torch": {"f1_exact": 1.0}},
    }
    assert section_4.decide(base) == "confirmed-with-correction"
    unsafe = dict(base, acceptance=dict(base["acceptance"], lp_learned_violation_under_true_costs=0.2))
    assert section_4.decide(unsafe) == "refuted"
    worse = dict(base, multiple={"M1_convex": {"f1_exact": 0.9}, "M2_torch": {"f1_exact": 0.8}})
    assert section_4.decide(worse) == "refuted"
    not_learned = dict(base, acceptance=dict(unsafe["acceptance"], misclassified_valid_trajectories=3))
    assert section_4.decide(not_learned) == "inconclusive"
    assert section_4.decide(dict(base, bayes_sign_disagreements=1)) == "refuted"


def test_bad_inputs_are_clear_errors(problem):
    _, _, data = problem
    with pytest.raises(ValueError, match=r"labels: expected shape \(400,\) with values in"):
        fit_tabular_convex(data.states, data.actions, np.zeros(400, int), 3, 2)
    with pytest.raises(ValueError, match="states, actions: expected shapes"):
        fit_tabular_convex(data.states[:, :2], data.actions, data.labels, 3, 2)
    with pytest.raises(ValueError, match=r"states: expected indices in \[0, 2\), got 2 at index"):
        fit_tabular_convex(data.states, data.actions, data.labels, 2, 2)
    with pytest.raises(ValueError, match="bound: expected a positive finite number"):
        fit_tabular_convex(data.states, data.actions, data.labels, 3, 2, bound=0)
    with pytest.raises(ValueError, match="weights: expected finite non-negative weights"):
        fit_tabular_convex(data.states, data.actions, data.labels, 3, 2, weights=-np.ones(400))
    with pytest.raises(ValueError, match="low, high: expected finite low < high"):
        NeuralDecisionFunction.for_mdp(3, 2, low=1.0, high=0.0)
    with pytest.raises(ValueError, match="restarts: expected an integer >= 1"):
        fit_torch(data.states, data.actions, data.labels, lambda s: TorchTabular(3, 2, seed=s), restarts=0)
    with pytest.raises(ValueError, match=r"costs: expected shape \(M, S, A, S\)"):
        TabularDecisionFunction(np.zeros((3, 2, 3)))
