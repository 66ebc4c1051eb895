"""Replay a recorded session as a live stream: real timing scaled 0.25×–8×, pause, seek, loop.

Samples come out in the order of their session-clock time, each sensor's with its own clock value
(as a sensor would send it), paced by an injectable `Clock`. A loop continues the clock past the end
(the next pass is shifted by the session's length plus one period), so the pipeline sees one
monotonic stream; a seek emits a `Discontinuity` first so that the pipeline restarts its filters.
"""

from __future__ import annotations

from collections.abc import AsyncIterator

import numpy as np

from legcap.alignment import common_clock_origin
from legcap.clock import Clock, MonotonicClock
from legcap.config import SEGMENTS, Config
from legcap.errors import UserError
from legcap.formats.dotcsv import SensorRecording
from legcap.stream import Discontinuity, Sample, near_origin

MIN_SPEED, MAX_SPEED = 0.25, 8.0


class ReplaySource:
    """A session's samples as a paced async stream (one instance per playback)."""

    def __init__(
        self,
        recordings: dict[str, SensorRecording],
        config: Config,
        *,
        speed: float = 1.0,
        loop: bool = False,
        clock: Clock | None = None,
    ) -> None:
        self.config = config
        self.clock = clock or MonotonicClock()
        self.loop = loop
        self.set_speed(speed)
        origin = common_clock_origin(recordings)
        times, sensors, rows = [], [], []
        self._quat, self._gyr, self._raw_time = [], [], []
        for j, seg in enumerate(SEGMENTS):
            rec = recordings[seg]
            raw = near_origin(rec.time_us, origin)
            session_t = raw + config.sensors[seg].clock_offset_us
            times.append(session_t)
            sensors.append(np.full(raw.size, j))
            rows.append(np.arange(raw.size))
            q = rec.quat if rec.quat is not None else np.full((raw.size, 4), np.nan)
            g = rec.gyr_rad_s if rec.gyr_rad_s is not None else np.full((raw.size, 3), np.nan)
            self._quat.append(q)
            self._gyr.append(g)
            self._raw_time.append(raw)
        t = np.concatenate(times)
        order = np.argsort(t, kind="stable")
        self._t = t[order] - t.min()  # stream time (µs) from the first sample
        self._sensor = np.concatenate(sensors)[order]
        self._row = np.concatenate(rows)[order]
        self.duration_s = float(self._t[-1]) * 1e-6 + 1.0 / config.rate_hz
        self._index = 0
        self._pass = 0
        self._paused = False
        self._seek_to: float | None = None
        self._ended = False

    # -- controls (call from the event loop's thread) ------------------------------------------
    def set_speed(self, speed: float) -> None:
        if not MIN_SPEED <= speed <= MAX_SPEED:
            raise UserError(f"speed: expected {MIN_SPEED}× to {MAX_SPEED}×, got {speed:g}")
        self.speed = float(speed)
        self._rebase = True

    def pause(self) -> None:
        self._paused = True

    def resume(self) -> None:
        self._paused = False
        self._rebase = True

    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def ended(self) -> bool:
        """The stream has delivered its last sample (never while looping); no control plays it
        again: the dashboard opens the recording anew for that."""
        return self._ended

    def seek(self, position_s: float) -> None:
        """Jump to `position_s` from the start of the recording (clamped to it)."""
        self._seek_to = min(max(0.0, position_s), self.duration_s)

    @property
    def position_s(self) -> float:
        """The playhead: stream time of the next sample within the current pass (s)."""
        i = min(self._index, self._t.size - 1)
        return float(self._t[i]) * 1e-6

    @property
    def lateness_s(self) -> float:
        """How long the aligner need wait for a sample: a replay delivers in time order, so a
        tick is complete once the stream is half a period past it (a live stream's 0.1 s would
        only hold the display back after every lost sample)."""
        return 0.5 / self.config.rate_hz

    async def drain(self) -> list[Sample]:
        """Nothing is buffered: a replay's samples are taken as they are paced."""
        return []

    # -- the stream ----------------------------------------------------------------------------
    async def samples(self) -> AsyncIterator[Sample | Discontinuity]:
        """Yield samples at their (scaled) time; ends after the last sample unless looping."""
        n = self._t.size
        self._rebase = True
        host0 = stream0 = 0.0
        while True:
            if self._seek_to is not None:
                self._index = int(np.searchsorted(self._t, self._seek_to * 1e6))
                self._seek_to = None
                self._rebase = True
                yield Discontinuity(self.position_s)
            if self._paused:
                await self.clock.sleep(0.02)
                continue
            if self._index >= n:
                if not self.loop:
                    self._ended = True
                    return
                self._index = 0
                self._pass += 1
            i = self._index
            t_stream = float(self._t[i]) * 1e-6 + self._pass * self.duration_s
            if self._rebase:  # (re)anchor host time to stream time after a change of pace
                host0, stream0 = self.clock.now(), t_stream
                self._rebase = False
            wait = host0 + (t_stream - stream0) / self.speed - self.clock.now()
            if wait > 0.0005:
                await self.clock.sleep(wait)
                continue  # controls may have changed while sleeping
            j, row = int(self._sensor[i]), int(self._row[i])
            shift = round(self._pass * self.duration_s * 1e6)
            self._index += 1
            yield Sample(
                sensor=j,
                time_us=int(self._raw_time[j][row]) + shift,
                quat=self._quat[j][row],
                gyr_rad_s=self._gyr[j][row],
                host_time_s=self.clock.now(),
            )
