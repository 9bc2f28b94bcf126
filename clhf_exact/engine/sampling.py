"""Drawing indices from rows of probabilities, guarded against rounding (the one sampler of the package).

Trajectories are drawn row by row: S_1 from P_1, A_h from π_h(· | ·), S_{h+1} from P(· | S_h, A_h), K rows at a time.
:func:`cumulative_rows` prepares a table of probability rows once; :func:`draw` then takes one uniform per row from
the caller's :class:`numpy.random.Generator` and returns the number of cumulative sums ≤ u, capped at the last
positive entry of the row. Zero-probability entries repeat the previous sum and so are never chosen, and a row that
sums to 1 − 1e-16 through rounding cannot pick an entry past its support (a u above the row's total would otherwise
select the last index, possibly one of probability 0).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def cumulative_rows(rows: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative sums over the last axis of probability rows ``(..., X)`` and the index of each row's last positive
    entry ``(...)``."""
    rows = np.asarray(rows, dtype=np.float64)
    positive = rows > 0
    last = rows.shape[-1] - 1 - np.argmax(positive[..., ::-1], axis=-1)
    return np.cumsum(rows, axis=-1), last


def draw(cumulative: np.ndarray, last: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One index per row of ``cumulative`` ``(K, X)`` (from :func:`cumulative_rows`), with ``last`` ``(K,)`` the
    rows' last positive entries; draws ``rng.random(K)``, one uniform per row in row order. Returns int64 ``(K,)``."""
    u = rng.random(len(cumulative))
    return np.minimum((cumulative <= u[:, None]).sum(axis=1), last)


__all__ = ["cumulative_rows", "draw"]
