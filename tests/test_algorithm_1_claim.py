"""The Algorithm 1 row is decided by the exact twin's numbers: too short a run cannot confirm it."""

from __future__ import annotations

from clhf_exact.claims import algorithm_1


def test_a_short_run_is_not_confirmed_and_the_default_run_is():
    short = algorithm_1.check_algorithm_1(iterations=3)
    assert short["relative_gap"] > algorithm_1.GAP_TOLERANCE
    assert algorithm_1.decide(short) == "inconclusive"
    numbers = algorithm_1.check_algorithm_1(iterations=200)
    assert algorithm_1.decide(numbers) == "confirmed"
    assert algorithm_1.decide(dict(numbers, violation_probability=numbers["delta"] + 0.01)) == "inconclusive"
