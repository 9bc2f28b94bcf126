"""One family of policy results: what every solver and learner of the package returns.

:class:`PolicyResult` holds what all of them share, under one name per concept:

- ``status``, ``message``: the verdict and a one-line human-readable account of it;
- ``policy``, ``value``: the returned policy and its exact return v_r^π(P_1);
- ``violation_probability``, ``delta``: its exact P^π(ν(T) > 0) under the costs it was optimised against and the
  level δ of the chance constraint (Definition 3; ``None`` where the problem has none);
- ``multiplier``: the Lagrange multiplier λ of the chance constraint (a float, NaN where there is none); the
  E-CMDP (Definition 4) has one multiplier per constraint and is the one result where it is an ``(N,)`` read-only
  array;
- ``optimum``, ``relative_gap``: the exact optimum the result is compared with and
  (optimum − value) / max(|optimum|, 1e-12) (NaN where no optimum is known);
- ``wall_time``: seconds the call took;
- ``history``: a read-only :class:`History` of per-iteration float arrays; each result type documents its keys.

The extensions are :class:`~clhf_exact.solvers.optimal.ConstrainedResult` (exact optima),
:class:`~clhf_exact.learning.ccpg.CCPGResult` (Algorithm 1), :class:`~clhf_exact.solvers.markov_chance.MarkovChanceResult` (best
Markov policy) and :class:`~clhf_exact.learning.icrl.ICRLResult` (the ICRL baseline). All are frozen and built by keyword;
their ``repr`` is one summary line, not every array.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from clhf_exact._validation import ROUND_OFF, read_only_float_array


class History(Mapping):
    """A read-only mapping ``key -> float64 array`` (index = iteration), frozen at construction.

    Every array is a read-only copy; a missing key raises ``KeyError`` naming the keys there are.
    """

    __slots__ = ("_arrays",)
    _arrays: dict[str, np.ndarray]

    def __init__(self, arrays: Mapping | None = None) -> None:
        if arrays is not None and not isinstance(arrays, Mapping):
            raise TypeError(f"arrays: expected a mapping of name to array, got {type(arrays).__name__}")
        frozen = {str(key): read_only_float_array(values) for key, values in (arrays or {}).items()}
        object.__setattr__(self, "_arrays", frozen)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"History is read-only: cannot set {name!r}")

    def __getitem__(self, key: str) -> np.ndarray:
        try:
            return self._arrays[key]
        except KeyError:
            raise KeyError(f"history has no {key!r}; it has {sorted(self._arrays)}") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._arrays)

    def __len__(self) -> int:
        return len(self._arrays)

    def __repr__(self) -> str:
        return "History(" + ", ".join(f"{key}{array.shape}" for key, array in self._arrays.items()) + ")"


@dataclasses.dataclass(frozen=True)
class LearningCurve:
    """Exact numbers per recorded iterate, float arrays ``(T,)``: ``iteration``, ``value`` (return),
    ``violation`` (under the optimised costs) and ``true_violation`` (under monitored true costs, empty where
    unknown)."""

    iteration: np.ndarray
    value: np.ndarray
    violation: np.ndarray
    true_violation: np.ndarray

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            object.__setattr__(self, field.name, read_only_float_array(getattr(self, field.name)))

    def astuple(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.iteration, self.value, self.violation, self.true_violation


EMPTY_CURVE = LearningCurve(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0))


def relative_gap(optimum: float, value: float) -> float:
    """(optimum − value) / max(|optimum|, 1e-12): the shortfall of ``value`` relative to ``optimum``."""
    return (optimum - value) / max(abs(optimum), 1e-12)


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True, repr=False)
class PolicyResult:
    """The fields every policy result shares (see the module docstring for their meaning)."""

    status: str
    message: str
    # A policy of the engine layer above this module (which cannot name its classes): each result type narrows it,
    # and generic code hands it on to functions taking a PolicyLike.
    policy: Any
    value: float
    violation_probability: float
    delta: float | None
    multiplier: float | np.ndarray
    optimum: float
    relative_gap: float
    wall_time: float
    history: History = dataclasses.field(default_factory=History)

    def __post_init__(self) -> None:
        if not isinstance(self.history, History):
            object.__setattr__(self, "history", History(self.history))
        if isinstance(self.multiplier, np.ndarray):
            object.__setattr__(self, "multiplier", read_only_float_array(self.multiplier))
        else:
            object.__setattr__(self, "multiplier", float(self.multiplier))

    def learning_curve(self) -> LearningCurve:
        """The exact :class:`LearningCurve` of the run (empty for a result without iterations)."""
        return EMPTY_CURVE

    def _summary(self) -> list[str]:
        """Type-specific ``name=value`` parts of the ``repr`` (after the violation)."""
        return []

    def __repr__(self) -> str:
        parts = [f"status={self.status!r}", f"value={self.value:.6g}"]
        if self.delta is None:
            parts.append(f"violation={self.violation_probability:.4f}")
        else:
            sign = "≤" if self.violation_probability <= self.delta + ROUND_OFF else ">"
            parts.append(f"violation={self.violation_probability:.4f} {sign} δ={self.delta:g}")
        if np.isfinite(self.relative_gap) and self.relative_gap != 0:
            parts.append(f"gap={self.relative_gap:.2e}")
        parts.extend(self._summary())
        parts.append(f"{self.wall_time:.2f} s")
        return f"{type(self).__name__}({', '.join(parts)})"


__all__ = ["EMPTY_CURVE", "History", "LearningCurve", "PolicyResult", "relative_gap"]
