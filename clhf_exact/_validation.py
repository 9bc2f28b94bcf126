"""Input checks shared by the model types.

Every check raises :class:`ValueError` (:class:`TypeError` for a wrong kind of object, :func:`check_mdp`) whose
message names the argument, what was expected and what was found, and never modifies its input (arrays are copied
before they are stored).
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import numbers
import sys
from collections.abc import Iterator, Sequence
from fractions import Fraction

import numpy as np

#: Absolute tolerance for "sums to one" checks of probability rows (floats from Gymnasium tables such as
#: 0.33333333333333337 + 0.3333333333333333 + 0.33333333333333337 are off by ~1e-16).
PROBABILITY_ATOL = 1e-9

#: The slack of every float comparison against an exact bound, "P^π(ν(T) > 0) ≤ δ + ROUND_OFF": the round-off of
#: a float sum of probabilities (~1e-16 per term), never a solver's tolerance (~1e-8). The one name for it,
#: everywhere (the feasibility of a C-CMDP or E-CMDP policy, of a CCPG iterate, of a loaded result).
ROUND_OFF = 1e-12

#: Largest denominator tried when a float is read as a rational (:func:`to_fraction`, :mod:`clhf_exact.costs`).
MAX_DENOMINATOR = 10**6

#: The largest number of demonstration steps an experiment accepts per size (its trajectories are held in memory).
MAX_STEPS = 10**9


class ArgumentTypeError(TypeError, ValueError):
    """A wrong kind of object: a :class:`TypeError`, and a :class:`ValueError` too, so that code catching the
    package's ``ValueError`` for bad input catches it as well."""


def check_real_array(name: str, value) -> None:
    """Raise unless ``value`` holds real numbers only: no complex (whose imaginary part a float cast would drop),
    booleans or strings (which a float cast reads as numbers). Elements of an object array may be Python or numpy
    reals and :class:`fractions.Fraction`.
    """
    if not isinstance(value, np.ndarray) and hasattr(value, "__array__"):
        value = np.asarray(value)  # a torch tensor, a pandas frame: its dtype says it all
    if isinstance(value, np.ndarray) and value.dtype != object:
        kinds = {_KINDS.get(value.dtype.kind)}
    else:
        try:
            elements = np.asarray(value, dtype=object).reshape(-1)
        except ValueError:
            return  # ragged: the conversion that follows reports it
        kinds = {_element_kind(v) for v in elements}
    found = {kind for kind in kinds if kind is not None}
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


_ADOPTED: contextvars.ContextVar[frozenset[int]] = contextvars.ContextVar("adopted", default=frozenset())


@contextlib.contextmanager
def adopting(*arrays: np.ndarray) -> Iterator[None]:
    """Within the block, :func:`as_float_array` keeps these float64 arrays (by identity) instead of copying them,
    and makes them read-only: for a builder that made the arrays itself and hands them over (a dense ``(S, A, S)``
    table at S = 2,500 is 250 MB, and each fresh copy costs its page faults). An array may be C-ordered or a
    read-only ``np.broadcast_to`` view of a C-ordered one (a table that repeats along some axes, such as a lake's
    r(s, a, s') = r(s')): see :func:`broadcast_base`."""
    token = _ADOPTED.set(_ADOPTED.get() | {id(array) for array in arrays})
    try:
        yield
    finally:
        _ADOPTED.reset(token)


