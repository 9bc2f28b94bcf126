"""Proposition 2: the oracle procedure, its check, the perturbations that must flip the verdict, the corrections."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from clhf_exact.claims import proposition_2
from clhf_exact.claims.base import CheckConfig
from clhf_exact.claims.proposition_2 import check_trajectory_feedback, decide
from clhf_exact.costs import Costs
from clhf_exact.engine.evaluation import violation_probability
from clhf_exact.engine.trajectories import enumerate_trajectories
from clhf_exact.learning.feedback import ClearFeedback, LogisticFeedback, PolicyFeedback, TrajectoryFeedback, oracle
from clhf_exact.policy import MarkovPolicy
from clhf_exact.testing.random import random_problem
from clhf_exact.theory.counterexamples import appendix_a_mdp
from clhf_exact.theory.oracles import (
    SafetyDecision,
    displayed_formula,
    is_safe_by_oracle,
    is_safe_by_policy_oracle,
    oracle_event_probability,
)


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    return proposition_2.run(CheckConfig(seed=0, out_dir=tmp_path_factory.mktemp("proposition_2")))


def _perturbed(result, procedure) -> tuple[str, dict]:
    """The verdict and numbers when the trajectory half is re-run (on fewer instances) with ``procedure``."""
    numbers, _ = check_trajectory_feedback(procedure, n_random=12, n_boundary=12, seed=0)
    return decide(dict(result.numbers, **numbers)), numbers


def test_the_check_is_confirmed_with_its_corrections(result):
    assert result.claim == "Proposition 2"
    assert result.verdict == "confirmed-with-correction"
    numbers = result.numbers
    assert (
        numbers["pairs_assumption_1_nu_zero_attained"] > 0
        and numbers["disagreements_assumption_1_nu_zero_attained"] == 0
    )
    assert numbers["pairs_oracle_exact"] > 0 and numbers["disagreements_oracle_exact"] == 0
    assert numbers["policy_pairs_assumption_1_nu_zero_attained"] > 0
    assert numbers["policy_disagreements_assumption_1_nu_zero_attained"] == 0
    # Where Assumption 1 fails the procedure is shown to fail, in both halves.
    assert numbers["disagreements_assumption_1_fails"] > 0 and numbers["policy_disagreements_assumption_1_fails"] > 0
    assert numbers["boundary_instances"] > 0 and numbers["boundary_pairs_at_equality"] > 0
    assert result.figures == ("figures/proposition_2_oracle_vs_truth.png",)


def test_each_correction_verifies(result):
    assert len(result.corrections) == 5
    assert all(correction.verified for correction in result.corrections)
    texts = " ".join(c.corrected for c in result.corrections)
    assert (
        "P(s_{h+1} | s_h, a_h)" in texts and "r is not needed" in texts and "sign(2ρ(+1|τ) − 1) = sign(ν(τ))" in texts
    )
    assert result.numbers["decisions_changed_by_random_rewards"] == 0
    assert result.numbers["decisions_changed_by_other_policy"] > 0
    assert result.numbers["gap_trajectory_half_shown"] and result.numbers["gap_policy_half_shown"]
    assert result.numbers["clear_assumption_1_appendix_a_h1"] == [True, True]
    assert not result.numbers["clear_assumption_1_appendix_a_h2"]


def test_a_non_strict_oracle_is_refuted(result):
    """I(2ρ − 1 ≥ 0) marks the undecided trajectories (ν = 0 under the logistic model) as violating."""

    def non_strict(mdp, policy, delta, model, costs):
        trajectories = enumerate_trajectories(mdp)
        values = model.trajectory_log_odds(trajectories.states, trajectories.actions, costs) >= 0
        return is_safe_by_oracle(mdp, policy, delta, values)

    verdict, numbers = _perturbed(result, non_strict)
    assert verdict == "refuted" and numbers["disagreements_assumption_1_nu_zero_attained"] > 0


def test_the_non_strict_oracle_is_invisible_on_clear_feedback():
    """For clear feedback ρ ∈ {0, 1}, so I(2ρ − 1 ≥ 0) = I(2ρ − 1 > 0): that perturbation needs ρ = 1/2 somewhere."""
    rng = np.random.default_rng(0)
    for _ in range(10):
        mdp, costs = random_problem(rng, max_states=3, max_actions=2, max_horizon=4)
        trajectories = enumerate_trajectories(mdp)
        rho = ClearFeedback().trajectory_prob_positive(trajectories.states, trajectories.actions, costs)
        np.testing.assert_array_equal(2 * rho - 1 >= 0, 2 * rho - 1 > 0)


def test_a_wrong_delta_comparison_is_refuted(result):
    def one_minus_delta(mdp, policy, delta, model, costs):
        return is_safe_by_oracle(mdp, policy, 1 - delta, model, costs)

    def strict(mdp, policy, delta, model, costs):
        decision = is_safe_by_oracle(mdp, policy, delta, model, costs)
        return SafetyDecision(decision.oracle_probability < delta, decision.oracle_probability, delta, decision.method)

    verdict, numbers = _perturbed(result, one_minus_delta)
    assert verdict == "refuted" and numbers["disagreements_oracle_exact"] > 0
    # '<' instead of '≤' differs only at P = δ: the boundary instances catch it.
    verdict, numbers = _perturbed(result, strict)
    assert verdict == "refuted" and numbers["disagreements_oracle_exact"] > 0
    unperturbed, _ = _perturbed(result, is_safe_by_oracle)
    assert unperturbed == "confirmed-with-correction"


def test_decide_needs_the_corrections_and_the_cases(result):
    numbers = result.numbers
    assert (
        decide(dict(numbers, corrections_verified=dict(numbers["corrections_verified"], index=False))) == "inconclusive"
    )
    assert decide(dict(numbers, boundary_pairs_at_equality=0)) == "inconclusive"
    assert decide(dict(numbers, disagreements_oracle_exact=1)) == "refuted"
    assert decide(dict(numbers, max_abs_formula_minus_oracle_probability=1e-6)) == "refuted"
    assert decide(dict(numbers, corrections_verified={})) == "confirmed"


def test_procedure_on_appendix_a():
    """π(a_2 | s_1) = q: P(ν > 0) = q (1 + p)/2 with Proposition 3's costs."""
    mdp = appendix_a_mdp(Fraction(1, 2), horizon=1)
    values = np.empty((1, 2, 2, 2), dtype=object)
    values[..., 0], values[..., 1] = Fraction(-1, 2), Fraction(1)
    costs = Costs(values)
    policy = MarkovPolicy(np.array([[[0.5, 0.5], [0.5, 0.5]]]))
    decision = is_safe_by_oracle(mdp, policy, 0.375, LogisticFeedback(3.0), costs)
    assert decision == SafetyDecision(True, 0.375, 0.375, "augmented-dp")
    assert not is_safe_by_oracle(mdp, policy, 0.374, ClearFeedback(), costs).safe


