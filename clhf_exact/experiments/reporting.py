"""Summary and report helpers shared by the experiments (written once here).

- :func:`mean_se`: mean and standard error over seeds of the finite values;
- :func:`moving_average`: the trailing moving average of a learning curve. **NaN rule**: entries that are not finite
  are skipped, each output is the mean of the finite values among the last ``window`` inputs, and it is NaN only
  where that window holds none. On a curve without NaN this is the plain trailing mean (fewer values at the start);
- :func:`json_safe`: a value made strict JSON (NaN and ±inf as ``None``, numpy scalars as Python numbers);
- :func:`cell`: a ``mean ± se`` table cell.

The figure helpers are :mod:`clhf_exact.figures`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from clhf_exact._validation import check_positive_int


def mean_se(values: Iterable[float | None]) -> tuple[float, float, int]:
    """Mean, standard error (sample std / √n; NaN for n < 2) and n of the finite values of ``values``
    (``None`` and non-finite entries are left out; all left out: ``(nan, nan, 0)``)."""
    values = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=np.float64)
    if len(values) == 0:
        return math.nan, math.nan, 0
    se = float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else math.nan
    return float(values.mean()), se, len(values)


def moving_average(values: npt.ArrayLike, window: int) -> np.ndarray:
    """Trailing mean over the finite values among the last ``window`` entries, ``(T,)`` → ``(T,)`` (module
    docstring: NaN entries are skipped; NaN where a window holds no finite value)."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1:
        raise ValueError(f"values: expected a vector (T,), got shape {values.shape}")
    window = check_positive_int("window", window)
    finite = np.isfinite(values)
    sums = np.concatenate([[0.0], np.cumsum(np.where(finite, values, 0.0))])
    counts = np.concatenate([[0], np.cumsum(finite)])
    ends = np.arange(1, len(values) + 1)
    starts = np.maximum(0, ends - window)
    count = counts[ends] - counts[starts]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (sums[ends] - sums[starts]) / np.maximum(count, 1), math.nan)


def json_safe(value: object) -> Any:
    """``value`` with numpy scalars as Python numbers and non-finite floats as ``None`` (strict JSON), recursively
    through mappings, lists and tuples (both become lists)."""
    if isinstance(value, Mapping):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item) for item in value]
    if isinstance(value, (float, np.floating)):
        return None if not math.isfinite(value) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def cell(mean: float, se: float, *, digits: int = 3, fixed: bool = True, missing: str = "n/a") -> str:
    """A table cell ``mean ± se`` (``mean`` alone when ``se`` is not finite, ``missing`` when ``mean`` is not):
    ``digits`` decimals with ``fixed``, else ``digits`` significant digits for the mean and 2 for the error."""
    if not math.isfinite(mean):
        return missing
    if fixed:
        return f"{mean:.{digits}f} ± {se:.{digits}f}" if math.isfinite(se) else f"{mean:.{digits}f}"
    return f"{mean:.{digits}g} ± {se:.2g}" if math.isfinite(se) else f"{mean:.{digits}g}"


__all__ = ["cell", "json_safe", "mean_se", "moving_average"]
