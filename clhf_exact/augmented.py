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

from clhf_exact.budget import check_within_budget, format_bytes
from clhf_exact.budget import memory_budget as memory_budget_bytes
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
        """Boolean ``(n_H,)``, read-only: final nodes whose trajectory violates, I(ν(τ) > 0)."""
        cached = self.__dict__.get("_violated")
        if cached is None:
            cached = self.layers[-1].status == VIOLATED
            cached.setflags(write=False)
            object.__setattr__(self, "_violated", cached)
        return cached

    @property
    def transposed(self) -> tuple:
        """``transitions[h].T`` as CSR ``(n_{h+1}, n_h · A)``, built once, for the forward passes (read-only)."""
        cached = self.__dict__.get("_transposed")
        if cached is None:
            cached = tuple(freeze_csr(matrix.T.tocsr()) for matrix in self.transitions)
            object.__setattr__(self, "_transposed", cached)
        return cached

    def expected_reward(self, h: int) -> np.ndarray:
        """E[r(s, a, S') | node, a] for layer h; shape ``(n_h, A)``, read-only."""
        rewards = self.mdp.expected_reward[self.layers[h].states]
        rewards.setflags(write=False)
        return rewards

    def locate(self, h: int, states: np.ndarray, cumulative: np.ndarray) -> np.ndarray:
        """Node indices of layer h for the given states ``(K,)`` and exact integer C_h ``(K, N)``.

        Raises if some pair is not a node (not reachable).
        """
        states = np.asarray(states, dtype=np.int64)
        cumulative = np.asarray(cumulative, dtype=np.int64).reshape(len(states), -1)
        status = _status(cumulative, self.horizon - h, self._bounds, self.costs.integer_thresholds, self.collapse)
        keys = _keys(states, status, np.where(status[:, None] == UNDECIDED, cumulative, 0))
        sorted_keys, order = self._lookup[h]
        found = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
        if not np.all(sorted_keys[found] == keys):
            raise ValueError(f"states: some (s, C_h) pairs are not reachable nodes of layer {h}")
        return order[found]

    @property
    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return _cost_bounds(self.mdp, self.costs)

    @property
    def _lookup(self) -> tuple:
        """Per layer ``(sorted_keys, order)``: the node keys sorted, and the node index of each (read-only)."""
        cached = self.__dict__.get("_lookup_cache")
        if cached is None:
            tables = []
            for layer in self.layers:
                keys = _keys(layer.states, layer.status, layer.cumulative)
                order = np.argsort(keys, kind="stable")
                sorted_keys = keys[order]
                sorted_keys.setflags(write=False)
                order.setflags(write=False)
                tables.append((sorted_keys, order))
            cached = tuple(tables)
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


#: Bytes per candidate (node, next state) pair while a layer is expanded: the int64 node, triple, next-state
#: and row indices, the int64 cumulative costs and sort keys (N + 2 columns), np.unique's sort order, inverse and
#: sorted copy, and the COO/CSR copies of the transitions. Measured (tracemalloc peak above the finished
#: structure, 4 M candidates, S = 16, A = 4): 142 bytes for N = 1, 178 for N = 2.
_CANDIDATE_BYTES = 112
_CANDIDATE_BYTES_PER_CONSTRAINT = 36
#: Layers per vectorised chunk of the a-priori size bound (keeps the projection cheap for huge horizons).
_BOUND_CHUNK = 1 << 20


def _lattice_steps(mdp: FiniteMDP, costs: Costs, low: np.ndarray) -> np.ndarray:
    """g_n ``(N,)``: the gcd of c_n − min c_n over valid triples, so every C_{n,h} lies on h·min c_n + g_n·Z."""
    values = costs.integer_values[:, mdp.valid] - low[:, None]
    steps = np.gcd.reduce(values, axis=1)
    return np.where(steps > 0, steps, 1)


