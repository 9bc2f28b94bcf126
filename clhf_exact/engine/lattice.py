"""The cost-augmented layered MDP as dense arrays over the cost lattice: the engine for large lakes.

The nodes (h, s, C_h) of :mod:`clhf_exact.engine.augmented` are kept here, for each state, as a dense array over the
reachable integer offsets of C_h. Every C_{n,h} lies on the lattice h·low_n + g_n·j_n, j_n ≥ 0 an integer
(low_n = min c_n over valid triples, g_n the gcd of c_n − low_n; integer-scaled costs, :mod:`clhf_exact.costs`),
and with r = H − h steps left:

- violation is certain once some n has C_{n,h} + r·low_n > θ_n, i.e. j_n > J_n = ⌊(θ_n − H·low_n)/g_n⌋ (the same
  bound for every h): the whole node collapses into a per-state VIOLATED mass;
- constraint n can no longer be the one that violates once C_{n,h} + r·high_n ≤ θ_n, i.e. j_n ≤ L_n(h) =
  ⌊(θ_n − h·low_n − r·high_n)/g_n⌋: its offset collapses into a sentinel slot (index 0 on its axis). When every
  axis is at its sentinel the node is SAFE (violation impossible), the collapse of :mod:`clhf_exact.engine.augmented`.

So layer h is an array ``(S, K_1(h) + 1, ..., K_N(h) + 1)`` (index i ≥ 1 on axis n is j_n = lo_n(h) + i − 1, the
open window lo_n(h) = max(0, L_n(h) + 1) ≤ j_n ≤ hi_n(h) = min(J_n, h·span_n)) plus a VIOLATED vector ``(S,)``.
For the paper's costs (0.2 / −0.3, scale 10: C = 5d − 3h) this is h + 1 offsets at most, cut by the window to at
most r, per state. A step is, for each distinct cost increment u = (c − low)/g of the valid triples, one sparse
``(S, S·A)`` product B_u @ F on the ``(S·A, P_h)`` flow F (P_h = Π_n (K_n + 1)) followed by a shifted add: the
work is the number of reachable (node, successor) pairs at a small constant, with no sorting and no per-node
index. Exactness is that of the node engine: integer C, ties safe (ν = 0 is not > 0), collapse.

Forward quantities keep one layer (the violation probability keeps every ⌈√H⌉-th, for a gradient of the same policy
that follows, within :data:`KEPT_PASS_FRACTION` of the budget); Theorem 2's gradient keeps the node masses of every
⌈√H⌉-th layer, recomputes each segment's masses from its checkpoint as the backward pass reaches it, and runs the
backward pass one layer at a time (memory O(√H) layers for one extra forward pass). Layer arrays come from a pool of
layer-sized buffers (:class:`_Buffers`), large products are split by rows over the cores (:data:`PARALLEL_ENTRIES`), and
large lattices run compiled loops where Numba is installed (:mod:`~clhf_exact.engine.kernels`,
:data:`COMPILED_ENTRIES`). The representation pays when the box of offsets is dense (few distinct cost values);
:func:`use_lattice` decides, and the public functions of :mod:`clhf_exact.engine.evaluation` and
:mod:`clhf_exact.engine.gradients` fall back to the node engine otherwise. The batched passes at the end of this module
(a trailing axis of m columns per layer) serve :mod:`clhf_exact.solvers.lattice_dual`: the C-CMDP dual path, the smallest
violation and cost-augmented policies streamed on the lattice.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import itertools
import math
import os
import threading
import types
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

try:  # SciPy's CSR × dense kernel, which writes into a given array (``@`` allocates a fresh result per call)
    from scipy.sparse._sparsetools import csr_matvecs as _CSR_MATVECS
except ImportError:  # pragma: no cover - a SciPy that moved it: the public product and a copy
    _CSR_MATVECS = None  # type: ignore[assignment]

from clhf_exact._validation import read_only
from clhf_exact.budget import MemoryBudget, check_within_budget
from clhf_exact.budget import memory_budget as memory_budget_bytes
from clhf_exact.costs import Costs, CostsLike, ThresholdsLike, as_costs
from clhf_exact.engine import kernels
from clhf_exact.engine.geometry import PairCache, cost_geometry
from clhf_exact.mdp import FiniteMDP

#: Use the lattice only if its boxes are at most this many times the a-priori count of distinct cumulative
#: costs (the multiset bound C(h + k − 1, k − 1) of k distinct cost vectors): a mostly empty box wastes work.
MAX_EMPTY_FACTOR = 8.0
#: Largest box P_h = Π_n (K_n + 1) per state the lattice accepts (beyond it the node engine is used).
MAX_BOX = 1 << 22
#: Below this many lattice entries Σ_h S·P_h the node engine is used: its build is cheap there, its cached
#: structure makes repeated evaluations faster, and the lattice's per-layer numpy overhead would dominate.
MIN_ENTRIES = 50_000
#: The C-CMDP solvers (the dual path, the smallest violation) move to the lattice only from this many entries: below
#: it the layered MDP is cheap, and its result keeps an :class:`~clhf_exact.policy.AugmentedPolicy` (one probability
#: table per layer, what users and notebooks read) rather than a
#: :class:`~clhf_exact.engine.lattice_policy.LatticePolicy` (both are saved by :func:`clhf_exact.save`).
SOLVER_MIN_ENTRIES = 1_000_000


@dataclasses.dataclass(frozen=True, eq=False)
class CostLattice:
    """The lattice description of (mdp, costs): windows, increments and the per-increment transition blocks.

    Attributes:
        mdp, costs: what it was built from.
        low, steps, top: int64 ``(N,)``: low_n, g_n and J_n (see the module docstring).
        windows: int64 ``(H + 1, N, 2)``: ``[h, n] = (lo_n(h), hi_n(h))``; K_n(h) = max(0, hi − lo + 1).
        increments: int64 ``(U, N)``: the distinct u = (c − low)/g over valid triples.
        triples: per increment, the valid triples with that u: ``(s, a, s', P(s' | s, a), pair)`` arrays, ``pair``
            the index of (s', s) in that increment's pattern.
        patterns: per increment, the (s', s) pairs ``(rows, columns)`` of its ``(S, S)`` one-step matrix, sorted by
            s' then s, and the order that sorts them by s then s' (for the transpose).
        all_triples: ``(s, a, s', P)`` over every valid triple (for the VIOLATED nodes).
    """

    mdp: FiniteMDP
    costs: Costs
    low: np.ndarray
    steps: np.ndarray
    top: np.ndarray
    windows: np.ndarray
    increments: np.ndarray
    triples: tuple
    patterns: tuple
    all_triples: tuple

    @property
    def horizon(self) -> int:
        return self.mdp.horizon

    @property
    def n_constraints(self) -> int:
        """N."""
        return len(self.low)

    def dims(self, h: int) -> tuple[int, ...]:
        """``(K_1(h) + 1, ..., K_N(h) + 1)``: the offset axes of layer h (index 0 the sentinel)."""
        low, high = self.windows[h, :, 0], self.windows[h, :, 1]
        return tuple(int(k) for k in np.maximum(0, high - low + 1) + 1)

    def box(self, h: int) -> int:
        """P_h = Π_n (K_n(h) + 1)."""
        boxes = self.__dict__.get("_boxes")
        if boxes is None:  # asked per layer in every sweep: computed once
            boxes = tuple(math.prod(self.dims(t)) for t in range(self.horizon + 1))
            self.__dict__["_boxes"] = boxes
        return boxes[h]

    @property
    def largest_box(self) -> int:
        """max_h P_h."""
        return max(self.box(h) for h in range(self.horizon + 1))

    @property
    def n_entries(self) -> int:
        """Σ_h S·P_h: the dense entries over all layers (the lattice's node count, decided nodes included; computed
        once)."""
        count = self.__dict__.get("_n_entries")
        if count is None:
            count = self.mdp.n_states * sum(self.box(h) for h in range(self.horizon + 1))
            self.__dict__["_n_entries"] = count
        return count

    def initial_layer(self) -> tuple[np.ndarray, np.ndarray]:
        """Layer 0: masses ``(S, P_0)`` and VIOLATED ``(S,)`` (C_1 = 0 at every start state)."""
        n_states = self.mdp.n_states
        mass = np.zeros((n_states, self.box(0)))
        violated = np.zeros(n_states)
        if np.any(self.top < 0):
            violated[:] = self.mdp.initial
            return mass, violated
        index = []
        for n in range(len(self.low)):
            lo, hi = self.windows[0, n]
            index.append(1 if lo <= 0 <= hi else 0)
        mass[:, int(np.ravel_multi_index(index, self.dims(0)))] = self.mdp.initial
        return mass, violated

    def _parts(self, h: int, u: np.ndarray) -> list[list[tuple]]:
        """Per axis, the (source slice, target, reduce) pieces of the shift from layer h to h + 1 by increment u.

        Target is a slice of the extended next axis (length K'_n + 2, last slot VIOLATED) or an index; ``reduce``
        says the source piece is summed onto that index.
        """
        parts = []
        for n in range(len(self.low)):
            k = max(0, int(self.windows[h, n, 1] - self.windows[h, n, 0] + 1))
            k_next = max(0, int(self.windows[h + 1, n, 1] - self.windows[h + 1, n, 0] + 1))
            shift = int(self.windows[h, n, 0] + u[n] - self.windows[h + 1, n, 0])
            axis: list[tuple[slice, slice | int, bool]] = []
            # Sentinel and offsets that fall at or below L_n(h + 1): constraint n can no longer violate.
            to_sentinel = 1 + max(0, min(k, -shift))
            axis.append((slice(0, to_sentinel), 0, True))
            first, last = max(1, 1 - shift), min(k, k_next - shift)
            if first <= last:
                axis.append((slice(first, last + 1), slice(first + shift, last + shift + 1), False))
            first_violated = max(1, k_next - shift + 1, to_sentinel)
            if first_violated <= k:
                axis.append((slice(first_violated, k + 1), k_next + 1, True))
            parts.append(axis)
        return parts

    def gather_index(self, h: int, u: np.ndarray) -> tuple[np.ndarray, ...]:
        """Per axis n, the index ``(K_n(h) + 1,)`` into the extended next axis that each offset of layer h reaches."""
        index = []
        for n in range(len(self.low)):
            k = max(0, int(self.windows[h, n, 1] - self.windows[h, n, 0] + 1))
            k_next = max(0, int(self.windows[h + 1, n, 1] - self.windows[h + 1, n, 0] + 1))
            shift = int(self.windows[h, n, 0] + u[n] - self.windows[h + 1, n, 0])
            target = np.arange(k + 1) + shift
            target = np.where(target <= 0, 0, np.minimum(target, k_next + 1))
            target[0] = 0
            index.append(read_only(target))
        return tuple(index)

    def _plan(self, h: int) -> tuple:
        """Per layer h < H, computed once: dims, next dims, and per increment its shift pieces and gather index."""
        plans = self.__dict__.setdefault("_plans", {})
        if h not in plans:
            plans[h] = (
                self.dims(h),
                self.dims(h + 1),
                tuple(list(itertools.product(*self._parts(h, u))) for u in self.increments),
                tuple(self.gather_index(h, u) for u in self.increments),
            )
        return plans[h]

    @property
    def sums(self) -> _Sums:
        """The per-layer sums over triples as sparse matrices (:class:`_Sums`, computed once)."""
        sums = self.__dict__.get("_sums")
        if sums is None:
            sums = _Sums.of(self)
            self.__dict__["_sums"] = sums
        return sums

    def step_data(self, probs_h: np.ndarray) -> list[np.ndarray]:
        """Per increment u, the entries of T_u[s', s] = Σ_a π_h(a | s) P(s' | s, a) over its (s', s) pattern, for
        π_h = ``probs_h`` ``(S, A)`` (see :class:`_StepMatrices`)."""
        flat = probs_h.ravel()
        return [matrix @ flat for matrix in self.sums.step]

    def _moves(self, h: int) -> tuple:
        """Per layer h < H, computed once: dims, next dims and, per increment, whether its shift is the identity
        (same window, no offset moved) and its pieces as ``(source index, reduced axes, target index)``, target
        ``None`` for the VIOLATED node."""
        moves = self.__dict__.setdefault("_move_plans", {})
        if h not in moves:
            dims, dims_next, pieces_of, _ = self._plan(h)
            same = dims == dims_next and bool(np.all(self.windows[h, :, 0] == self.windows[h + 1, :, 0]))
            per_increment = []
            for u, all_pieces in zip(self.increments, pieces_of):
                identity = same and not np.any(u)
                translated = []
                for pieces in all_pieces:
                    source = tuple(piece[0] for piece in pieces)
                    reduce_axes = tuple(1 + n for n, piece in enumerate(pieces) if piece[2])
                    violates = any(piece[1] == d for piece, d in zip(pieces, dims_next) if isinstance(piece[1], int))
                    target = (
                        None
                        if violates
                        else tuple(slice(t, t + 1) if isinstance(t, int) else t for t in (piece[1] for piece in pieces))
                    )
                    translated.append((source, reduce_axes, target))
                per_increment.append((identity, tuple(translated)))
            moves[h] = (dims, dims_next, tuple(per_increment))
        return moves[h]

    @property
    def blocks(self) -> tuple[_Block, ...]:
        """Per increment, its :class:`_Block` (computed once)."""
        blocks = self.__dict__.get("_blocks")
        if blocks is None:
            blocks = tuple(_Block.of(self.mdp.n_states, rows, columns) for rows, columns, *_ in self.patterns)
            self.__dict__["_blocks"] = blocks
        return blocks

    def forward(
        self,
        h: int,
        mass: np.ndarray,
        violated: np.ndarray,
        probs_h: np.ndarray,
        matrices: list,
        buffers: _Buffers | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One step h → h + 1 of the node masses under the Markov policy row ``probs_h`` = π_h ``(S, A)``.

        Args:
            mass: ``(S, P_h)``; violated: ``(S,)``.
            matrices: the T_u of π_h (:meth:`_StepMatrices.forward`), restricted to their rows
                (:attr:`_Block.rows`).
            buffers: where the layer arrays come from (:class:`_Buffers`; fresh arrays if ``None``).

        Returns:
            ``(S, P_{h+1})`` (from ``buffers`` if given) and ``(S,)``.
        """
        n_states = self.mdp.n_states
        buffers = buffers if buffers is not None else _Buffers(None)
        dims, dims_next, moves = self._moves(h)
        loops = kernels.compiled() if kernels.loaded() or self.n_entries >= COMPILED_ENTRIES else None
        next_violated = (
            self.sums.into_violated @ (probs_h * violated[:, None]).ravel() if violated.any() else np.zeros(n_states)
        )
        out: np.ndarray | None = None
        for u in self._order(h):
            (identity, pieces), rows = moves[u], self.blocks[u].rows
            if identity and rows is None and out is None:
                # The common step: same window, zero increment — the product is the next layer as it stands.
                out = _product(matrices[u], mass, buffers.take((n_states,) + dims_next), loops=loops)
                continue
            if rows is None:
                moved = _product(matrices[u], mass, buffers.take((n_states,) + dims), loops=loops)
            else:
                moved = (matrices[u] @ mass).reshape((-1,) + dims)
            # The first increment over all states writes its pieces (disjoint targets) into an empty layer and zeros
            # the rest; the others add. A zeroed layer and += costs four times as much.
            first = out is None and rows is None
            if out is None:
                out = buffers.take((n_states,) + dims_next)
                if not first:
                    out.fill(0.0)
            for source_index, reduce_axes, target in pieces:
                source = moved[(slice(None),) + source_index]
                if target is None:
                    # Summed directly (a difference of totals would cancel tiny probabilities).
                    total = source.sum(axis=tuple(range(1, source.ndim)))
                    if rows is None:
                        next_violated += total
                    else:
                        next_violated[rows] += total
                    continue
                if reduce_axes:
                    source = source.sum(axis=reduce_axes, keepdims=True)
                if first:
                    out[(slice(None),) + target] = source
                elif rows is None:
                    out[(slice(None),) + target] += source
                else:
                    out[(rows,) + target] += source
            if first:
                out.reshape(n_states, -1)[:, self._uncovered(h, u)] = 0.0
            if rows is None:
                buffers.give(moved)
        if out is None:  # every increment touches a few states only
            out = buffers.take((n_states,) + dims_next)
            out.fill(0.0)
        return out.reshape(n_states, -1), next_violated

    def compiled_loops(self) -> types.SimpleNamespace | None:
        """The compiled loops (:func:`kernels.compiled`) for this lattice's gradient if it has at least
        :data:`COMPILED_ENTRIES` entries, else ``None``. By size alone, so that a lattice's numbers do not depend on
        what else the process ran: the fused backward step sums the pair terms in another order. (The forward products
        use the loops whenever they are loaded: there both give the same floats.)"""
        return kernels.compiled() if self.n_entries >= COMPILED_ENTRIES else None

    def _uncovered(self, h: int, u: int) -> np.ndarray:
        """The flat offsets of layer h + 1 that increment u's pieces do not reach (computed once)."""
        cache = self.__dict__.setdefault("_uncovered_offsets", {})
        if (h, u) not in cache:
            _, dims_next, moves = self._moves(h)
            covered = np.zeros(dims_next, dtype=bool)
            for _, _, target in moves[u][1]:
                if target is not None:
                    covered[target] = True
            cache[h, u] = read_only(np.flatnonzero(~covered.ravel()))
        return cache[h, u]

    def _order(self, h: int) -> list[int]:
        """The increments of layer h, those over all states first and among them an identity shift (its product
        becomes the next layer)."""
        moves = self._moves(h)[2]
        return sorted(range(len(moves)), key=lambda u: (self.blocks[u].rows is not None, not moves[u][0]))

    def _gather_blocks(self, h: int, u: int) -> tuple:
        """The blocks of :meth:`gathered` for increment u at layer h (computed once): ``(into, source)`` index tuples
        of layer h's offset axes and of the next layer's, ``source`` ``None`` for a block that reaches VIOLATED.

        An axis's :meth:`gather_index` is nondecreasing — the sentinel (index 0) repeated, consecutive offsets, then
        the VIOLATED slot repeated — so it has at most three runs, and the blocks are their products over the axes.
        """
        cache = self.__dict__.setdefault("_gather_block_cache", {})
        if (h, u) not in cache:
            dims_next, index = self._plan(h)[1], self._plan(h)[3][u]
            axes = []
            for target, last in zip(index, dims_next):
                runs, begin = [], 0
                while begin < len(target):
                    value, end = int(target[begin]), begin + 1
                    if value == 0 or value == last:
                        while end < len(target) and target[end] == value:
                            end += 1
                        source = None if value == last else slice(0, 1)
                    else:
                        while end < len(target) and target[end] == target[end - 1] + 1 and target[end] < last:
                            end += 1
                        source = slice(value, value + end - begin)
                    runs.append((slice(begin, end), source))
                    begin = end
                axes.append(runs)
            blocks = []
            for block in itertools.product(*axes):
                into = (slice(None),) + tuple(run for run, _ in block)
                sources = tuple(source for _, source in block)
                blocks.append((into, None if any(x is None for x in sources) else (slice(None),) + sources))
            cache[h, u] = tuple(blocks)
        return cache[h, u]

    def gathered(
        self,
        h: int,
        u: int,
        values: np.ndarray,
        violated_values: np.ndarray,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """G_u[s', i] = V_{h+1}(node reached from offset i of layer h by increment u, at s'): ``(R, P_h)``, C-ordered,
        from ``values`` ``(R, P_{h+1})`` and ``violated_values`` ``(R,)`` (any R rows); into ``out`` ``(R, P_h)`` if
        given. One slice copy per block of :meth:`_gather_blocks`, no index arrays."""
        dims, dims_next = self._plan(h)[:2]
        n_rows = len(values)
        gathered = out if out is not None else np.empty((n_rows, math.prod(dims)))
        target, source_values = gathered.reshape((n_rows,) + dims), values.reshape((n_rows,) + dims_next)
        violated_column = violated_values.reshape((n_rows,) + (1,) * len(dims))
        for into, source in self._gather_blocks(h, u):
            target[into] = violated_column if source is None else source_values[source]
        return gathered


#: The gradients of lattices of at least this many entries (S·Σ_h P_h, :attr:`CostLattice.n_entries`) load the
#: compiled loops of :mod:`~clhf_exact.engine.kernels` and take the fused backward step (forward products use the
#: loops whenever they are loaded). Loading costs about 0.6 s per process; warm, the loops save about 0.7–1.5 ns per
#: entry of a forward pass and 2–5 ns per entry of a gradient. Measured on the 50×50 lakes, H = 500: at N = 1
#: (1.5·10⁸ entries) they about break even, also when loaded in a thread of their own during the probability pass
#: (the load holds the GIL that the pass's many small steps need); at N = 2 (2.4·10⁹) the probability and gradient
#: take 19.9 s against 31.8 s.
COMPILED_ENTRIES = 5 * 10**8


#: Products with at least this many output entries are split by rows over :func:`_workers` threads (SciPy's kernel
#: releases the GIL; each row's sums are the same, so the result is bit for bit that of one thread).
PARALLEL_ENTRIES = 1 << 20


#: The gradient recomputes a segment alongside the backward pass for layers of at least this many entries (and below
#: :data:`PARALLEL_ENTRIES`). Measured on the lakes (N = 1, two cores): 15% off at 257k and 503k entries (40×40 and
#: 50×50), nothing at 109k, and slower below, where the two threads mostly wait for each other's Python steps.
OVERLAP_ENTRIES = 1 << 17


_EXECUTOR: tuple[int, concurrent.futures.ThreadPoolExecutor, int] | None = None


def _workers() -> tuple[concurrent.futures.ThreadPoolExecutor, int] | None:
    """The threads of the large products and their count: one per available core up to 4, or ``None`` on one core.
    Made again in a forked child (a parent's threads do not survive the fork)."""
    global _EXECUTOR
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if cores < 2:
        return None
    if _EXECUTOR is None or _EXECUTOR[0] != os.getpid():
        count = min(cores, 4)
        _EXECUTOR = (os.getpid(), concurrent.futures.ThreadPoolExecutor(count, "clhf-lattice"), count)
    return _EXECUTOR[1], _EXECUTOR[2]


def _by_rows(indptr: np.ndarray, entries: int, rows_of: Callable[[int, int], None]) -> None:
    """Run ``rows_of(first, last)`` over all rows of a CSR ``indptr`` ``(M + 1,)``: at once, or past
    :data:`PARALLEL_ENTRIES` output ``entries`` in row blocks of about equal nonzeros over the :func:`_workers`
    threads (each row's sums are the same either way)."""
    rows = len(indptr) - 1
    workers = _workers() if entries >= PARALLEL_ENTRIES else None
    if workers is None:
        rows_of(0, rows)
        return
    executor, n_blocks = workers
    bounds = np.searchsorted(indptr, np.linspace(0, indptr[-1], n_blocks + 1)[1:-1])
    edges = [0, *(int(b) for b in bounds), rows]
    list(executor.map(lambda pair: rows_of(*pair), zip(edges[:-1], edges[1:])))


def _product(
    matrix: sp.csr_matrix,
    dense: np.ndarray,
    out: np.ndarray,
    *,
    accumulate: bool = False,
    loops: types.SimpleNamespace | None = None,
) -> np.ndarray:
    """``out`` = ``matrix @ dense`` (or ``+=`` with ``accumulate``) for a CSR ``matrix`` ``(M, N)`` and a dense
    ``(N, ...)``, written into the C-ordered ``out`` ``(M, ...)`` and returned: SciPy's own kernel (the same sums in
    the same order as ``@``; its compiled twin in ``loops``, :func:`kernels.compiled`, if given) without a fresh
    result array, over several threads past :data:`PARALLEL_ENTRIES`."""
    rows, columns = matrix.shape
    width = dense.size // columns if columns else 0
    if (_CSR_MATVECS is None and loops is None) or out.size != rows * width:
        if accumulate:
            out += (matrix @ dense.reshape(columns, -1)).reshape(out.shape)
        else:
            np.copyto(out, (matrix @ dense.reshape(columns, -1)).reshape(out.shape))
        return out
    flat_dense, flat_out = np.ascontiguousarray(dense).reshape(columns, width), out.reshape(rows, width)

    def rows_of(first: int, last: int) -> None:
        # indptr's slice keeps absolute positions into indices and data: no copy of the matrix.
        target, indptr = flat_out[first:last], matrix.indptr[first : last + 1]
        if loops is not None:
            loops.csr_dense(indptr, matrix.indices, matrix.data, flat_dense, target, accumulate)
            return
        if not accumulate:
            target.fill(0.0)
        _CSR_MATVECS(
            last - first, columns, width, indptr, matrix.indices, matrix.data, flat_dense.ravel(), target.ravel()
        )

    _by_rows(matrix.indptr, out.size, rows_of)
    return out


def _backward_step(
    block: _Block,
    transpose: sp.csr_matrix,
    order: np.ndarray,
    mu: np.ndarray,
    gathered: np.ndarray,
    out: np.ndarray,
    *,
    accumulate: bool,
    loops: types.SimpleNamespace | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """One full increment of the backward pass: ``out`` ``(S, P_h)`` = (or += with ``accumulate``) Tᵀ @ ``gathered``
    and the pair sums E_u ``(pairs,)`` of :meth:`_Block.pair_terms` (returned), from the masses ``mu`` ``(S, P_h)``
    and ``gathered`` ``(S, P_h)``; ``transpose`` is :meth:`_StepMatrices.backward`'s, whose k-th entry is pair
    ``order[k]``. With ``loops`` (:func:`kernels.compiled`), one pass over ``gathered`` instead of two, which also
    returns Σ_i ``mu[s, i] out[s, i]`` per state ``(S,)`` (``None`` without)."""
    if loops is None:
        terms = block.pair_terms(mu, gathered)
        _product(transpose, gathered, out, accumulate=accumulate)
        return terms, None
    terms, dots = np.empty(len(order)), np.empty(len(out))
    fused = loops.backward_pairs
    indptr, indices, data = transpose.indptr, transpose.indices, transpose.data

    def rows_of(first: int, last: int) -> None:
        fused(first, last, indptr, indices, data, order, mu, gathered, out, terms, dots, accumulate)

    _by_rows(transpose.indptr, out.size, rows_of)
    return terms, dots


def _read_only_csr(matrix: sp.csr_matrix) -> sp.csr_matrix:
    """``matrix`` with its arrays read-only: for the CSR matrices a cached lattice shares with every caller."""
    for array in (matrix.data, matrix.indices, matrix.indptr):
        array.setflags(write=False)
    return matrix


#: NumPy ≥ 2's row-wise dot product, or None.
_VECDOT = getattr(np, "vecdot", None)


def _row_dots(left: np.ndarray, right: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Σ_k left[i, k] right[i, k] per row ``(rows,)``: NumPy 2's ``vecdot`` (a third faster than the einsum, which
    older NumPy uses)."""
    if _VECDOT is None:
        return np.einsum("sk,sk->s", left, right, out=out)
    return _VECDOT(left, right, out=out)


class _Buffers:
    """Flat float64 buffers of one layer's size, handed out as views and given back.

    A pass allocates its layer arrays from these instead of fresh memory: at S = 2,500 a layer is megabytes, and the
    page faults of fresh arrays took a third of the time of a gradient at 50×50. ``size`` ``None`` hands out fresh
    arrays and keeps nothing.
    """

    def __init__(self, size: int | None):
        self._size = size
        self._free: list[np.ndarray] = []
        self._owned: dict[int, np.ndarray] = {}  # held, so that no other array can take a buffer's id
        self._lock = threading.Lock()  # the gradient's recomputation takes buffers in a thread of its own

    def take(self, shape: tuple[int, ...]) -> np.ndarray:
        """An uninitialised C-ordered array of ``shape`` (at most ``size`` entries)."""
        if self._size is None:
            return np.empty(shape)
        with self._lock:
            if self._free:
                flat = self._free.pop()
            else:
                flat = np.empty(self._size)  # untouched pages until written: cheap under the lock
                self._owned[id(flat)] = flat
        return flat[: math.prod(shape)].reshape(shape)

    def give(self, array: np.ndarray) -> None:
        """Take back the buffer under ``array`` (a view from :meth:`take`); arrays from elsewhere are ignored."""
        base = array.base
        with self._lock:
            if base is not None and self._owned.get(id(base)) is base and not any(base is free for free in self._free):
                self._free.append(base)


@dataclasses.dataclass(frozen=True, eq=False)
class _Sums:
    """The sums over valid triples that every layer repeats, as CSR matrices (one C loop each, no temporaries).

    Attributes:
        step: per increment u, ``(pairs_u, S·A)`` with [pair of (s', s), s·A + a] = P(s' | s, a): T_u's entries are
            ``step[u] @ π_h.ravel()``.
        pair_to_actions: per increment u, its transpose ``(S·A, pairs_u)``: Σ_{s'} P(s' | s, a) E_u(s, s').
        into_violated: ``(S, S·A)`` with [s', s·A + a] = P(s' | s, a) over all valid triples.
        from_violated: ``(S·A, S)``, its transpose.
    """

    step: tuple[sp.csr_matrix, ...]
    pair_to_actions: tuple[sp.csr_matrix, ...]
    into_violated: sp.csr_matrix
    from_violated: sp.csr_matrix

    @classmethod
    def of(cls, lattice: CostLattice) -> _Sums:
        n_states, n_actions = lattice.mdp.n_states, lattice.mdp.n_actions
        step, pair_to_actions = [], []
        for (s, a, _, probability, pair), (rows, *_) in zip(lattice.triples, lattice.patterns):
            matrix = sp.csr_matrix((probability, (pair, s * n_actions + a)), shape=(len(rows), n_states * n_actions))
            step.append(matrix)
            pair_to_actions.append(matrix.T.tocsr())
        s, a, s_next, probability = lattice.all_triples
        into = sp.csr_matrix((probability, (s_next, s * n_actions + a)), shape=(n_states, n_states * n_actions))
        return cls(
            tuple(_read_only_csr(m) for m in step),
            tuple(_read_only_csr(m) for m in pair_to_actions),
            _read_only_csr(into),
            _read_only_csr(into.T.tocsr()),
        )


#: A full increment block is treated as banded (its pairs on at most this many diagonals s' − s = d) ...
MAX_BANDS = 64
#: ... if the diagonals' row ranges hold at most this many times its pairs.
BAND_SLACK = 1.5
#: The pair sums of a banded block run over blocks of states whose masses take about this many bytes.
BAND_BLOCK_BYTES = 1 << 19


@dataclasses.dataclass(frozen=True, eq=False)
class _Block:
    """Where one increment's one-step matrix T_u ``(S, S)`` has entries, and how the passes use that.

    Attributes:
        rows, columns: the s' and the s (sorted) of its pairs when the s' are few (at most S/4, e.g. the steps into a
            hole), else ``None`` (all states): the forward product is then ``(R, P_h)`` and the backward one reads R
            rows of V_{h+1} and writes C rows.
        pair_rows: per pair, its s' as a row of the gathered values (an index into ``rows`` when restricted).
        pair_columns: per pair, its s.
        bands: for a full block whose pairs lie on a few diagonals s' − s = d (a grid's moves): per diagonal
            ``(d, first s, last s + 1, positions of its pairs, their s − first)``, else ``None``. The pair sums
            E_u(s, s') = Σ_i μ(s, i) G_u(s', i) are then row-wise products of two contiguous row ranges instead of two
            gathers.
    """

    rows: np.ndarray | None
    columns: np.ndarray | None
    pair_rows: np.ndarray
    pair_columns: np.ndarray
    bands: tuple | None

    @classmethod
    def of(cls, n_states: int, rows: np.ndarray, columns: np.ndarray) -> _Block:
        unique_rows = np.unique(rows)
        if 4 * len(unique_rows) <= n_states:
            unique_columns = np.unique(columns)
            return cls(
                read_only(unique_rows),
                read_only(unique_columns),
                read_only(np.searchsorted(unique_rows, rows)),
                columns,
                None,
            )
        diagonal = rows.astype(np.int64) - columns
        diagonals = np.unique(diagonal)
        bands = None
        if len(diagonals) <= MAX_BANDS:
            pieces, span = [], 0
            for d in diagonals:
                positions = np.flatnonzero(diagonal == d)
                first, last = int(columns[positions].min()), int(columns[positions].max()) + 1
                span += last - first
                pieces.append((int(d), first, last, read_only(positions), read_only(columns[positions] - first)))
            if span <= BAND_SLACK * len(rows):
                bands = tuple(pieces)
        return cls(None, None, rows, columns, bands)

    def pair_terms(self, mu: np.ndarray, gathered: np.ndarray) -> np.ndarray:
        """E_u per pair ``(pairs,)`` from the masses μ_h ``(S, P_h)`` and :meth:`CostLattice.gathered` ``(R, P_h)``."""
        bands = self.bands
        if bands is None:
            return np.einsum("ek,ek->e", mu[self.pair_columns], gathered[self.pair_rows])
        sums = [np.empty(last - first) for _, first, last, _, _ in bands]
        # Blocks of states whose μ rows fit in a core's cache, all diagonals in turn: μ and G are read about once
        # instead of once per diagonal (at 50×50 with two constraints a layer is 44 MB).
        block = max(16, BAND_BLOCK_BYTES // (8 * max(1, mu.shape[1])))
        n_states = len(mu)

        def rows_of(begin: int, end: int) -> None:
            for start in range(begin, end, block):
                stop = min(start + block, end)
                for (d, first, last, _, _), out in zip(bands, sums):
                    lo, hi = max(first, start), min(last, stop)
                    if lo < hi:
                        _row_dots(mu[lo:hi], gathered[lo + d : hi + d], out[lo - first : hi - first])

        workers = _workers() if mu.size >= PARALLEL_ENTRIES else None
        if workers is None:
            rows_of(0, n_states)
        else:
            # One run of consecutive blocks per thread (a task per block costs more in hand-offs than it saves).
            edges = np.linspace(0, n_states, workers[1] + 1).astype(int)
            list(workers[0].map(rows_of, edges[:-1], edges[1:]))
        terms = np.empty(len(self.pair_rows))
        for (_, _, _, positions, offsets), out in zip(bands, sums):
            terms[positions] = out[offsets]
        return terms


class _StepMatrices:
    """The one-step matrices T_u ``(S, S)`` of a policy layer, and their transposes, as CSR matrices whose
    structure is fixed by the lattice and whose entries are rewritten for each layer (no per-layer construction)."""

    def __init__(self, lattice: CostLattice):
        n_states = lattice.mdp.n_states
        self.orders: list[np.ndarray] = []  # per increment, the pair at each entry of its backward matrix
        self._forward, self._backward = [], []
        for (rows, columns, order, indptr, indptr_t), block in zip(lattice.patterns, lattice.blocks):
            if block.rows is None or block.columns is None:
                forward_shape, backward_shape = (n_states, n_states), (n_states, n_states)
                backward_indices = rows[order]
            else:
                # Only the R states reached and the C states left: (R, S) forward, (C, R) backward.
                forward_shape, backward_shape = (len(block.rows), n_states), (len(block.columns), len(block.rows))
                indptr = np.concatenate([[0], np.cumsum(np.bincount(block.pair_rows, minlength=len(block.rows)))])
                at = np.searchsorted(block.columns, columns)
                indptr_t = np.concatenate([[0], np.cumsum(np.bincount(at, minlength=len(block.columns)))])
                backward_indices = block.pair_rows[order]
            self._forward.append(
                sp.csr_matrix((np.zeros(len(rows)), columns.copy(), indptr.copy()), shape=forward_shape)
            )
            self._backward.append(
                sp.csr_matrix((np.zeros(len(rows)), backward_indices.copy(), indptr_t.copy()), shape=backward_shape)
            )
            self.orders.append(order)

    def forward(self, data: list[np.ndarray]) -> list[sp.csr_matrix]:
        for matrix, values in zip(self._forward, data):
            matrix.data[:] = values
        return self._forward

    def backward(self, data: list[np.ndarray]) -> list[sp.csr_matrix]:
        for matrix, values, order in zip(self._backward, data, self.orders):
            matrix.data[:] = values[order]
        return self._backward


def build_cost_lattice(mdp: FiniteMDP, costs: CostsLike, thresholds: ThresholdsLike | None = None) -> CostLattice:
    """The :class:`CostLattice` of ``mdp`` and ``costs`` (thresholds θ ``(N,)`` overriding those of ``costs``)."""
    costs = as_costs(costs, thresholds, mdp)
    n_states = mdp.n_states
    geometry = cost_geometry(mdp, costs)
    values, low, steps, windows, top = geometry.values, geometry.low, geometry.steps, geometry.windows, geometry.top
    s, a, s_next = geometry.triples
    increments_of_triples = ((values - low[:, None]) // steps[:, None]).T  # (T, N)
    increments, which = np.unique(increments_of_triples, axis=0, return_inverse=True)
    which = which.ravel()
    probability = mdp.transition[s, a, s_next]
    triples, patterns = [], []
    for index in range(len(increments)):
        chosen = which == index
        ts, ta, tn, tp = s[chosen], a[chosen], s_next[chosen], probability[chosen]
        pairs, pair = np.unique(tn * n_states + ts, return_inverse=True)
        rows, columns = np.divmod(pairs, n_states)
        order = np.lexsort((rows, columns))
        indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=n_states))])
        indptr_t = np.concatenate([[0], np.cumsum(np.bincount(columns, minlength=n_states))])
        triples.append(tuple(read_only(x) for x in (ts, ta, tn, tp, pair.ravel())))
        patterns.append(tuple(read_only(x) for x in (rows, columns, order, indptr, indptr_t)))
    all_triples = tuple(read_only(x) for x in (s, a, s_next, probability))
    return CostLattice(
        mdp,
        costs,
        read_only(low.astype(np.int64)),
        read_only(steps.astype(np.int64)),
        read_only(top),
        read_only(windows),
        read_only(increments.astype(np.int64)),
        tuple(triples),
        tuple(patterns),
        all_triples,
    )


def use_lattice(lattice: CostLattice, budget: int) -> bool:
    """Whether the dense lattice suits this problem: boxes not mostly empty, and within the memory budget.

    The count of distinct cumulative cost vectors after h steps is at most C(h + k − 1, k − 1) for k distinct
    increments (multisets); a box much larger than that is mostly unreachable.
    """
    boxes = np.array([lattice.box(h) for h in range(lattice.horizon + 1)], dtype=np.float64)
    if boxes.max() > MAX_BOX:
        return False
    k = len(lattice.increments) - 1
    # math.lgamma over the H + 1 layers: importing scipy.special for it costs a cold process 0.3 s.
    multisets = (
        np.array(
            [
                math.exp(min(math.lgamma(h + k + 1) - math.lgamma(k + 1) - math.lgamma(h + 1), 700.0))
                for h in range(lattice.horizon + 1)
            ]
        )
        if k
        else np.ones(lattice.horizon + 1)
    )
    reachable = np.minimum(boxes, multisets)
    if boxes.sum() > MAX_EMPTY_FACTOR * reachable.sum():
        return False
    return gradient_bytes(lattice) <= budget


#: The build is a fraction of a second even at 50×50, less than hashing the tables would take: found by identity
#: (by content when the fingerprints are known already).
_CACHE = PairCache(8, by_content=False)


def cost_lattice(mdp: FiniteMDP, costs: CostsLike, thresholds: ThresholdsLike | None = None) -> CostLattice:
    """:func:`build_cost_lattice`, cached (:class:`~clhf_exact.engine.geometry.PairCache`, the last few builds)."""
    costs = as_costs(costs, thresholds, mdp)
    return _CACHE.get(mdp, costs, lambda: build_cost_lattice(mdp, costs))


def _entry_count(mdp: FiniteMDP, costs: Costs) -> int:
    """Σ_h S·P_h from the windows alone (cheap, cached): decides small problems without building the lattice."""
    return cost_geometry(mdp, costs).entry_count


#: The engines a user may ask for: ``"auto"`` (the lattice where it suits, :func:`lattice_for`), ``"lattice"`` (the
#: dense cost lattice whenever it fits the budget) and ``"layered"`` (the layered MDP of nodes).
ENGINES = ("auto", "lattice", "layered")


def lattice_for_engine(
    mdp: FiniteMDP, costs: Costs, memory_budget: MemoryBudget, engine: str, *, solver: bool = False
) -> CostLattice | None:
    """The lattice to evaluate a Markov policy on (or, ``solver=True``, to run the C-CMDP dual path on) under ``engine``
    (:data:`ENGINES`), or ``None`` for the layered MDP.

    ``"lattice"`` skips the size heuristics of :func:`lattice_for` (the threshold :data:`MIN_ENTRIES` and the
    mostly-empty test) but not the limits: a box past :data:`MAX_BOX` or a pass past the memory budget is refused
    with a ``ValueError`` that says so.
    """
    if engine == "layered":
        return None
    if engine == "auto":
        return lattice_for(mdp, costs, memory_budget, solver=solver)
    # The build holds per-increment blocks of the valid triples only; the passes' layer arrays are checked below.
    lattice = cost_lattice(mdp, costs)
    if lattice.largest_box > MAX_BOX:
        raise ValueError(
            f"engine: the dense cost lattice has a box of {lattice.largest_box:,} cost offsets per state, past "
            f"MAX_BOX = {MAX_BOX:,}; use engine='layered' or engine='auto'"
        )
    check_within_budget(
        f"a pass over the dense cost lattice (largest layer {mdp.n_states * lattice.largest_box:,} entries)",
        gradient_bytes(lattice),
        memory_budget_bytes(memory_budget),
        advice="use engine='layered' or engine='auto'",
    )
    return lattice


def lattice_for(
    mdp: FiniteMDP, costs: Costs, memory_budget: MemoryBudget = None, *, solver: bool = False
) -> CostLattice | None:
    """The cached lattice of (mdp, costs) if it has at least :data:`MIN_ENTRIES` entries (:data:`SOLVER_MIN_ENTRIES`
    for the C-CMDP solvers, ``solver=True``) and :func:`use_lattice` accepts it, else ``None`` (use the node engine
    of :mod:`clhf_exact.engine.augmented`)."""
    if _entry_count(mdp, costs) < (SOLVER_MIN_ENTRIES if solver else MIN_ENTRIES):
        return None
    lattice = cost_lattice(mdp, costs)
    return lattice if use_lattice(lattice, memory_budget_bytes(memory_budget)) else None


#: The probability pass keeps its checkpoints for a gradient of the same policy that follows while they take at most
#: this fraction of the memory budget (one pass of the two the gradient needs is then saved).
KEPT_PASS_FRACTION = 0.125


def _policy_key(probs: np.ndarray) -> str:
    """A hash of the Markov policy ``probs`` ``(H, S, A)``: equal keys, equal floats."""
    digest = hashlib.sha1(np.ascontiguousarray(probs).data)
    digest.update(str(probs.shape).encode())
    return digest.hexdigest()


def _checkpointed_pass(
    lattice: CostLattice, probs: np.ndarray, matrices: _StepMatrices, *, keep: bool = True
) -> tuple[dict[int, tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """One forward pass: the masses and VIOLATED masses of every ⌈√H⌉-th layer (:func:`checkpoint_stride`), read-only
    (none with ``keep=False``: one layer in memory at a time), and the VIOLATED masses ``(S,)`` at H."""
    stride = checkpoint_stride(lattice.horizon)
    buffers = _Buffers(lattice.mdp.n_states * lattice.largest_box)
    checkpoints = {}
    mass, violated = lattice.initial_layer()
    for h in range(lattice.horizon):
        if keep and h % stride == 0:  # kept in an array of its own size (a buffer holds the largest layer)
            checkpoints[h] = (read_only(mass.copy()), read_only(violated))
        data = matrices.forward(lattice.step_data(probs[h]))
        mass, violated, previous = *lattice.forward(h, mass, violated, probs[h], data, buffers), mass
        buffers.give(previous)
    return checkpoints, violated


def violation_probability(lattice: CostLattice, probs: np.ndarray, memory_budget: MemoryBudget = None) -> float:
    """P^π(ν(T) > 0) for a Markov policy ``probs`` ``(H, S, A)``.

    One forward pass. Its checkpoints (⌈√H⌉ layers) stay on the lattice for :func:`violation_gradient` of the same
    policy, the last policy only and while they fit :data:`KEPT_PASS_FRACTION` of the memory budget; otherwise one
    layer is in memory at a time.
    """
    matrices = _StepMatrices(lattice)
    stride = checkpoint_stride(lattice.horizon)
    kept_bytes = 8.0 * (lattice.horizon // stride + 1) * lattice.mdp.n_states * lattice.largest_box
    lattice.__dict__.pop("_kept_pass", None)
    keep = kept_bytes <= KEPT_PASS_FRACTION * memory_budget_bytes(memory_budget)
    checkpoints, violated = _checkpointed_pass(lattice, probs, matrices, keep=keep)
    if keep:
        lattice.__dict__["_kept_pass"] = (_policy_key(probs), checkpoints)
    return float(violated.sum())


def violation_gradient(
    lattice: CostLattice, probs: np.ndarray, baseline: bool, memory_budget: MemoryBudget = None
) -> np.ndarray:
    """Theorem 2 (``baseline=False``) or Remark 2 (``True``) for softmax logits of the Markov policy ``probs``.

    ∂P/∂θ[h, s, b] = π_h(b | s) (W_h(s, b) − Σ_a π_h(a | s) W_h(s, a)) with W_h(s, a) = Σ_C μ_h(s, C) P_h(s, a, C)
    (Remark 2: minus Σ_C μ_h(s, C) V_h(s, C), which does not depend on a), summed over the lattice nodes of (h, s)
    and its VIOLATED node (P_h = 1 there). With P_h(s, a, C) = Σ_{s'} P(s' | s, a) V_{h+1}(s', C + c(s, a, s')),
    W_h(s, a) = Σ_{s'} P(s' | s, a) E_u(s, s'), E_u(s, s') = Σ_C μ_h(s, C) G_u(s', C) for the increment u of
    (s, a, s'): work per (s, s') pair, not per (s, a, s') triple. The forward pass stores the masses μ_h
    ``(S, P_h)`` of every ⌈√H⌉-th layer and each segment's are recomputed from them; the backward pass keeps one V_h.
    The forward pass of a :func:`violation_probability` of the same policy just before is reused.

    Returns:
        ``(H, S, A)`` indexed ``[h, s, b]``.
    """
    horizon, n_states, n_actions = lattice.horizon, lattice.mdp.n_states, lattice.mdp.n_actions
    stride = checkpoint_stride(horizon)
    check_within_budget(
        f"the checkpointed node masses of the cost lattice ({2 * stride} of {horizon + 1} layers, "
        f"largest {n_states * lattice.largest_box:,} entries)",
        gradient_bytes(lattice),
        memory_budget_bytes(memory_budget),
        advice="coarsen the costs or shorten the horizon",
    )
    matrices = _StepMatrices(lattice)
    # Checkpoints: the masses of every ``stride``-th layer from one forward pass; each segment's masses are
    # recomputed from its checkpoint (the same operations, so the same floats) when the backward pass reaches it.
    kept = lattice.__dict__.pop("_kept_pass", None)
    if kept is not None and kept[0] == _policy_key(probs):
        checkpoints = dict(kept[1])
    else:
        checkpoints = _checkpointed_pass(lattice, probs, matrices)[0]
    del kept
    masses: dict[int, np.ndarray] = {}
    violated_masses: dict[int, np.ndarray] = {}
    step_data: dict[int, list[np.ndarray]] = {}
    buffers = _Buffers(n_states * lattice.largest_box)

    def segment(first: int) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray], dict[int, list[np.ndarray]]]:
        """The masses, VIOLATED masses and step data of the segment from layer ``first`` (the backward pass gives
        each layer back). It writes only the forward matrices: the backward pass may run meanwhile."""
        segment_masses: dict[int, np.ndarray] = {}
        segment_violated: dict[int, np.ndarray] = {}
        segment_data: dict[int, list[np.ndarray]] = {}
        mass, violated = checkpoints.pop(first)
        last = min(first + stride, horizon)
        for t in range(first, last):
            segment_masses[t], segment_violated[t] = mass, violated
            segment_data[t] = lattice.step_data(probs[t])
            if t + 1 < last:
                mass, violated = lattice.forward(
                    t, mass, violated, probs[t], matrices.forward(segment_data[t]), buffers
                )
        return segment_masses, segment_violated, segment_data

    # Where the layers' products run on one thread (below PARALLEL_ENTRIES) but are large enough to release the GIL
    # for most of a layer (OVERLAP_ENTRIES), the segment before is recomputed in a thread of its own while the backward
    # pass goes through this one, if a third segment of layers fits the budget.
    ahead = (
        concurrent.futures.ThreadPoolExecutor(1, "clhf-recompute")
        if OVERLAP_ENTRIES <= n_states * lattice.largest_box < PARALLEL_ENTRIES
        and _workers() is not None
        and gradient_bytes(lattice, overlapped=True) <= memory_budget_bytes(memory_budget)
        else None
    )
    pending: concurrent.futures.Future | None = None
    values = np.zeros((n_states, lattice.box(horizon)))
    violated_values = np.ones(n_states)
    gradient = np.empty((horizon, n_states, n_actions))
    sums = lattice.sums
    loops = lattice.compiled_loops()
    try:
        for h in range(horizon - 1, -1, -1):
            if h not in masses:
                first = h - h % stride
                segment_masses, segment_violated, segment_data = segment(first) if pending is None else pending.result()
                masses.update(segment_masses)
                violated_masses.update(segment_violated)
                step_data.update(segment_data)
                pending = ahead.submit(segment, first - stride) if ahead is not None and first > 0 else None
            transposes = matrices.backward(step_data[h])
            weights = (sums.from_violated @ violated_values).reshape(n_states, n_actions)
            violated_weights = violated_masses[h][:, None] * weights
            new_values: np.ndarray | None = None
            # With the compiled loops, Σ_C μ_h V_h per state comes out of the last full increment's pass (the rows
            # that the restricted increments after it add to are summed again).
            dots: np.ndarray | None = None
            touched: list[np.ndarray] = []
            mu = masses[h]
            moves = lattice._moves(h)[2]
            for u in lattice._order(h):
                block = lattice.blocks[u]
                if block.rows is not None:
                    gathered = lattice.gathered(h, u, values[block.rows], violated_values[block.rows])
                elif moves[u][0]:
                    gathered = values
                else:
                    gathered = lattice.gathered(h, u, values, violated_values, buffers.take(mu.shape))
                if block.columns is not None:
                    terms = block.pair_terms(mu, gathered)
                    if new_values is None:
                        new_values = buffers.take(mu.shape)
                        new_values.fill(0.0)
                    new_values[block.columns] += transposes[u] @ gathered
                    touched.append(block.columns)
                else:
                    accumulate = new_values is not None
                    if new_values is None:
                        new_values = buffers.take(mu.shape)
                    touched.clear()
                    terms, dots = _backward_step(
                        block,
                        transposes[u],
                        matrices.orders[u],
                        mu,
                        gathered,
                        new_values,
                        accumulate=accumulate,
                        loops=loops,
                    )
                violated_weights += (sums.pair_to_actions[u] @ terms).reshape(n_states, n_actions)
                if gathered is not values:
                    buffers.give(gathered)
            if new_values is None:
                new_values = buffers.take(mu.shape)
                new_values.fill(0.0)
            violated_values = np.sum(probs[h] * weights, axis=1)
            weights = violated_weights
            if baseline:
                if dots is None:
                    dots = _row_dots(mu, new_values)
                elif touched:
                    rows = np.unique(np.concatenate(touched))
                    dots[rows] = _row_dots(mu[rows], new_values[rows])
                weights = weights - (dots + violated_masses[h] * violated_values)[:, None]
            buffers.give(values)
            values = new_values
            gradient[h] = probs[h] * (weights - np.sum(probs[h] * weights, axis=1, keepdims=True))
            buffers.give(masses.pop(h))
            del violated_masses[h], step_data[h]
    finally:
        if ahead is not None:
            ahead.shutdown(wait=True, cancel_futures=True)
    return gradient


def checkpoint_stride(horizon: int) -> int:
    """Layers per segment of the gradient's recomputation: ⌈√(H)⌉, so that the checkpoints and one segment each hold
    about √H layers (memory O(√H) layers for one extra forward pass)."""
    return max(1, int(np.ceil(np.sqrt(horizon))))


def gradient_bytes(lattice: CostLattice, *, overlapped: bool = False) -> float:
    """Peak bytes of :func:`violation_gradient` beyond its inputs: the checkpoints and one segment (2·⌈√H⌉ layers at
    most; one segment more when the one before is recomputed alongside, ``overlapped``), the backward pass's values,
    gathers and flows (a few dozen ``(S, P)`` arrays), and the gradient."""
    n_states, n_actions, horizon = lattice.mdp.n_states, lattice.mdp.n_actions, lattice.horizon
    largest = n_states * lattice.largest_box
    return 8.0 * (
        (3 if overlapped else 2) * checkpoint_stride(horizon) * largest
        + (2 * n_actions + 6 + 4 * len(lattice.increments)) * largest
        + horizon * n_states * n_actions
    )


# ----------------------------------------------------------------------------------------------------------
# Batched passes for policies on the lattice nodes (the dual path, cost-augmented policies): a trailing axis of m
# columns (k policies, or their return and violation) on every layer array ``(S, P_h, m)``.


def pair_matrices(lattice: CostLattice) -> tuple[list[sp.csr_matrix], list[sp.csr_matrix], sp.csr_matrix]:
    """Per increment u, B_u ``(S·A, S)`` with [s·A + a, s'] = P(s' | s, a) on the triples of increment u, its
    transpose ``(S, S·A)`` (CSR), and the full transpose Σ_u B_uᵀ (for the VIOLATED nodes); built once, cached."""
    cached = lattice.__dict__.get("_pair_matrices")
    if cached is None:
        n_states, n_actions = lattice.mdp.n_states, lattice.mdp.n_actions
        shape = (n_states * n_actions, n_states)
        backward, forward = [], []
        for s, a, s_next, probability, _ in lattice.triples:
            matrix = sp.csr_matrix((probability, (s * n_actions + a, s_next)), shape=shape)
            backward.append(matrix)
            forward.append(matrix.T.tocsr())
        s, a, s_next, probability = lattice.all_triples
        full = sp.csr_matrix((probability, (s_next, s * n_actions + a)), shape=shape[::-1])
        cached = ([_read_only_csr(m) for m in backward], [_read_only_csr(m) for m in forward], _read_only_csr(full))
        lattice.__dict__["_pair_matrices"] = cached
    return cached


def advance_batched(lattice: CostLattice, h: int, moved: list[np.ndarray], m: int) -> tuple[np.ndarray, np.ndarray]:
    """Shift the per-increment inflows ``moved[u]`` ``(S, P_h·m)`` (B_uᵀ @ flow) into layer h + 1.

    Returns the masses ``(S, P_{h+1}, m)`` and the part of the next VIOLATED masses ``(S, m)`` that comes from
    undecided nodes (the VIOLATED nodes' own flow is the caller's).
    """
    n_states = lattice.mdp.n_states
    dims, dims_next, moves = lattice._moves(h)
    out = np.zeros((n_states,) + dims_next + (m,))
    violated = np.zeros((n_states, m))
    for inflow, (_, pieces) in zip(moved, moves):
        inflow = inflow.reshape((n_states,) + dims + (m,))
        for source_index, reduce_axes, target in pieces:
            source = inflow[(slice(None),) + source_index]
            if target is None:
                # Summed directly, as in CostLattice.forward.
                violated += source.sum(axis=tuple(range(1, source.ndim - 1)))
                continue
            if reduce_axes:
                source = source.sum(axis=reduce_axes, keepdims=True)
            out[(slice(None),) + target] += source
    return out.reshape(n_states, -1, m), violated
