"""The compiled loops (``clhf_exact.engine.kernels``, the fast extra) against the SciPy and NumPy code they replace,
and the lattice engine with and without them."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

import clhf_exact as ce
from clhf_exact.engine import kernels
from clhf_exact.engine import lattice as lt
from clhf_exact.envs import lake
from clhf_exact.testing import cost_functions, finite_mdps

FAST = kernels.compiled()
needs_numba = pytest.mark.skipif(FAST is None, reason="Numba is not installed (the fast extra)")


@pytest.fixture
def without_numba(monkeypatch):
    monkeypatch.setattr(kernels, "compiled", lambda: None)


def _banded(rng: np.random.Generator, n: int, index_dtype) -> sp.csr_matrix:
    """A grid-like CSR matrix (five diagonals, some entries dropped), indices of ``index_dtype``."""
    rows, columns = [], []
    for s in range(n):
        for d in (-7, -1, 0, 1, 7):
            if 0 <= s + d < n and rng.random() < 0.8:
                rows.append(s + d)
                columns.append(s)
    matrix = sp.csr_matrix((rng.random(len(rows)), (rows, columns)), shape=(n, n))
    matrix.indices, matrix.indptr = matrix.indices.astype(index_dtype), matrix.indptr.astype(index_dtype)
    return matrix


def _sequential(matrix: sp.csr_matrix, dense: np.ndarray, start: np.ndarray) -> np.ndarray:
    """``start`` plus the product, each nonzero's term added in turn in storage order (SciPy's loop)."""
    out = start.copy()
    for row in range(matrix.shape[0]):
        for k in range(matrix.indptr[row], matrix.indptr[row + 1]):
            out[row] += matrix.data[k] * dense[matrix.indices[k]]
    return out


@needs_numba
@pytest.mark.parametrize("index_dtype", [np.int32, np.int64])
def test_the_compiled_product_gives_scipys_floats(index_dtype):
    rng = np.random.default_rng(11)
    matrix = _banded(rng, 60, index_dtype)
    dense = rng.normal(size=(60, 13))
    out = np.empty((60, 13))
    FAST.csr_dense(matrix.indptr, matrix.indices, matrix.data, dense, out, False)
    np.testing.assert_array_equal(out, matrix @ dense)
    # Rows 20..40 only, indptr's slice holding absolute positions; then added onto what is there.
    start = rng.normal(size=(20, 13))
    part = start.copy()
    FAST.csr_dense(matrix.indptr[20:41], matrix.indices, matrix.data, dense, part, True)
    np.testing.assert_array_equal(part, _sequential(matrix[20:40], dense, start))


@pytest.mark.parametrize("threads", [False, True], ids=["one thread", "row blocks"])
def test_product_is_the_same_with_and_without_numba(monkeypatch, threads):
    if threads:
        monkeypatch.setattr(lt, "PARALLEL_ENTRIES", 1)
    rng = np.random.default_rng(12)
    matrix = _banded(rng, 80, np.int32)
    dense = rng.normal(size=(80, 3, 5))
    expected = (matrix @ dense.reshape(80, -1)).reshape(80, 3, 5)
    expected_added = _sequential(matrix, dense.reshape(80, -1), np.ones((80, 15))).reshape(80, 3, 5)
    for loops in (FAST, None):
        np.testing.assert_array_equal(lt._product(matrix, dense, np.empty((80, 3, 5)), loops=loops), expected)
        added = lt._product(matrix, dense, np.ones((80, 3, 5)), accumulate=True, loops=loops)
        np.testing.assert_array_equal(added, expected_added)


@needs_numba
@pytest.mark.parametrize("threads", [False, True], ids=["one thread", "row blocks"])
def test_the_fused_backward_step_equals_product_and_pair_sums(monkeypatch, threads):
    if threads:
        monkeypatch.setattr(lt, "PARALLEL_ENTRIES", 1)
    rng = np.random.default_rng(13)
    n, width = 70, 9
    forward = _banded(rng, n, np.int32).tocoo()
    rows, columns = forward.row, forward.col  # pairs (s', s) of T[s', s]
    block = lt._Block(None, None, rows, columns, None)
    order = np.argsort(columns, kind="stable")
    transpose = sp.csr_matrix((forward.data[order], rows[order], np.searchsorted(columns[order], np.arange(n + 1))))
    mu, gathered = rng.random((n, width)), rng.random((n, width))
    start = rng.random((n, width))
    for accumulate in (False, True):
        out = start.copy()
        terms, dots = lt._backward_step(block, transpose, order, mu, gathered, out, accumulate=accumulate, loops=FAST)
        np.testing.assert_allclose(dots, np.einsum("sk,sk->s", mu, out), rtol=1e-14)
        np.testing.assert_array_equal(
            out, _sequential(transpose, gathered, start if accumulate else np.zeros_like(start))
        )
        # The pair sums in another order than NumPy's: equal to rounding.
        np.testing.assert_allclose(terms, np.einsum("ek,ek->e", mu[columns], gathered[rows]), rtol=1e-14)


def _reference_gathered(lattice, h, u, values, violated_values):
    """G_u by the index arrays: V_{h+1} extended by its VIOLATED slots, then np.ix_ of gather_index."""
    dims_next = lattice.dims(h + 1)
    n_rows = len(values)
    extended = np.empty((n_rows,) + tuple(d + 1 for d in dims_next))
    extended[...] = violated_values.reshape((n_rows,) + (1,) * len(dims_next))
    extended[(slice(None),) + tuple(slice(0, d) for d in dims_next)] = values.reshape((n_rows,) + dims_next)
    return extended[(slice(None),) + np.ix_(*lattice.gather_index(h, lattice.increments[u]))].reshape(n_rows, -1)


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_gathered_values_equal_the_index_gather(data):
    mdp = data.draw(finite_mdps(max_horizon=6))
    costs = data.draw(cost_functions(mdp))
    lattice = lt.build_cost_lattice(mdp, costs)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    for h in range(lattice.horizon):
        values = rng.random((mdp.n_states, lattice.box(h + 1)))
        violated_values = rng.random(mdp.n_states)
        for u in range(len(lattice.increments)):
            np.testing.assert_array_equal(
                lattice.gathered(h, u, values, violated_values),
                _reference_gathered(lattice, h, u, values, violated_values),
            )


def _lake(constraints: str):
    instance = lake(7, constraints=constraints, horizon=40, danger_cost=Fraction(1, 5), safe_cost=Fraction(-1, 50))
    return instance.mdp, instance.costs


@needs_numba
@pytest.mark.parametrize("baseline", [False, True], ids=["Theorem 2", "Remark 2"])
@pytest.mark.parametrize("two_constraints", [False, True], ids=["N=1", "N=2"])
def test_the_lattice_gives_the_same_numbers_with_and_without_numba(monkeypatch, two_constraints, baseline):
    mdp, costs = _lake("two_holes" if two_constraints else "one")
    assert costs.n_constraints == (2 if two_constraints else 1)
    probs = ce.softmax(np.random.default_rng(14).normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions)))
    outcomes = []
    for compiled in (FAST, None):
        monkeypatch.setattr(kernels, "compiled", lambda compiled=compiled: compiled)
        monkeypatch.setattr(lt, "COMPILED_ENTRIES", 0)
        lattice = lt.build_cost_lattice(mdp, costs)
        assert lattice.compiled_loops() is compiled
        outcomes.append((lt.violation_probability(lattice, probs), lt.violation_gradient(lattice, probs, baseline)))
    (fast_probability, fast_gradient), (probability, gradient) = outcomes
    assert 0 < probability < 1
    assert fast_probability == probability  # the forward pass's products: the same floats
    np.testing.assert_allclose(fast_gradient, gradient, rtol=1e-12, atol=1e-15 * np.abs(gradient).max())


def test_large_lattices_only_take_the_fused_backward_step(monkeypatch):
    mdp, costs = _lake("one")
    lattice = lt.build_cost_lattice(mdp, costs)
    kernels.compiled()
    assert lattice.n_entries < lt.COMPILED_ENTRIES
    # By size alone, loaded or not: a lattice's numbers do not depend on what else the process ran.
    assert lattice.compiled_loops() is None
    monkeypatch.setattr(lt, "COMPILED_ENTRIES", lattice.n_entries)
    assert lattice.compiled_loops() is FAST


def test_the_loops_can_be_turned_off_from_the_environment(monkeypatch):
    monkeypatch.setenv("CLHF_EXACT_COMPILED", "0")
    assert kernels._load() is None


def test_the_engine_runs_without_numba(without_numba, monkeypatch):
    monkeypatch.setattr(lt, "COMPILED_ENTRIES", 0)
    mdp, costs = _lake("two_holes")
    lattice = lt.build_cost_lattice(mdp, costs)
    assert lattice.compiled_loops() is None
    logits = np.random.default_rng(15).normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions))
    gradient = lt.violation_gradient(lattice, ce.softmax(logits), False)
    assert np.isfinite(gradient).all() and np.abs(gradient).max() > 0
