"""Crash-safe recording of a live or replayed stream into a new session folder.

The recorder takes every sample as it arrives, before alignment, so a sample that comes too late
for the filter still reaches the file. Each sensor's CSV is append-only: lines are written in
sample-time order after a short hold (to put stragglers back in order), by a writer thread that
appends, flushes and fsyncs them at least every `flush_interval_s`. session.yaml says
`recording.state: in_progress` until `close()`; after a crash (even SIGKILL) the folder reads back
with at most the last second missing and the torn last line ignored and counted by the reader.

A write that fails (disk full, I/O error, the folder removed, permission lost) stops the recording
at the next `maybe_flush` (every sample calls it): nothing more is written, the files are closed,
and session.yaml says `recording: {state: interrupted, reason: …, kept_s: …}`. To be able to say
so on a full disk, the folder holds a hidden reserve (`RESERVE_NAME`, `RESERVE_BYTES`) that is
given back first. `failure` tells any thread why at once, `interrupted` that the stop is done.
"""

from __future__ import annotations

import contextlib
import errno
import heapq
import logging
import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from legcap.config import SEGMENTS, Config, config_to_mapping
from legcap.errors import UserError
from legcap.formats.dotcsv import session_csv_header
from legcap.formats.session import FORMAT
from legcap.formats.yamlfile import dump_yaml
from legcap.stream import WRAP_US, Sample
from legcap.writing import reason

log = logging.getLogger(__name__)