def as_float_array(name: str, value, shape: Sequence[int | None] | None = None, *, copy: bool = True) -> np.ndarray:
    """Return a read-only float64 copy of ``value``, checking its shape and finiteness.

    ``shape`` may contain ``None`` for free axes. Complex, boolean and string input raises (see
    :func:`check_real_array`); an object array of :class:`fractions.Fraction` is read as floats. An array handed
    over with :func:`adopting` is kept, not copied. ``copy=False``, for an input that is read and not kept: a
    float64 array is returned as a read-only view of itself (the caller's array stays writable).
    """
    check_real_array(name, value)
    is_float_array = isinstance(value, np.ndarray) and value.dtype == np.float64
    adopted = is_float_array and broadcast_base(value).flags.c_contiguous and id(value) in _ADOPTED.get()
    try:
        if adopted:
            array = value
        elif is_float_array and not copy:
            array = value.view()
        else:
            array = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a numeric array, got {type(value).__name__} ({exc})") from None
    if shape is not None:
        expected = tuple(shape)
        if array.ndim != len(expected) or any(e is not None and e != a for e, a in zip(expected, array.shape)):
            shown = (
                "("
                + ", ".join("?" if e is None else str(e) for e in expected)
                + ("," if len(expected) == 1 else "")
                + ")"
            )
            raise ValueError(f"{name}: expected shape {shown}, got {array.shape}")
    # From the extremes (NaN propagates through min and max): no temporary as large as the array.
    distinct = broadcast_base(array)
    if array.size and not (np.isfinite(distinct.min()) and np.isfinite(distinct.max())):
        index = tuple(int(i) for i in np.argwhere(~np.isfinite(array))[0])
        raise ValueError(f"{name}: expected finite values, got {float(array[index])} at index {index}")
    array.setflags(write=False)
    return array


def read_only_float_array(values) -> np.ndarray:
    """A read-only float64 copy of ``values``: the arrays of frozen result objects cannot be edited in place."""
    array = np.array(values, dtype=np.float64)
    array.setflags(write=False)
    return array


def broadcast_base(array: np.ndarray) -> np.ndarray:
    """The part of ``array`` that holds its distinct entries: index 0 (kept as an axis of length 1) of every axis
    along which it repeats with stride 0, as in an ``np.broadcast_to`` view; ``array`` itself when there is none.

    Elementwise work on the base and :func:`rebroadcast` of the result equal the work on the whole array, at the
    base's size (a lake's cost table ``(N, S, A, S)`` depends on ``(n, a, s')`` only: 1/S of its entries).
    """
    repeated = [stride == 0 and length > 1 for stride, length in zip(array.strides, array.shape)]
    if not any(repeated):
        return array
    return array[tuple(slice(0, 1) if r else slice(None) for r in repeated)]


def rebroadcast(base: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """``base`` (the result of elementwise work on a :func:`broadcast_base`) as an array of ``shape``, read-only: a
    stride-0 view when the shapes differ, no copy. The arrays under ``base`` are made read-only too: a view
    reached through ``.base`` must not edit what it shows."""
    under: object = base
    while isinstance(under, np.ndarray):
        under.setflags(write=False)
        under = under.base
    return base if base.shape == tuple(shape) else np.broadcast_to(base, shape)


def update_digest(digest, array: np.ndarray) -> None:
    """Feed ``array``'s bytes in C order to ``digest`` (a :mod:`hashlib` hash) a contiguous part at a time: the
    digest of ``np.ascontiguousarray(array)``, without that copy of a :func:`broadcast_base` view."""
    if array.flags.c_contiguous or array.ndim <= 1:
        digest.update(np.ascontiguousarray(array).data)  # the buffer itself when contiguous: no copy of the bytes
        return
    for part in array:
        update_digest(digest, part)


def read_only(array: np.ndarray) -> np.ndarray:
    """``array`` itself, made read-only: for arrays that a frozen or cached object shares with every caller."""
    array.setflags(write=False)
    return array


#: Up to this many entries on the last axis, :func:`fold_last_axis` folds its columns (fewer than eight: NumPy adds
#: fewer than eight numbers left to right, so the sums are the same floats as ``sum(axis=-1)``).
FEW_ENTRIES = 7


def fold_last_axis(array: np.ndarray, ufunc: np.ufunc) -> np.ndarray:
    """``ufunc.reduce(array, axis=-1)`` (``np.add`` or ``np.maximum``), the same floats: for a short last axis as one
    elementwise pass per column. A reduction over it runs an inner loop per row, and an ``(H, S, A)`` policy table of a
    50×50 lake has 1.25 million rows of 5 (three times the time)."""
    if array.ndim == 0 or not 1 < array.shape[-1] <= FEW_ENTRIES:
        return ufunc.reduce(array, axis=-1)
    folded = array[..., 0].copy()
    for column in range(1, array.shape[-1]):
        ufunc(folded, array[..., column], out=folded)
    return folded


def are_probability_rows(array: np.ndarray) -> bool:
    """Whether ``array`` is non-negative and sums to one over its last axis (the test of
    :func:`check_probability_rows`, without the message)."""
    return bool(array.min(initial=0.0) >= 0 and np.all(np.abs(fold_last_axis(array, np.add) - 1.0) <= PROBABILITY_ATOL))


def check_probability_rows(name: str, array: np.ndarray, row_axes_description: str) -> None:
    """Check that ``array`` is non-negative and sums to one over its last axis."""
    if array.size and broadcast_base(array).min() < 0:  # no temporary as large as the array
        index = tuple(int(i) for i in np.argwhere(array < 0)[0])
        raise ValueError(f"{name}: expected non-negative probabilities, got {float(array[index])} at index {index}")
    sums = fold_last_axis(array, np.add)
    bad = np.abs(sums - 1.0) > PROBABILITY_ATOL
    if np.any(bad):
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{name}: expected every row {row_axes_description} to sum to 1, "
            f"got sum {float(sums[index])!r} at {row_axes_description.split('[')[0]}{list(index)}"
        )


