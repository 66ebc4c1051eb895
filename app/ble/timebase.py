"""Live placement of a DOT's samples on the session's ticks by the sensor's own clock.

Without DOT sync the host only knows when a notification arrived, and BLE delivers them in bursts
per connection event, with backlogs after subscribing and a crystal of its own per sensor. Placing
each sample by its receive time (nearest tick of `sensor time + smallest receive delay`) puts two
samples on one tick whenever that smallest delay drops by half a period. Here instead:

- consecutive samples of one clock segment (sample time / rate) take consecutive ticks: the tick
  is `n + K`, n the sample's index in its segment by the sensor's clock, K a whole-tick offset;
- K is chosen once per segment from the smallest receive delay seen (`host − sensor` µs). After
  subscribing, the samples are held back until that delay is known: a backlog arrives late and
  would make K too late. No sample is older than the start command, so the offset lies between
  `start − first sensor time` and the smallest `host − sensor`: K is chosen once these are
  within `hysteresis_ticks` (a current delivery), or once the smallest delay has
  not fallen by a quarter period for `STABLE_S` (a backlog has drained), or at the latest after
  `SETTLE_AFTER_SUBSCRIBE_S`;
- afterwards K moves by one tick at a time, only when the host estimate has disagreed with the
  placement by more than `hysteresis_ticks` for `persist_s`: a clock slip, counted. A slow
  crystal skips one tick (K + 1); a fast one drops the sample that would fall on the tick its
  predecessor filled (K − 1).

Pure: no I/O, no clock of its own; times come in as arguments. Rule: docs/conventions.md.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

T = TypeVar("T")

#: Receive delays are judged over this long (s): long enough to see a fast delivery, short
#: enough to follow a crystal's drift.
DELAY_WINDOW_S = 10.0
#: The host estimate must be off by more than this many ticks …
HYSTERESIS_TICKS = 0.75
#: … for this long (s) before K moves by one tick.
PERSIST_S = 5.0
#: After subscribing, the samples are held (not placed) at most this long (s; it bounds the
#: memory): BLE may deliver a backlog of up to 2 s first, and only the samples after it show the
#: true receive delay. A deadline that ends the hold while a backlog still drains would fix K
#: seconds late, so normally the hold ends by the bracket or the stable delay (STABLE_S). The
#: held samples are placed then and, being old, reach the aligner as late (recorded, not
#: filtered); from then on every sample goes straight through.
SETTLE_AFTER_SUBSCRIBE_S = 10.0
#: The smallest receive delay is taken as known once it has not fallen by a quarter period for
#: this long (s): a draining backlog lowers it by about a period per sample.
STABLE_S = 0.3
#: After a reboot (a new clock segment without a new subscription) the delivery is current, so
#: K is chosen at the first delivery after this hold (s), the next connection event: the first
#: event's burst is then complete (its newest sample shows the delay), and its oldest samples,
#: up to two connection intervals old, stay within the aligner's lateness (0.1 s). A longer hold
#: (0.08 s) made them late at a 46 ms interval.
SETTLE_AFTER_REBOOT_S = 0.005


class Spacing:
    """Keeps a DOT-synced sensor's consecutive samples apart on the shared host mapping
    (`legcap.ble.acquisition.HostClockMapping`): when the mapping's smallest delay drops by more
    than half the step between two samples, the later one would land on its predecessor's tick
    (a duplicate, the sample lost); it is placed the sensor's own step after it instead. Times
    in µs; a step back (a reboot) starts afresh."""

    def __init__(self) -> None:
        self._last: tuple[int, int] | None = None  # (sensor µs, placed µs)

    def __call__(self, sensor_us: int, placed_us: int) -> int:
        if self._last is not None:
            last_sensor, last_placed = self._last
            step = sensor_us - last_sensor
            if step > 0 and placed_us - last_placed < step / 2:
                placed_us = last_placed + step
        self._last = (sensor_us, placed_us)
        return placed_us


@dataclass
class TickGrid:
    """The live session's ticks on the host clock, shared by all sensors of a source.

    period_us: nominal period (µs); anchor_us: host-clock time of the grid's tick 0 (µs), set by
    the first sensor that places a sample. Every placed time is `anchor + tick·period` plus the
    sensor clock's sub-period residual (µs), so the aligner's ticks never sit near a half period.
    """

    period_us: float
    anchor_us: float | None = None


class SensorTicks(Generic[T]):
    """One sensor's samples → host-clock times (µs) on `grid`'s ticks; see the module docstring.

    `push` takes a sample's unwrapped sensor time (µs), its receive time (host clock, s) and an
    item; it returns the (placed µs, item) pairs ready now (none while settling, all held ones
    at the end of the settling; a dropped sample never comes back). `slips` counts the
    corrections of K (each one skipped tick or one dropped sample).
    """

    def __init__(
        self,
        grid: TickGrid,
        *,
        window_s: float = DELAY_WINDOW_S,
        hysteresis_ticks: float = HYSTERESIS_TICKS,
        persist_s: float = PERSIST_S,
        stable_s: float = STABLE_S,
    ) -> None:
        self.grid = grid
        self.window_us = window_s * 1e6
        self.hysteresis_us = hysteresis_ticks * grid.period_us
        self.persist_us = persist_s * 1e6
        self.stable_us = stable_s * 1e6
        self.slips = 0
        self.new_segment(0.0, 0.0)

    def new_segment(self, host_s: float, settle_s: float, earliest_s: float | None = None) -> None:
        """A new clock segment (first connection, reboot): K is chosen afresh from the delays
        seen by `host_s` + `settle_s` (s), or sooner when `earliest_s` (s), a host time no
        sample of the segment precedes, brackets the offset within the hysteresis; samples until
        then are held."""
        self._earliest_us = None if earliest_s is None else earliest_s * 1e6
        self._s0: int | None = None  # sensor µs of the segment's first sample (index 0)
        self._k: int | None = None  # whole-tick offset in force for the newest samples
        self._min: deque[tuple[float, float]] = deque()  # (host µs, host − sensor µs), rising
        self._settle_until_us = (host_s + settle_s) * 1e6
        self._held: list[tuple[int, T]] = []
        self._stable_since_us = -np.inf  # when the least delay last fell by ¼ period
        self._least_then = np.inf
        # (first sample index, K from it): a late sample of an earlier index keeps its old K.
        self._history: deque[tuple[int, int]] = deque(maxlen=8)
        self._dropped: set[int] = set()
        self._since_us: float | None = None  # since when the estimate disagrees (one sign)
        self._sign = 0

    @property
    def settled(self) -> bool:
        return self._k is not None

    def push(self, sensor_us: int, host_s: float, item: T) -> list[tuple[int, T]]:
        host_us = host_s * 1e6
        if self._s0 is None:
            self._s0 = sensor_us
        least = self._least_delay(host_us, host_us - sensor_us)
        if self._k is None:
            self._held.append((sensor_us, item))
            if not self._known(host_us, least):
                return []
            self._choose(least)
            held, self._held = self._held, []
            return [(t, it) for s, it in held if (t := self._place(s)) is not None]
        self._correct(sensor_us, host_us, least)
        t = self._place(sensor_us)
        return [] if t is None else [(t, item)]

    def flush(self) -> list[tuple[int, T]]:
        """The held samples, placed by the delays seen so far (end of the stream)."""
        if self._k is None and self._held:
            self._choose(self._min[0][1])
        held, self._held = self._held, []
        return [(t, it) for s, it in held if (t := self._place(s)) is not None]

    def _known(self, host_us: float, least_us: float) -> bool:
        """Whether the smallest delay so far (µs) can be trusted to choose K."""
        assert self._s0 is not None
        if least_us < self._least_then - self.grid.period_us / 4:
            self._least_then, self._stable_since_us = least_us, host_us
        if host_us >= self._settle_until_us or host_us - self._stable_since_us >= self.stable_us:
            return True
        if self._earliest_us is None:
            return False
        bracket = least_us - (self._earliest_us - self._s0)
        return bracket <= self.hysteresis_us

    def _least_delay(self, host_us: float, d: float) -> float:
        """Push one `host − sensor` (µs) and return the window's smallest (a monotonic queue)."""
        while self._min and self._min[-1][1] >= d:
            self._min.pop()
        self._min.append((host_us, d))
        while self._min[0][0] < host_us - self.window_us:
            self._min.popleft()
        return self._min[0][1]

    def _choose(self, least_us: float) -> None:
        assert self._s0 is not None
        estimate = self._s0 + least_us  # host time of sample 0 by the fastest delivery
        if self.grid.anchor_us is None:
            self.grid.anchor_us = estimate
        self._k = round((estimate - self.grid.anchor_us) / self.grid.period_us)
        self._history.append((-(2**62), self._k))

    def _index(self, sensor_us: int) -> int:
        assert self._s0 is not None
        return round((sensor_us - self._s0) / self.grid.period_us)

    def _place(self, sensor_us: int) -> int | None:
        n = self._index(sensor_us)
        if n in self._dropped:
            return None
        k = next((k for first, k in reversed(self._history) if n >= first), self._history[0][1])
        assert self._s0 is not None and self.grid.anchor_us is not None
        residual = sensor_us - self._s0 - n * self.grid.period_us
        return round(self.grid.anchor_us + (n + k) * self.grid.period_us + residual)

    def _correct(self, sensor_us: int, host_us: float, least_us: float) -> None:
        """Move K by one tick when the host estimate has disagreed long enough."""
        assert self._s0 is not None and self._k is not None and self.grid.anchor_us is not None
        placed_0 = self.grid.anchor_us + self._k * self.grid.period_us
        error = self._s0 + least_us - placed_0  # > 0: the samples are placed too early
        sign = (error > self.hysteresis_us) - (error < -self.hysteresis_us)
        if sign == 0 or sign != self._sign:
            self._sign, self._since_us = sign, (host_us if sign else None)
            return
        assert self._since_us is not None
        if host_us - self._since_us < self.persist_us:
            return
        n = self._index(sensor_us)
        self._k += sign
        self._history.append((n, self._k))
        if sign < 0:  # this sample's tick is its predecessor's: it is the one dropped
            self._dropped.add(n)
            if len(self._dropped) > 8:
                self._dropped.discard(min(self._dropped))
        self.slips += 1
        self._sign, self._since_us = 0, None