class _SizeBound:
    """An a-priori upper bound on the number of nodes of layer h, from the cost lattice and the collapse window.

    Per state, the undecided C_h of layer h lie on the lattice h·low + g·Z inside [h·low, h·high]; with collapse, also
    below θ − r·low (else violation is certain) and, for some n, above θ − r·high (else it is impossible), r = H − h.
    The count is Π_n A_n − Π_n B_n (box minus its all-safe corner), capped by the number of distinct sums of h of
    the k distinct cost vectors, C(h + k − 1, k − 1); times S, plus the 2 S decided nodes. Floats: an estimate only.
    """

    def __init__(self, mdp: FiniteMDP, costs: Costs, bounds: tuple[np.ndarray, np.ndarray], collapse: bool):
        self.horizon = mdp.horizon
        self.n_states = mdp.n_states
        self.collapse = collapse
        self._sources = (mdp, costs, bounds)
        self._prepared = False

    def _prepare(self) -> None:
        """The lattice steps and the count of distinct cost vectors, computed only if a projection needs them."""
        mdp, costs, (low, high) = self._sources
        self.low, self.high = low.astype(np.float64), high.astype(np.float64)
        self.steps = _lattice_steps(mdp, costs, low).astype(np.float64)
        self.thresholds = costs.integer_thresholds.astype(np.float64)
        self.extra_vectors = len(np.unique(costs.integer_values[:, mdp.valid].T, axis=0)) - 1
        self._prepared = True

    def __call__(self, h: np.ndarray) -> np.ndarray:
        """Upper bounds ``(len(h),)`` on the node counts of layers ``h`` (float)."""
        if not self._prepared:
            self._prepare()
        h = np.asarray(h, dtype=np.float64)[:, None]
        steps_left = self.horizon - h
        top = h * self.high
        if self.collapse:
            top = np.minimum(top, self.thresholds - steps_left * self.low)
            safe_top = np.minimum(top, self.thresholds - steps_left * self.high)
        else:
            safe_top = h * self.low - 1
        box = np.maximum(0.0, np.floor((top - h * self.low) / self.steps) + 1)
        safe = np.maximum(0.0, np.floor((safe_top - h * self.low) / self.steps) + 1)
        undecided = np.prod(box, axis=1) - (np.prod(safe, axis=1) if self.collapse else 0.0)
        if self.extra_vectors > 0:
            k = self.extra_vectors
            h1 = h[:, 0]
            log_count = _log_binomial(h1 + k, np.full_like(h1, k))
            undecided = np.minimum(undecided, np.exp(np.minimum(log_count, 700.0)))
        else:
            undecided = np.minimum(undecided, 1.0)
        return self.n_states * (undecided + 2.0)


def _log_binomial(n: np.ndarray, k: np.ndarray) -> np.ndarray:
    from scipy.special import gammaln

    return gammaln(n + 1) - gammaln(k + 1) - gammaln(n - k + 1)


def _projected_bytes(bound: _SizeBound, first: int, current: int, node_bytes: float, edge_bytes: float,
                     limit: float) -> float:
    """Bytes of the layers ``first..H`` and of the transitions out of layers ``first − 1..H − 1``.

    Layer h' counts min(bound(h'), current) nodes of ``node_bytes`` each, plus ``edge_bytes`` per node for its
    outgoing transitions (layer ``first − 1`` has ``current`` nodes); stops early once past ``limit``.
    """
    total = current * edge_bytes
    for chunk in range(first, bound.horizon + 1, _BOUND_CHUNK):
        layers = np.arange(chunk, min(chunk + _BOUND_CHUNK, bound.horizon + 1))
        sizes = np.minimum(bound(layers), current)
        total += float(sizes.sum()) * node_bytes + float(sizes[layers < bound.horizon].sum()) * edge_bytes
        if total > limit:
            break
    return total


def _layer_bytes(layer: Layer) -> int:
    return layer.states.nbytes + layer.cumulative.nbytes + layer.status.nbytes


def _matrix_bytes(matrix: sp.csr_matrix) -> int:
    # Counted twice: ``transposed`` holds a copy once the forward passes have built it.
    return 2 * (matrix.data.nbytes + matrix.indices.nbytes + matrix.indptr.nbytes)


