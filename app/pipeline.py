"""The one asyncio pipeline that replayed, emulated and live sensors all feed:

    source → (recorder) → aligner → filter bank → kinematics → statistics → sinks

The recorder taps each sample before alignment, so a late sample is never lost to the file; a
recording whose write failed is detached at the next sample (the stream goes on), kept in
`failed_recordings` and told once through `notice`. Sinks
(the terminal status, the dashboard) get frames through a bounded hand-over each: the pipeline
never waits for a sink; a sink that lags loses its oldest frames (counted), never the pipeline's.
Parameter changes (noise, body model) may come from other threads; they apply at the next frame.
"""

from __future__ import annotations

import asyncio
import contextlib
import copy
import gc
import threading
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from legcap import quaternion as quat
from legcap.alignment import DEFAULT_LATENESS_S, StreamAligner
from legcap.clock import Clock, MonotonicClock
from legcap.compiled import announced_if_slow
from legcap.config import JOINTS, SEGMENTS, BodyModel, Config, Noise
from legcap.errors import UserError
from legcap.kinematics import FRAME_ANGLES, frame_kinematics
from legcap.processing import filter_settings
from legcap.qkf import FilterBank, FilterResult, warm_up
from legcap.recorder import SessionRecorder
from legcap.statistics import RunningStatistics
from legcap.stream import Discontinuity, Frame, Sample, SensorCounters, Source
from legcap.types import Array, BoolArray

#: Samples the pipeline takes in one go before it lets the event loop run other tasks.
YIELD_EVERY = 16


@dataclass(frozen=True)
class PipelineFrame:
    """What sinks receive for one tick (arrays in SEGMENTS / JOINTS order, SI units).

    time_s: stream time since the pipeline's first tick; time_us: the tick's session-clock time;
    valid `(5,)`; q_sensor `(5, 4)` the sensors' own (normalised) quaternions and omega `(5, 3)`
    their gyroscope (rad/s), NaN where missing — what a calibration needs;
    q_raw, q_filtered `(5, 4)` segment orientations (NaN where missing);
    positions_raw, positions_filtered `(6, 3)` in frame C (m); angles: joint angles (rad) from the
    filtered orientations; filter: the bank's output for this tick; health: per-sensor counters.
    """

    tick: int
    time_s: float
    time_us: float
    valid: BoolArray
    q_sensor: Array
    omega: Array
    q_raw: Array
    q_filtered: Array
    positions_raw: Array
    positions_filtered: Array
    angles: dict[str, float]
    filter: FilterResult
    health: tuple[SensorCounters, ...]
    body: BodyModel


Consumer = Callable[[PipelineFrame], Awaitable[None] | None]


class BoundedHandover:
    """A sink's inbox of at most `maxsize` frames; when full the oldest is dropped (counted)."""

    def __init__(self, consumer: Consumer, maxsize: int = 32) -> None:
        self.consumer = consumer
        self.queue: asyncio.Queue[PipelineFrame | None] = asyncio.Queue(maxsize)
        self.dropped = 0
        self.delivered = 0

    def offer(self, frame: PipelineFrame | None) -> None:
        while True:
            try:
                self.queue.put_nowait(frame)
                return
            except asyncio.QueueFull:
                self.queue.get_nowait()
                self.dropped += 1

    async def run(self) -> None:
        while (frame := await self.queue.get()) is not None:
            result = self.consumer(frame)
            if asyncio.iscoroutine(result):
                await result
            self.delivered += 1