def check_positive_int(name: str, value, minimum: int = 1, maximum: int | None = None) -> int:
    """An integer (not a bool) in [minimum, maximum] (``maximum`` None: no upper bound), as an int."""
    bound = f"{minimum}" if maximum is None else f"{minimum} and <= {maximum}"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: expected an integer >= {bound}, got {value!r}")
    if value < minimum or (maximum is not None and value > maximum):
        raise ValueError(f"{name}: expected an integer >= {bound}, got {value}")
    return int(value)


def check_seed(seed, name: str = "seed") -> int:
    """A seed for ``numpy.random.default_rng`` or ``torch.Generator.manual_seed``: an integer, not a bool, as an int."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"{name}: expected an integer, got {seed!r}")
    return int(seed)


def check_rng(rng, name: str = "rng") -> np.random.Generator:
    """A :class:`numpy.random.Generator` (never the global state or a legacy ``RandomState``); returns it.

    Raises :class:`ArgumentTypeError`.
    """
    if not isinstance(rng, np.random.Generator):
        raise ArgumentTypeError(
            f"{name}: expected a numpy.random.Generator (numpy.random.default_rng(seed)), got {type(rng).__name__}"
        )
    return rng


def check_choice(name: str, value, choices: Sequence[str]) -> str:
    """``value`` if it is one of the strings ``choices`` (a list or array holding one is not)."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name}: expected one of {list(choices)}, got {value!r}")
    return value


def check_positive_number(name: str, value, what: str = "") -> float:
    """A finite real > 0 (not a bool), as a float; ``what`` says in the message what the number is."""
    if (
        isinstance(value, (bool, np.bool_))
        or not isinstance(value, (int, float, np.integer, np.floating))
        or not (math.isfinite(value) and value > 0)
    ):
        raise ValueError(f"{name}: expected a positive finite number{f' ({what})' if what else ''}, got {value!r}")
    return float(value)


def check_number(
    name: str, value, low: float = -math.inf, high: float = math.inf, *, low_open: bool = False, high_open: bool = False
) -> float:
    """A finite real in [low, high] (``low_open``/``high_open``: that end open), as a float.

    Reals of any kind (:class:`fractions.Fraction` too), never a bool or a numeric string.
    """
    interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.integer, np.floating)):
        raise ValueError(f"{name}: expected a number in {interval}, got {value!r}")
    number = float(value)
    inside = (number > low if low_open else number >= low) and (number < high if high_open else number <= high)
    if not (math.isfinite(number) and inside):
        raise ValueError(f"{name}: expected a finite number in {interval}, got {value!r}")
    return number


