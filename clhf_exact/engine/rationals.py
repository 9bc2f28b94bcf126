"""The MDP's floats read as rationals, by one rule shared by the PRISM export (:mod:`clhf_exact.io.export`, whose
docstring states the rule) and the exact rational engine (:mod:`clhf_exact.engine.exact_rational`).

A probability row of short rationals (denominator ≤ 10^6) is read exactly, its difference of sum to 1 given to its
largest entry; any other row goes on the grid k / :data:`PROBABILITY_GRID`; an expected reward is the exact sum over
the row's rationals when that is a literal below :data:`MAX_LITERAL`, else rounded to the finest grid that keeps it
one.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from clhf_exact._validation import MAX_DENOMINATOR, to_fraction

#: Numerators and denominators of written literals stay below this (Storm's integer literals are 64-bit).
MAX_LITERAL = 2**62
#: The grid k / PROBABILITY_GRID of a probability row that is not made of short rationals (module docstring).
PROBABILITY_GRID = 10**15


def exact_fraction(value: float) -> Fraction:
    """The shortest rational (denominator ≤ 10^6) whose nearest double is ``value``, else its exact binary value."""
    return to_fraction("value", value, strict=False)


def short_rational(value: float) -> Fraction | None:
    """The shortest rational with denominator ≤ 10^6 whose nearest double is ``value``, or None."""
    exact = Fraction(value).limit_denominator(MAX_DENOMINATOR)
    return exact if float(exact) == value else None


def is_literal(value: Fraction) -> bool:
    """Whether ``value`` is written with a numerator and a denominator below :data:`MAX_LITERAL`."""
    return abs(value.numerator) < MAX_LITERAL and value.denominator < MAX_LITERAL


def rational_distribution(probabilities: np.ndarray) -> list[Fraction]:
    """Rationals for one probability row ``(k,)`` that sum to exactly 1, by the rule of the module docstring."""
    floats = [float(p) for p in probabilities]
    shortest = [short_rational(p) for p in floats]
    exact = [value for value in shortest if value is not None]
    if len(exact) == len(shortest):
        residual = 1 - sum(exact)
        if residual:
            exact[int(np.argmax(floats))] += residual
        if all(is_literal(value) and value >= 0 for value in exact):
            return exact
    counts = [max(1, round(p * PROBABILITY_GRID)) if p > 0 else 0 for p in floats]
    largest = int(np.argmax(floats))
    counts[largest] += PROBABILITY_GRID - sum(counts)
    if counts[largest] <= 0:  # only for a row of more than 10^15 entries or far from summing to 1
        raise ValueError(
            f"probabilities: a row of {len(floats)} entries summing to {sum(floats)!r} cannot be written "
            f"on the grid 1/{PROBABILITY_GRID}"
        )
    return [Fraction(count, PROBABILITY_GRID) for count in counts]


def rational_expected_reward(probabilities: list[Fraction], rewards: np.ndarray, where: str) -> Fraction:
    """r̄ = Σ p·r over the written probabilities, as a literal by the rule of the module docstring."""
    exact = sum((p * exact_fraction(float(r)) for p, r in zip(probabilities, rewards)), Fraction(0))
    if is_literal(exact):
        return exact
    if abs(exact) >= MAX_LITERAL:
        raise ValueError(
            f"mdp: the expected reward {float(exact):.6g} of {where} is beyond the 64-bit literals "
            f"Storm parses (|r̄| < 2^62); scale the rewards before exporting"
        )
    grid = PROBABILITY_GRID
    while abs(exact) * grid >= MAX_LITERAL:
        grid //= 10
    return Fraction(round(exact * grid), grid)