#: The hidden file that keeps room for the last session.yaml on a full disk (bytes it holds).
RESERVE_NAME = ".legcap-reserve"
RESERVE_BYTES = 64 * 1024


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
        self._job_rows = [0] * len(SEGMENTS)  # what the current job writes: rows per sensor,
        self._job_until_us = -np.inf  # and the newest sample time among them (µs)
        self._due_until_us = -np.inf  # the newest sample time handed over so far (µs)
        self._kept_us = -np.inf  # the newest sample time of the last job that succeeded
        self._error: BaseException | None = None  # the first failed write
        self.interrupted = False  # stopped after a failed write (files closed)
        self.yaml_updated = True  # False: even session.yaml could not say it was interrupted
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
        try:
            for seg in SEGMENTS:
                fh = open(self.path / f"{seg}.csv", "a", encoding="utf-8", newline="\n")
                self._files.append(fh)
                tag = self._tags.get(seg) or self.config.sensors[seg].device_tag or seg
                fh.write(session_csv_header(tag, self.config.rate_hz, started))
                fh.flush()
            with open(self.path / RESERVE_NAME, "wb") as reserve:
                reserve.write(bytes(RESERVE_BYTES))
                reserve.flush()
                os.fsync(reserve.fileno())
            self._recording = {"state": "in_progress", "started": started, "source": self._source}
            if self._time_base:
                self._recording["time_base"] = self._time_base
            if self._subject:
                self._recording["subject"] = self._subject
            self._write_yaml()
        except OSError as exc:
            for fh in self._files:
                with contextlib.suppress(OSError):
                    fh.close()
            self._files = []
            raise UserError(f"{self.path}: cannot record ({exc.strerror or exc})") from None
        return self

    def close(self) -> None:
        """Write everything held, and mark the session complete (or interrupted, when a write
        failed: then `failure_message` says why; close never raises for a failed write)."""
        if not self._files:
            return
        if self._error is None:
            try:
                self._write_held(until_us=None, wait=True)
            except Exception as exc:  # whatever the writer thread met: the session must end
                self._error = exc
        if self._check_failed():
            self._interrupt()
            return
        self._executor.shutdown()
        self._close_files()
        self._release_reserve()
        self._recording.update(state="complete", ended=_now_text())
        try:
            self._write_yaml()
        except OSError as exc:
            self._error = exc
            self._interrupt()
            return
        self._update_index()

    def _update_index(self) -> None:
        """Tell the data folder's session index (legcap.session_index) that this folder is
        complete, when the folder lies in a data folder whose index exists (a bare --record
        path elsewhere creates no index). In a thread: summarising runs the data path, and the
        recording is done. A failure of the index never fails the recording: one log line."""
        from legcap.session_index import INDEX_NAME, SessionIndex

        sessions = self.path.parent
        root = sessions.parent
        if sessions.name != "sessions" or not (root / INDEX_NAME).is_file():
            return

        def update() -> None:
            try:
                SessionIndex(root).update(self.path)
            except Exception as exc:  # a cache: the next refresh rebuilds the row
                log.warning("session index of %s not updated: %s", root, exc)

        threading.Thread(target=update, name="legcap-index", daemon=False).start()

    # -- failure -------------------------------------------------------------------------------
    @property
    def failure(self) -> str | None:
        """Why the recording stopped (the OS's reason), as soon as a write failed; None while
        it is fine. Safe to read from any thread (the dashboard's refresh reads it)."""
        exc = self._error
        job = self._job
        if exc is None and job is not None and job.done():
            exc = job.exception()
        return None if exc is None else reason(exc)

    @property
    def kept_s(self) -> float:
        """Seconds of stream safely written (from the recording's first sample)."""
        firsts = [t for t in self._first_us if t is not None]
        if not firsts or not np.isfinite(self._kept_us):
            return 0.0
        return max(0.0, (self._kept_us - min(firsts)) / 1e6)

    @property
    def failure_message(self) -> str | None:
        """The one line that tells the operator (terminal, dashboard), or None."""
        reason = self.failure
        if reason is None:
            return None
        tail = "" if self.yaml_updated else "; session.yaml could not be updated"
        return (
            f"recording to {self.path} stopped: {reason} "
            f"(everything before {self.kept_s:.1f} s is kept{tail})"
        )

    def _check_failed(self) -> bool:
        """Whether a write failed; takes the writer thread's error (call on the owner's thread)."""
        job = self._job
        if self._error is None and job is not None and job.done():
            self._error = job.exception()
        return self._error is not None

    def _interrupt(self) -> None:
        """Stop after a failed write: no more writes, files closed, session.yaml says why."""
        if self.interrupted:
            return
        self.interrupted = True
        self._heaps = [[] for _ in SEGMENTS]
        self._due = [[] for _ in SEGMENTS]
        self._executor.shutdown(wait=False)
        # Closed before the reserve is given back, so that the failed batch's buffered tail
        # finds no room: the files end at most with one torn line (the reader skips it).
        self._close_files()
        self._release_reserve()
        self._recording.update(
            state="interrupted", reason=self.failure, ended=_now_text(),
            kept_s=round(self.kept_s, 3),
        )  # fmt: skip
        try:
            self._write_yaml()
        except OSError:
            self.yaml_updated = False  # the reader still reads an in_progress folder

    def _close_files(self) -> None:
        for fh in self._files:
            with contextlib.suppress(OSError, ValueError):
                fh.close()
        self._files = []

    def _release_reserve(self) -> None:
        with contextlib.suppress(OSError):
            os.unlink(self.path / RESERVE_NAME)

    def __enter__(self) -> SessionRecorder:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- data ----------------------------------------------------------------------------------
    def write(self, sample: Sample) -> None:
        if self._error is not None:
            return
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
        """Write what is older than the hold window, at most every `flush_interval_s`; after a
        failed write, stop the recording instead (`interrupted`)."""
        if self._check_failed():
            self._interrupt()
            return
        if now_s - self._last_flush < self.flush_interval_s:
            return
        self._last_flush = now_s
        try:
            self._write_held(until_us=True)
            if self._events_dirty:
                self._write_yaml()
        except Exception as exc:  # the writer thread's error, or session.yaml's own
            self._error = exc
            self._interrupt()

    def _write_held(self, until_us: bool | None, wait: bool = False) -> None:
        """Hand the lines due to the writer thread, which appends, flushes and fsyncs them: the
        event loop never touches the files (a write waits while the file is being fsync'ed).
        While the thread is still busy (a slow disk), the lines wait for the next hand-over, so
        at most one job is ever queued."""
        for j, heap in enumerate(self._heaps):
            limit = self._newest_us[j] - self.hold_us if until_us else np.inf
            lines = self._due[j]
            while heap and heap[0][0] <= limit:
                t_us, _, line = heapq.heappop(heap)
                lines.append(line)
                self._due_until_us = max(self._due_until_us, t_us)
        if self._job is not None:
            if not self._job.done() and not wait:
                return
            self._job.result()  # a failed job raises here: nothing more is handed over
            self._confirm()
        batch = [(self._files[j], "".join(lines)) for j, lines in enumerate(self._due) if lines]
        self._job_rows = [len(lines) for lines in self._due]
        self._job_until_us = self._due_until_us
        self._due = [[] for _ in SEGMENTS]
        self._job = self._executor.submit(self._append, batch, list(self._files))
        if wait:
            self._job.result()
            self._confirm()

    def _confirm(self) -> None:
        """The current job succeeded: its rows and time are on disk."""
        for j, n in enumerate(self._job_rows):
            self.rows_written[j] += n
        self._job_rows = [0] * len(SEGMENTS)
        self._kept_us = max(self._kept_us, self._job_until_us)

    @staticmethod
    def _append(batch: list[tuple[Any, str]], files: list[Any]) -> None:
        for fh, text in batch:
            fh.write(text)
        for fh in files:
            fh.flush()
            os.fsync(fh.fileno())
            # Writing on into a removed folder succeeds and is lost: say so instead.
            if os.fstat(fh.fileno()).st_nlink == 0:
                raise FileNotFoundError(errno.ENOENT, "the session folder was removed")

    def _write_yaml(self) -> None:
        doc: dict[str, Any] = {"format": FORMAT}
        doc.update(config_to_mapping(self.config, in_session=True))
        doc["recording"] = dict(self._recording)
        doc["calibrations"] = list(self._calibrations)
        doc["events"] = list(self._events)
        tmp = self.path / "session.yaml.tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(f"# legcap session ({FORMAT}), written by the recorder.\n")
            dump_yaml(doc, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path / "session.yaml")
        self._events_dirty = False
