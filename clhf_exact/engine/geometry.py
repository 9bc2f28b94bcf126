"""The cost geometry of an (MDP, costs) pair: computed once, shared by both engines.

The layered MDP of :mod:`clhf_exact.engine.augmented` and the dense lattice of :mod:`clhf_exact.engine.lattice` both
start from the same numbers: the valid triples (s, a, s') (Section 2.1: P(s' | s, a) > 0), the exact integer costs
D·c_n of each, their extremes and the step g_n (the gcd of the costs' differences) of the lattice h·low + g·Z on which
the cumulative costs lie, and, per layer, the window of cumulative costs that can still go either way. At scale the
gather of the integer costs of the valid triples alone reads every S·A·S·N entry, so it is done once per pair here,
behind a :class:`PairCache` (the kind of cache the lattice and the layered MDP use too).
"""

from __future__ import annotations

import dataclasses
import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable
from functools import cached_property
from typing import TypeVar

import numpy as np

from clhf_exact._validation import read_only
from clhf_exact.costs import Costs
from clhf_exact.mdp import FiniteMDP

T = TypeVar("T")


@dataclasses.dataclass(frozen=True, eq=False)
class CostGeometry:
    """The valid triples and the integer-cost lattice of (mdp, costs); every array read-only.

    Attributes:
        triples: ``(s, a, s')``, three int ``(T,)`` arrays of the valid triples in row-major order.
        values: int64 ``(N, T)``, D·c_n of each valid triple (:attr:`Costs.integer_values` there).
        low, high: int64 ``(N,)``, the smallest and largest of them per constraint.
        steps: int64 ``(N,)``, the gcd of ``values − low`` per constraint (1 where all are equal).
        thresholds: int64 ``(N,)``, D·θ_n; horizon: H; n_states: S.
        windows: int64 ``(H + 1, N, 2)`` (computed on first use): per layer h and constraint, the offsets [lo, hi]
            (in steps above h·low) of the cumulative costs that can still end either way; below lo the constraint
            can no longer be violated, above hi it is certain to be.
        top: int64 ``(N,)``: the largest offset at the end, (θ − H·low) // g.
    """

    triples: tuple[np.ndarray, np.ndarray, np.ndarray]
    values: np.ndarray
    low: np.ndarray
    high: np.ndarray
    steps: np.ndarray
    thresholds: np.ndarray
    horizon: int
    n_states: int

    @cached_property
    def _windows_and_top(self) -> tuple[np.ndarray, np.ndarray]:
        # Only the lattice reads these (H + 1 rows): the layered build of a huge horizon never asks for them.
        layer_windows, top = windows(self.horizon, self.low, self.high, self.steps, self.thresholds)
        return read_only(layer_windows), read_only(top)

    @property
    def windows(self) -> np.ndarray:
        return self._windows_and_top[0]

    @property
    def top(self) -> np.ndarray:
        return self._windows_and_top[1]

    @cached_property
    def entry_count(self) -> int:
        """Σ_h S·P_h, the entries of the dense lattice (P_h = Π_n (K_n(h) + 2), a VIOLATED slot per axis)."""
        widths = np.maximum(0, self.windows[:, :, 1] - self.windows[:, :, 0] + 1).astype(np.float64)
        return int(min(self.n_states * np.prod(widths + 1, axis=1).sum(), 2**62))


