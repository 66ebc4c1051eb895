"""The stream's vocabulary, shared by every source, the aligner, the pipeline and the recorder.

A source yields `Sample`s (one sensor, one instant, its own clock) and `Discontinuity` marks; the
aligner turns samples into `Frame`s (one tick of the common clock, every sensor); `SensorCounters`
is each sensor's stream health. A sensor's clock is a uint32 µs counter (`WRAP_US`) that wraps and
restarts at a reboot: `ClockUnwrapper` makes it monotonic, `near_origin` shifts an unwrapped clock
by whole wraps. Clock conventions: docs/conventions.md.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from legcap.config import Config
from legcap.types import Array, BoolArray, IntArray

#: A DOT's SampleTimeFine is a uint32 count of µs: it wraps every 71.6 minutes.
WRAP_US = 2**32


@dataclass(frozen=True)
class Sample:
    """One sensor sample as it enters the pipeline.

    sensor: index in the pipeline's segment order; time_us: the sensor's sample clock, unwrapped
    (µs); quat: `(4,)` w,x,y,z; gyr_rad_s: `(3,)` body-frame rate (NaN when the sensor sends none);
    host_time_s: when it arrived (the receiving clock, s).
    """

    sensor: int
    time_us: int
    quat: Array
    gyr_rad_s: Array
    host_time_s: float = 0.0


@dataclass(frozen=True)
class Frame:
    """One tick of the common clock: each sensor's sample or a missing mark.

    tick: index from the stream's first tick; time_us: its session-clock time; Z `(n, 4)`,
    omega `(n, 3)` (NaN where missing), valid `(n,)`, T `(n,)` interval between the sensor's samples
    at this and the previous tick (nominal when one is missing), s.
    """

    tick: int
    time_us: float
    Z: Array
    omega: Array
    valid: BoolArray
    T: Array


@dataclass
class SensorCounters:
    """Per-sensor stream health: samples received, ticks missing, samples that arrived out of
    order (earlier than that sensor's previous one), duplicates (a second sample on one tick),
    late (after their tick was emitted: not filtered, still recorded)."""

    received: int = 0
    missing: int = 0
    out_of_order: int = 0
    duplicates: int = 0
    late: int = 0


@dataclass(frozen=True)
class Discontinuity:
    """The stream jumped (a seek): filters and alignment must start afresh."""

    at_s: float


class Source(Protocol):
    """What the pipeline reads: replayed, simulated, emulated and live sensors alike."""

    config: Config

    def samples(self) -> AsyncIterator[Sample | Discontinuity]: ...

    async def drain(self) -> list[Sample]:
        """Stop, and return what had arrived but was not yet taken (it belongs in the file)."""
        ...


def near_origin(time_us: IntArray, origin: int) -> IntArray:
    """Shift an unwrapped uint32 µs clock by whole wraps so it starts nearest to `origin`.

    Synced DOTs share one clock, but each file is unwrapped from its own first sample: a file that
    starts just after a wrap would otherwise sit 71.6 minutes early.
    """
    shift = np.round((origin - int(time_us[0])) / WRAP_US) * WRAP_US
    return time_us + np.int64(shift)


class ClockUnwrapper:
    """A sensor's uint32 µs sample clock → a monotonic µs clock.

    A forward step modulo 2³² is a normal advance (a wrap every 71.6 minutes included). A backward
    jump of more than `reboot_tolerance_us` means the sensor restarted its clock (a reboot): a new
    clock segment begins, placed one period after the last sample, since the time the reboot took is
    unknown. Smaller backward steps (a sample out of order) are returned as they are.
    """

    def __init__(self, period_us: float, wrap: int = WRAP_US, reboot_tolerance_us: float = 1e6):
        self.period_us, self.wrap, self.tolerance = period_us, wrap, reboot_tolerance_us
        self._last_raw: int | None = None
        self._last_out = 0
        self.segments = 0

    def __call__(self, raw: int) -> int:
        if self._last_raw is None:
            self._last_raw, self._last_out = raw, raw
            return raw
        step = (raw - self._last_raw) % self.wrap
        if step > self.wrap // 2:  # backwards
            back = self.wrap - step
            if back > self.tolerance:
                self.segments += 1
                self._last_raw = raw
                self._last_out = self._last_out + round(self.period_us)
                return self._last_out
            return self._last_out - back
        self._last_raw = raw
        self._last_out += step
        return self._last_out
