"""Cost functions, thresholds and exact cumulative-cost arithmetic.

A trajectory τ = (s_1, a_1, ..., s_H, a_H, s_{H+1}) violates the constraints iff

    ν(τ) = max_n ( Σ_h c_n(s_h, a_h, s_{h+1}) − θ_n ) > 0,

Equation (1) with the per-constraint thresholds θ_n of Algorithm 1 (θ_n = 0 in Definition 3). A tie,
ν(τ) = 0, is *safe*. Ties must be decided exactly: with floats, 0.2·30 − 0.3·20 is 4.4e-16 > 0.

The exact rule used everywhere in this package: every cost value and threshold is read as a rational
number p/q (the shortest fraction whose nearest double is the given float, q ≤ 10**6; or given directly
as :class:`fractions.Fraction`), all are scaled by the least common denominator D, and cumulative costs
are carried as integers, so "Σ_h c_n > θ_n" is an integer comparison. A float that is not such a short
rational raises an error; passing ``denominator=D`` instead rounds every value to the grid k/D, a
documented, deliberate rounding.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Sequence
from fractions import Fraction
from functools import cached_property
from typing import TYPE_CHECKING, Any, TypeAlias, cast

import numpy as np
import numpy.typing as npt

from clhf_exact._validation import (
    MAX_DENOMINATOR,
    as_float_array,
    as_trajectory_arrays,
    broadcast_base,
    check_bool,
    check_mdp,
    check_real_array,
    read_only,
    rebroadcast,
    to_fraction,
    update_digest,
)

if TYPE_CHECKING:
    from clhf_exact.mdp import FiniteMDP

#: Cumulative integer costs must stay below this in absolute value (int64 with head-room).
MAX_INTEGER_COST = 2**62


#: Costs as the exact functions take them (:func:`as_costs`): a :class:`Costs`, or c ``(N, S, A, S)`` (an
#: ``(S, A, S)`` array for N = 1) of floats, Fractions or strings such as ``"1/5"``.
CostsLike: TypeAlias = "Costs | npt.ArrayLike | Sequence[Any]"
#: Thresholds θ ``(N,)`` as the exact functions take them (``thresholds=``): floats, Fractions or strings.
ThresholdsLike: TypeAlias = "npt.ArrayLike | Sequence[Any]"


class _DerivedCosts:
    # Declared on a plain base class so that neither dataclasses nor type checkers take them for constructor
    # fields: Costs.__post_init__ sets them, and persistence saves only the fields.
    scale: int
    integer_values: np.ndarray
    integer_thresholds: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class Costs(_DerivedCosts):
    """N cost functions c_n(s, a, s') with thresholds θ_n, kept exactly.

    Args:
        values: c, shape ``(N, S, A, S)`` indexed ``[n, s, a, s']``; floats that are short rationals,
            or an object array of :class:`fractions.Fraction`.
        thresholds: θ, shape ``(N,)``; default zeros (Definition 3).
        bounded: check the paper's range c_n ∈ [-1, 1] (Definition 3); ``False`` opts out (a bool, nothing else).
        denominator: if given, round every value and threshold to the grid k/denominator instead of
            requiring exact short rationals.

    Complex, boolean and string values or thresholds raise (a float cast would drop or misread them).

    Attributes:
        values: float64 ``(N, S, A, S)``, read-only.
        thresholds: float64 ``(N,)``, read-only.
        scale: the common denominator D (int).
        integer_values: int64 ``(N, S, A, S)``, equal to D·c exactly.
        integer_thresholds: int64 ``(N,)``, equal to D·θ exactly.
    """

    values: np.ndarray
    thresholds: np.ndarray | None = None
    bounded: bool = True
    denominator: int | None = None

    def __post_init__(self) -> None:
        check_real_array("costs", self.values)
        if self.thresholds is not None:
            check_real_array("thresholds", self.thresholds)
        object.__setattr__(self, "bounded", check_bool("bounded", self.bounded))
        if isinstance(self.values, np.ndarray) and self.values.dtype == np.float64:
            raw_values = self.values  # read only; as_float_array below makes the one copy kept
        else:
            raw_values = np.array(self.values, dtype=object if _is_object(self.values) else np.float64)
        if raw_values.ndim != 4 or raw_values.shape[0] == 0:
            raise ValueError(f"costs: expected shape (N, S, A, S) with N >= 1, got {raw_values.shape}")
        n_constraints = raw_values.shape[0]
        raw_thresholds = _raw_thresholds(self.thresholds, n_constraints)
        if self.denominator is not None and (
            isinstance(self.denominator, (bool, np.bool_))
            or not isinstance(self.denominator, (int, np.integer))
            or self.denominator < 1
        ):
            raise ValueError(f"denominator: expected a positive integer, got {self.denominator!r}")
        values = as_float_array(
            "costs", raw_values if raw_values.dtype != object else raw_values.astype(np.float64), raw_values.shape
        )
        thresholds = as_float_array("thresholds", raw_thresholds.astype(np.float64), (n_constraints,))
        # A table that repeats along some axes (np.broadcast_to, as the lakes build theirs) is read and scaled once
        # per distinct entry, and its integers repeat the same way.
        distinct = broadcast_base(values)
        if self.bounded and values.size and (distinct.min() < -1 or distinct.max() > 1):
            index = tuple(int(i) for i in np.argwhere((values < -1) | (values > 1))[0])
            raise ValueError(
                f"costs: expected values in [-1, 1] (Definition 3), got {float(values[index])} at index {index}; "
                "pass bounded=False to allow other values"
            )

        if raw_values.dtype == object:
            flat = list(raw_values.reshape(-1))
            lookup = {key: i for i, key in enumerate(dict.fromkeys(flat))}
            unique_keys = list(lookup)
            inverse = np.array([lookup[v] for v in flat])
            first = np.unique(inverse, return_index=True)[1]
        else:
            unique_keys, first, inverse = _factorize(distinct.reshape(-1))
        # A first occurrence in the distinct entries is one in the whole table (index 0 on the repeated axes).
        cells_shape = raw_values.shape if raw_values.dtype == object else distinct.shape
        unique_fractions = []
        for key, position in zip(unique_keys, first):
            cell = np.unravel_index(int(position), cells_shape)
            unique_fractions.append(to_fraction(f"costs[{', '.join(map(str, cell))}]", key, self.denominator))
        threshold_fractions = _threshold_fractions(raw_thresholds, self.denominator)
        scale = math.lcm(*(f.denominator for f in unique_fractions + threshold_fractions))
        unique_integers = [int(f * scale) for f in unique_fractions]
        threshold_integers = [int(f * scale) for f in threshold_fractions]
        largest = max(abs(v) for v in unique_integers + threshold_integers)
        if largest >= MAX_INTEGER_COST:
            raise ValueError(
                f"costs: common denominator {scale} is too large for exact integer arithmetic "
                f"(scaled magnitude {largest}); use denominator=D with a smaller D"
            )
        integer_values = rebroadcast(
            np.array(unique_integers, dtype=np.int64)[np.asarray(inverse).reshape(-1)].reshape(cells_shape),
            raw_values.shape,
        )
        integer_thresholds = np.array(threshold_integers, dtype=np.int64)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "thresholds", thresholds)
        object.__setattr__(self, "scale", scale)
        integer_thresholds.setflags(write=False)
        object.__setattr__(self, "integer_values", integer_values)
        object.__setattr__(self, "integer_thresholds", integer_thresholds)

    @property
    def n_constraints(self) -> int:
        """N."""
        return self.values.shape[0]

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """``(N, S, A, S)``."""
        return self.values.shape

    @cached_property
    def fingerprint(self) -> str:
        digest = hashlib.sha1()
        update_digest(digest, self.integer_values)
        update_digest(digest, self.integer_thresholds)
        digest.update(str(self.scale).encode())
        return digest.hexdigest()

    def exact_values(self) -> tuple[np.ndarray, np.ndarray]:
        """c and θ as object arrays of :class:`fractions.Fraction`, ``(N, S, A, S)`` and ``(N,)``: exactly what is used."""
        as_fraction = np.vectorize(lambda v: Fraction(int(v), self.scale), otypes=[object])
        return as_fraction(self.integer_values), as_fraction(self.integer_thresholds)

    def with_thresholds(self, thresholds: ThresholdsLike | None) -> Costs:
        """The same cost functions with other thresholds θ ``(N,)`` (None: zeros), exactly.

        The costs are taken from their exact integers D·c, never re-read from their floats (costs given as
        fractions such as 333333333333333334/10¹⁸ have floats that are not short rationals, or that round to
        another rational); the result equals ``Costs(c, thresholds)`` built from the same exact c (same scale,
        integers and fingerprint). ``denominator``, if set, applies to the new thresholds as in the constructor.
        """
        raw_thresholds = _raw_thresholds(thresholds, self.n_constraints)
        float_thresholds = as_float_array("thresholds", raw_thresholds.astype(np.float64), (self.n_constraints,))
        threshold_fractions = _threshold_fractions(raw_thresholds, self.denominator)
        # c = k / D for the stored integers k and scale D; the c alone need only D / gcd(D, k...) (what the
        # constructor would have found without the old thresholds).
        distinct = broadcast_base(self.integer_values)
        common = math.gcd(self.scale, int(np.gcd.reduce(np.abs(distinct), axis=None)))
        value_scale = self.scale // common
        scale = math.lcm(value_scale, *(f.denominator for f in threshold_fractions))
        factor = scale // value_scale
        threshold_integers = [int(f * scale) for f in threshold_fractions]
        largest_value = int(np.max(np.abs(distinct))) // common * factor
        largest = max([largest_value] + [abs(v) for v in threshold_integers])
        if largest >= MAX_INTEGER_COST:
            raise ValueError(
                f"thresholds: common denominator {scale} with the costs is too large for exact integer arithmetic "
                f"(scaled magnitude {largest}); use thresholds on the costs' grid or denominator=D with a smaller D"
            )
        integer_values = rebroadcast((distinct // common) * factor, self.integer_values.shape)
        integer_thresholds = read_only(np.array(threshold_integers, dtype=np.int64))
        result = object.__new__(Costs)
        for name, value in (
            ("values", self.values),
            ("thresholds", float_thresholds),
            ("bounded", self.bounded),
            ("denominator", self.denominator),
            ("scale", scale),
            ("integer_values", integer_values),
            ("integer_thresholds", integer_thresholds),
        ):
            object.__setattr__(result, name, value)
        return result

    def cumulative_integer_costs(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """D · Σ_h c_n(s_h, a_h, s_{h+1}) exactly, as int64 ``(K, N)``.

        Args:
            states: ``(K, H+1)`` int, in [0, S).
            actions: ``(K, H)`` int, in [0, A).
        """
        _, n_states, n_actions, _ = self.shape
        states, actions = as_trajectory_arrays(states, actions, n_states, n_actions)
        per_step = self.integer_values[:, states[:, :-1], actions, states[:, 1:]]
        return per_step.sum(axis=-1).T

    def violates(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """I(ν(τ) > 0) for each trajectory, decided exactly; bool ``(K,)``."""
        return np.any(self.cumulative_integer_costs(states, actions) > self.integer_thresholds, axis=1)

    def nu(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """ν(τ) = max_n Σ_h c_n − θ_n for each trajectory, float ``(K,)``.

        The sign of the returned float is exact (it is computed from the exact integer margin).
        """
        margin = (self.cumulative_integer_costs(states, actions) - self.integer_thresholds).max(axis=1)
        return margin / self.scale

    @cached_property
    def _largest_integer_value(self) -> int:
        # From the extremes: |values| would be a temporary as large as the table (250 MB at S = 2,500).
        distinct = broadcast_base(self.integer_values)
        return max(abs(int(distinct.max())), abs(int(distinct.min())))

    def check_compatible(self, mdp: FiniteMDP) -> None:
        """Raise if the cost table does not match the MDP's (S, A)."""
        check_mdp(mdp)
        expected = (self.n_constraints, mdp.n_states, mdp.n_actions, mdp.n_states)
        if self.values.shape != expected:
            hint = (
                "; for an MDP from Gymnasium (absorbing copies appended after Gymnasium's states), write the costs "
                "with clhf_exact.envs.gymnasium_mdp(env).lift_costs(...) or its entering/reward_below/taking helpers"
                if self.values.shape[1] < mdp.n_states
                else ""
            )
            raise ValueError(
                f"costs: expected shape (N, S, A, S) = {expected} for this MDP, got {self.values.shape}{hint}"
            )
        largest = self._largest_integer_value * mdp.horizon + int(np.max(np.abs(self.integer_thresholds)))
        if largest >= MAX_INTEGER_COST:
            raise ValueError(
                f"costs: cumulative integer costs over H = {mdp.horizon} steps may reach {largest}, "
                "beyond exact int64 arithmetic; use denominator=D with a smaller D"
            )

    def __repr__(self) -> str:
        assert self.thresholds is not None  # __post_init__ stores the float array
        return f"Costs(N={self.n_constraints}, scale={self.scale}, thresholds={self.thresholds.tolist()})"


#: Above this many distinct cost values :func:`_factorize` sorts (``np.unique``) instead of comparing.
FEW_DISTINCT = 16


def _factorize(flat: np.ndarray) -> tuple[list, np.ndarray, np.ndarray]:
    """The distinct values of ``flat`` (float64, finite), the position of each one's first occurrence and each
    entry's index into them: ``np.unique(..., return_index=True, return_inverse=True)`` up to the order of the
    values. Cost tables usually hold a handful of values (a hole, a step, zero), so one comparison pass per value
    replaces a sort of all S·A·S·N entries (at S = 2,500 seconds and several copies of the table); past
    :data:`FEW_DISTINCT` values it falls back to the sort."""
    codes = np.full(flat.shape, -1, dtype=np.int8)
    keys: list[float] = []
    first: list[int] = []
    start = 0
    while True:
        unassigned = codes[start:] < 0
        if not unassigned.any():
            return keys, np.array(first, dtype=np.int64), codes
        if len(keys) == FEW_DISTINCT:
            unique_keys, positions, inverse = np.unique(flat, return_index=True, return_inverse=True)
            return list(unique_keys), positions, inverse
        start += int(unassigned.argmax())
        key = flat[start]
        codes[flat == key] = len(keys)
        keys.append(key)
        first.append(start)


def _raw_thresholds(thresholds, n_constraints: int) -> np.ndarray:
    """θ as given, ``(N,)``: an object array if it holds fractions (kept exact), float64 otherwise; None is zeros."""
    if thresholds is None:
        return np.zeros(n_constraints)
    check_real_array("thresholds", thresholds)
    raw = np.array(thresholds, dtype=object if _is_object(thresholds) else np.float64)
    if raw.shape != (n_constraints,):
        raise ValueError(f"thresholds: expected shape ({n_constraints},), got {raw.shape}")
    return raw


def _threshold_fractions(raw_thresholds: np.ndarray, denominator: int | None) -> list[Fraction]:
    return [to_fraction(f"thresholds[{n}]", value, denominator) for n, value in enumerate(raw_thresholds)]


def _is_object(value) -> bool:
    """Whether ``value`` holds exact fractions (an object array), which must not pass through floats."""
    if isinstance(value, np.ndarray) and value.dtype != object:
        return False
    array = np.asarray(value, dtype=object)
    return any(isinstance(v, Fraction) for v in array.reshape(-1))


def as_costs(costs: CostsLike, thresholds: ThresholdsLike | None = None, mdp: FiniteMDP | None = None) -> Costs:
    """Accept a :class:`Costs` or an ``(N, S, A, S)`` array (plus optional θ ``(N,)``) and check it fits ``mdp``.

    A ``(S, A, S)`` array is read as a single cost function (N = 1).
    """
    if mdp is not None:
        check_mdp(mdp)
    if isinstance(costs, Costs):
        result = costs if thresholds is None else costs.with_thresholds(thresholds)
    else:
        check_real_array("costs", costs)
        array = np.asarray(costs, dtype=object if _is_object(costs) else np.float64)
        if array.ndim == 3:
            array = array[None]
        # Costs reads any array-like θ; its field is typed as the array it stores.
        result = Costs(array, cast("np.ndarray | None", thresholds))
    if mdp is not None:
        result.check_compatible(mdp)
    return result


__all__ = ["MAX_DENOMINATOR", "MAX_INTEGER_COST", "Costs", "CostsLike", "ThresholdsLike", "as_costs", "to_fraction"]
