"""Crash-safe recording of a live or replayed stream into a new session folder.

The recorder takes every sample as it arrives, before alignment, so a sample that comes too late
for the filter still reaches the file. Each sensor's CSV is append-only: lines are written in
sample-time order after a short hold (to put stragglers back in order), by a writer thread that
appends, flushes and fsyncs them at least every `flush_interval_s`. session.yaml says `recording.state: in_progress` until `close()`;
after a crash (even SIGKILL) the folder reads back with at most the last second missing and the
torn last line ignored and counted by the reader.
"""

from __future__ import annotations

import heapq
import os
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from legcap.config import SEGMENTS, Config, config_to_mapping
from legcap.errors import UserError
from legcap.formats.dotcsv import session_csv_header
from legcap.formats.session import FORMAT
from legcap.stream import WRAP_US, Sample


def _now_text() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%d_%H:%M:%S_%f")[:-3] + " UTC"


class SessionRecorder:
    """Writes one session folder; `path` must not exist (it is never overwritten)."""

    def __init__(
        self,
        path: Path,
        config: Config,
        *,
        source: str,
        flush_interval_s: float = 0.5,
        hold_s: float = 0.25,
        device_tags: dict[str, str] | None = None,
        time_base: str | None = None,
        subject: dict[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        # The recorder names the files itself, whatever the source session called them.
        sensors = {seg: replace(config.sensors[seg], file=f"{seg}.csv") for seg in SEGMENTS}
        self.config = replace(config, sensors=sensors)
        self.flush_interval_s, self.hold_us = flush_interval_s, hold_s * 1e6
        self._source = source
        self._time_base = time_base  # how the samples' times were put on one clock
        self._tags = device_tags or {}
        self._heaps: list[list[tuple[int, int, str]]] = [[] for _ in SEGMENTS]
        self._seq = 0
        self._first_us: list[int | None] = [None] * len(SEGMENTS)
        self._newest_us = [-(2**62)] * len(SEGMENTS)
        self._files: list[Any] = []
        self._events: list[dict[str, Any]] = []
        self._calibrations: list[dict[str, Any]] = []
        self._events_dirty = False
        self._last_flush = -np.inf
        self.rows_written = [0] * len(SEGMENTS)
        # One writer thread: jobs run in order, so the files stay append-only and in order.
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="legcap-recorder")
        self._job: Future[None] | None = None  # the writer thread's current job
        self._due: list[list[str]] = [[] for _ in SEGMENTS]  # lines waiting for the next job
        self._recording: dict[str, Any] = {}
        self._subject = {k: v for k, v in (subject or {}).items() if v}  # pseudonymous only

    # -- lifecycle -----------------------------------------------------------------------------
    def open(self) -> SessionRecorder:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.mkdir()
        except FileExistsError:
            raise UserError(
                f"{self.path}: already exists; choose a new folder for --record "
                "(sessions are never overwritten)"
            ) from None
        except OSError as exc:
            raise UserError(f"{self.path}: cannot create ({exc.strerror or exc})") from None
        started = _now_text()
        for seg in SEGMENTS:
            fh = open(self.path / f"{seg}.csv", "a", encoding="utf-8", newline="\n")
            tag = self._tags.get(seg) or self.config.sensors[seg].device_tag or seg
            fh.write(session_csv_header(tag, self.config.rate_hz, started))
            fh.flush()
            self._files.append(fh)
        self._recording = {"state": "in_progress", "started": started, "source": self._source}
        if self._time_base:
            self._recording["time_base"] = self._time_base
        if self._subject:
            self._recording["subject"] = self._subject
        self._write_yaml()
        return self

    def close(self) -> None:
        """Write everything held, and mark the session complete."""
        if not self._files:
            return
        self._write_held(until_us=None, wait=True)
        self._executor.shutdown()
        for fh in self._files:
            fh.close()
        self._files = []
        self._recording.update(state="complete", ended=_now_text())
        self._write_yaml()

    def __enter__(self) -> SessionRecorder:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- data ----------------------------------------------------------------------------------
    def write(self, sample: Sample) -> None:
        j = sample.sensor
        if self._first_us[j] is None:
            self._first_us[j] = sample.time_us
        q, g = sample.quat, np.degrees(sample.gyr_rad_s)
        first = self._first_us[j]
        assert first is not None
        pc = 1 + round((sample.time_us - first) * self.config.rate_hz / 1e6)
        line = (
            f"{pc},{sample.time_us % WRAP_US},{q[0]:.9f},{q[1]:.9f},{q[2]:.9f},{q[3]:.9f},"
            f"{g[0]:.6f},{g[1]:.6f},{g[2]:.6f}\n"
        )
        self._seq += 1
        heapq.heappush(self._heaps[j], (sample.time_us, self._seq, line))
        self._newest_us[j] = max(self._newest_us[j], sample.time_us)

    def add_calibration(self, entry: dict[str, Any]) -> None:
        """A calibration done during the recording, for session.yaml's `calibrations`."""
        self._calibrations.append(entry)
        self._events_dirty = True

    def add_event(self, event: dict[str, Any]) -> None:
        """A time-stamped parameter change or marker for session.yaml's `events`."""
        self._events.append(event)
        self._events_dirty = True

    def maybe_flush(self, now_s: float) -> None:
        """Write what is older than the hold window, at most every `flush_interval_s`."""
        if now_s - self._last_flush < self.flush_interval_s:
            return
        self._last_flush = now_s
        self._write_held(until_us=True)
        if self._events_dirty:
            self._write_yaml()

    def _write_held(self, until_us: bool | None, wait: bool = False) -> None:
        """Hand the lines due to the writer thread, which appends, flushes and fsyncs them: the
        event loop never touches the files (a write waits while the file is being fsync'ed).
        While the thread is still busy (a slow disk), the lines wait for the next hand-over, so
        at most one job is ever queued."""
        for j, heap in enumerate(self._heaps):
            limit = self._newest_us[j] - self.hold_us if until_us else np.inf
            lines = self._due[j]
            while heap and heap[0][0] <= limit:
                lines.append(heapq.heappop(heap)[2])
        if self._job is not None and not self._job.done():
            if not wait:
                return
            self._job.result()
        batch = [(self._files[j], "".join(lines)) for j, lines in enumerate(self._due) if lines]
        for j, lines in enumerate(self._due):
            self.rows_written[j] += len(lines)
        self._due = [[] for _ in SEGMENTS]
        self._job = self._executor.submit(self._append, batch, list(self._files))
        if wait:
            self._job.result()

    @staticmethod
    def _append(batch: list[tuple[Any, str]], files: list[Any]) -> None:
        for fh, text in batch:
            fh.write(text)
        for fh in files:
            fh.flush()
            os.fsync(fh.fileno())

    def _write_yaml(self) -> None:
        doc: dict[str, Any] = {"format": FORMAT}
        doc.update(config_to_mapping(self.config, in_session=True))
        doc["recording"] = dict(self._recording)
        doc["calibrations"] = list(self._calibrations)
        doc["events"] = list(self._events)
        tmp = self.path / "session.yaml.tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(f"# legcap session ({FORMAT}), written by the recorder.\n")
            yaml.safe_dump(doc, fh, sort_keys=False, default_flow_style=None, allow_unicode=True)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path / "session.yaml")
        self._events_dirty = False
