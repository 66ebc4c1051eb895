"""Batch alignment: each sensor's samples onto the session's common tick grid (docs/conventions.md).

Each sensor clock is mapped to the session clock (`t + offset_us + drift_ppm·1e−6·(t − t_first)`).
The tick grid is the nominal period from the earliest sample of any sensor; a sample belongs to the
nearest tick (within half a period). A second sample on the same tick is a duplicate: the first is
kept and the duplicate counted. Ticks with no sample are missing (NaN, `valid = False`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from legcap.config import SEGMENTS, Config
from legcap.formats.dotcsv import SensorRecording
from legcap.stream import Frame, Sample, SensorCounters, near_origin
from legcap.types import Array, BoolArray, IntArray


@dataclass(frozen=True)
class AlignedStreams:
    """All sensors on one tick grid (`N` ticks, `n` sensors in SEGMENTS order).

    t0_us: session-clock time of tick 0 (µs); period_s: nominal tick period;
    Z: `(N, n, 4)` measured quaternions (NaN where missing); omega: `(N, n, 3)` rad/s (NaN where
    missing or the file has no gyroscope); valid: `(N, n)`; T: `(N, n)` interval between the
    sensor's samples at consecutive ticks (nominal when one is missing), s;
    duplicates: `(n,)` samples dropped because their tick was already taken.
    """

    segments: tuple[str, ...]
    t0_us: float
    period_s: float
    Z: Array
    omega: Array
    valid: BoolArray
    T: Array
    duplicates: IntArray

    @property
    def n_ticks(self) -> int:
        return int(self.valid.shape[0])

    def tick_of(self, session_time_us: ArrayLike) -> IntArray:
        """Nearest tick index of session-clock times (µs); may be outside 0..N−1."""
        return np.round((np.asarray(session_time_us) - self.t0_us) / (self.period_s * 1e6)).astype(
            np.int64
        )


def common_clock_origin(recordings: Mapping[str, SensorRecording]) -> int:
    """The raw clock value all files are unwrapped against (the first file's first sample)."""
    return int(next(iter(recordings.values())).time_us[0])


def align(
    recordings: Mapping[str, SensorRecording], config: Config, segments: tuple[str, ...] = SEGMENTS
) -> AlignedStreams:
    """Put the sensors' samples on the tick grid of `config.rate_hz`."""
    period_us = 1e6 / config.rate_hz
    origin = common_clock_origin(recordings)
    times: list[Array] = []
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
        duplicates=duplicates,
    )


# ------------------------------------------------------------------------------------------------
# Streaming alignment (live and replay)
# ------------------------------------------------------------------------------------------------

#: How long a tick waits for a sensor's sample before it is emitted without it (s). BLE delivers
#: the five sensors' notifications up to a few tens of ms apart; 100 ms covers that with margin
#: while a complete tick (all sensors in) is emitted at once, without waiting.
DEFAULT_LATENESS_S = 0.1


class StreamAligner:
    """Per-sensor samples in (in any order across sensors), one `Frame` per tick out.

    A tick is emitted as soon as every sensor has a sample for it, or when the stream has moved
    `lateness_s` past it (judged on the session clock by the newest sample of any sensor, or by
    `flush_until`): then the sensors without a sample are marked missing.
    """

    def __init__(
        self,
        n_sensors: int,
        rate_hz: float,
        *,
        offsets_us: Array | None = None,
        lateness_s: float = DEFAULT_LATENESS_S,
    ) -> None:
        self.n = n_sensors
        self.period_us = 1e6 / rate_hz
        self.lateness_us = lateness_s * 1e6
        self.offsets_us = (
            np.zeros(n_sensors) if offsets_us is None else np.asarray(offsets_us, float)
        )
        self.counters = [SensorCounters() for _ in range(n_sensors)]
        self._t0: float | None = None
        self._next_tick = 0  # the first tick not yet emitted
        self._pending: dict[int, dict[int, Sample]] = {}
        self._newest_us = -np.inf
        self._last_time_us = np.full(n_sensors, -np.inf)  # per sensor, for out-of-order
        self._prev_sample_us = np.full(n_sensors, np.nan)  # at the previous emitted tick

    @property
    def t0_us(self) -> float | None:
        """Session-clock time of tick 0 (the first sample seen), or None before any sample."""
        return self._t0

    def push(self, sample: Sample) -> list[Frame]:
        """Add a sample; returns the frames it completes (possibly none)."""
        c = self.counters[sample.sensor]
        c.received += 1
        t = float(sample.time_us) + self.offsets_us[sample.sensor]
        if t < self._last_time_us[sample.sensor]:
            c.out_of_order += 1
        self._last_time_us[sample.sensor] = max(self._last_time_us[sample.sensor], t)
        if self._t0 is None:
            self._t0 = t
        k = round((t - self._t0) / self.period_us)
        if k < self._next_tick:
            c.late += 1
            return []
        slot = self._pending.setdefault(k, {})
        if sample.sensor in slot:
            c.duplicates += 1
        else:
            slot[sample.sensor] = sample
        self._newest_us = max(self._newest_us, t)
        return self._emit_ready()

    def flush_until(self, session_time_us: float) -> list[Frame]:
        """Emit every tick that is `lateness` older than `session_time_us` (a quiet stream)."""
        self._newest_us = max(self._newest_us, session_time_us)
        return self._emit_ready()

    def flush(self) -> list[Frame]:
        """Emit everything still pending (end of stream)."""
        frames = []
        while self._pending:
            frames.append(self._emit(self._next_tick))
        return frames

    def _emit_ready(self) -> list[Frame]:
        frames = []
        while self._t0 is not None:
            k = self._next_tick
            slot = self._pending.get(k)
            complete = slot is not None and len(slot) == self.n
            overdue = self._t0 + k * self.period_us + self.lateness_us <= self._newest_us
            if not (complete or (overdue and self._pending)):
                break
            frames.append(self._emit(k))
        return frames

    def _emit(self, k: int) -> Frame:
        slot = self._pending.pop(k, {})
        n = self.n
        Z, omega = np.full((n, 4), np.nan), np.full((n, 3), np.nan)
        valid = np.zeros(n, bool)
        T = np.full(n, self.period_us * 1e-6)
        for j in range(n):
            s = slot.get(j)
            if s is None:
                self.counters[j].missing += 1
                self._prev_sample_us[j] = np.nan
                continue
            Z[j], omega[j], valid[j] = s.quat, s.gyr_rad_s, True
            t = float(s.time_us) + self.offsets_us[j]
            if np.isfinite(self._prev_sample_us[j]):
                T[j] = (t - self._prev_sample_us[j]) * 1e-6
            self._prev_sample_us[j] = t
        self._next_tick = k + 1
        assert self._t0 is not None
        return Frame(k, self._t0 + k * self.period_us, Z, omega, valid, T)
