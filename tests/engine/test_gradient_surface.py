"""The value and its gradient take the same policy object, and say what they differentiate in."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import clhf_exact as ce
from clhf_exact.testing.random import random_costs, random_mdp


@pytest.fixture
def problem():
    rng = np.random.default_rng(16)
    mdp = random_mdp(rng, n_states=3, n_actions=2, horizon=3)
    costs = random_costs(rng, mdp, n_constraints=2)
    logits = rng.normal(size=(3, 3, 2))
    return mdp, costs, logits


def test_value_and_gradient_take_the_same_softmax_policy(problem):
    mdp, costs, logits = problem
    policy = ce.SoftmaxPolicy(logits)
    assert ce.violation_probability(mdp, policy, costs) == ce.violation_probability(mdp, policy.to_markov(), costs)
    np.testing.assert_array_equal(
        ce.violation_probability_gradient(mdp, policy, costs), ce.violation_probability_gradient(mdp, logits, costs)
    )
    np.testing.assert_array_equal(ce.expected_return_gradient(mdp, policy), ce.expected_return_gradient(mdp, logits))
    np.testing.assert_allclose(
        ce.violation_probability_gradient_autograd(mdp, policy, costs),
        ce.violation_probability_gradient(mdp, policy, costs),
        atol=1e-12,
    )


def test_the_gradient_is_with_respect_to_the_softmax_parameters(problem):
    # Central differences of the value at SoftmaxPolicy(v) in one coordinate of v agree with the gradient there.
    mdp, costs, logits = problem
    gradient = ce.violation_probability_gradient(mdp, ce.SoftmaxPolicy(logits), costs)
    step = 1e-6
    for index in [(0, 0, 1), (1, 2, 0), (2, 1, 1)]:
        up, down = logits.copy(), logits.copy()
        up[index] += step
        down[index] -= step
        numeric = (
            ce.violation_probability(mdp, ce.SoftmaxPolicy(up), costs)
            - ce.violation_probability(mdp, ce.SoftmaxPolicy(down), costs)
        ) / (2 * step)
        assert gradient[index] == pytest.approx(numeric, abs=1e-8)


def test_a_markov_policy_is_refused_by_the_gradient_with_the_way_out(problem):
    mdp, costs, logits = problem
    markov = ce.SoftmaxPolicy(logits).to_markov()
    for gradient in (
        lambda p: ce.violation_probability_gradient(mdp, p, costs),
        lambda p: ce.expected_return_gradient(mdp, p),
        lambda p: ce.violation_probability_gradient_autograd(mdp, p, costs),
        lambda p: ce.expected_return_gradient_autograd(mdp, p),
    ):
        with pytest.raises(TypeError, match=r"policy: expected a SoftmaxPolicy .*SoftmaxPolicy.from_markov"):
            gradient(markov)
    recovered = ce.SoftmaxPolicy.from_markov(markov)
    np.testing.assert_allclose(recovered.to_markov().probs, markov.probs, atol=1e-15)
    np.testing.assert_allclose(
        ce.violation_probability_gradient(mdp, recovered, costs),
        ce.violation_probability_gradient(mdp, logits, costs),
        atol=1e-12,
    )


def test_probabilities_passed_as_logits_are_flagged(problem):
    mdp, costs, logits = problem
    probabilities = ce.SoftmaxPolicy(logits).to_markov().probs
    with pytest.warns(UserWarning, match="every row is a probability vector; they are read as softmax logits"):
        ce.violation_probability_gradient(mdp, probabilities, costs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ce.violation_probability_gradient(mdp, np.zeros_like(logits), costs)  # zeros: the uniform policy's v
        ce.violation_probability_gradient(mdp, logits, costs)


def test_softmax_policy_checks(problem):
    mdp, costs, logits = problem
    with pytest.raises(ValueError, match=r"policy: expected full support"):
        ce.SoftmaxPolicy.from_markov(ce.MarkovPolicy.deterministic(np.zeros((3, 3), int), 2))
    with pytest.raises(ValueError, match=r"policy: expected logits of shape \(H, S, A\) = \(3, 3, 2\)"):
        ce.violation_probability_gradient(mdp, ce.SoftmaxPolicy(logits[:2]), costs)
    with pytest.raises(ValueError, match="logits"):
        ce.SoftmaxPolicy(logits + 1j)
    assert not ce.SoftmaxPolicy(logits).logits.flags.writeable


@pytest.mark.parametrize("n_actions", [1, 2, 5, 7, 8, 12])
def test_softmax_gives_the_floats_of_the_textbook_formula(n_actions):
    # The pass per column for a short action axis must not change a bit: the kept forward pass of a probability is
    # found again by the gradient through a hash of these floats.
    rng = np.random.default_rng(n_actions)
    logits = rng.normal(size=(40, 300, n_actions)) * 20
    shifted = np.exp(logits - logits.max(axis=-1, keepdims=True))
    np.testing.assert_array_equal(ce.policy.softmax(logits), shifted / shifted.sum(axis=-1, keepdims=True))
    np.testing.assert_array_equal(
        ce.policy.softmax(np.arange(6).reshape(2, 3)), ce.policy.softmax(np.arange(6.0).reshape(2, 3))
    )
    middle = np.exp(logits - logits.max(axis=1, keepdims=True))
    np.testing.assert_array_equal(ce.policy.softmax(logits, axis=1), middle / middle.sum(axis=1, keepdims=True))


def test_logits_are_read_without_a_copy_and_stay_the_callers(problem):
    mdp, costs, logits = problem
    logits = logits.copy()
    before = logits.copy()
    gradient = ce.violation_probability_gradient(mdp, logits, costs)
    policy = ce.MarkovPolicy.from_logits(logits)
    assert logits.flags.writeable and np.array_equal(logits, before)
    logits += 1.0  # nothing computed or kept aliases the caller's table
    np.testing.assert_array_equal(policy.probs, ce.MarkovPolicy.from_logits(before).probs)
    np.testing.assert_array_equal(gradient, ce.violation_probability_gradient(mdp, before, costs))
    assert not policy.probs.flags.writeable
