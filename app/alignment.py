"""Batch alignment: each sensor's samples onto the session's common tick grid (conventions.md).

Each sensor clock is mapped to the session clock (`t + offset_us + drift_ppm·1e−6·(t − t_first)`).
The tick grid is the nominal period from the earliest sample of any sensor; a sample belongs to the
nearest tick (within half a period). A second sample on the same tick is a duplicate: the first is
kept and the duplicate counted. Ticks with no sample are missing (NaN, `valid = False`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from app.config import SEGMENTS, Config
from app.formats.dotcsv import WRAP_US, SensorRecording


@dataclass(frozen=True)
class AlignedStreams:
    """All sensors on one tick grid (`N` ticks, `n` sensors in SEGMENTS order).

    t0_us: session-clock time of tick 0 (µs); period_s: nominal tick period;
    Z: `(N, n, 4)` measured quaternions (NaN where missing); omega: `(N, n, 3)` rad/s (NaN where
    missing or the file has no gyroscope); valid: `(N, n)`; T: `(N, n)` interval between the
    sensor's samples at consecutive ticks (nominal when one is missing), s;
    sample_time_us: `(N, n)` each sample's session-clock time (NaN where missing);
    duplicates: `(n,)` samples dropped because their tick was already taken.
    """

    segments: tuple[str, ...]
    t0_us: float
    period_s: float
    Z: NDArray[np.float64]
    omega: NDArray[np.float64]
    valid: NDArray[np.bool_]
    T: NDArray[np.float64]
    sample_time_us: NDArray[np.float64]
    duplicates: NDArray[np.int64]

    @property
    def n_ticks(self) -> int:
        return int(self.valid.shape[0])

    def tick_of(self, session_time_us: NDArray) -> NDArray[np.int64]:
        """Nearest tick index of session-clock times (µs); may be outside 0..N−1."""
        return np.round((np.asarray(session_time_us) - self.t0_us) / (self.period_s * 1e6)).astype(
            np.int64
        )


def common_clock_origin(recordings: Mapping[str, SensorRecording]) -> int:
    """The raw clock value all files are unwrapped against (the first file's first sample)."""
    return int(next(iter(recordings.values())).time_us[0])


def near_origin(time_us: NDArray[np.int64], origin: int) -> NDArray[np.int64]:
    """Shift an unwrapped uint32 µs clock by whole wraps so it starts nearest to `origin`.

    Synced DOTs share one clock, but each file is unwrapped from its own first sample: a file that
    starts just after a wrap would otherwise sit 71.6 minutes early.
    """
    shift = np.round((origin - int(time_us[0])) / WRAP_US) * WRAP_US
    return time_us + np.int64(shift)


def align(
    recordings: Mapping[str, SensorRecording], config: Config, segments: tuple[str, ...] = SEGMENTS
) -> AlignedStreams:
    """Put the sensors' samples on the tick grid of `config.rate_hz`."""
    period_us = 1e6 / config.rate_hz
    origin = common_clock_origin(recordings)
    times: list[NDArray[np.float64]] = []
    for seg in segments:
        rec, sc = recordings[seg], config.sensors[seg]
        t = near_origin(rec.time_us, origin).astype(float)
        t = t + sc.clock_offset_us + sc.clock_drift_ppm * 1e-6 * (t - t[0])
        times.append(t)
    t0 = min(float(t[0]) for t in times)
    ticks = [np.round((t - t0) / period_us).astype(np.int64) for t in times]
    N = int(max(k.max() for k in ticks)) + 1
    n = len(segments)
    Z = np.full((N, n, 4), np.nan)
    omega = np.full((N, n, 3), np.nan)
    sample_t = np.full((N, n), np.nan)
    duplicates = np.zeros(n, np.int64)
    for j, seg in enumerate(segments):
        rec, k = recordings[seg], ticks[j]
        first = np.ones(k.size, bool)
        first[1:] = k[1:] != k[:-1]  # times are monotonic: duplicates are neighbours
        first &= k >= 0
        duplicates[j] = int(np.sum(~first))
        kk = k[first]
        if rec.quat is not None:
            Z[kk, j] = rec.quat[first]
        if rec.gyr_rad_s is not None:
            omega[kk, j] = rec.gyr_rad_s[first]
        sample_t[kk, j] = times[j][first]
    valid = np.isfinite(sample_t)
    T = np.full((N, n), 1.0 / config.rate_hz)
    both = valid[1:] & valid[:-1]
    T[1:][both] = (sample_t[1:] - sample_t[:-1])[both] * 1e-6
    return AlignedStreams(
        segments=segments,
        t0_us=t0,
        period_s=1.0 / config.rate_hz,
        Z=Z,
        omega=omega,
        valid=valid,
        T=T,
        sample_time_us=sample_t,
        duplicates=duplicates,
    )
