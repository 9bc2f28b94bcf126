"""Input checks shared by the model types.

Every check raises :class:`ValueError` whose message names the argument, what was expected and what
was found, and never modifies its input (arrays are copied before they are stored).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: Absolute tolerance for "sums to one" checks of probability rows (floats from Gymnasium tables such as
#: 0.33333333333333337 + 0.3333333333333333 + 0.33333333333333337 are off by ~1e-16).
PROBABILITY_ATOL = 1e-9


def as_float_array(name: str, value, shape: Sequence[int | None] | None = None) -> np.ndarray:
    """Return a read-only float64 copy of ``value``, checking its shape and finiteness.

    ``shape`` may contain ``None`` for free axes.
    """
    try:
        array = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a numeric array, got {type(value).__name__} ({exc})") from None
    if shape is not None:
        expected = tuple(shape)
        if array.ndim != len(expected) or any(e is not None and e != a for e, a in zip(expected, array.shape)):
            shown = "(" + ", ".join("?" if e is None else str(e) for e in expected) + ("," if len(expected) == 1 else "") + ")"
            raise ValueError(f"{name}: expected shape {shown}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        index = tuple(int(i) for i in np.argwhere(~np.isfinite(array))[0])
        raise ValueError(f"{name}: expected finite values, got {float(array[index])} at index {index}")
    array.setflags(write=False)
    return array


def read_only_float_array(values) -> np.ndarray:
    """A read-only float64 copy of ``values``: the arrays of frozen result objects cannot be edited in place."""
    array = np.array(values, dtype=np.float64)
    array.setflags(write=False)
    return array


def are_probability_rows(array: np.ndarray) -> bool:
    """Whether ``array`` is non-negative and sums to one over its last axis (the test of
    :func:`check_probability_rows`, without the message)."""
    return bool(array.min(initial=0.0) >= 0 and np.all(np.abs(array.sum(axis=-1) - 1.0) <= PROBABILITY_ATOL))


def check_probability_rows(name: str, array: np.ndarray, row_axes_description: str) -> None:
    """Check that ``array`` is non-negative and sums to one over its last axis."""
    if np.any(array < 0):
        index = tuple(int(i) for i in np.argwhere(array < 0)[0])
        raise ValueError(
            f"{name}: expected non-negative probabilities, got {float(array[index])} at index {index}"
        )
    sums = array.sum(axis=-1)
    bad = np.abs(sums - 1.0) > PROBABILITY_ATOL
    if np.any(bad):
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{name}: expected every row {row_axes_description} to sum to 1, "
            f"got sum {float(sums[index])!r} at {row_axes_description.split('[')[0]}{list(index)}"
        )


def check_positive_int(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value}")
    return int(value)


def check_number(name: str, value, low: float, high: float = math.inf, *, low_open: bool = False) -> float:
    """A finite real in [low, high] (``low_open``: (low, high]), as a float."""
    interval = f"{'(' if low_open else '['}{low}, {high}]"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: expected a number in {interval}, got {value!r}")
    inside = (value > low if low_open else value >= low) and value <= high
    if not (math.isfinite(value) and inside):
        raise ValueError(f"{name}: expected a number in {interval}, got {value!r}")
    return float(value)


def check_delta(value, *, low_open: bool = True, high_open: bool = True, name: str = "delta") -> float:
    """Check an admissible violation probability; Definition 3 asks for δ ∈ (0, 1)."""
    try:
        delta = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number in {_interval(low_open, high_open)}, got {value!r}") from None
    low_ok = delta > 0 if low_open else delta >= 0
    high_ok = delta < 1 if high_open else delta <= 1
    if not (np.isfinite(delta) and low_ok and high_ok):
        raise ValueError(f"{name}: expected a number in {_interval(low_open, high_open)}, got {value!r}")
    return delta


def _interval(low_open: bool, high_open: bool) -> str:
    return f"{'(' if low_open else '['}0, 1{')' if high_open else ']'}"
