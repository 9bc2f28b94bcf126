"""The cost-augmented layered MDP: nodes (h, s, C_h) with exact cumulative costs.

Every exact quantity about chance constraints is a function of the augmented state (h, s, C_h) with
C_h = (C_{1,h}, ..., C_{N,h}) the cumulative costs before step h (Theorem 2). This module builds, once per
(MDP, costs, θ), the layers h = 0..H of reachable (s, C) pairs (reachable under *some* policy, so one
structure serves every policy), with sparse transitions between consecutive layers.

Cumulative costs are integers (costs scaled by their common denominator, see :mod:`clhf_exact.costs`),
so the violation test C_n > θ_n at the end is exact, and ν = 0 counts as safe.

Collapse (``collapse=True``): with r steps left, violation is already certain if some n has
C_n + r · min c_n > θ_n, and impossible if every n has C_n + r · max c_n ≤ θ_n (min and max over the valid
triples of the cost table); then C is forgotten and the node becomes one of two absorbing flags per state.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict

import numpy as np
import scipy.sparse as sp

from clhf_exact.costs import Costs, as_costs
from clhf_exact.mdp import FiniteMDP

UNDECIDED = 0
SAFE = 1
VIOLATED = 2

#: Default cap on the nodes of one layer; past it the build stops with an error rather than exhausting memory.
MAX_LAYER_NODES = 5_000_000


@dataclasses.dataclass(frozen=True, eq=False)
class Layer:
    """The nodes of one layer h.

    Attributes:
        states: int64 ``(n_h,)``, the MDP state of each node.
        cumulative: int64 ``(n_h, N)``, D · C_h exactly (zeros on decided nodes, whose C is forgotten).
        status: int8 ``(n_h,)``: ``UNDECIDED`` (0), ``SAFE`` (1: violation impossible), ``VIOLATED``
            (2: violation certain).
    """

    states: np.ndarray
    cumulative: np.ndarray
    status: np.ndarray

    @property
    def size(self) -> int:
        return int(self.states.shape[0])


@dataclasses.dataclass(frozen=True, eq=False)
class LayeredMDP:
    """The cost-augmented layered MDP of ``mdp`` and ``costs``.

    Attributes:
        mdp, costs, collapse: what it was built from.
        layers: ``H + 1`` :class:`Layer` objects, h = 0..H (layer H holds the final nodes (s_{H+1}, C_{H+1}),
            all decided).
        transitions: ``H`` CSR matrices; ``transitions[h]`` has shape ``(n_h · A, n_{h+1})`` and entry
            ``[i · A + a, j]`` = P(next node j | node i, action a).
        initial: ``(n_0,)`` probability of each node of layer 0.
    """

    mdp: FiniteMDP
    costs: Costs
    collapse: bool
    layers: tuple
    transitions: tuple
    initial: np.ndarray

    @property
    def horizon(self) -> int:
        return self.mdp.horizon

    @property
    def layer_sizes(self) -> list[int]:
        return [layer.size for layer in self.layers]

    @property
    def n_nodes(self) -> int:
        """Number of augmented states over all layers."""
        return sum(self.layer_sizes)

    @property
    def n_state_actions(self) -> int:
        """Number of (node, action) pairs over layers 0..H-1: the variables of the occupancy LP."""
        return sum(self.layer_sizes[:-1]) * self.mdp.n_actions

    @property
    def violated(self) -> np.ndarray:
        """Boolean ``(n_H,)``: final nodes whose trajectory violates, I(ν(τ) > 0)."""
        return self.layers[-1].status == VIOLATED

    @property
    def transposed(self) -> tuple:
        """``transitions[h].T`` as CSR ``(n_{h+1}, n_h · A)``, built once, for the forward passes."""
        cached = self.__dict__.get("_transposed")
        if cached is None:
            cached = tuple(matrix.T.tocsr() for matrix in self.transitions)
            object.__setattr__(self, "_transposed", cached)
        return cached

    def expected_reward(self, h: int) -> np.ndarray:
        """E[r(s, a, S') | node, a] for layer h; shape ``(n_h, A)``."""
        return self.mdp.expected_reward[self.layers[h].states]

    def locate(self, h: int, states: np.ndarray, cumulative: np.ndarray) -> np.ndarray:
        """Node indices of layer h for the given states ``(K,)`` and exact integer C_h ``(K, N)``.

        Raises if some pair is not a node (not reachable).
        """
        states = np.asarray(states, dtype=np.int64)
        cumulative = np.asarray(cumulative, dtype=np.int64).reshape(len(states), -1)
        status = _status(cumulative, self.horizon - h, self._bounds, self.costs.integer_thresholds, self.collapse)
        keys = _keys(states, status, np.where(status[:, None] == UNDECIDED, cumulative, 0))
        table = self._lookup[h]
        found = np.searchsorted(table["sorted_keys"], keys)
        found = np.minimum(found, len(table["sorted_keys"]) - 1)
        if not np.all(table["sorted_keys"][found] == keys):
            raise ValueError(f"states: some (s, C_h) pairs are not reachable nodes of layer {h}")
        return table["order"][found]

    @property
    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return _cost_bounds(self.mdp, self.costs)

    @property
    def _lookup(self) -> list[dict]:
        cached = self.__dict__.get("_lookup_cache")
        if cached is None:
            cached = []
            for layer in self.layers:
                keys = _keys(layer.states, layer.status, layer.cumulative)
                order = np.argsort(keys, kind="stable")
                cached.append({"sorted_keys": keys[order], "order": order})
            object.__setattr__(self, "_lookup_cache", cached)
        return cached

    def __repr__(self) -> str:
        return (
            f"LayeredMDP(S={self.mdp.n_states}, A={self.mdp.n_actions}, H={self.horizon}, "
            f"N={self.costs.n_constraints}, collapse={self.collapse}, nodes={self.n_nodes})"
        )


def _cost_bounds(mdp: FiniteMDP, costs: Costs) -> tuple[np.ndarray, np.ndarray]:
    """min_n and max_n of the integer costs over valid triples, each ``(N,)``."""
    valid = mdp.valid
    values = costs.integer_values[:, valid]
    return values.min(axis=1), values.max(axis=1)


def _status(cumulative, steps_left, bounds, thresholds, collapse) -> np.ndarray:
    low, high = bounds
    if steps_left == 0 or collapse:
        certain = np.any(cumulative + steps_left * low > thresholds, axis=1)
        impossible = np.all(cumulative + steps_left * high <= thresholds, axis=1)
    else:
        certain = impossible = np.zeros(len(cumulative), dtype=bool)
    return np.where(certain, VIOLATED, np.where(impossible, SAFE, UNDECIDED)).astype(np.int8)


def _keys(states, status, cumulative) -> np.ndarray:
    """One structured key per node so that nodes sort and compare as rows (state, status, C)."""
    columns = np.column_stack([states.astype(np.int64), status.astype(np.int64), cumulative.astype(np.int64)])
    return np.ascontiguousarray(columns).view(np.dtype((np.void, columns.dtype.itemsize * columns.shape[1]))).ravel()


def build_layered_mdp(mdp: FiniteMDP, costs, thresholds=None, *, collapse: bool = True,
                      max_layer_nodes: int = MAX_LAYER_NODES) -> LayeredMDP:
    """Build the cost-augmented layered MDP (see the module docstring).

    Args:
        mdp: the MDP.
        costs: :class:`Costs` or an ``(N, S, A, S)`` array.
        thresholds: θ ``(N,)``, overriding those of ``costs``.
        collapse: forget C on nodes whose outcome is decided (exact for every quantity in this package
            except the full distribution of C_{H+1}, which needs ``collapse=False``).
        max_layer_nodes: raise instead of building a layer with more nodes than this.
    """
    costs = as_costs(costs, thresholds, mdp)
    n_actions = mdp.n_actions
    horizon = mdp.horizon
    bounds = _cost_bounds(mdp, costs)
    thresholds_int = costs.integer_thresholds
    n_constraints = costs.n_constraints

    # Valid triples grouped by s, so that the successors of a batch of nodes expand with np.repeat.
    triple_s, triple_a, triple_next = np.nonzero(mdp.valid)
    triple_p = mdp.transition[triple_s, triple_a, triple_next]
    triple_cost = costs.integer_values[:, triple_s, triple_a, triple_next].T
    counts = np.bincount(triple_s, minlength=mdp.n_states)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])

    start = np.nonzero(mdp.initial > 0)[0]
    start_cost = np.zeros((len(start), n_constraints), dtype=np.int64)
    start_status = _status(start_cost, horizon, bounds, thresholds_int, collapse)
    layers = [Layer(start.astype(np.int64), start_cost, start_status)]
    initial = mdp.initial[start].copy()
    transitions = []
    for h in range(horizon):
        layer = layers[-1]
        per_node = counts[layer.states]
        node = np.repeat(np.arange(layer.size), per_node)
        triple = np.repeat(offsets[layer.states] - np.cumsum(np.concatenate([[0], per_node[:-1]])), per_node)
        triple = triple + np.arange(len(node))
        next_states = triple_next[triple]
        parent_status = layer.status[node]
        cumulative = layer.cumulative[node] + triple_cost[triple]
        status = _status(cumulative, horizon - h - 1, bounds, thresholds_int, collapse)
        status = np.where(parent_status != UNDECIDED, parent_status, status).astype(np.int8)
        if collapse:
            cumulative[status != UNDECIDED] = 0
        keys = _keys(next_states, status, cumulative)
        unique_keys, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        if len(unique_keys) > max_layer_nodes:
            raise ValueError(
                f"layer {h + 1} would have {len(unique_keys)} augmented states, more than "
                f"max_layer_nodes={max_layer_nodes}; coarsen the costs (fewer distinct cumulative values) "
                "or raise max_layer_nodes"
            )
        layers.append(Layer(next_states[first], cumulative[first], status[first]))
        rows = node * n_actions + triple_a[triple]
        transitions.append(
            sp.csr_matrix((triple_p[triple], (rows, inverse.ravel())), shape=(layer.size * n_actions, len(unique_keys)))
        )
    for layer in layers:
        for array in (layer.states, layer.cumulative, layer.status):
            array.setflags(write=False)
    initial.setflags(write=False)
    return LayeredMDP(mdp, costs, collapse, tuple(layers), tuple(transitions), initial)


_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 8


def layered_mdp(mdp: FiniteMDP, costs, thresholds=None, *, collapse: bool = True) -> LayeredMDP:
    """:func:`build_layered_mdp`, cached on the contents of ``mdp`` and ``costs`` (the last few builds)."""
    costs = as_costs(costs, thresholds, mdp)
    key = (mdp.fingerprint, costs.fingerprint, collapse)
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    built = build_layered_mdp(mdp, costs, collapse=collapse)
    _CACHE[key] = built
    if len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return built
