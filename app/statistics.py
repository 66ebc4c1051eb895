"""Error statistics of estimated against reference joint positions and angles (pure numerics).

The paper reports, per joint and axis, the RMSE before (raw quaternions) and after filtering, and
the cumulative distribution of the 3-D joint error (its Figs. 8–9, read at y = 0.9).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def rmse_per_axis(estimate: ArrayLike, reference: ArrayLike) -> Array:
    """RMSE of each axis over frames: `(M, 3)` and `(M, 3)` → `(3,)` (NaN when M = 0)."""
    e = np.asarray(estimate, float) - np.asarray(reference, float)
    if e.shape[0] == 0:
        return np.full(e.shape[1:], np.nan)
    return np.sqrt(np.mean(e * e, axis=0))


def error_norm(estimate: ArrayLike, reference: ArrayLike) -> Array:
    """3-D error per frame, `(M, 3)` → `(M,)`."""
    return np.linalg.norm(np.asarray(estimate, float) - np.asarray(reference, float), axis=-1)


def percentile_error(estimate: ArrayLike, reference: ArrayLike, percent: float = 90.0) -> float:
    """The 3-D error that `percent` % of frames stay below (the error CDF read at percent/100)."""
    d = error_norm(estimate, reference)
    return float(np.percentile(d, percent)) if d.size else float("nan")


def error_cdf(estimate: ArrayLike, reference: ArrayLike) -> tuple[Array, Array]:
    """Empirical CDF of the 3-D error: sorted errors and their cumulative fractions."""
    d = np.sort(error_norm(estimate, reference))
    return d, np.arange(1, d.size + 1) / max(d.size, 1)


def rmse(estimate: ArrayLike, reference: ArrayLike) -> float:
    """RMSE of a scalar series (NaN when empty)."""
    e = np.asarray(estimate, float) - np.asarray(reference, float)
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan")
