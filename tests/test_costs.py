"""The exact cost table: the factorisation that replaces a sort of every entry (clhf_exact.costs._factorize)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from clhf_exact.costs import FEW_DISTINCT, Costs, _factorize


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 2 * FEW_DISTINCT + 2), st.integers(1, 400), st.integers(0, 2**32 - 1))
def test_factorize_agrees_with_np_unique_on_few_and_many_values(n_distinct, size, seed):
    rng = np.random.default_rng(seed)
    palette = np.concatenate([[0.0, -0.0], rng.integers(-50, 50, size=n_distinct) / 50])
    flat = rng.choice(palette, size=size)
    keys, first, codes = _factorize(flat)
    # Every entry is its key (0.0 and -0.0 are one value, as for np.unique), each key first occurs at `first`.
    np.testing.assert_array_equal(np.asarray(keys)[np.asarray(codes)], flat)
    assert len(keys) == len(np.unique(flat))
    for key, position in zip(keys, first):
        assert flat[position] == key and not np.any(flat[:position] == key)


def test_costs_from_many_distinct_values_take_the_sorting_path_and_stay_exact():
    rng = np.random.default_rng(3)
    values = rng.integers(-100, 101, size=(1, 6, 2, 6)) / 100  # ~100 distinct values, above FEW_DISTINCT
    costs = Costs(values)
    assert costs.scale == 100 or 100 % costs.scale == 0
    np.testing.assert_array_equal(costs.integer_values, np.rint(values * costs.scale).astype(np.int64))
    few = Costs(np.where(values > 0, 0.2, -0.3))
    assert few.scale == 10 and set(np.unique(few.integer_values)) == {2, -3}
