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

Two builds give the same nodes and transitions (up to the order of the nodes within a layer): with collapse, the
nodes are indexed by their cell on the cost lattice (every C_{n,h} is h·min c_n + g_n·j_n, j_n a small integer;
see :class:`_LatticePlan`), so a layer's successors are found by integer arithmetic and a dense mask, with no
sorting; otherwise (``collapse=False``, or costs whose lattice index would not fit in int64) by sorting structured
byte keys (state, status, C) with ``np.unique``. ``build_layered_mdp(..., method=...)`` chooses.

Longer than 600 lines because it holds two builds of the one structure (sorted keys for costs with many
distinct rationals, lattice index arithmetic otherwise) and their shared budget checks side by side; the tests
compare the two node for node.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import scipy.sparse as sp

from clhf_exact.budget import MemoryBudget, check_within_budget, format_bytes
from clhf_exact.budget import memory_budget as memory_budget_bytes
from clhf_exact.costs import Costs, CostsLike, ThresholdsLike, as_costs
from clhf_exact.engine.geometry import PairCache, cost_geometry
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
    geometry = cost_geometry(mdp, costs)
    return geometry.low, geometry.high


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


def _projected_bytes(
    bound: _SizeBound, first: int, current: int, node_bytes: float, edge_bytes: float, limit: float
) -> float:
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


#: Build methods of :func:`build_layered_mdp`.
BUILD_METHODS = ("auto", "lattice", "keys")
#: Largest |value| the lattice index arithmetic accepts for J_n, h·span_n and S·W_h (int64 with room to spare).
_LATTICE_INDEX_LIMIT = 1 << 52
#: "auto" builds by the keys below this many (layer, valid triple) pairs, H·T: on tiny problems the lattice's fixed
#: per-layer work costs more than sorting (measured: S = 3, A = 2, H ≤ 7 about 1.2× slower; FrozenLake, H·T ≈ 10⁴,
#: 1.5–2.5× faster).
_LATTICE_MIN_WORK = 4096
#: A layer is indexed by a dense mask over its S·W_h cells when that is at most this many times its candidate
#: successors (plus a constant); otherwise by ``np.unique`` of the integer cell keys (same order).
_DENSE_FACTOR = 4


