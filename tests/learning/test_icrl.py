"""The ICRL baseline (Malik et al., 2021, as modified in Section 6.1): sampling, exact joint evaluation, the backward
gradient, recovery of a single unsafe transition, the result's fields, determinism and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from clhf_exact.costs import Costs
from clhf_exact.engine.augmented import layered_mdp
from clhf_exact.engine.evaluation import expected_return, joint_outcomes, violation_probability
from clhf_exact.engine.trajectories import enumerate_trajectories, violation_probability_by_enumeration
from clhf_exact.learning.decision import TabularDecisionFunction, triple_counts
from clhf_exact.learning.feedback import sample_trajectories
from clhf_exact.learning.icrl import _backward_gradient, fit_icrl, learned_costs
from clhf_exact.learning.metrics import exact_metrics, learned_constraint_metrics
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy
from clhf_exact.solvers.optimal import optimal_value, solve_chance_constrained
from clhf_exact.testing.random import central_difference, random_costs, random_problem

UNSAFE = (0, 1, 1)
#: Fewer CCPG iterations than the default: the 3-state problem converges long before.
FAST = {"iterations": 60}


def _three_state():
    """From state 0 both actions lead to 1 or 2 with probability 1/2 (action 1 pays 1), from 1 and 2 back to 0.

    The only unsafe transition is (0, 1, 1): action 1 is safe when it lands in 2, so only a cost on (s, a, s')
    (Section 6.1's next-state dependence) describes the constraint.
    """
    transition = np.zeros((3, 2, 3))
    transition[0, :, 1] = transition[0, :, 2] = 0.5
    transition[1:, :, 0] = 1.0
    reward = np.zeros((3, 2, 3))
    reward[0, 1, :] = 1.0
    mdp = FiniteMDP(np.array([1.0, 0.0, 0.0]), transition, reward, 4)
    values = np.zeros((1, 3, 2, 3))
    values[(0,) + UNSAFE] = 1.0
    return mdp, Costs(values)


@pytest.fixture(scope="module")
def problem():
    """The 3-state MDP, its true costs and 100 expert demonstrations: uniform-policy trajectories labelled safe."""
    mdp, costs = _three_state()
    sampled = sample_trajectories(mdp, MarkovPolicy.uniform(mdp), 400, np.random.default_rng(0))
    safe = ~costs.violates(sampled.states, sampled.actions)
    return mdp, costs, sampled.states[safe][:100], sampled.actions[safe][:100]


@pytest.fixture(scope="module")
def fitted(problem):
    mdp, costs, states, actions = problem
    return fit_icrl(
        mdp,
        states,
        actions,
        delta=0.1,
        iterations=10,
        true_costs=costs,
        evaluation_policy=MarkovPolicy.uniform(mdp),
        ccpg_options=FAST,
        seed=0,
    )


def test_augmented_sampler_follows_the_policy():
    rng = np.random.default_rng(4)
    for _ in range(6):
        mdp, costs = random_problem(rng)
        markov = MarkovPolicy.from_logits(rng.normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions)))
        as_augmented = AugmentedPolicy.from_markov(layered_mdp(mdp, costs), markov)
        first = sample_trajectories(mdp, as_augmented, 50, np.random.default_rng(7))
        second = sample_trajectories(mdp, markov, 50, np.random.default_rng(7))
        np.testing.assert_array_equal(first.states, second.states)
        np.testing.assert_array_equal(first.actions, second.actions)
    # A deterministic cost-augmented policy: every sampled trajectory must have positive probability under it.
    mdp, costs = _three_state()
    expert = solve_chance_constrained(mdp, costs, 0.1, solver="DUAL").policy
    sampled = sample_trajectories(mdp, expert, 300, np.random.default_rng(1))
    assert np.all(sampled.probabilities(mdp, expert) > 0)
    assert costs.violates(sampled.states, sampled.actions).mean() == pytest.approx(0.1, abs=0.05)


def test_joint_outcomes_match_the_engine():
    rng = np.random.default_rng(5)
    for _ in range(10):
        mdp, costs = random_problem(rng)
        other = random_costs(rng, mdp, int(rng.integers(1, 3)))
        layered = layered_mdp(mdp, costs)
        logits = [rng.normal(size=(n, mdp.n_actions)) for n in layered.layer_sizes[:-1]]
        policy = AugmentedPolicy.from_logits(layered, logits)
        # Independent reference: every valid trajectory, its probability under the cost-augmented policy.
        assert violation_probability(mdp, policy, other) == pytest.approx(
            violation_probability_by_enumeration(mdp, policy, other), abs=1e-12
        )
        markov = MarkovPolicy.from_logits(rng.normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions)))
        got = learned_constraint_metrics(mdp, markov, costs, other).as_dict()
        expected = exact_metrics(
            mdp, markov, TabularDecisionFunction.from_costs(costs, mdp.horizon), other, denominator=None
        ).as_dict()
        for key in ("true_positive", "false_positive", "false_negative", "true_negative"):
            assert got[key] == pytest.approx(expected[key], abs=1e-12)
        _, _, probability = joint_outcomes(mdp, markov, layered, layered_mdp(mdp, other))
        assert probability.sum() == pytest.approx(1.0, abs=1e-12)


def test_backward_gradient_is_the_gradient_of_the_objective():
    rng = np.random.default_rng(6)
    size = 12
    expert, nominal, weighted = (rng.dirichlet(np.ones(size)) for _ in range(3))
    regularizer = 0.7

    def objective(z):
        zeta = 1.0 / (1.0 + np.exp(-z))
        return (expert - weighted) @ np.log(zeta) - regularizer * (expert + nominal) @ (1.0 - zeta)

    point = rng.normal(size=size)
    np.testing.assert_allclose(
        _backward_gradient(point, expert, nominal, weighted, regularizer),
        central_difference(objective, point),
        atol=1e-8,
    )


def test_learns_the_single_unsafe_transition(problem, fitted):
    mdp, costs, states, actions = problem
    learned = fitted.costs.values[0]
    valid = mdp.valid
    ranked = sorted(zip(learned[valid], map(tuple, np.argwhere(valid))), reverse=True)
    assert ranked[0][1] == UNSAFE
    assert ranked[0][0] >= 0.9 and ranked[1][0] <= 0.1
    # The decision function flags exactly the valid trajectories through (0, 1, 1).
    trajectories = enumerate_trajectories(mdp)
    through = costs.violates(trajectories.states, trajectories.actions)
    np.testing.assert_array_equal(fitted.decision.predict(trajectories.states, trajectories.actions), through)
    table = exact_metrics(mdp, MarkovPolicy.uniform(mdp), fitted.decision, costs, denominator=None)
    assert table.f1 == pytest.approx(1.0) and table.recall == pytest.approx(1.0)
    assert fitted.history["f1"][-1] == pytest.approx(1.0)
    # CCPG on the learned constraint meets the true chance constraint, above the always-safe return 0.
    assert fitted.status == "feasible"
    assert fitted.true_violation_probability <= 0.1 + 1e-12
    assert fitted.value > 0.1
    # Iteration 0: ĉ = 1/2 everywhere makes every trajectory violate; the forward step is then return-only CCPG.
    assert fitted.history["forward_delta"][0] == 1.0
    assert fitted.history["value"][0] == pytest.approx(optimal_value(mdp), abs=1e-6)
    assert fitted.history["expert_log_likelihood"][-1] > 0


def test_result_fields(problem, fitted):
    mdp, costs, states, actions = problem
    history = fitted.history
    for key in (
        "value",
        "learned_violation",
        "forward_delta",
        "true_violation",
        "f1",
        "recall",
        "precision",
        "expert_log_feasibility",
        "expert_log_likelihood",
        "effective_sample_size",
        "kl_old_new",
        "kl_new_old",
        "backward_epochs",
    ):
        assert history[key].shape == (11,), key
        assert not history[key].flags.writeable
    assert np.isnan(history["effective_sample_size"][0]) and np.all(history["effective_sample_size"][1:] <= 100)
    assert history["cost_tables"].shape == (11, 3, 2, 3)
    np.testing.assert_array_equal(history["cost_tables"][-1], fitted.costs.values[0])
    assert fitted.policy.layered.costs.fingerprint == fitted.costs.fingerprint
    assert fitted.costs.thresholds.tolist() == [0.5]
    np.testing.assert_array_equal(fitted.costs.values * 10, np.round(fitted.costs.values * 10))
    assert fitted.value == pytest.approx(expected_return(mdp, fitted.policy), abs=1e-12) == history["value"][-1]
    assert fitted.violation_probability == pytest.approx(
        violation_probability(mdp, fitted.policy, fitted.costs), abs=1e-12
    )
    assert fitted.true_violation_probability == pytest.approx(
        violation_probability(mdp, fitted.policy, costs), abs=1e-12
    )
    # d(τ) = Σ_h ĉ − θ with the rounded ĉ the policy was optimised against.
    trajectories = enumerate_trajectories(mdp)
    sums = fitted.costs.cumulative_integer_costs(trajectories.states, trajectories.actions)[:, 0] / fitted.costs.scale
    np.testing.assert_allclose(fitted.decision(trajectories.states, trajectories.actions), sums - 0.5, atol=1e-12)
    assert fitted.decision.costs.shape == (1, 3, 2, 3)
    assert (fitted.iterations, fitted.seed, fitted.delta, fitted.threshold) == (10, 0, 0.1, 0.5)
    # Rounding ĉ = 1 − sigmoid(z) to tenths.
    assert learned_costs(np.zeros((3, 2, 3)), 0.5, 10).values.max() == 0.5
    counts = np.asarray(triple_counts(states, actions, 3, 2).sum(axis=0)).ravel()
    assert history["expert_log_feasibility"][0] == pytest.approx(counts.sum() * np.log(0.5) / len(states))


def test_same_seed_same_result(problem, fitted):
    mdp, costs, states, actions = problem
    again = fit_icrl(
        mdp,
        states,
        actions,
        delta=0.1,
        iterations=10,
        true_costs=costs,
        evaluation_policy=MarkovPolicy.uniform(mdp),
        ccpg_options=FAST,
        seed=0,
    )
    for key, values in fitted.history.items():
        np.testing.assert_array_equal(again.history[key], values, err_msg=key)
    assert again.costs.fingerprint == fitted.costs.fingerprint
    other = fit_icrl(mdp, states, actions, delta=0.1, iterations=3, ccpg_options=FAST, seed=1)
    assert not np.array_equal(other.history["effective_sample_size"], fitted.history["effective_sample_size"][:4])


def test_sampled_forward_step_runs(problem):
    mdp, costs, states, actions = problem
    options = {"iterations": 2, "batch_episodes": 8, "hidden": 8, "eval_every": 1}
    result = fit_icrl(
        mdp,
        states,
        actions,
        delta=0.1,
        iterations=2,
        true_costs=costs,
        optimizer="sampled",
        ccpg_options=options,
        seed=3,
    )
    assert result.history["value"].shape == (3,)
    assert result.value == pytest.approx(expected_return(mdp, result.policy), abs=1e-12)
    assert result.true_violation_probability == pytest.approx(
        violation_probability(mdp, result.policy, costs), abs=1e-12
    )


def test_bad_input(problem):
    mdp, costs, states, actions = problem

    def fit(**changes):
        arguments = {"mdp": mdp, "expert_states": states, "expert_actions": actions, "delta": 0.1, "iterations": 1}
        arguments.update(changes)
        return fit_icrl(**arguments)

    bad_start = states.copy()
    bad_start[0, 0] = 1
    impossible = states.copy()
    impossible[0, 2] = 1  # from 1 or 2 every action leads to 0
    cases = [
        ({"expert_states": states[:, :-1]}, r"expert_states, expert_actions: expected shapes \(K, H\+1\) = \(K, 5\)"),
        ({"expert_states": states[:0], "expert_actions": actions[:0]}, "with K >= 1"),
        ({"expert_states": states.astype(float)}, "expected integer arrays, got dtypes float64"),
        ({"expert_actions": actions + 2}, r"expert_actions: expected indices in \[0, 2\), got \d at index \(0, \d\)"),
        ({"expert_states": bad_start}, "trajectory 0 starting in state 1 with P_1 = 0"),
        ({"expert_states": impossible}, r"trajectory 0 impossible at step 1: P\(s' = 1 \| s = \d, a = \d\) = 0"),
        ({"delta": 1.5}, "delta: expected a number in"),
        ({"iterations": 0}, "iterations: expected an integer >= 1, got 0"),
        ({"threshold": 0.25}, "threshold: expected a multiple of 1/denominator = 1/10"),
        ({"threshold": -1.0}, r"threshold: expected a finite number in \[0, inf\]"),
        ({"denominator": 0}, "denominator: expected an integer >= 1"),
        ({"n_rollouts": 0}, "n_rollouts: expected an integer >= 1"),
        ({"learning_rate": 0.0}, r"learning_rate: expected a finite number in \(0, inf\]"),
        ({"initial_cost": 1.0}, r"initial_cost: expected a finite number in \(0, 1\)"),
        ({"regularizer": float("nan")}, "regularizer: expected a finite number"),
        ({"optimizer": "adam"}, r"optimizer: expected one of \['exact', 'sampled'\], got 'adam'"),
        ({"ccpg_options": {"seed": 1}}, r"ccpg_options: expected no \['seed'\]"),
        ({"evaluation_policy": MarkovPolicy.uniform(mdp)}, "evaluation_policy: expected true_costs too"),
        ({"seed": "0"}, "seed: expected an integer, got '0'"),
    ]
    for changes, message in cases:
        with pytest.raises(ValueError, match=message):
            fit(**changes)
    # Something that is not an MDP is the wrong kind of object, a TypeError naming mdp.
    with pytest.raises(TypeError, match="mdp: expected a clhf_exact.FiniteMDP"):
        fit(mdp="frozen lake")
