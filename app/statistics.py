"""Error statistics of estimated against reference joint positions and angles (pure numerics).

The paper reports, per joint and axis, the RMSE before (raw quaternions) and after filtering, and
the cumulative distribution of the 3-D joint error (its Figs. 8–9, read at y = 0.9: the p90).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from legcap.types import Array


def rmse_per_axis(estimate: ArrayLike, reference: ArrayLike) -> Array:
    """RMSE of each axis over frames: `(M, 3)` and `(M, 3)` → `(3,)` (NaN when M = 0)."""
    e = np.asarray(estimate, float) - np.asarray(reference, float)
    if e.shape[0] == 0:
        return np.full(e.shape[1:], np.nan)
    out: Array = np.sqrt(np.mean(e * e, axis=0))
    return out


def _error_norm(estimate: ArrayLike, reference: ArrayLike) -> Array:
    """3-D error per frame, `(M, 3)` → `(M,)`."""
    out: Array = np.linalg.norm(np.asarray(estimate, float) - np.asarray(reference, float), axis=-1)
    return out


def percentile_error(estimate: ArrayLike, reference: ArrayLike, percent: float = 90.0) -> float:
    """The 3-D error that `percent` % of frames stay below (the error CDF read at percent/100)."""
    d = _error_norm(estimate, reference)
    return float(np.percentile(d, percent)) if d.size else float("nan")


def rmse(estimate: ArrayLike, reference: ArrayLike) -> float:
    """RMSE of a scalar series (NaN when empty)."""
    e = np.asarray(estimate, float) - np.asarray(reference, float)
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan")


class RunningStatistics:
    """Statistics the live path keeps without a reference (cheap per frame, O(sensors)).

    Per sensor: the number of updates, the mean normalised innovation squared (≈ 4 when G and R
    describe the data), and the RMS angle between the raw and the filtered orientation (rad).
    Per joint: the RMS distance between the raw and the filtered position (m).
    """

    def __init__(self, n_sensors: int, n_joints: int) -> None:
        self.updates = np.zeros(n_sensors, np.int64)
        self._nis_sum = np.zeros(n_sensors)
        self._angle_sq = np.zeros(n_sensors)
        self._angle_n = np.zeros(n_sensors, np.int64)
        self._joint_sq = np.zeros(n_joints)
        self._joint_n = np.zeros(n_joints, np.int64)

    def update(
        self,
        nis: Array,
        angle_raw_filtered: Array,
        joint_raw: Array,
        joint_filtered: Array,
    ) -> None:
        """nis, angle `(n,)` (NaN where not updated / missing); joints `(J, 3)` (NaN missing)."""
        ok = np.isfinite(nis)
        self.updates += ok
        self._nis_sum[ok] += nis[ok]
        ok = np.isfinite(angle_raw_filtered)
        self._angle_sq[ok] += angle_raw_filtered[ok] ** 2
        self._angle_n += ok
        d = np.linalg.norm(joint_raw - joint_filtered, axis=-1)
        ok = np.isfinite(d)
        self._joint_sq[ok] += d[ok] ** 2
        self._joint_n += ok

    @property
    def mean_nis(self) -> Array:
        with np.errstate(invalid="ignore", divide="ignore"):
            return self._nis_sum / self.updates

    @property
    def rms_angle_raw_filtered(self) -> Array:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.sqrt(self._angle_sq / self._angle_n)

    @property
    def rms_joint_raw_filtered(self) -> Array:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.sqrt(self._joint_sq / self._joint_n)