class Pipeline:
    """Runs one source through the data path until the source ends, `duration_s` passes (from
    the first sample, so connecting does not count), or `stop()` is called."""

    def __init__(
        self,
        source: Source,
        config: Config,
        *,
        recorder: SessionRecorder | None = None,
        lateness_s: float = DEFAULT_LATENESS_S,
        clock: Clock | None = None,
        notice: Callable[[str], None] | None = None,
    ) -> None:
        self.source, self.config, self.recorder = source, config, recorder
        #: The calibration applied in this run (its session.yaml entry), None before any.
        self.calibration: dict[str, Any] | None = None
        self.notice = notice  # hears a failed recording's one line (the terminal)
        self.failed_recordings: list[SessionRecorder] = []
        self.clock = clock or MonotonicClock()
        self.lateness_s = lateness_s
        self.handovers: list[BoundedHandover] = []
        self.frames = 0
        self.samples = 0
        self.statistics = RunningStatistics(len(SEGMENTS), len(JOINTS))
        self._lock = threading.Lock()
        self._pending: dict[str, Any] = {}
        self._stop = asyncio.Event()
        self._reset()
        self._prepared = False

    def _reset(self) -> None:
        cfg = self.config
        offsets = np.array([cfg.sensors[s].clock_offset_us for s in SEGMENTS])
        self.aligner = StreamAligner(
            len(SEGMENTS), cfg.rate_hz, offsets_us=offsets, lateness_s=self.lateness_s
        )
        self.bank = FilterBank(len(SEGMENTS), filter_settings(cfg))
        self._mounting, self._heading = cfg.mountings(), cfg.headings()

    # -- controls (thread-safe) ----------------------------------------------------------------
    def add_sink(self, consumer: Consumer, maxsize: int = 32) -> BoundedHandover:
        """`maxsize` should hold a burst: when a sample is missing, the aligner releases the
        held ticks together after its lateness (0.1 s = 6 frames at 60 Hz)."""
        handover = BoundedHandover(consumer, maxsize)
        self.handovers.append(handover)
        return handover

    def set_noise(self, G: Noise | None = None, R: Noise | None = None) -> None:
        with self._lock:
            if G is not None:
                self._pending["G"] = G
            if R is not None:
                self._pending["R"] = R

    def set_body(self, body: BodyModel) -> None:
        with self._lock:
            self._pending["body"] = body

    def set_calibration(self, entry: dict[str, Any]) -> None:
        """New mountings and heading turns (a calibration's session.yaml entry, `mounting`:
        {segment: [w,x,y,z]}, optional `heading_rad`: {segment: rad}); recorded into the session's `calibrations` when recording."""
        with self._lock:
            self._pending["calibration"] = entry

    def stop(self) -> None:
        self._stop.set()

    def start_recording(self, recorder: SessionRecorder) -> None:
        """Record from the next sample on (call on the pipeline's event-loop thread)."""
        if self.recorder is not None and self.recorder.failure is not None:
            self._recording_failed(self.recorder)  # not yet seen: the stream was quiet
        if self.recorder is not None:
            raise UserError(f"already recording to {self.recorder.path}")
        if self.calibration is not None:  # the session says which calibration it was made with
            recorder.add_calibration(self.calibration)
        self.recorder = recorder

    def recording_failed(self, recorder: SessionRecorder) -> None:
        """Keep and tell (once) a recording stopped by a failed write."""
        if recorder not in self.failed_recordings:
            self.failed_recordings.append(recorder)
            if self.notice is not None and recorder.failure_message:
                self.notice(recorder.failure_message)

    def _recording_failed(self, recorder: SessionRecorder) -> None:
        recorder.close()  # stops it: files closed, session.yaml says interrupted
        if self.recorder is recorder:
            self.recorder = None
        self.recording_failed(recorder)

    def stop_recording(self) -> SessionRecorder | None:
        """Detach the recorder (call on the loop's thread); the caller closes it, off the loop."""
        recorder, self.recorder = self.recorder, None
        return recorder

    # -- running -------------------------------------------------------------------------------
    async def prepare(self, notice: Callable[[str], None] | None = None) -> None:
        """Load the compiled kernels (the filter's and the live kinematics') off the event loop,
        so that a dashboard already serving stays responsive; the first run after an install
        compiles them, and `notice` hears when that takes a while. `run` calls it if needed."""
        if not self._prepared:
            await asyncio.to_thread(self._load_kernels, notice)
            self._prepared = True

    def _load_kernels(self, notice: Callable[[str], None] | None) -> None:
        # Loading a kernel at the first frame would hold the loop ~10 ms, compiling it seconds.
        with announced_if_slow(notice):
            warm_up(self.bank.settings)
            frame_kinematics(
                np.tile([1.0, 0.0, 0.0, 0.0], (2, len(SEGMENTS), 1)),
                self._mounting,
                self.config.body,
                self._heading,
            )

    async def run(self, duration_s: float | None = None) -> None:
        await self.prepare()
        # Everything loaded so far (numpy, scipy, numba, the recordings) lives for the whole run:
        # keep it out of the garbage collector's full passes, which otherwise stall the loop for
        # tens of ms every few seconds.
        gc.collect()
        gc.freeze()
        sink_tasks = [asyncio.create_task(h.run()) for h in self.handovers]
        stream = self.source.samples()
        consume = asyncio.create_task(self._consume(stream, duration_s))
        stopped = asyncio.create_task(self._stop.wait())
        try:
            await asyncio.wait({consume, stopped}, return_when=asyncio.FIRST_COMPLETED)
            # stop() also ends a quiet stream (a paused replay, sensors all away): the source
            # hands over what it holds first, then the wait for its next sample is cancelled.
            rest = await self.source.drain()
            consume.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await consume
            for item in rest:
                self._take(item)
            self._emit(self.aligner.flush())
        finally:
            stopped.cancel()
            await stream.aclose()  # type: ignore[attr-defined]
            if self.recorder is not None:
                self.recorder.close()
                if self.recorder.interrupted:
                    self._recording_failed(self.recorder)
            for h in self.handovers:
                h.offer(None)
            await asyncio.gather(*sink_tasks)

    async def _consume(
        self, stream: AsyncIterator[Sample | Discontinuity], duration_s: float | None
    ) -> None:
        start: float | None = None  # the duration counts from the first sample (after connecting)
        taken = 0
        async for item in stream:
            taken += 1
            if taken % YIELD_EVERY == 0:
                # A backlog (after the OS paused us) is otherwise taken in one loop callback;
                # letting the loop run between chunks keeps the other tasks' waits short.
                await asyncio.sleep(0)
            if isinstance(item, Discontinuity):
                self._emit(self.aligner.flush())
                self._reset()
                continue
            self._take(item)
            if self._stop.is_set():
                return
            if start is None:
                start = self.clock.now()
            if duration_s is not None and self.clock.now() - start >= duration_s:
                return

    def _take(self, sample: Sample) -> None:
        self.samples += 1
        recorder = self.recorder
        if recorder is not None:
            recorder.write(sample)
            recorder.maybe_flush(self.clock.now())
            if recorder.interrupted:
                self._recording_failed(recorder)
        self._emit(self.aligner.push(sample))

    def _apply_pending(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, {}
        if not pending:
            return
        flt = self.config.filter
        if "G" in pending or "R" in pending:
            flt = replace(flt, G=pending.get("G", flt.G), R=pending.get("R", flt.R))
            self.bank.set_noise(flt.G, flt.R)
        body = pending.get("body", self.config.body)
        self.config = replace(self.config, filter=flt, body=body)
        calibration = pending.pop("calibration", None)
        if calibration is not None:
            heading = calibration.get("heading_rad") or {}
            sensors = {
                seg: replace(
                    sc,
                    mounting=tuple(calibration["mounting"][seg]),
                    heading_rad=float(heading.get(seg, 0.0)),
                )
                for seg, sc in self.config.sensors.items()
            }
            self.config = replace(self.config, sensors=sensors)
            self._mounting, self._heading = self.config.mountings(), self.config.headings()
            self.calibration = calibration
            if self.recorder is not None:
                self.recorder.add_calibration(calibration)
        if self.recorder is not None and pending:
            event = {"t_s": self.frames / self.config.rate_hz, "kind": "parameters"}
            event.update(
                {
                    k: (list(v) if isinstance(v, tuple) else v)
                    for k, v in pending.items()
                    if k != "body"
                }
            )
            if "body" in pending:
                event["body"] = {
                    "thigh_length_m": dict(body.thigh_length_m),
                    "shank_length_m": dict(body.shank_length_m),
                }
            self.recorder.add_event(event)

    def _emit(self, frames: list[Frame]) -> None:
        for f in frames:
            self._apply_pending()
            res = self.bank.step(f.Z, f.omega, f.valid, f.T)
            ok = res.updated[0] | (res.restarts > 0)
            z_raw = np.where(ok[:, None], quat.normalize(f.Z), np.nan)
            body = self.config.body
            (q_raw, q_f), (p_raw, p_f), angles = frame_kinematics(
                np.stack([z_raw, res.Q[0]]), self._mounting, body, self._heading
            )
            self.statistics.update(
                res.normalized_innovation_squared[0],
                quat.angle_between(q_raw, q_f),
                p_raw,
                p_f,
            )
            frame = PipelineFrame(
                tick=f.tick,
                time_s=f.tick / self.config.rate_hz,
                time_us=f.time_us,
                valid=f.valid,
                q_sensor=z_raw,
                omega=f.omega,
                q_raw=q_raw,
                q_filtered=q_f,
                positions_raw=p_raw,
                positions_filtered=p_f,
                angles=dict(zip(FRAME_ANGLES, angles[1].tolist(), strict=True)),
                filter=res,
                health=tuple(copy.copy(c) for c in self.aligner.counters),
                body=body,
            )
            self.frames += 1
            for h in self.handovers:
                h.offer(frame)