def windows(
    horizon: int, low: np.ndarray, high: np.ndarray, steps: np.ndarray, thresholds: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The per-layer windows ``(H + 1, N, 2)`` and the top offsets ``(N,)`` of :class:`CostGeometry`, in Python
    integers until the end (thresholds and horizons can be large, and nothing here may wrap around)."""
    h = np.arange(horizon + 1, dtype=object)[:, None]
    low_o, high_o, steps_o, theta = (
        np.array([int(v) for v in x], dtype=object) for x in (low, high, steps, thresholds)
    )
    top = (theta - horizon * low_o) // steps_o
    span = (high_o - low_o) // steps_o
    never = (theta - h * low_o - (horizon - h) * high_o) // steps_o
    lo = np.maximum(0, never + 1)
    hi = np.minimum(top[None, :], h * span[None, :])
    stacked = np.stack([lo, hi], axis=-1)
    stacked = np.maximum(np.minimum(stacked, 2**62), -(2**62)).astype(np.int64)
    return stacked, np.array([int(v) for v in top], dtype=np.int64)


def content_key(mdp: FiniteMDP, costs: Costs) -> tuple[str, str]:
    """``(mdp.fingerprint, costs.fingerprint)``, hashed side by side when neither is known yet (hashlib releases the
    GIL: at S = 2,500 the tables are 750 MB, half a second of hashing)."""
    if "fingerprint" in mdp.__dict__ or "fingerprint" in costs.__dict__:
        return mdp.fingerprint, costs.fingerprint
    costs_hash = threading.Thread(target=lambda: costs.fingerprint)
    costs_hash.start()
    try:
        mdp_fingerprint = mdp.fingerprint
    finally:
        costs_hash.join()
    return mdp_fingerprint, costs.fingerprint


class PairCache:
    """The last few structures built from an (mdp, costs) pair (and an ``extra`` key), found by identity, else by
    content (:func:`content_key`).

    ``by_content=False`` compares contents only when both fingerprints are already known or the tables are small
    (at most :data:`CONTENT_KEY_BYTES`): hashing the tables of a large problem just to look here (half a second at
    S = 2,500) would cost more than the structure it finds, so there a pair is found by identity alone (pass the same
    ``Costs`` object, not an array or ``thresholds=``, to reuse it). An entry holds its pair weakly (the structure
    itself may hold it), and a dead pair's entry is found by nothing.
    """

    def __init__(self, size: int, *, by_content: bool):
        self._size, self._by_content = size, by_content
        # (id(mdp), id(costs), *extra) -> (weak mdp, weak costs, structure)
        self._entries: OrderedDict[tuple, tuple] = OrderedDict()

    def get(self, mdp: FiniteMDP, costs: Costs, build: Callable[[], T], extra: tuple = ()) -> T:
        """The cached structure of (mdp, costs, extra), or ``build()``'s, kept."""
        identity = (id(mdp), id(costs), *extra)
        entry = self._entries.get(identity)
        if entry is not None and entry[0]() is mdp and entry[1]() is costs:
            self._entries.move_to_end(identity)
            return entry[2]
        if self._by_content or _hashable(mdp, costs):
            content = (*content_key(mdp, costs), *extra)
            for key, (mdp_ref, costs_ref, structure) in self._entries.items():
                cached_mdp, cached_costs = mdp_ref(), costs_ref()
                if (
                    cached_mdp is not None
                    and cached_costs is not None
                    and (self._by_content or _hashable(cached_mdp, cached_costs))
                    and (*content_key(cached_mdp, cached_costs), *key[2:]) == content
                ):
                    self._entries.move_to_end(key)
                    return structure
        structure = build()
        self._entries[identity] = (weakref.ref(mdp), weakref.ref(costs), structure)
        self._entries.move_to_end(identity)
        if len(self._entries) > self._size:
            self._entries.popitem(last=False)
        return structure


#: Tables of at most this many bytes in all (as hashed: a stride-0 view counts at its full size) are compared by
#: content in a :class:`PairCache` that is not keyed by content: their hash takes milliseconds.
CONTENT_KEY_BYTES = 1 << 26


def _hashable(mdp: FiniteMDP, costs: Costs) -> bool:
    """Whether both fingerprints are known, or cheap to compute."""
    if "fingerprint" in mdp.__dict__ and "fingerprint" in costs.__dict__:
        return True
    tables = (mdp.initial, mdp.transition, mdp.reward, costs.integer_values)
    return sum(table.nbytes for table in tables) <= CONTENT_KEY_BYTES


_CACHE = PairCache(16, by_content=False)


def cost_geometry(mdp: FiniteMDP, costs: Costs) -> CostGeometry:
    """The :class:`CostGeometry` of (mdp, costs), cached (:class:`PairCache`, the last few pairs)."""
    return _CACHE.get(mdp, costs, lambda: _build_geometry(mdp, costs))


def _build_geometry(mdp: FiniteMDP, costs: Costs) -> CostGeometry:
    valid = mdp.valid
    s, a, s_next = np.nonzero(valid)
    triples = (read_only(s), read_only(a), read_only(s_next))
    # The triples' entries by index: a boolean mask would scan all N·S·A·S entries.
    values = read_only(np.ascontiguousarray(costs.integer_values[:, s, a, s_next]))
    low, high = values.min(axis=1), values.max(axis=1)
    steps = np.gcd.reduce(values - low[:, None], axis=1)
    steps = np.where(steps > 0, steps, 1)
    low, high, steps = (read_only(np.asarray(x, dtype=np.int64)) for x in (low, high, steps))
    return CostGeometry(
        triples,
        values,
        low,
        high,
        steps,
        read_only(np.array(costs.integer_thresholds, dtype=np.int64)),
        mdp.horizon,
        mdp.n_states,
    )