def build_layered_mdp(mdp: FiniteMDP, costs, thresholds=None, *, collapse: bool = True,
                      max_layer_nodes: int = MAX_LAYER_NODES, memory_budget=None) -> LayeredMDP:
    """Build the cost-augmented layered MDP (see the module docstring).

    Args:
        mdp: the MDP.
        costs: :class:`Costs` or an ``(N, S, A, S)`` array.
        thresholds: θ ``(N,)``, overriding those of ``costs``.
        collapse: forget C on nodes whose outcome is decided (exact for every quantity in this package
            except the full distribution of C_{H+1}, which needs ``collapse=False``).
        max_layer_nodes: raise instead of building a layer with more nodes than this.
        memory_budget: bytes (int, or a string like ``"2GB"``) the structure may take; default
            :func:`clhf_exact.budget.memory_budget` (a fraction of the available memory, or
            ``$CLHF_EXACT_MEMORY_BUDGET``).

    Raises:
        ValueError: before allocating, if the next layer's expansion would exceed the budget, or if the
            projected size of the whole structure does (an estimate: bytes held plus, for every later layer,
            the smaller of its a-priori bound and the current layer's size, times the bytes per node).
    """
    costs = as_costs(costs, thresholds, mdp)
    budget = memory_budget_bytes(memory_budget)
    n_actions = mdp.n_actions
    horizon = mdp.horizon
    bounds = _cost_bounds(mdp, costs)
    thresholds_int = costs.integer_thresholds
    n_constraints = costs.n_constraints
    size_bound = _SizeBound(mdp, costs, bounds, collapse)
    advice = ("coarsen the costs (Costs(..., denominator=D): fewer distinct cumulative values), shorten the "
              "horizon, or use fewer constraints")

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
    held = _layer_bytes(layers[0])
    # A node: its state, status and N costs; its rows of ``transitions`` and ``transposed`` (int32 indptr per
    # action, float64 data and int32 indices per edge, both twice), with the successors averaged over states.
    node_bytes, edge_bytes = 9 + 8 * n_constraints, 8 * n_actions + 24 * float(counts.mean())
    _check_projection(layers, held, size_bound, node_bytes, edge_bytes, budget, advice)
    for h in range(horizon):
        layer = layers[-1]
        per_node = counts[layer.states]
        n_candidates = int(per_node.sum())
        needed = n_candidates * (_CANDIDATE_BYTES + _CANDIDATE_BYTES_PER_CONSTRAINT * n_constraints)
        if held + needed > budget:
            check_within_budget(
                f"expanding layer {h} of the layered MDP ({layer.size:,} nodes, {n_candidates:,} candidate successors)",
                needed, budget, in_use=held, advice=advice)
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
        del node, next_states, parent_status, cumulative, status, keys, unique_keys, first
        transitions.append(freeze_csr(
            sp.csr_matrix((triple_p[triple], (rows, inverse.ravel())), shape=(layer.size * n_actions, layers[-1].size))
        ))
        del rows, inverse, triple
        held += _layer_bytes(layers[-1]) + _matrix_bytes(transitions[-1])
        _check_projection(layers, held, size_bound, node_bytes, edge_bytes, budget, advice)
    for layer in layers:
        for array in (layer.states, layer.cumulative, layer.status):
            array.setflags(write=False)
    initial.setflags(write=False)
    return LayeredMDP(mdp, costs, collapse, tuple(layers), tuple(transitions), initial)


def _check_projection(layers, held: int, size_bound: _SizeBound, node_bytes: float, edge_bytes: float, budget,
                      advice) -> None:
    """Refuse early when the ``held`` bytes built so far plus a projection of the remaining layers exceed the budget."""
    h = len(layers) - 1
    current = layers[-1].states.shape[0]
    if h == size_bound.horizon or held + current * (size_bound.horizon - h + 1) * (node_bytes + edge_bytes) <= budget:
        return  # even as large as this layer, every later one fits: no need for the a-priori bound
    projected = _projected_bytes(size_bound, h + 1, current, node_bytes, edge_bytes, budget - held)
    if held + projected > budget:
        check_within_budget(
            f"the layered MDP (layers 0..{h} built, {sum(layer.size for layer in layers):,} nodes; "
            f"H = {size_bound.horizon:,}) is estimated at {format_bytes(held + projected)}: the remaining layers "
            f"{h + 1:,}..{size_bound.horizon:,} projected as the smaller of layer {h}'s size ({current:,} nodes) and "
            "their a-priori bound from the cost lattice and the collapse window, so it",
            projected, budget, in_use=held, advice=advice)


def freeze_csr(matrix: sp.csr_matrix) -> sp.csr_matrix:
    """Make a CSR matrix's ``data``, ``indices`` and ``indptr`` read-only (it is shared through caches)."""
    for array in (matrix.data, matrix.indices, matrix.indptr):
        array.setflags(write=False)
    return matrix


_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 8


def layered_mdp(mdp: FiniteMDP, costs, thresholds=None, *, collapse: bool = True, memory_budget=None) -> LayeredMDP:
    """:func:`build_layered_mdp`, cached on the contents of ``mdp`` and ``costs`` (the last few builds).

    ``memory_budget`` applies to a build (a cached structure is returned whatever the budget).
    """
    costs = as_costs(costs, thresholds, mdp)
    key = (mdp.fingerprint, costs.fingerprint, collapse)
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    built = build_layered_mdp(mdp, costs, collapse=collapse, memory_budget=memory_budget)
    _CACHE[key] = built
    if len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return built
