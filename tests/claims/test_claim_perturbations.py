"""Each hardened verdict moves when its construction is perturbed: not the result dictionary, the
computation that produces it."""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
import pytest

from clhf_exact.claims import proposition_2, section_4
from clhf_exact.costs import Costs
from clhf_exact.learning.feedback import LogisticFeedback, check_assumption_1_on_values, policy_nu
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy
from clhf_exact.solvers.optimal import _smallest_max_expected_cost, expected_lp_matrices
from clhf_exact.testing.random import random_costs


def _dyadic_problem(seed: int, n_constraints: int):
    rng = np.random.default_rng(seed)
    mdp = proposition_2._dyadic_mdp(rng)
    return mdp, random_costs(rng, mdp, n_constraints).with_thresholds(None), rng


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 5])
@pytest.mark.parametrize("n_constraints", [1, 2])
def test_nu_prime_range_is_the_exact_range_over_markov_policies(seed, n_constraints):
    mdp, costs, rng = _dyadic_problem(seed, n_constraints)
    low, high = proposition_2.nu_prime_range(mdp, costs)
    assert isinstance(low, Fraction) and isinstance(high, Fraction) and low <= high
    assert mdp.n_actions ** (mdp.horizon * mdp.n_states) <= 512  # the brute force below stays fast
    deterministic = [
        policy_nu(
            mdp, MarkovPolicy.deterministic(np.array(actions).reshape(mdp.horizon, mdp.n_states), mdp.n_actions), costs
        )
        for actions in itertools.product(range(mdp.n_actions), repeat=mdp.horizon * mdp.n_states)
    ]
    assert max(deterministic) == high  # a maximum of a max of linear functions sits at a vertex
    smallest = _smallest_max_expected_cost(expected_lp_matrices(mdp, costs), "CLARABEL", None)
    assert float(low) == pytest.approx(smallest, abs=1e-7)
    for _ in range(20):
        policy = MarkovPolicy(proposition_2._dyadic_rows(rng, (mdp.horizon, mdp.n_states, mdp.n_actions)))
        assert low <= policy_nu(mdp, policy, costs) <= high


def test_the_policy_set_recount_moves_pairs_out_of_no_zero_and_the_sampled_check_does_not():
    over = proposition_2.check_policy_feedback(n_instances=12, seed=0)
    sampled = proposition_2.check_policy_feedback(n_instances=12, seed=0, over_policy_set=False)
    assert over["policy_pairs"] == sampled["policy_pairs"]
    assert (
        over["policy_pairs_assumption_1_nu_zero_not_attained"]
        < sampled["policy_pairs_assumption_1_nu_zero_not_attained"]
    )
    assert over["policy_disagreements_assumption_1_fails"] > sampled["policy_disagreements_assumption_1_fails"]
    assert over["policy_models_moved_into_assumption_1_fails"] > 0
    assert sampled["policy_models_moved_into_assumption_1_fails"] == 0
    assert over["policy_disagreements_assumption_1_nu_zero_attained"] == 0


def test_a_biased_annotator_fails_assumption_1_once_zero_is_in_the_range_of_nu_prime():
    """Policies that all have ν' > 0 hide a ν' = 0 that some other policy attains: over the policy set the biased
    annotator (ρ' = 1/2 at ν' = 0.15, not at 0) breaks Assumption 1."""
    mdp = FiniteMDP(np.array([1.0]), np.ones((1, 2, 1)), np.zeros((1, 2, 1)), 1)
    costs = Costs(np.array([[[[Fraction(1, 2)], [Fraction(-1, 2)]]]], dtype=object))
    low, high = proposition_2.nu_prime_range(mdp, costs)
    assert (low, high) == (Fraction(-1, 2), Fraction(1, 2))
    biased = LogisticFeedback(2.0, 0.15)
    sampled = [Fraction(1, 2), Fraction(3, 10)]  # ν' of π(a_1) = 1 and 0.8
    assert check_assumption_1_on_values(biased, sampled).holds
    assert not check_assumption_1_on_values(biased, sampled + proposition_2._range_values(low, high)).holds


def test_section_4_at_the_paper_range_misclassifies_where_the_wide_range_does_not():
    """The same data and ERM with ĉ ∈ [−100, 100] classify 𝒯 exactly; at the paper's [−H, H] they do not, so the
    row cannot be confirmed (its rule: a run that misclassifies is inconclusive)."""
    wide = section_4.check_acceptance(seed=0, n_trajectories=3000)
    paper = section_4.check_acceptance(seed=0, n_trajectories=3000, bound=None)
    assert paper["bound"] == 3.0
    assert wide["misclassified_valid_trajectories"] == 0 and section_4._safe(wide)
    assert paper["misclassified_valid_trajectories"] > 0
    assert paper["lp_learned_violation_under_true_costs"] > paper["delta"]
    noisy = section_4.check_acceptance(
        seed=0, n_trajectories=3000, bound=None, instance_seed=8, feedback=LogisticFeedback(section_4.NOISY_BETA)
    )
    assert noisy["label_disagreements_with_oracle"] > 0


def test_the_sigmoid_finding_holds_only_without_a_threshold():
    """ĉ ∈ (0, 1) predicts every trajectory violating when the prediction is Σ_h ĉ > 0; with θ = 1 (Σ_h ĉ > θ) the
    same network learns the constraint, so the erratum is about Section 4.1's threshold-free d_w."""
    numbers = section_4.check_sigmoid_with_threshold(seed=0, n_trajectories=400, epochs=150)
    assert numbers["without_threshold"]["predicted_violation_probability"] >= 1 - 1e-12
    assert numbers["with_threshold"]["predicted_violation_probability"] < 1 - 1e-3
    assert numbers["with_threshold"]["f1_exact"] > numbers["without_threshold"]["f1_exact"]
