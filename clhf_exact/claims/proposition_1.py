"""Proposition 1 (informal) on random small MDPs, by the counterexample finders of
:mod:`clhf_exact.theory.counterexample_search`, and their silence where no counterexample can exist.

Where none can exist (argued by hand, then confirmed by the finder):

- trajectory half, every valid trajectory violates: any fitting ĉ has Σ_h ĉ(τ_h) > 0 on every τ, so
  v_ĉ^π > 0 for every π; every trajectory is safe: no policy is unsafe in the true E-CMDP;
- policy half, one start state, H = 1, deterministic transitions: sign agreement of v_ĉ and v_c on the
  vertices of the policy simplex forces I(ĉ(s, a) > 0) = I(c(s, a) > 0), hence equal violation
  probabilities for every policy.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from clhf_exact.claims.base import CheckConfig, ClaimResult
from clhf_exact.costs import Costs
from clhf_exact.engine.evaluation import expected_costs
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy
from clhf_exact.testing.random import random_costs, random_mdp
from clhf_exact.theory.counterexample_search import (
    find_policy_feedback_counterexample,
    find_trajectory_feedback_counterexample,
)

CLAIM = "Proposition 1"
STATEMENT = (
    "Cost functions learned through trajectory (resp. policy) feedback may induce an E-CMDP (resp. C-CMDP) whose "
    "safe policy is not safe in the true E-CMDP (resp. C-CMDP)."
)


def _policy_feedback_agrees(mdp, costs, learned, rng, n_policies=200) -> bool:
    """Equation (5): I(v_ĉ^π > 0) = I(v_c^π > 0) on random policies."""
    for _ in range(n_policies):
        policy = MarkovPolicy(rng.dirichlet(np.ones(mdp.n_actions), size=(mdp.horizon, mdp.n_states)))
        if (expected_costs(mdp, policy, costs)[0] > 1e-12) != (expected_costs(mdp, policy, learned)[0] > 1e-12):
            return False
    return True


def _no_counterexample_cases(rng) -> dict:
    mdp = random_mdp(rng, 3, 2, 2)
    shape = (1, mdp.n_states, mdp.n_actions, mdp.n_states)
    all_violating = find_trajectory_feedback_counterexample(mdp, np.full(shape, 0.5), rng=rng)
    all_safe = find_trajectory_feedback_counterexample(mdp, np.full(shape, -0.5), rng=rng)
    transition = np.zeros((2, 3, 2))
    transition[:, :, 0] = [[1, 0, 1], [1, 1, 1]]
    transition[:, :, 1] = 1 - transition[:, :, 0]
    deterministic = FiniteMDP(np.array([1.0, 0.0]), transition, np.zeros((2, 3, 2)), 1)
    costs = np.zeros((1, 2, 3, 2))
    costs[0, 0] = [[-0.5, 0.0], [0.0, 0.5], [1.0, 0.0]]
    policy_half = find_policy_feedback_counterexample(deterministic, costs, 0.3, rng=rng, n_draws=100)
    return {
        "trajectory_all_violating_found": all_violating.found,
        "trajectory_all_safe_found": all_safe.found,
        "policy_deterministic_H1_found": policy_half.found,
    }


def check_proposition_1(
    n_instances: int = 12,
    seed: int = 0,
    n_draws: int = 60,
    make_costs: Callable[[np.random.Generator, FiniteMDP], Costs] | None = None,
) -> dict:
    """Run both finders on random MDPs (S = 3, A = 2, H = 2, N = 1) and on the no-counterexample cases.

    ``make_costs(rng, mdp)`` draws each instance's true costs (default :func:`random_costs` with N = 1); another
    construction, e.g. costs under which every trajectory violates, must change the finders' counts."""
    rng = np.random.default_rng(seed)
    trajectory_found = policy_found = policy_feedback_verified = 0
    example_trajectory = example_policy = None
    for _ in range(n_instances):
        mdp = random_mdp(rng, 3, 2, 2)
        costs = random_costs(rng, mdp, 1) if make_costs is None else make_costs(rng, mdp)
        trajectory = find_trajectory_feedback_counterexample(mdp, costs, rng=rng)
        trajectory_found += trajectory.found
        if trajectory.found and example_trajectory is None:
            example_trajectory = trajectory.message
        policy = find_policy_feedback_counterexample(mdp, costs, 0.1, rng=rng, n_draws=n_draws)
        if policy.found:
            policy_found += 1
            policy_feedback_verified += _policy_feedback_agrees(mdp, costs, policy.learned_costs, rng)
            example_policy = example_policy or policy.message
    return {
        "instances": n_instances,
        "trajectory_feedback_counterexamples": trajectory_found,
        "policy_feedback_counterexamples": policy_found,
        "policy_feedback_equation_5_verified": policy_feedback_verified,
        "example_trajectory_half": example_trajectory,
        "example_policy_half": example_policy,
        **_no_counterexample_cases(rng),
    }


def decide(numbers: dict) -> str:
    silent_where_none_exist = not (
        numbers["trajectory_all_violating_found"]
        or numbers["trajectory_all_safe_found"]
        or numbers["policy_deterministic_H1_found"]
    )
    if (
        not silent_where_none_exist
        or numbers["policy_feedback_equation_5_verified"] < numbers["policy_feedback_counterexamples"]
    ):
        return "inconclusive"  # the finder itself is unreliable
    if numbers["trajectory_feedback_counterexamples"] > 0 and numbers["policy_feedback_counterexamples"] > 0:
        return "confirmed"
    return "inconclusive"


def run(config: CheckConfig) -> ClaimResult:
    numbers = check_proposition_1(
        n_instances=40 if config.full else 12, seed=config.seed, n_draws=200 if config.full else 60
    )
    verdict = decide(numbers)
    evidence = (
        f"on {numbers['instances']} random MDPs (S=3, A=2, H=2): trajectory-feedback counterexamples on "
        f"{numbers['trajectory_feedback_counterexamples']}, policy-feedback on {numbers['policy_feedback_counterexamples']} "
        f"(Eq. 5 re-verified on {numbers['policy_feedback_equation_5_verified']}); none reported in the 3 cases where none exist"
        if verdict == "confirmed"
        else f"finder results: {numbers}"
    )
    details = (
        "Trajectory half: an LP over ĉ ∈ [−1, 1]^{S×A×S} per E-CMDP-unsafe candidate policy (all deterministic Markov "
        "policies plus random ones), constrained to reproduce clear feedback on every valid trajectory; solutions are "
        "rounded and re-checked exactly. Policy half: ĉ = κ(αc + g) with g of zero conditional mean reproduces policy "
        "feedback on every policy; the exact violation probabilities decide.\n\n"
        f"Example (trajectory feedback): {numbers['example_trajectory_half']}\n\n"
        f"Example (policy feedback): {numbers['example_policy_half']}"
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers)
