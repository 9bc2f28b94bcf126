"""Every float MDP exports to a PRISM file that Storm parses and that agrees with the engine.

Probabilities estimated from data or drawn with ``rng.dirichlet`` are not short rationals; their exact binary
values have literals past 64 bits, which Storm refuses ("Overflow when parsing integer literal"). The export rule
(:mod:`clhf_exact.io.export`): such a row is written on the grid k / 10^15, summing to exactly 1, and a reward that is
not a short literal is rounded to a grid that keeps it below 2^62. Here 24 random float MDPs (Dirichlet
transitions, initial distributions and policies, exponential rewards, exact short-rational costs) are exported, every
literal is checked to be below 2^62, and Storm's exact values (violation probability and return of a Dirichlet
Markov policy, the smallest violation probability, the largest return) agree with the engine within 1e-9.
"""

from __future__ import annotations

import re
from fractions import Fraction

import numpy as np
import pytest

from clhf_exact.costs import Costs
from clhf_exact.engine.evaluation import expected_return, violation_probability
from clhf_exact.engine.rationals import MAX_LITERAL, PROBABILITY_GRID
from clhf_exact.io.export import to_prism
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy
from clhf_exact.solvers.optimal import min_violation_probability, optimal_value
from clhf_exact.testing.storm import storm_values

pytestmark = pytest.mark.integration

try:
    import stormpy  # noqa: F401  (the module skips without it)
except ImportError as error:  # stormpy==2.0.0 is in the test extra; a plain install may lack it
    pytest.skip(
        f"stormpy is not importable ({error}); install the test extra: pip install -e '.[test]'",
        allow_module_level=True,
    )

N_MDPS = 24
TOLERANCE = 1e-9


def _float_problem(seed: int) -> tuple[FiniteMDP, Costs, MarkovPolicy]:
    rng = np.random.default_rng(seed)
    n_states, n_actions, horizon = int(rng.integers(2, 5)), int(rng.integers(1, 4)), int(rng.integers(2, 6))
    transition = rng.dirichlet(np.full(n_states, 0.7), size=(n_states, n_actions))
    # Non-negative: Storm's total-reward computation on an MDP refuses negative rewards.
    reward = rng.exponential(2.0, size=(n_states, n_actions, n_states))
    mdp = FiniteMDP(rng.dirichlet(np.ones(n_states)), transition, reward, horizon)
    n_constraints = int(rng.integers(1, 3))
    values = rng.integers(-2, 5, size=(n_constraints, n_states, n_actions, n_states)) / 4
    costs = Costs(values, rng.integers(0, horizon + 1, size=n_constraints) / 2)
    policy = MarkovPolicy(rng.dirichlet(np.ones(n_actions), size=(horizon, n_states)))
    return mdp, costs, policy


def _storm(tmp_path, text: str, formulas: list[str]) -> list[Fraction]:
    return storm_values(text, formulas, tmp_path)


def _largest_literal(text: str) -> int:
    body = "\n".join(line.split("//")[0] for line in text.splitlines())
    return max(int(number) for number in re.findall(r"\d+", body))


def test_the_old_rule_would_overflow_storm():
    # The exact binary values of a Dirichlet row and of its expected reward: denominators 2^k with k > 62, which
    # the old rule (exact binary fractions) wrote and Storm refused.
    mdp, _, _ = _float_problem(0)
    row, rewards = mdp.transition[0, 0], mdp.reward[0, 0]
    assert sum(Fraction(float(p)) * Fraction(float(r)) for p, r in zip(row, rewards)).denominator >= MAX_LITERAL


@pytest.mark.parametrize("seed", range(N_MDPS))
def test_float_mdps_export_parse_and_agree_with_the_engine(tmp_path, seed):
    mdp, costs, policy = _float_problem(seed)
    chain, model = to_prism(mdp, costs, policy), to_prism(mdp, costs)
    assert _largest_literal(chain) < MAX_LITERAL and _largest_literal(model) < MAX_LITERAL
    # The grid is used (Dirichlet rows are not short rationals): denominators past 10^6, dividing 10^15.
    denominators = [int(d) for d in re.findall(r"\d+/(\d+)", model)]
    assert any(d > 10**6 and PROBABILITY_GRID % d == 0 for d in denominators)
    violation, value = _storm(tmp_path, chain, ['P=? [F "violated"]', 'R{"r"}=? [C]'])
    assert abs(float(violation) - violation_probability(mdp, policy, costs)) <= TOLERANCE
    assert abs(float(value) - expected_return(mdp, policy)) <= TOLERANCE * max(1.0, abs(float(value)))
    smallest, largest = _storm(tmp_path, model, ['Pmin=? [F "violated"]', 'R{"r"}max=? [C]'])
    assert abs(float(smallest) - min_violation_probability(mdp, costs)) <= TOLERANCE
    assert abs(float(largest) - optimal_value(mdp)) <= TOLERANCE * max(1.0, abs(float(largest)))


def test_every_row_sums_to_exactly_one_on_the_grid():
    from clhf_exact.engine.rationals import rational_distribution as _distribution

    rng = np.random.default_rng(5)
    for row in rng.dirichlet(np.full(7, 0.3), size=50):
        row = row[row > 0]
        written = _distribution(row)
        assert sum(written) == 1 and all(p > 0 for p in written)
        assert max(abs(float(p) - q) for p, q in zip(written, row)) <= len(row) / PROBABILITY_GRID + 1e-15
    # Short rationals are still written exactly.
    assert _distribution(np.array([0.1, 0.2, 0.7])) == [Fraction(1, 10), Fraction(1, 5), Fraction(7, 10)]


def test_rewards_too_large_for_64_bit_literals_are_refused_before_writing():
    transition = np.ones((1, 1, 1))
    mdp = FiniteMDP([1.0], transition, np.full((1, 1, 1), 1e19), 2)
    with pytest.raises(
        ValueError, match=r"mdp: the expected reward 1e\+19 of \(s, a\) = \(0, 0\) is beyond the 64-bit"
    ):
        to_prism(mdp, np.zeros((1, 1, 1, 1)))
