"""What the operator's buttons do to the source and the recording: replay (play, speed, seek,
loop, open another recording), live sensors (identify, scan, heading reset, reassign) and the
session recorder (start, stop, markers).

Browser callbacks run in viser's thread pool; the replay, the live sensors and the pipeline's
recorder belong to the pipeline's event loop, so every change is handed to it
(`call_soon_threadsafe`, `run_coroutine_threadsafe`).
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from pathlib import Path

import legcap.dashboard.controls as controls
from legcap.ble.acquisition import scan
from legcap.config import SEGMENTS, Config
from legcap.dashboard.context import DashboardContext, LiveSensors
from legcap.errors import UserError
from legcap.escaping import excerpt
from legcap.pipeline import Pipeline
from legcap.recorder import SessionRecorder


class SourceControls:
    """The replay, live and recording actions for the shown pipeline.

    `say(message)` reports a clamped value, `changed()` runs after the sensor mapping changed,
    `config()` is the configuration a recording starts with, `seeked()` runs after a seek (the
    traces restart), `time_s()` is the shown frame's stream time (s, for markers).
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        *,
        say: Callable[[str | None], None],
        changed: Callable[[], None],
        config: Callable[[], Config],
        seeked: Callable[[], None],
        time_s: Callable[[], float],
    ) -> None:
        self.loop = loop
        self._say, self._changed, self._config = say, changed, config
        self._seeked, self._time_s = seeked, time_s
        self.recorder: SessionRecorder | None = None
        self.open_request: Path | None = None  # a recording to open next (the runner does it)
        self.subject: dict[str, object] = {}  # the subject of the last recording started here

    def attach(self, pipeline: Pipeline, context: DashboardContext) -> None:
        self.pipeline, self.ctx = pipeline, context
        self.open_request = None

    def close(self) -> None:
        if self.recorder is not None:
            self.stop_recording()

    def _on_loop(self, fn: Callable[[], None]) -> None:
        self.loop.call_soon_threadsafe(fn)

    # -- replay ----------------------------------------------------------------------------------
    def recordings_available(self) -> list[Path]:
        """Session folders under the context's `recordings_dir` (sorted by name)."""
        root = self.ctx.recordings_dir
        if root is None or not root.is_dir():
            return []
        return sorted(p.parent for p in root.glob("*/session.yaml"))

    def open_recording(self, name: object) -> str:
        """Ask the runner to replay another recording: the name of one of
        `recordings_available`, or a `Path` to a session folder directly in the data folder's
        sessions/ (the Sessions panel). Refused on live sensors (the stream and any recording
        go on) and while recording."""
        if isinstance(name, Path):
            path, label = self._data_session(name), name.name
        else:
            by_name = {p.name: p for p in self.recordings_available()}
            if not isinstance(name, str) or name not in by_name:
                raise UserError(f"open: expected one of {', '.join(by_name) or 'no recordings'}")
            path, label = by_name[name], name
        if self.ctx.replay is None:
            raise UserError(
                "open: this dashboard shows live sensors; it keeps streaming (replay a session "
                "with `legcap replay SESSION`)"
            )
        if self.recorder is not None or self.pipeline.recorder is not None:
            raise UserError("open: stop the recording first")
        self.open_request = path
        self._on_loop(self.pipeline.stop)
        return f"opening {label} …"

    def _data_session(self, path: Path) -> Path:
        """`path` when it is a session folder directly in the data folder's sessions/."""
        sessions = self.ctx.data.sessions
        try:
            resolved = path.resolve()
            inside = resolved.parent == sessions.resolve() and resolved.name == path.name
        except (OSError, RuntimeError):  # a symlink loop names no session
            inside = False
        if not inside or not (path / "session.yaml").is_file():
            raise UserError(f"open: expected a session in {sessions}, got {excerpt(str(path))}")
        return path

    def replay_toggle(self) -> None:
        r = self.ctx.replay
        if r is not None:
            self._on_loop(r.resume if r.paused else r.pause)

    def replay_speed(self, value: object) -> None:
        v, message = controls.SPEED.clamp(value)
        self._say(message)
        r = self.ctx.replay
        if r is not None and v is not None:
            self._on_loop(lambda: r.set_speed(v))

    def replay_seek(self, value: object) -> None:
        """To `value` seconds into the replay (clamped to its duration)."""
        r = self.ctx.replay
        if r is None:
            return
        v, message = controls.Limits("seek", 0.0, r.duration_s, "s").clamp(value)
        self._say(message)
        if v is not None:
            self._seeked()
            self._on_loop(lambda: r.seek(v))

    def replay_loop(self, value: object) -> None:
        r = self.ctx.replay
        if r is not None and isinstance(value, bool):
            r.loop = value

    # -- recording -------------------------------------------------------------------------------
    def start_recording(self, name: object, subject: dict[str, str]) -> str:
        """Record to the data folder's `sessions/<name>` (a time-stamped name when empty; a name
        that is not a bare file name is refused) with the shown configuration; `subject`: the
        subject's pseudonym, affected side, notes."""
        # The command's own --record recording is the pipeline's, not this panel's.
        busy = self.recorder or self.pipeline.recorder
        if busy is not None and busy.failure is None:
            raise UserError(f"already recording to {busy.path}")
        path = self.ctx.data.session(name, warn=self._say)
        recorder = SessionRecorder(
            path, self._config(), source=f"dashboard: {self.ctx.title}",
            subject={k: v.strip() for k, v in subject.items() if isinstance(v, str)},
        ).open()  # fmt: skip
        self.recorder = recorder
        self.subject = dict(subject)
        self._on_loop(lambda: self.pipeline.start_recording(recorder))
        return str(recorder.path)

    @property
    def affected_side(self) -> str:
        """The affected side of the recording in progress (else of the shown session): "left",
        "right", "both" or "" (unknown or not said)."""
        side = self.subject.get("affected_side") if self.recorder is not None else None
        side = side if side is not None else self.ctx.affected_side
        return side if side in ("left", "right", "both") else ""

    def stop_recording(self) -> str | None:
        recorder = self.recorder
        if recorder is None:
            return None
        self.recorder = None
        done = threading.Event()

        def detach() -> None:
            self.pipeline.stop_recording()
            done.set()

        self._on_loop(detach)
        done.wait(5.0)
        recorder.close()  # here, in a pool thread: the fsyncs stay off the pipeline's loop
        if recorder.failure_message is not None:
            self._on_loop(lambda: self.pipeline.recording_failed(recorder))
            raise UserError(recorder.failure_message)
        return str(recorder.path)

    def recording_status(self) -> tuple[str | None, list[str]]:
        """The recording in progress (its folder, or None) and every recording of the shown
        pipeline that a failed write stopped (their one-line messages, oldest first); a failure
        shows here as soon as the writer thread met it, before the pipeline's next sample."""
        recorders = [r for r in (self.pipeline.recorder, self.recorder) if r is not None]
        failed = list(self.pipeline.failed_recordings)
        failed += [r for r in recorders if r.failure is not None and r not in failed]
        active = next((r for r in recorders if r.failure is None), None)
        messages = [r.failure_message or "" for r in failed]
        return (None if active is None else str(active.path)), messages

    def add_marker(self, text: object) -> None:
        """A marker event at the shown frame's time."""
        recorder = self.recorder
        if recorder is None:
            raise UserError("marker: not recording")
        label = text.strip() if isinstance(text, str) and text.strip() else "marker"
        t = self._time_s()
        self._on_loop(lambda: recorder.add_event({"t_s": round(t, 3), "marker": label}))

    # -- live sensors ----------------------------------------------------------------------------
    def _live(self, what: str) -> LiveSensors:
        if self.ctx.live is None:
            raise UserError(f"{what}: only for live sensors")
        return self.ctx.live

    def identify(self, segment: object) -> str:
        live = self.ctx.live
        if live is None or not isinstance(segment, str) or segment not in SEGMENTS:
            raise UserError(f"identify: expected a live sensor's segment, got {excerpt(segment)}")
        future = asyncio.run_coroutine_threadsafe(live.identify(segment), self.loop)
        try:
            future.result(10.0)
        except UserError:
            raise
        except Exception as exc:
            raise UserError(f"identify {segment}: {exc}") from None
        return f"{segment}: the LED blinks"

    def scan(self) -> str:
        """DOTs advertising nearby now (connected ones do not advertise), one line each."""
        live = self._live("scan")
        found = asyncio.run_coroutine_threadsafe(scan(3.0, live.scanner), self.loop).result(15.0)
        mapping = {a: seg for seg, a in live.mapping().items()}
        if not found:
            return "no other DOT is advertising nearby"
        return "; ".join(
            f"{d.address} ({d.rssi} dBm){' = ' + mapping[d.address] if d.address in mapping else ''}"
            for d in found
        )

    def heading_reset(self) -> str:
        """The DOTs' own heading reset on every connected sensor (before a calibration, so that
        all share one heading)."""
        live = self._live("heading reset")
        asyncio.run_coroutine_threadsafe(live.heading_reset(), self.loop).result(15.0)
        return "heading reset sent to every connected DOT (see the log for any that refused)"

    def reassign(self, segment: object, address: object) -> str:
        """Put the DOT at `address` on `segment` (the two sensors swap)."""
        live = self.ctx.live
        if (
            live is None
            or not isinstance(segment, str)
            or segment not in SEGMENTS
            or not isinstance(address, str)
        ):
            raise UserError(f"assign: expected a segment and a DOT address, got {excerpt(segment)}")
        error: list[Exception] = []
        finished = threading.Event()

        def swap() -> None:
            try:
                live.reassign(segment, address)
            except Exception as exc:
                error.append(exc)
            finished.set()

        self._on_loop(swap)
        finished.wait(5.0)
        if error:
            raise error[0] if isinstance(error[0], UserError) else UserError(str(error[0]))
        self._changed()
        return f"{segment} ← {address}"
