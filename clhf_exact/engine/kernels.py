"""Compiled loops of the lattice engine (:mod:`clhf_exact.engine.lattice`), where NumPy and SciPy make several passes
over a layer that one loop makes once.

Numba (the ``fast`` extra) compiles them on first use and caches them on disk (:func:`compiled`). Without Numba,
:func:`compiled` is ``None`` and the engine uses SciPy's and NumPy's kernels. The product loop gives SciPy's floats
(tested bit for bit), so the forward passes use it whenever it is loaded; the fused backward step sums the pair terms
in another order than NumPy (equal to rounding, tested), so only the gradients of lattices past a size take it
(:data:`clhf_exact.engine.lattice.COMPILED_ENTRIES`), whatever else the process ran. The loops release the GIL: the
engine splits a large layer by rows over its own threads, as it does SciPy's kernel, so Numba's threading layer is
not used.
"""

from __future__ import annotations

import os
import threading
import types
import warnings

_LOCK = threading.Lock()
_DONE = False  # _load has run in this process
_LOOPS: types.SimpleNamespace | None = None


def compiled() -> types.SimpleNamespace | None:
    """The compiled loops (``csr_dense``, ``backward_pairs``), or ``None`` without Numba; loaded at the first call.

    Loading costs about 0.6 s per process (importing Numba, reading its cache), once: which passes are large enough to
    pay for it is the engine's choice (:data:`clhf_exact.engine.lattice.COMPILED_ENTRIES`). ``CLHF_EXACT_COMPILED=0``
    in the environment at the first call turns them off (to compare the two, or where Numba misbehaves).
    """
    global _DONE, _LOOPS
    with _LOCK:
        if not _DONE:
            _LOOPS, _DONE = _load(), True
        return _LOOPS


def loaded() -> bool:
    """Whether the loops are loaded in this process (then they cost nothing more); never loads them."""
    return _DONE and _LOOPS is not None


def _load() -> types.SimpleNamespace | None:
    if os.environ.get("CLHF_EXACT_COMPILED", "1") == "0":
        return None
    try:
        import numba
    except ImportError:
        return None

    def jit(**options):
        def compile_one(function):
            try:
                return numba.njit(nogil=True, cache=True, **options)(function)
            except RuntimeError as error:  # no writable cache folder: compiled again in each process
                warnings.warn(
                    f"Numba cannot cache the engine's loops ({error}); compiling them in memory", stacklevel=2
                )
                return numba.njit(nogil=True, **options)(function)

        return compile_one

    @jit()
    def csr_dense(indptr, indices, data, dense, out, accumulate):
        """``out`` ``(R, W)`` = (or += with ``accumulate``) the CSR rows of ``indptr`` ``(R + 1,)`` (absolute
        positions into ``indices`` and ``data``) times ``dense`` ``(N, W)``: SciPy's ``csr_matvecs`` loop, an axpy of
        the row width per nonzero in storage order, hence the same floats."""
        width = out.shape[1]
        for row in range(out.shape[0]):
            if not accumulate:
                for j in range(width):
                    out[row, j] = 0.0
            for k in range(indptr[row], indptr[row + 1]):
                value, column = data[k], indices[k]
                for j in range(width):
                    out[row, j] += value * dense[column, j]

    # Reassociation lets the pair sums' reductions vectorise. The products keep SciPy's order (each step is a store;
    # tested bit for bit) and no multiply-add is contracted (a fused one rounds differently).
    @jit(fastmath={"reassoc"})
    def backward_pairs(first, last, indptr, indices, data, order, mu, gathered, out, terms, dots, accumulate):
        """For the rows s in [first, last) of a backward CSR matrix Tᵀ (row s: the pairs (s', s), its k-th entry
        pair ``order[k]``): ``out[s]`` = (or += with ``accumulate``) Σ_k T[s', s] ``gathered[s']`` and
        ``terms[order[k]]`` = Σ_i ``mu[s, i] gathered[s', i]`` — one increment's backward product and pair sums
        E_u(s, s'), reading ``gathered`` ``(S, P)`` once instead of twice — and, while the row is in cache,
        ``dots[s]`` = Σ_i ``mu[s, i] out[s, i]`` (Remark 2's baseline Σ_C μ_h V_h once ``out`` is complete)."""
        width = out.shape[1]
        for s in range(first, last):
            if not accumulate:
                for j in range(width):
                    out[s, j] = 0.0
            for k in range(indptr[s], indptr[s + 1]):
                row, value = indices[k], data[k]
                total = 0.0
                for j in range(width):
                    g = gathered[row, j]
                    out[s, j] += value * g
                    total += mu[s, j] * g
                terms[order[k]] = total
            total = 0.0
            for j in range(width):
                total += mu[s, j] * out[s, j]
            dots[s] = total

    return types.SimpleNamespace(csr_dense=csr_dense, backward_pairs=backward_pairs)