def to_fraction(
    name: str, value, denominator: int | None = None, *, strict: bool = True, low=None, high=None
) -> Fraction:
    """``value`` as an exact rational, the package's one reader of floats as fractions (:mod:`clhf_exact.costs`).

    A :class:`fractions.Fraction` or an integer is exact already. A float is read as the shortest fraction
    (denominator ≤ :data:`MAX_DENOMINATOR`) whose nearest double it is; if there is none, ``strict`` raises (ties
    Σ c = θ could not be decided exactly), otherwise the float's exact binary value is returned (probabilities,
    which are only ever compared after an exact normalisation). ``denominator=D`` instead rounds a float to the
    grid k/D and requires other values to lie on it. ``low``/``high``: the value must lie in [low, high].
    """
    if isinstance(value, (bool, np.bool_, str, bytes)) or not isinstance(
        value, (numbers.Real, np.integer, np.floating)
    ):
        # float() would read True as 1 and "0.1" as 0.1.
        raise ValueError(f"{name}: expected a real number (int, float or fractions.Fraction), got {value!r}")
    if isinstance(value, Fraction):
        exact = value
    elif isinstance(value, (int, np.integer)):
        exact = Fraction(int(value))
    else:
        as_float = float(value)
        if not math.isfinite(as_float):
            raise ValueError(f"{name}: expected a finite number, got {value!r}")
        if denominator is not None:
            exact = Fraction(round(as_float * denominator), denominator)
        else:
            exact = Fraction(as_float).limit_denominator(MAX_DENOMINATOR)
            if float(exact) != as_float:
                if strict:
                    raise ValueError(
                        f"{name}: value {as_float!r} is not a rational with denominator <= {MAX_DENOMINATOR}, "
                        "so ties Σ c = θ cannot be decided exactly; pass exact fractions.Fraction values or "
                        "denominator=D to round every value to the grid k/D"
                    )
                exact = Fraction(as_float)
    if (low is not None and exact < low) or (high is not None and exact > high):
        raise ValueError(f"{name}: expected a number in [{low}, {high}], got {value!r}")
    if denominator is not None and (exact * denominator).denominator != 1:
        raise ValueError(f"{name}: value {exact} is not a multiple of 1/{denominator}")
    return exact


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


def check_mdp(mdp, name: str = "mdp", *, carried: bool = False):
    """Raise :class:`TypeError` unless ``mdp`` is a :class:`~clhf_exact.mdp.FiniteMDP`; returns it.

    With ``carried``, an object that carries one as ``.mdp`` (an environment instance such as
    :func:`~clhf_exact.envs.frozen_lake.frozen_lake`'s) is accepted too, and that MDP is returned.
    """
    # Only a loaded clhf_exact.mdp can have made a FiniteMDP; reading the class from sys.modules keeps this module
    # free of package imports, so that mdp.py (and everything else) can import it without a cycle.
    module = sys.modules.get("clhf_exact.mdp")
    if carried and module is not None and isinstance(getattr(mdp, "mdp", None), module.FiniteMDP):
        return mdp.mdp
    if module is None or not isinstance(mdp, module.FiniteMDP):
        raise TypeError(
            f"{name}: expected a clhf_exact.FiniteMDP, got {type(mdp).__module__}.{type(mdp).__qualname__}; "
            "for a Gymnasium toy-text environment call FiniteMDP.from_gymnasium(env) (or "
            "clhf_exact.envs.mdp_from_gymnasium(env, horizon=H)) first"
        )
    return mdp


def as_integer_array(name: str, value, ndim: int) -> np.ndarray:
    """An int64 copy of the integer array ``value`` with ``ndim`` axes (labels, counts; for indices, which must
    also be non-negative, see :func:`as_index_array`). An empty float array (``np.asarray([])``) counts as integer."""
    array = np.array(value, copy=True)
    if array.size == 0 and array.dtype.kind == "f":
        array = array.astype(np.int64)
    if array.dtype.kind not in "iu":
        raise ValueError(f"{name}: expected an integer array, got dtype {array.dtype}")
    if array.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dimensions, got shape {array.shape}")
    return array.astype(np.int64)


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


def as_trajectory_arrays(
    states,
    actions,
    n_states: int | None = None,
    n_actions: int | None = None,
    horizon: int | None = None,
    *,
    names: tuple[str, str] = ("states", "actions"),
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