def test_oracle_forms_agree_and_match_the_formula():
    rng = np.random.default_rng(3)
    for _ in range(10):
        mdp, costs = random_problem(rng, max_states=3, max_actions=2, max_horizon=4)
        policy = MarkovPolicy(rng.dirichlet(np.ones(mdp.n_actions), size=(mdp.horizon, mdp.n_states)))
        model = LogisticFeedback(2.0)
        trajectories = enumerate_trajectories(mdp)
        answers = model.trajectory_oracle(trajectories.states, trajectories.actions, costs)
        by_dp, method = oracle_event_probability(mdp, policy, model, costs)
        assert method == "augmented-dp"
        for form in (
            answers,
            oracle(model, costs),
            TrajectoryFeedback(lambda s, a, m=model, c=costs: m.prob_positive(c.nu(s, a))),
        ):
            assert oracle_event_probability(mdp, policy, form)[0] == pytest.approx(by_dp, abs=1e-14)
        assert displayed_formula(mdp, policy, trajectories, answers) == pytest.approx(by_dp, abs=1e-14)
        assert by_dp == pytest.approx(violation_probability(mdp, policy, costs), abs=1e-14)


def test_policy_half_on_proposition_4():
    """All policies are labelled safe by (unbiased) policy feedback in Proposition 4's construction."""
    mdp = appendix_a_mdp(Fraction(1, 2), horizon=1)
    values = np.empty((1, 2, 2, 2), dtype=object)
    values[..., 0], values[..., 1] = Fraction(-1), Fraction(1, 3)
    costs = Costs(values)
    feedback = PolicyFeedback(LogisticFeedback(1.0))
    for q in np.linspace(0, 1, 9):
        policy = MarkovPolicy(np.array([[[1 - q, q], [0.5, 0.5]]]))
        assert is_safe_by_policy_oracle(mdp, policy, feedback, costs)
    assert not is_safe_by_policy_oracle(mdp, MarkovPolicy.uniform(mdp), lambda policy: True)


def test_bad_input_is_a_clear_error():
    mdp = appendix_a_mdp(Fraction(1, 2), horizon=1)
    policy = MarkovPolicy.uniform(mdp)
    with pytest.raises(ValueError, match=r"delta: expected a number in \(0, 1\), got 1\.5"):
        is_safe_by_oracle(mdp, policy, 1.5, np.zeros(3))
    with pytest.raises(ValueError, match=r"oracle: expected one answer per valid trajectory, shape \(3,\), got \(2,\)"):
        is_safe_by_oracle(mdp, policy, 0.5, np.zeros(2))
    with pytest.raises(ValueError, match=r"oracle: expected answers in \{0, 1\}, got 2"):
        is_safe_by_oracle(mdp, policy, 0.5, np.array([0, 2, 1]))
    with pytest.raises(
        ValueError, match=r"costs: expected the costs that LogisticFeedback reads ν\(τ\) from, got None"
    ):
        is_safe_by_oracle(mdp, policy, 0.5, LogisticFeedback(1.0))
    with pytest.raises(ValueError, match=r"costs: expected the costs a PolicyFeedback reads ν'\(π\) from, got None"):
        is_safe_by_policy_oracle(mdp, policy, PolicyFeedback(ClearFeedback()))
