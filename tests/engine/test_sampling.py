"""The package's one trajectory sampler (clhf_exact.engine.sampling): guarded against rounding, zero entries never drawn."""

from __future__ import annotations

import numpy as np

from clhf_exact.engine.sampling import cumulative_rows, draw


def test_a_row_short_of_one_never_draws_past_its_support():
    # Sums to 1 − 2⁻⁵³·k through rounding and ends in zeros: a uniform above the total must still pick index 1.
    rows = np.array([[0.3, 0.7 - 1e-16, 0.0, 0.0]] * 4)
    cumulative, last = cumulative_rows(rows)
    np.testing.assert_array_equal(last, [1, 1, 1, 1])

    class High:
        def random(self, size):
            return np.full(size, 1.0 - 1e-17)

    np.testing.assert_array_equal(draw(cumulative, last, High()), [1, 1, 1, 1])


def test_draws_follow_the_rows_and_skip_zero_entries():
    rows = np.array([0.0, 0.25, 0.0, 0.75])
    cumulative, last = cumulative_rows(np.broadcast_to(rows, (20_000, 4)))
    picks = draw(cumulative, last, np.random.default_rng(0))
    counts = np.bincount(picks, minlength=4) / len(picks)
    assert counts[0] == counts[2] == 0
    assert abs(counts[1] - 0.25) < 5 * np.sqrt(0.25 * 0.75 / len(picks))


def test_one_uniform_per_row_in_order():
    rows = np.array([[0.5, 0.5], [0.1, 0.9], [1.0, 0.0]])
    cumulative, last = cumulative_rows(rows)
    u = np.random.default_rng(7).random(3)
    expected = [int(u[0] >= 0.5), int(u[1] >= 0.1), 0]
    np.testing.assert_array_equal(draw(cumulative, last, np.random.default_rng(7)), expected)