def build_layered_mdp(
    mdp: FiniteMDP,
    costs: CostsLike,
    thresholds: ThresholdsLike | None = None,
    *,
    collapse: bool = True,
    max_layer_nodes: int = MAX_LAYER_NODES,
    memory_budget: MemoryBudget = None,
    method: str = "auto",
) -> LayeredMDP:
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
        method: ``"lattice"`` indexes the nodes by their cell on the cost lattice (:func:`_lattice_plan`):
            integer arithmetic, no sorting, CSR rows written directly; ``"keys"`` sorts structured byte keys
            (state, status, C) with ``np.unique`` (any costs, and ``collapse=False``); ``"auto"`` (default) takes
            the lattice whenever it applies (``collapse=True`` and the lattice index fits in int64) and the problem
            is not tiny (H · valid triples ≥ :data:`_LATTICE_MIN_WORK`, where sorting is cheaper). Both give the
            same nodes and transitions; the lattice orders each layer by (s, status, C) numerically, the keys by
            their bytes.

    Raises:
        ValueError: before allocating, if the next layer's expansion would exceed the budget, or if the
            projected size of the whole structure does (an estimate: bytes held plus, for every later layer,
            the smaller of its a-priori bound and the current layer's size, times the bytes per node).
    """
    costs = as_costs(costs, thresholds, mdp)
    if method not in BUILD_METHODS:
        raise ValueError(f"method: expected one of {', '.join(map(repr, BUILD_METHODS))}, got {method!r}")
    budget = memory_budget_bytes(memory_budget)
    small = mdp.horizon * int(np.count_nonzero(mdp.valid)) < _LATTICE_MIN_WORK
    if method == "lattice" or (method == "auto" and not small):
        plan = _lattice_plan(mdp, costs) if collapse else None
        if plan is not None:
            return _build_on_lattice(mdp, costs, plan, max_layer_nodes, budget)
        if method == "lattice":
            raise ValueError(
                "method: 'lattice' needs collapse=True and cumulative costs whose lattice index fits in "
                "int64; use method='keys' or 'auto'"
            )
    n_actions = mdp.n_actions
    horizon = mdp.horizon
    bounds = _cost_bounds(mdp, costs)
    thresholds_int = costs.integer_thresholds
    n_constraints = costs.n_constraints
    size_bound = _SizeBound(mdp, costs, bounds, collapse)
    advice = (
        "coarsen the costs (Costs(..., denominator=D): fewer distinct cumulative values), shorten the "
        "horizon, or use fewer constraints"
    )

    # Valid triples grouped by s (row-major), so that the successors of a batch of nodes expand with np.repeat.
    geometry = cost_geometry(mdp, costs)
    triple_s, triple_a, triple_next = geometry.triples
    triple_p = mdp.transition[triple_s, triple_a, triple_next]
    triple_cost = geometry.values.T
    counts = np.bincount(triple_s, minlength=mdp.n_states)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])

    start = np.nonzero(mdp.initial > 0)[0]
    start_cost = np.zeros((len(start), n_constraints), dtype=np.int64)
    start_status = _status(start_cost, horizon, bounds, thresholds_int, collapse)
    layers = [Layer(start.astype(np.int64), start_cost, start_status)]
    initial = mdp.initial[start].copy()
    transitions = []
    held = _layer_bytes(layers[0])
    node_bytes, edge_bytes = _bytes_per_node(n_constraints, n_actions, counts)
    _check_projection(layers, held, size_bound, node_bytes, edge_bytes, budget, advice)
    for h in range(horizon):
        layer = layers[-1]
        per_node, n_candidates = _expansion(layer, h, counts, n_constraints, held, budget, advice)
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
        transitions.append(
            freeze_csr(
                sp.csr_matrix(
                    (triple_p[triple], (rows, inverse.ravel())), shape=(layer.size * n_actions, layers[-1].size)
                )
            )
        )
        del rows, inverse, triple
        held += _layer_bytes(layers[-1]) + _matrix_bytes(transitions[-1])
        _check_projection(layers, held, size_bound, node_bytes, edge_bytes, budget, advice)
    for layer in layers:
        for array in (layer.states, layer.cumulative, layer.status):
            array.setflags(write=False)
    initial.setflags(write=False)
    return LayeredMDP(mdp, costs, collapse, tuple(layers), tuple(transitions), initial)


def _bytes_per_node(n_constraints: int, n_actions: int, counts: np.ndarray) -> tuple[float, float]:
    """The memory model of both builds: bytes of a node (its state, status and N costs) and of its edges (its rows
    of ``transitions`` and ``transposed``: int32 indptr per action, float64 data and int32 indices per edge, both
    twice), with the successors per node ``counts`` ``(S,)`` averaged over states."""
    return 9 + 8 * n_constraints, 8 * n_actions + 24 * float(counts.mean())


def _expansion(
    layer: Layer, h: int, counts: np.ndarray, n_constraints: int, held: float, budget: int, advice: str
) -> tuple[np.ndarray, int]:
    """Successor counts ``(n_h,)`` of layer h's nodes and their total, refusing before the candidates are allocated
    if they would not fit the memory budget next to the ``held`` bytes."""
    per_node = counts[layer.states]
    n_candidates = int(per_node.sum())
    needed = n_candidates * (_CANDIDATE_BYTES + _CANDIDATE_BYTES_PER_CONSTRAINT * n_constraints)
    if held + needed > budget:
        check_within_budget(
            f"expanding layer {h} of the layered MDP ({layer.size:,} nodes, {n_candidates:,} candidate successors)",
            needed,
            budget,
            in_use=held,
            advice=advice,
        )
    return per_node, n_candidates


def _check_projection(
    layers, held: int, size_bound: _SizeBound, node_bytes: float, edge_bytes: float, budget, advice
) -> None:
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
            projected,
            budget,
            in_use=held,
            advice=advice,
        )


@dataclasses.dataclass(frozen=True, eq=False)
class _LatticePlan:
    """The cost lattice of (mdp, costs) for :func:`_build_on_lattice`.

    Every C_{n,h} lies on h·low_n + g_n·j_n with an integer j_n ≥ 0 (g_n the gcd of c_n − low_n over valid
    triples). With r = H − h steps left, violation is certain iff some j_n > J_n = ⌊(θ_n − H·low_n)/g_n⌋ and
    impossible iff every j_n ≤ L_n(h) = ⌊(θ_n − h·low_n − r·high_n)/g_n⌋: the collapse rule of
    :func:`_status` in integers. The undecided j of layer h lie in the box Π_n [first_n(h), last_n(h)],
    last_n = min(J_n, h·span_n) and first_n = max(0, L_n(h) + 1) for N = 1 (0 for N ≥ 2, where one axis at or
    below L_n does not decide the node); a node's cell is its row-major index in that box, and the cells
    ``P_h`` and ``P_h + 1`` of a state are its SAFE and VIOLATED nodes (W_h = P_h + 2 cells per state).

    Attributes (int64 ``(N,)``): low, high, steps, top (low_n, high_n, g_n, J_n), span ((high_n − low_n)/g_n),
    thresholds (θ_n); increments ``(T, N)``, (c − low)/g of each valid triple in ``np.nonzero(mdp.valid)`` order;
    horizon H. The per-layer windows are computed on demand (:meth:`window`): H may be far too large for arrays.
    """

    low: np.ndarray
    high: np.ndarray
    steps: np.ndarray
    top: np.ndarray
    span: np.ndarray
    thresholds: np.ndarray
    increments: np.ndarray
    horizon: int

    def window(self, h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(first(h), safe_below(h), dims(h))``, each int64 ``(N,)``: first_n(h), L_n(h) and K_n(h)."""
        safe_below = (self.thresholds - h * self.low - (self.horizon - h) * self.high) // self.steps
        last = np.minimum(self.top, h * self.span)
        first = np.maximum(0, safe_below + 1) if len(self.low) == 1 else np.zeros_like(last)
        return first, safe_below, np.maximum(0, last - first + 1)

    def first(self, h: int) -> np.ndarray:
        return self.window(h)[0]

    def dims(self, h: int) -> np.ndarray:
        return self.window(h)[2]

    def box(self, h: int) -> int:
        return int(np.prod(self.dims(h)))

    @property
    def distinct_increments(self) -> tuple[np.ndarray, np.ndarray]:
        """For N = 1: the distinct increments ``(U,)`` and the index of each triple's among them ``(T,)``."""
        cached = self.__dict__.get("_distinct")
        if cached is None:
            values, which = np.unique(self.increments[:, 0], return_inverse=True)
            cached = (_frozen(values), _frozen(which.ravel()))
            object.__setattr__(self, "_distinct", cached)
        return cached

    def classify(self, h: int, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Status int8 ``(K,)`` and cell int64 ``(K,)`` in layer h of the lattice offsets j ``(K, N)``."""
        first, safe_below, dims = self.window(h)
        violated = np.any(offsets > self.top, axis=1)
        safe = np.all(offsets <= safe_below, axis=1)
        status = np.where(violated, VIOLATED, np.where(safe, SAFE, UNDECIDED)).astype(np.int8)
        cell = np.zeros(len(offsets), dtype=np.int64)
        for n, side in enumerate(dims):
            cell = cell * side + (offsets[:, n] - first[n])
        return status, np.where(status == UNDECIDED, cell, int(np.prod(dims)) - 1 + status.astype(np.int64))

    def offsets(self, h: int, cells: np.ndarray) -> np.ndarray:
        """The offsets j ``(K, N)`` of undecided cells ``(K,)`` of layer h (row-major in the box)."""
        first, _, dims = self.window(h)
        if len(self.low) == 1:
            return cells.astype(np.int64)[:, None] + first
        columns = (
            np.unravel_index(cells, tuple(int(d) for d in dims))
            if len(cells)
            else [np.zeros(0, dtype=np.int64)] * len(self.low)
        )
        return np.column_stack([np.asarray(c, dtype=np.int64) for c in columns]) + first


def _lattice_plan(mdp: FiniteMDP, costs: Costs) -> _LatticePlan | None:
    """The :class:`_LatticePlan` of (mdp, costs), or None if its index arithmetic could leave int64."""
    geometry = cost_geometry(mdp, costs)
    values, low, high, steps = geometry.values, geometry.low, geometry.high, geometry.steps
    horizon, n_states = mdp.horizon, mdp.n_states
    # Python integers first: thresholds and horizons can be large, and nothing here may wrap around.
    low_o, high_o, steps_o, theta = ([int(v) for v in x] for x in (low, high, steps, costs.integer_thresholds))
    top = [(t - horizon * lo) // g for t, lo, g in zip(theta, low_o, steps_o)]
    span = [(hi - lo) // g for hi, lo, g in zip(high_o, low_o, steps_o)]
    limit = _LATTICE_INDEX_LIMIT
    if (
        any(abs(v) > limit for v in top)
        or any(horizon * v > limit for v in span)
        or any(abs(t) + horizon * (abs(lo) + abs(hi)) > limit for t, lo, hi in zip(theta, low_o, high_o))
    ):
        return None
    # The largest box over the layers is at most Π_n (min(J_n, H·span_n) + 1): bound the cell keys by it.
    largest = 1
    for t, v in zip(top, span):
        largest *= max(0, min(t, horizon * v)) + 1
    if n_states * (largest + 2) > limit:
        return None
    increments = ((values - low[:, None]) // steps[:, None]).T.astype(np.int64)
    arrays = (low, high, steps, np.array(top), np.array(span), costs.integer_thresholds, increments)
    low, high, steps, top_array, span_array, thresholds, increments = (
        _frozen(np.asarray(a, dtype=np.int64)) for a in arrays
    )
    return _LatticePlan(low, high, steps, top_array, span_array, thresholds, increments, horizon)


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array)
    array.setflags(write=False)
    return array


def _build_on_lattice(
    mdp: FiniteMDP, costs: Costs, plan: _LatticePlan, max_layer_nodes: int, budget: int
) -> LayeredMDP:
    """:func:`build_layered_mdp` with ``collapse=True`` by lattice cells (see :class:`_LatticePlan`).

    Per layer: every (node, valid triple) candidate gets its successor's key s'·W_{h+1} + cell by integer
    arithmetic; the keys present are found by a dense mask over the S·W_{h+1} cells (or ``np.unique`` of the
    integer keys when the mask would be much larger than the candidates) and numbered in key order, which is
    (s', status, C) order; the CSR rows (node, a) are then written directly (the triples of (s, a) are
    consecutive and sorted by s', so each row's column indices come out sorted).
    """
    n_states, n_actions, horizon, n_constraints = mdp.n_states, mdp.n_actions, mdp.horizon, costs.n_constraints
    bounds = _cost_bounds(mdp, costs)
    size_bound = _SizeBound(mdp, costs, bounds, True)
    advice = (
        "coarsen the costs (Costs(..., denominator=D): fewer distinct cumulative values), shorten the "
        "horizon, or use fewer constraints"
    )
    triple_s, triple_a, triple_next = cost_geometry(mdp, costs).triples
    triple_p = mdp.transition[triple_s, triple_a, triple_next]
    increments = plan.increments
    data_table = triple_p
    counts = np.bincount(triple_s, minlength=n_states)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
    row_counts = np.count_nonzero(mdp.valid, axis=2)  # (S, A): entries of the CSR row of (node at s, a)

    start = np.nonzero(mdp.initial > 0)[0].astype(np.int64)
    offsets_now = np.zeros((len(start), n_constraints), dtype=np.int64)
    status, _ = plan.classify(0, offsets_now)
    layers = [_lattice_layer(plan, 0, start, status, offsets_now)]
    initial = mdp.initial[start].copy()
    transitions = []
    held = _layer_bytes(layers[0])
    node_bytes, edge_bytes = _bytes_per_node(n_constraints, n_actions, counts)
    _check_projection(layers, held, size_bound, node_bytes, edge_bytes, budget, advice)
    for h in range(horizon):
        layer = layers[-1]
        per_node, n_candidates = _expansion(layer, h, counts, n_constraints, held, budget, advice)
        index_type: type[np.signedinteger[Any]] = np.int32 if max(n_candidates, len(triple_p)) < 2**31 - 1 else np.int64
        before = np.cumsum(per_node) - per_node
        width = plan.box(h + 1) + 2
        key_type: type[np.signedinteger[Any]] = np.int32 if n_states * width < 2**31 else np.int64
        next_base = triple_next.astype(key_type) * key_type(width)
        table = _key_table(plan, h, layer, offsets_now, next_base, n_candidates) if n_constraints == 1 else None
        if table is not None:
            # N = 1, few offsets: each candidate is one position in a (row, triple) table of successor keys.
            rows, key_table = table
            position_type = np.int32 if len(key_table) + n_candidates < 2**31 else np.int64
            position = np.repeat(
                (rows * len(triple_p) + offsets[layer.states] - before).astype(position_type), per_node
            )
            position += np.arange(n_candidates, dtype=position_type)
            keys = key_table[position]
            if len(data_table) < len(key_table):
                data_table = np.tile(triple_p, len(key_table) // len(triple_p))
            data = data_table[position]
            del position
        else:
            triple = np.repeat((offsets[layer.states] - before).astype(index_type), per_node)
            triple += np.arange(n_candidates, dtype=index_type)
            parent_status = np.repeat(layer.status, per_node)
            _, cell = plan.classify(h + 1, np.repeat(offsets_now, per_node, axis=0) + increments[triple])
            decided = parent_status != UNDECIDED
            cell[decided] = width - 3 + parent_status[decided].astype(np.int64)
            del parent_status, decided
            keys = next_base[triple] + cell.astype(key_type, copy=False)
            data = triple_p[triple]
            del cell, triple
        if n_states * width <= _DENSE_FACTOR * n_candidates + (1 << 16):
            present = np.zeros(n_states * width, dtype=bool)
            present[keys] = True
            unique_keys = np.flatnonzero(present)
            del present
            rank = np.empty(n_states * width, dtype=index_type)
            rank[unique_keys] = np.arange(len(unique_keys), dtype=index_type)
            columns = rank[keys]
            del rank
        else:
            unique_keys, columns = np.unique(keys, return_inverse=True)
        del keys
        if len(unique_keys) > max_layer_nodes:
            raise ValueError(
                f"layer {h + 1} would have {len(unique_keys)} augmented states, more than "
                f"max_layer_nodes={max_layer_nodes}; coarsen the costs (fewer distinct cumulative values) "
                "or raise max_layer_nodes"
            )
        next_states, cells = np.divmod(unique_keys, width)
        box = width - 2
        next_status = np.where(cells < box, UNDECIDED, cells - box + 1).astype(np.int8)
        undecided = next_status == UNDECIDED
        offsets_now = np.zeros((len(cells), n_constraints), dtype=np.int64)
        offsets_now[undecided] = plan.offsets(h + 1, cells[undecided])
        layers.append(_lattice_layer(plan, h + 1, next_states, next_status, offsets_now))
        indptr = np.zeros(layer.size * n_actions + 1, dtype=index_type)
        np.cumsum(row_counts[layer.states].ravel(), out=indptr[1:])
        transitions.append(
            freeze_csr(
                sp.csr_matrix(
                    (data, columns.astype(index_type, copy=False).ravel(), indptr),
                    shape=(layer.size * n_actions, len(unique_keys)),
                )
            )
        )
        del data, columns
        held += _layer_bytes(layers[-1]) + _matrix_bytes(transitions[-1])
        _check_projection(layers, held, size_bound, node_bytes, edge_bytes, budget, advice)
    for layer in layers:
        for array in (layer.states, layer.cumulative, layer.status):
            array.setflags(write=False)
    initial.setflags(write=False)
    return LayeredMDP(mdp, costs, True, tuple(layers), tuple(transitions), initial)


def _key_table(
    plan: _LatticePlan, h: int, layer: Layer, offsets: np.ndarray, next_base: np.ndarray, n_candidates: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """For N = 1: a row per node of layer h and a flat ``(K_h + 2, T)`` table whose entry [row, t] is the key
    s'·W_{h+1} + cell of the successor by the valid triple t of a node in that row; None if the table would be
    larger than about twice the layer's candidates (then the cells are classified per candidate).

    Row i < K_h is the undecided offset j = first(h) + i, rows K_h and K_h + 1 the SAFE and VIOLATED nodes (their
    successors stay SAFE / VIOLATED whatever the increment).
    """
    n_triples = len(next_base)
    first, side = int(plan.first(h)[0]), int(plan.dims(h)[0])
    if (side + 2) * n_triples > 2 * n_candidates + 4096:
        return None
    box = plan.box(h + 1)
    # Classified once per (row, distinct increment), then spread over the triples by their increment's index.
    values, which = plan.distinct_increments
    reached = first + np.arange(side, dtype=np.int64)[:, None] + values[None, :]
    _, cells = plan.classify(h + 1, reached.reshape(-1, 1))
    cells = np.concatenate([cells.reshape(side, len(values)), np.full((2, len(values)), box)])
    cells[-1] += 1
    table = cells.astype(next_base.dtype)[:, which]
    table += next_base
    rows = np.where(layer.status == UNDECIDED, offsets[:, 0] - first, side - 1 + layer.status.astype(np.int64))
    return rows, table.ravel()


def _lattice_layer(plan: _LatticePlan, h: int, states: np.ndarray, status: np.ndarray, offsets: np.ndarray) -> Layer:
    """The :class:`Layer` of nodes at ``states`` with lattice ``offsets`` ``(n, N)``: D·C_h = h·low + g·j on
    undecided nodes, 0 on decided ones (their C is forgotten)."""
    cumulative = np.where((status == UNDECIDED)[:, None], h * plan.low + plan.steps * offsets, 0)
    return Layer(states.astype(np.int64), cumulative.astype(np.int64), status.astype(np.int8))


def freeze_csr(matrix: sp.csr_matrix) -> sp.csr_matrix:
    """Make a CSR matrix's ``data``, ``indices`` and ``indptr`` read-only (it is shared through caches)."""
    for array in (matrix.data, matrix.indices, matrix.indptr):
        array.setflags(write=False)
    return matrix


#: Keyed by content as well (the build takes seconds, far more than the hash).
_CACHE = PairCache(8, by_content=True)


def layered_mdp(
    mdp: FiniteMDP,
    costs: CostsLike,
    thresholds: ThresholdsLike | None = None,
    *,
    collapse: bool = True,
    memory_budget: MemoryBudget = None,
) -> LayeredMDP:
    """:func:`build_layered_mdp`, cached on the contents of ``mdp`` and ``costs`` (the last few builds).

    ``memory_budget`` applies to a build; a cached structure is already held, so an explicit budget is checked
    against the working memory of one pass over it (a few float64 vectors of its largest layer, per action).
    """
    costs = as_costs(costs, thresholds, mdp)
    built: list[LayeredMDP] = []

    def build() -> LayeredMDP:
        built.append(build_layered_mdp(mdp, costs, collapse=collapse, memory_budget=memory_budget))
        return built[0]

    layered = _CACHE.get(mdp, costs, build, (collapse,))
    if not built and memory_budget is not None:
        check_within_budget(
            f"a pass over the cached layered MDP ({layered.n_nodes:,} nodes)",
            8.0 * (mdp.n_actions + 2) * max(layered.layer_sizes),
            memory_budget_bytes(memory_budget),
            advice="coarsen the costs or shorten the horizon",
        )
    return layered
