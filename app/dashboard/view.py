"""The dashboard itself: a pipeline sink that draws the legs in viser and serves the panels.

Threads: `on_frame` runs on the pipeline's event loop and only stores the frame, appends it to
the trace window and assigns the scene (under a millisecond); panels (charts 5 Hz, text 2 Hz) are
refreshed by one dashboard thread; browser callbacks run in viser's pool. Every value from a
browser goes through `controls` before it reaches the pipeline, whose setters are thread-safe;
replay controls are handed to the pipeline's loop with `call_soon_threadsafe`.

Scene (display frame, docs/conventions.md): gravity up, pelvis heading forward — frame-C positions
rotated by the pelvis orientation without its heading, lifted so that a straight leg stands on
the floor grid. Filtered skeleton solid, raw one faint, the reference (when the session has one)
green.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import viser
import yaml

from legcap import quaternion as quat
from legcap.alignment import align
from legcap.calibration import Calibration, calibrate
from legcap.config import JOINTS, SEGMENTS, SIDES, BodyModel, Config, config_to_mapping
from legcap.dashboard import controls
from legcap.dashboard.access import VIEWER, Tokens, upstream_role
from legcap.dashboard.analysis import SessionScores, score_session
from legcap.dashboard.panels import build_panel, refresh_charts, refresh_text, sync_controls
from legcap.errors import UserError
from legcap.formats.dotcsv import SensorRecording
from legcap.formats.session import Reference
from legcap.kinematics import joint_positions
from legcap.pipeline import BoundedHandover, Pipeline, PipelineFrame
from legcap.recorder import SessionRecorder
from legcap.sources.replay import ReplaySource
from legcap.tuning import tune

log = logging.getLogger("legcap.dashboard")

TRACE_CAPACITY_S = 60.0
#: Bones as index pairs into [pelvis sensor origin, *JOINTS]: origin to both hips, thighs, shanks.
BONES = ((0, 1), (0, 2), (1, 3), (3, 5), (2, 4), (4, 6))


@dataclass
class DashboardContext:
    """What the dashboard shows besides frames: where they come from and what can be done."""

    title: str
    replay: ReplaySource | None = None
    recordings: dict[str, SensorRecording] | None = None
    reference: Reference | None = None
    record_root: Path = Path("recordings")
    session_path: Path | None = None  # the replayed session
    recordings_dir: Path | None = None  # replays: sessions that can be opened from the panel
    live: Any = None  # live: the DotSource (health, identify, reassign, mapping)
    loss_alert_percent: float = 5.0
    low_battery_percent: float = 15.0


def display_rotation(q_pelvis: np.ndarray) -> np.ndarray:
    """The pelvis orientation without its heading: frame C → display frame, `(4,)`."""
    if not np.all(np.isfinite(q_pelvis)):
        return np.array([1.0, 0.0, 0.0, 0.0])
    x = quat.rotate(q_pelvis, [1.0, 0.0, 0.0])
    heading = math.atan2(x[1], x[0])
    yaw = quat.from_axis_angle([0.0, 0.0, 1.0], -heading)
    return quat.multiply(yaw, q_pelvis)


class TraceWindow:
    """The last `capacity` frames for the charts (ring buffer, SI units)."""

    def __init__(self, capacity: int) -> None:
        self.capacity, self.n, self.head = capacity, 0, 0
        self.t = np.zeros(capacity)
        self.q_raw = np.zeros((capacity, 5, 4))
        self.q_f = np.zeros((capacity, 5, 4))
        self.p_raw = np.zeros((capacity, 6, 3))
        self.p_f = np.zeros((capacity, 6, 3))
        self.p_ref = np.full((capacity, 6, 3), np.nan)
        # knee flexion L, R; hip flexion L, R; hip abduction L, R (rad): pedalling.ANGLES first
        self.angles = np.zeros((capacity, 6))
        self.lock = threading.Lock()

    def append(self, f: PipelineFrame, ref: np.ndarray | None) -> None:
        with self.lock:
            i = self.head
            self.t[i] = f.time_s
            self.q_raw[i], self.q_f[i] = f.q_raw, f.q_filtered
            self.p_raw[i], self.p_f[i] = f.positions_raw, f.positions_filtered
            self.p_ref[i] = np.nan if ref is None else ref
            a = f.angles
            self.angles[i] = (
                a["knee_flexion_left"], a["knee_flexion_right"],
                a["hip_flexion_left"], a["hip_flexion_right"],
                a["hip_abduction_left"], a["hip_abduction_right"],
            )  # fmt: skip
            self.head = (i + 1) % self.capacity
            self.n = min(self.n + 1, self.capacity)

    def clear(self) -> None:
        with self.lock:
            self.n = self.head = 0

    def last(self, seconds: float, rate_hz: float) -> np.ndarray:
        """Ring indices of the last `seconds`, oldest first."""
        with self.lock:
            m = min(self.n, max(2, int(seconds * rate_hz)))
            return (self.head - m + np.arange(m)) % self.capacity


@dataclass
class CalibrationRun:
    """The guided calibration: a countdown, then the frames of a standing pose (3 s) and,
    optionally, of a pedalling bout (10 s); the result waits for "Apply"."""

    phase: str = "idle"  # idle | countdown-standing | standing | countdown-pedalling | pedalling
    until: float = 0.0
    q: list[np.ndarray] = field(default_factory=list)
    w: list[np.ndarray] = field(default_factory=list)
    t: list[float] = field(default_factory=list)
    standing: tuple[np.ndarray, np.ndarray, tuple[float, float]] | None = None
    pedalling: tuple[np.ndarray, np.ndarray, tuple[float, float]] | None = None
    result: Calibration | None = None
    status: str = "Not calibrated in this run."


COUNTDOWN_S, STANDING_S, PEDALLING_S = 3.0, 3.0, 10.0


@dataclass
class ClientPanel:
    """One browser's controls (viser GUI elements are per client so that a viewer's are
    disabled and each browser picks its own sensor, joint and window)."""

    client: viser.ClientHandle
    role: str
    handles: dict[str, Any] = field(default_factory=dict)
    sensor: str = "thigh_left"
    joint: str = "knee_left"
    window_s: float = 10.0


class Dashboard:
    """Sink + viser scene + per-client panels for one pipeline."""

    def __init__(
        self,
        server: viser.ViserServer,
        pipeline: Pipeline,
        loop: asyncio.AbstractEventLoop,
        context: DashboardContext,
    ) -> None:
        self.server, self.loop = server, loop
        self.same_both_legs = True
        self.frames_shown = 0
        self.messages: list[str] = []  # the last refusals/clamps shown to operators
        self.open_request: Path | None = None  # a recording to open next (the runner does it)
        self.panels: dict[int, ClientPanel] = {}
        self._panels_lock = threading.Lock()
        self.scores: SessionScores | None = None
        self._params_version = 0
        self._scoring = ThreadPoolExecutor(max_workers=1, thread_name_prefix="legcap-scoring")
        self.recorder: SessionRecorder | None = None
        self.handover: BoundedHandover | None = None  # this sink's inbox in the pipeline
        self.tokens: Tokens | None = None  # set by the server: roles come through its proxy
        self.rates = np.full(len(SEGMENTS), np.nan)
        self._rate_state: tuple[float, np.ndarray] | None = None  # (time, counts) of the last call
        self.last_rescore_s = float("nan")
        self.calibration = CalibrationRun()
        self.calibration_timing = (COUNTDOWN_S, STANDING_S, PEDALLING_S)  # s: countdown, steps
        self._stop = threading.Event()
        self.attach(pipeline, context)
        self._build_scene()
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        self._thread = threading.Thread(target=self._refresh_loop, name="legcap-dashboard")
        self._thread.daemon = True
        self._thread.start()

    def attach(self, pipeline: Pipeline, context: DashboardContext) -> None:
        """Show `pipeline` (a first one, or another recording opened from the Session panel):
        its sink is added here, parameters start from its configuration, panels are rebuilt."""
        self.pipeline, self.ctx = pipeline, context
        cfg = pipeline.config
        self.rate_hz = cfg.rate_hz
        self.body: BodyModel = cfg.body
        self.g = controls.isotropic(cfg.filter.G)
        self.r = controls.isotropic(cfg.filter.R)
        self.frame: PipelineFrame | None = None
        self.scores = None
        self.open_request = None
        self.traces = TraceWindow(int(TRACE_CAPACITY_S * self.rate_hz))
        self.handover = pipeline.add_sink(self.on_frame)
        if context.reference is not None and context.recordings is not None:
            self._rescore()
        if hasattr(self, "h_reference"):
            self.h_reference.visible = context.reference is not None
        for panel in self._panel_list():
            panel.client.gui.reset()
            panel.handles.clear()
            build_panel(self, panel)

    def recordings_available(self) -> list[Path]:
        """Session folders under the context's `recordings_dir` (sorted by name)."""
        root = self.ctx.recordings_dir
        if root is None or not root.is_dir():
            return []
        return sorted(p.parent for p in root.glob("*/session.yaml"))

    def open_recording(self, name: object) -> str:
        """Ask the runner to replay another recording (one of `recordings_available`)."""
        by_name = {p.name: p for p in self.recordings_available()}
        if not isinstance(name, str) or name not in by_name:
            raise UserError(f"open: expected one of {', '.join(by_name) or 'no recordings'}")
        if self.recorder is not None:
            raise UserError("open: stop the recording first")
        self.open_request = by_name[name]
        self._on_loop(self.pipeline.stop)
        return f"opening {name} …"

    # -- the sink (pipeline loop) ---------------------------------------------------------------
    def on_frame(self, frame: PipelineFrame) -> None:
        """Every frame goes into the traces; the scene is drawn for the newest of a burst."""
        self.frame = frame
        ref = self._reference_at(frame)
        self.traces.append(frame, ref)
        run = self.calibration
        if run.phase in ("standing", "pedalling"):
            run.q.append(frame.q_sensor)
            run.w.append(frame.omega)
            run.t.append(frame.time_s)
        if self.handover is None or self.handover.queue.empty():
            self._draw(frame.positions_filtered, frame.positions_raw, frame.q_filtered, ref)
            self.frames_shown += 1

    def _reference_tick(self, frame: PipelineFrame) -> int | None:
        s = self.scores
        if s is None:
            return None
        a = s.run.aligned
        period_us = a.period_s * 1e6
        k = round((frame.time_us - a.t0_us) / period_us) % max(1, a.n_ticks)  # loops repeat
        return int(k)

    def _reference_at(self, frame: PipelineFrame) -> np.ndarray | None:
        k = self._reference_tick(frame)
        return None if k is None or self.scores is None else self.scores.reference_positions[k]

    # -- scene ----------------------------------------------------------------------------------
    def _build_scene(self) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        sc.add_grid("/floor", width=3.0, height=3.0, cell_size=0.1, plane="xy")
        zero = np.zeros((len(BONES), 2, 3))

        def lines(name: str, colour: tuple[int, int, int], px: float, visible: bool = True):  # type: ignore[no-untyped-def]
            return sc.add_line_segments(
                name, zero, colors=colour, thickness=px, thickness_units="screen", visible=visible
            )

        self.h_filtered = lines("/legs/filtered", (30, 90, 200), 6.0)
        self.h_raw = lines("/legs/raw", (185, 185, 185), 2.0)
        self.h_reference = lines(
            "/legs/reference", (40, 170, 60), 3.0, self.ctx.reference is not None
        )
        self.h_joints = sc.add_point_cloud(
            "/legs/joints", np.zeros((7, 3), np.float32), colors=(20, 40, 120), point_size=0.035,
            point_shape="circle", precision="float32",
        )  # fmt: skip
        self.h_axes = sc.add_batched_axes(
            "/legs/axes", np.tile([1.0, 0, 0, 0], (5, 1)), np.zeros((5, 3)),
            axes_length=0.08, axes_radius=0.004, visible=False,
        )  # fmt: skip
        self._last_ok = np.zeros((3, 6, 3))  # the last finite positions, per drawn skeleton

    def _lift(self) -> float:
        b = self.body
        return max(b.thigh_length_m[s] + b.shank_length_m[s] for s in SIDES) + 0.12

    def _points(self, p: np.ndarray, which: int) -> np.ndarray:
        """[pelvis origin, *joints] `(7, 3)` from display positions `(6, 3)`; a missing (NaN)
        joint keeps its last place rather than vanishing for a tick."""
        ok = np.isfinite(p).all(axis=1)
        self._last_ok[which][ok] = p[ok]
        return np.vstack([[0.0, 0.0, self._lift()], self._last_ok[which]])

    def _draw(
        self,
        p_filtered: np.ndarray,
        p_raw: np.ndarray,
        q_segments: np.ndarray,
        ref: np.ndarray | None,
    ) -> None:
        """Positions `(6, 3)` in frame C (m) (the reference's, or None), orientations `(5, 4)`."""
        rot = display_rotation(q_segments[0])
        lift = np.array([0.0, 0.0, self._lift()])
        bones = np.array(BONES)
        pts = self._points(quat.rotate(rot, p_filtered) + lift, 0)
        with self.server.atomic():
            self.h_filtered.points = pts[bones]
            self.h_raw.points = self._points(quat.rotate(rot, p_raw) + lift, 1)[bones]
            self.h_joints.points = pts.astype(np.float32)
            if ref is not None:
                self.h_reference.points = self._points(quat.rotate(rot, ref) + lift, 2)[bones]
            if self.h_axes.visible:
                ok = np.isfinite(q_segments).all(axis=1)
                q_disp = quat.multiply(rot, np.where(ok[:, None], q_segments, [1.0, 0, 0, 0]))
                self.h_axes.batched_wxyzs = q_disp
                self.h_axes.batched_positions = pts[[0, 1, 2, 3, 4]]

    def redraw(self) -> None:
        """Draw the last frame again with the current body model (e.g. while paused)."""
        f = self.frame
        if f is None:
            return
        p_f = joint_positions(f.q_filtered, self.body)
        p_r = joint_positions(f.q_raw, self.body)
        self.frame = replace(f, positions_filtered=p_f, positions_raw=p_r, body=self.body)
        self._draw(p_f, p_r, f.q_filtered, self._reference_at(f))

    # -- parameters (any thread; values already validated) --------------------------------------
    def _say(self, message: str | None) -> None:
        if message:
            log.warning("dashboard: %s", message)
            self.messages = [*self.messages[-4:], message]

    def set_length(self, kind: str, side: str, value_cm: object) -> None:
        limits = controls.THIGH if kind == "thigh" else controls.SHANK
        numeric = isinstance(value_cm, int | float) and not isinstance(value_cm, bool)
        value, message = limits.clamp(value_cm / 100 if numeric else value_cm)  # type: ignore[operator]
        self._say(message)
        if value is None:
            self._sync_controls()
            return
        sides = SIDES if self.same_both_legs else (side,)
        lengths = dict(getattr(self.body, f"{kind}_length_m"))
        for s in sides:
            lengths[s] = value
        self._apply_body(replace(self.body, **{f"{kind}_length_m": lengths}))

    def set_height(self, height_m: object) -> None:
        value, message = controls.HEIGHT.clamp(height_m)
        self._say(message)
        if value is not None:
            self._apply_body(controls.body_from_height(value, self.body))
        else:
            self._sync_controls()

    def _apply_body(self, body: BodyModel) -> None:
        self.body = body
        self.pipeline.set_body(body)
        self.redraw()
        self._sync_controls()
        self._rescore()

    def set_noise(self, which: str, log10_value: object) -> None:
        limits = controls.G_LIMITS if which == "G" else controls.R_LIMITS
        raw = log10_value
        if isinstance(raw, int | float) and not isinstance(raw, bool) and math.isfinite(raw):
            raw = 10.0 ** float(raw)
        value, message = limits.clamp(raw)
        self._say(message)
        if value is None:
            self._sync_controls()
            return
        if which == "G":
            self.g = value
            self.pipeline.set_noise(G=value)
        else:
            self.r = value
            self.pipeline.set_noise(R=value)
        self._sync_controls()
        self._rescore()

    def tune_noise(self) -> str:
        """G and R tuned from the replayed session (legcap.tuning), applied."""
        if self.ctx.recordings is None:
            raise UserError("tune: only a replayed session can be tuned from")
        cfg = self.current_config()
        aligned = align(self.ctx.recordings, cfg)
        result = tune(aligned, self.g, self.r, cfg.filter.max_gap_s, mountings=cfg.mountings())
        self.g, self.r = result.g, result.r
        self.pipeline.set_noise(G=result.g, R=result.r)
        self._sync_controls()
        self._rescore()
        return f"G = {result.g:.3g}, R = {result.r:.3g} ({result.evaluations} filter runs)"

    # -- guided calibration ---------------------------------------------------------------------
    def start_calibration(self, step: str) -> str:
        run = self.calibration
        if step not in ("standing", "pedalling"):
            raise UserError(f"calibration: unknown step {step!r}")
        if step == "pedalling" and run.standing is None:
            raise UserError("calibration: do the standing pose first")
        run.phase, run.until = f"countdown-{step}", time.monotonic() + self.calibration_timing[0]
        what = (
            "Stand still, legs straight, facing forward" if step == "standing" else "Pedal steadily"
        )
        run.status = f"{what}: starting in {self.calibration_timing[0]:.0f} s …"
        return run.status

    def _calibration_tick(self) -> None:
        """Advance the guided calibration (the refresh thread calls this 10 times a second)."""
        run, now = self.calibration, time.monotonic()
        if run.phase.startswith("countdown-"):
            step = run.phase.split("-", 1)[1]
            if now < run.until:
                run.status = f"{run.status.split(':')[0]}: starting in {run.until - now:.0f} s …"
                return
            run.phase = step
            run.until = now + self.calibration_timing[1 if step == "standing" else 2]
            run.q, run.w, run.t = [], [], []
            run.status = f"{'Standing still' if step == 'standing' else 'Pedalling'}: recording …"
        elif run.phase in ("standing", "pedalling") and now >= run.until:
            step, run.phase = run.phase, "idle"
            if len(run.q) < 30:
                run.status = f"✗ Failed: only {len(run.q)} frames arrived during the {step} step."
                return
            data = (np.array(run.q), np.array(run.w), (run.t[0], run.t[-1]))
            if step == "standing":
                run.standing, run.pedalling = data, None
            else:
                run.pedalling = data
            self._compute_calibration()
        elif run.phase in ("standing", "pedalling"):
            run.status = f"{run.phase.capitalize()}: recording, {run.until - now:.0f} s left …"

    def _compute_calibration(self) -> None:
        run = self.calibration
        assert run.standing is not None
        q, w, _ = run.standing
        gyro = w if np.isfinite(w).any() else None
        try:
            if run.pedalling is not None:
                qp, wp, _ = run.pedalling
                run.result = calibrate(q, gyro, q_pedalling=qp, omega_pedalling=wp)
            else:
                run.result = calibrate(q, gyro)
        except UserError as exc:
            run.result = None
            run.status = f"✗ Failed: {exc}"
            return
        worst = max(
            float(np.degrees(quat.angle_between(m, [1.0, 0.0, 0.0, 0.0])))
            for m in run.result.mounting
        )
        run.status = (
            f"✓ Passed: forward from {run.result.forward_from}; the straps sit up to {worst:.0f}° "
            "off their segments. Press Apply."
            + ("" if run.pedalling else " (Optional: the pedalling step refines the heading.)")
        )
        if run.result.heading_note:
            run.status += f" Note: {run.result.heading_note}."
        if run.result.warning:
            run.status += f" ⚠ {run.result.warning}."

    def apply_calibration(self) -> str:
        run = self.calibration
        if run.result is None or run.standing is None:
            raise UserError("calibration: nothing to apply (calibrate first)")
        entry = run.result.to_mapping(run.standing[2], run.pedalling[2] if run.pedalling else None)
        self.pipeline.set_calibration(entry)
        recording = self.pipeline.recorder is not None
        kept = (
            "into the recording's calibrations" if recording else "to this run (record to keep it)"
        )
        run.status = f"Applied {kept}."
        return run.status

    def current_config(self) -> Config:
        """The configuration as the dashboard shows it (live: with the sensors' addresses)."""
        cfg = self.pipeline.config
        cfg = replace(cfg, body=self.body, filter=replace(cfg.filter, G=self.g, R=self.r))
        if self.ctx.live is not None:
            mapping = self.ctx.live.mapping()
            sensors = {
                seg: replace(sc, address=mapping.get(seg, sc.address))
                for seg, sc in cfg.sensors.items()
            }
            cfg = replace(cfg, sensors=sensors)
        return cfg

    # -- live sensors -------------------------------------------------------------------------
    def identify(self, segment: object) -> str:
        live = self.ctx.live
        if live is None or segment not in SEGMENTS:
            raise UserError(f"identify: expected a live sensor's segment, got {segment!r}")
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
        live = self.ctx.live
        if live is None:
            raise UserError("scan: only for live sensors")
        from legcap.ble.acquisition import scan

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
        live = self.ctx.live
        if live is None:
            raise UserError("heading reset: only for live sensors")
        asyncio.run_coroutine_threadsafe(live.heading_reset(), self.loop).result(15.0)
        return "heading reset sent to every connected DOT (see the log for any that refused)"

    def reassign(self, segment: object, address: object) -> str:
        live = self.ctx.live
        if live is None or segment not in SEGMENTS or not isinstance(address, str):
            raise UserError(f"assign: expected a segment and a DOT address, got {segment!r}")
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
        self._sync_controls()
        return f"{segment} ← {address}"

    def save_config(self, path_text: object) -> str:
        """Write the current values to a new YAML file (never over an existing one)."""
        if not isinstance(path_text, str) or not path_text.strip():
            raise UserError("save: expected a file name")
        path = Path(path_text.strip()).expanduser()
        if path.suffix not in (".yaml", ".yml"):
            raise UserError(f"save: {path}: expected a .yaml file name")
        mapping = config_to_mapping(self.current_config(), in_session=False)
        text = "# legcap configuration saved from the dashboard\n" + yaml.safe_dump(
            mapping, sort_keys=False, default_flow_style=None
        )
        try:
            with open(path, "x", encoding="utf-8") as fh:
                fh.write(text)
        except FileExistsError:
            raise UserError(f"save: {path} already exists; choose a new name") from None
        except OSError as exc:
            raise UserError(f"save: {path}: {exc.strerror or exc}") from None
        return str(path)

    # -- whole-session scores (replay with a reference) ----------------------------------------
    def _rescore(self) -> None:
        if self.ctx.reference is None or self.ctx.recordings is None:
            return
        self._params_version += 1
        version, cfg = self._params_version, self.current_config()

        def work() -> None:
            if version != self._params_version:
                return  # a newer change is queued: skip this one
            t = time.perf_counter()
            scores = score_session(self.ctx.recordings, self.ctx.reference, cfg)  # type: ignore[arg-type]
            self.scores = scores
            self.last_rescore_s = time.perf_counter() - t

        self._scoring.submit(work)

    # -- replay and recording controls ----------------------------------------------------------
    def _on_loop(self, fn: Callable[[], None]) -> None:
        self.loop.call_soon_threadsafe(fn)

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
        r = self.ctx.replay
        if r is None:
            return
        v, message = controls.Limits("seek", 0.0, r.duration_s, "s").clamp(value)
        self._say(message)
        if v is not None:
            self.traces.clear()
            self._on_loop(lambda: r.seek(v))

    def start_recording(self, name: object, subject: dict[str, str]) -> str:
        if self.recorder is not None:
            raise UserError(f"already recording to {self.recorder.path}")
        if not isinstance(name, str) or not name.strip():
            name = datetime.now(UTC).strftime("session-%Y%m%d-%H%M%S")
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name.strip())
        recorder = SessionRecorder(
            self.ctx.record_root / safe, self.current_config(), source=f"dashboard: {self.ctx.title}",
            subject={k: v.strip() for k, v in subject.items() if isinstance(v, str)},
        ).open()  # fmt: skip
        self.recorder = recorder
        self._on_loop(lambda: self.pipeline.start_recording(recorder))
        return str(recorder.path)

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
        return str(recorder.path)

    def add_marker(self, text: object) -> None:
        recorder = self.recorder
        if recorder is None:
            raise UserError("marker: not recording")
        label = text.strip() if isinstance(text, str) and text.strip() else "marker"
        t = self.frame.time_s if self.frame is not None else 0.0
        self._on_loop(lambda: recorder.add_event({"t_s": round(t, 3), "marker": label}))

    # -- clients --------------------------------------------------------------------------------
    def _role_of(self, client: viser.ClientHandle) -> str:
        """The role the access proxy put in the websocket URL; a connection that did not come
        through the proxy is a viewer."""
        conn = self.server._websock_server._live_connections.get(client.client_id)  # viser 1.1
        path = getattr(getattr(conn, "request", None), "path", "") or ""
        return VIEWER if self.tokens is None else upstream_role(path, self.tokens)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        panel = ClientPanel(client, self._role_of(client))
        client.camera.position = (1.5, -1.1, 1.0)
        client.camera.look_at = (0.0, 0.0, 0.5)
        build_panel(self, panel)
        with self._panels_lock:
            self.panels[client.client_id] = panel

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._panels_lock:
            self.panels.pop(client.client_id, None)

    def _sync_controls(self) -> None:
        for panel in self._panel_list():
            sync_controls(self, panel)

    def _panel_list(self) -> list[ClientPanel]:
        with self._panels_lock:
            return list(self.panels.values())

    # -- refresh thread -------------------------------------------------------------------------
    def _refresh_loop(self) -> None:
        tick = 0
        while not self._stop.wait(0.1):
            tick += 1
            self._calibration_tick()
            if tick % 5 == 0:
                self.rates = self.sample_rates()
            for panel in self._panel_list():
                try:
                    if tick % 2 == 0:  # 5 Hz: enough for a 10 s window, half the bytes of 10 Hz
                        refresh_charts(self, panel)
                    if tick % 5 == 0:
                        refresh_text(self, panel)
                except Exception:  # a browser that left mid-update
                    log.debug("dashboard: panel refresh failed", exc_info=True)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._scoring.shutdown(wait=False, cancel_futures=True)
        if self.recorder is not None:
            self.stop_recording()

    # -- values shown ---------------------------------------------------------------------------
    def sample_rates(self) -> np.ndarray:
        """Samples/s per sensor since the previous call (from the pipeline's counters)."""
        f, now = self.frame, time.monotonic()
        received = np.array([c.received for c in f.health], float) if f else np.zeros(5)
        prev_t, prev = self._rate_state or (now, received)
        self._rate_state = (now, received)
        dt = now - prev_t
        return (received - prev) / dt if dt > 0 else np.full(5, np.nan)

    def playhead_tick(self) -> int | None:
        return None if self.frame is None else self._reference_tick(self.frame)

    @staticmethod
    def joint_names() -> tuple[str, ...]:
        return JOINTS
