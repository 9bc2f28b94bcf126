"""Input checks shared by the model types.

Every check raises :class:`ValueError` (:class:`TypeError` for a wrong kind of object, :func:`check_mdp`) whose
message names the argument, what was expected and what was found, and never modifies its input (arrays are copied
before they are stored).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np

#: Absolute tolerance for "sums to one" checks of probability rows (floats from Gymnasium tables such as
#: 0.33333333333333337 + 0.3333333333333333 + 0.33333333333333337 are off by ~1e-16).
PROBABILITY_ATOL = 1e-9


def check_real_array(name: str, value) -> None:
    """Raise unless ``value`` holds real numbers only: no complex (whose imaginary part a float cast would drop),
    booleans or strings (which a float cast reads as numbers). Elements of an object array may be Python or numpy
    reals and :class:`fractions.Fraction`.
    """
    if not isinstance(value, np.ndarray) and hasattr(value, "__array__"):
        value = np.asarray(value)  # a torch tensor, a pandas frame: its dtype says it all
    if isinstance(value, np.ndarray) and value.dtype != object:
        found = {_KINDS.get(value.dtype.kind)} - {None}
    else:
        try:
            elements = np.asarray(value, dtype=object).reshape(-1)
        except ValueError:
            return  # ragged: the conversion that follows reports it
        found = {_element_kind(v) for v in elements} - {None}
    if found:
        raise ValueError(f"{name}: expected real numbers, got {' and '.join(sorted(found))} values")


#: The numpy dtype kinds that a float cast would accept but misread.
_KINDS = {"c": "complex", "b": "boolean", "U": "string", "S": "bytes"}


def _element_kind(value) -> str | None:
    """What is wrong with one element of an object array (``None`` for a real number)."""
    if isinstance(value, (bool, np.bool_)):
        return "boolean"
    if isinstance(value, (complex, np.complexfloating)):
        return "complex"
    if isinstance(value, (str, bytes)):
        return "string"
    if isinstance(value, (numbers.Real, np.number)):
        return None
    return type(value).__name__


def as_float_array(name: str, value, shape: Sequence[int | None] | None = None) -> np.ndarray:
    """Return a read-only float64 copy of ``value``, checking its shape and finiteness.

    ``shape`` may contain ``None`` for free axes. Complex, boolean and string input raises (see
    :func:`check_real_array`); an object array of :class:`fractions.Fraction` is read as floats.
    """
    check_real_array(name, value)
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


def read_only(array: np.ndarray) -> np.ndarray:
    """``array`` itself, made read-only: for arrays that a frozen or cached object shares with every caller."""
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
    """Check an admissible violation probability; Definition 3 asks for δ ∈ (0, 1).

    A real number only: booleans and numeric strings are refused, not read as 1 or 0.1.
    """
    interval = _interval(low_open, high_open)
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
        value = value[()]
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.integer, np.floating)):
        raise ValueError(f"{name}: expected a number in {interval}, got {value!r}")
    delta = float(value)
    low_ok = delta > 0 if low_open else delta >= 0
    high_ok = delta < 1 if high_open else delta <= 1
    if not (np.isfinite(delta) and low_ok and high_ok):
        raise ValueError(f"{name}: expected a number in {interval}, got {value!r}")
    return delta


def check_bool(name: str, value) -> bool:
    """A flag: ``True`` or ``False`` (numpy booleans too), never a string or number read by truthiness."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}: expected True or False, got {value!r}")
    return bool(value)


def check_mdp(mdp, name: str = "mdp"):
    """Raise :class:`TypeError` unless ``mdp`` is a :class:`~clhf_exact.mdp.FiniteMDP`; returns it."""
    from clhf_exact.mdp import FiniteMDP

    if not isinstance(mdp, FiniteMDP):
        raise TypeError(
            f"{name}: expected a clhf_exact.FiniteMDP, got {type(mdp).__module__}.{type(mdp).__qualname__}; "
            "for a Gymnasium toy-text environment call FiniteMDP.from_gymnasium(env) (or "
            "clhf_exact.envs.mdp_from_gymnasium(env, horizon=H)) first"
        )
    return mdp


def as_index_array(name: str, value, size: int | None = None, *, ndim: int | None = None) -> np.ndarray:
    """An int64 copy of integer indices ``value``, each in [0, size) (only >= 0 if ``size`` is None).

    Float, boolean and other non-integer arrays raise (a float index is a mistake, not an index); so do
    negative indices, which numpy would read from the end.
    """
    array = np.asarray(value)
    if array.size == 0 and array.dtype.kind == "f":
        array = array.astype(np.int64)  # np.asarray([]) is float64
    if array.dtype.kind not in "iu":
        raise ValueError(f"{name}: expected integer indices, got dtype {array.dtype}")
    if ndim is not None and array.ndim != ndim:
        raise ValueError(f"{name}: expected a {ndim}-dimensional array of indices, got shape {array.shape}")
    if array.size:
        bad = (array < 0) if size is None else (array < 0) | (array >= size)
        if np.any(bad):
            index = tuple(int(i) for i in np.argwhere(bad)[0])
            bounds = ">= 0" if size is None else f"in [0, {size})"
            raise ValueError(f"{name}: expected indices {bounds}, got {array[index]} at index {index}")
        if array.dtype.kind == "u" and int(array.max()) > np.iinfo(np.int64).max:
            raise ValueError(f"{name}: expected indices below 2**63, got {array.max()}")
    return array.astype(np.int64, copy=True)


def as_trajectory_arrays(states, actions, n_states: int | None = None, n_actions: int | None = None,
                         horizon: int | None = None, *, names: tuple[str, str] = ("states", "actions")
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Check K trajectories: int64 copies of ``states (K, H+1)`` in [0, S) and ``actions (K, H)`` in [0, A).

    ``horizon``: if given, H must equal it; otherwise any H >= 1. Bounds are only checked for >= 0 when S or A
    is None.
    """
    states_name, actions_name = names
    states = as_index_array(states_name, states, n_states, ndim=2)
    actions = as_index_array(actions_name, actions, n_actions, ndim=2)
    steps = actions.shape[1] if horizon is None else horizon
    if states.shape != (actions.shape[0], steps + 1) or actions.shape[1] != steps or steps < 1:
        expected_h = "H >= 1" if horizon is None else f"H = {horizon}"
        raise ValueError(
            f"{states_name}, {actions_name}: expected shapes (K, H+1) and (K, H) with {expected_h}, got "
            f"{states.shape} and {actions.shape}"
        )
    return states, actions


def _interval(low_open: bool, high_open: bool) -> str:
    return f"{'(' if low_open else '['}0, 1{')' if high_open else ']'}"
