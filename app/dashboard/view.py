"""The dashboard itself: a pipeline sink that draws the legs in viser and serves the panels.

Threads: `on_frame` runs on the pipeline's event loop and only stores the frame, appends it to
the trace window, feeds the guided calibration and draws the scene (under a millisecond); panels
(charts 5 Hz, text 2 Hz) and the calibration's clock are refreshed by one dashboard thread;
browser callbacks run in viser's pool and act through the concerns the dashboard holds:

    parameters (legcap.dashboard.parameters)       body lengths, noises, saving, rescoring
    sources (legcap.dashboard.source_controls)     replay, live sensors, recording
    calibration (legcap.dashboard.guided_calibration)
    scene (legcap.dashboard.scene)                 the viser scene nodes and the drawing

The panels (legcap.dashboard.panels) see the dashboard only as a
`legcap.dashboard.panel_state.PanelState`.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import viser

from legcap.config import SEGMENTS
from legcap.dashboard.access import OPERATOR, VIEWER, Tokens
from legcap.dashboard.callbacks import ClientPanel
from legcap.dashboard.context import DashboardContext
from legcap.dashboard.guided_calibration import GuidedCalibration
from legcap.dashboard.panels import build_panel, refresh_charts, refresh_text, sync_controls
from legcap.dashboard.parameters import Parameters
from legcap.dashboard.reports import ReportPages
from legcap.dashboard.scene import Scene
from legcap.dashboard.sessions_panel import SessionBrowser
from legcap.dashboard.source_controls import SourceControls
from legcap.dashboard.traces import TRACE_CAPACITY_S, TraceWindow
from legcap.dashboard.upstream_gate import claimed_role
from legcap.kinematics import joint_positions
from legcap.pipeline import BoundedHandover, Pipeline, PipelineFrame
from legcap.statistics import RunningStatistics
from legcap.types import Array

log = logging.getLogger("legcap.dashboard")
#: viser warns when a message is queued for a browser that has just gone; a panel being built
#: for a browser that closed at once is ordinary, and the rest of the panel is simply dropped.
CLOSED_CONNECTION_WARNING = r"Queued a \w+ on a closed connection"


class Dashboard:
    """Sink + viser scene + per-client panels for one pipeline (a `PanelState` for the panels)."""

    def __init__(
        self,
        server: viser.ViserServer,
        pipeline: Pipeline,
        loop: asyncio.AbstractEventLoop,
        context: DashboardContext,
    ) -> None:
        self.server, self.loop = server, loop
        self.frames_shown = 0
        self.messages: list[str] = []  # the last refusals/clamps shown to operators
        self.panels: dict[int, ClientPanel] = {}
        self._panels_lock = threading.Lock()
        self.handover: BoundedHandover | None = None  # this sink's inbox in the pipeline
        self.tokens: Tokens | None = None  # set by the server: roles come through its proxy
        self.rates = np.full(len(SEGMENTS), np.nan)
        self._rate_state: tuple[float, Array] | None = None  # (time, counts) of the last call
        self.frame: PipelineFrame | None = None
        self._redraw_lock = threading.Lock()
        self.parameters = Parameters(self._say, self._sync_controls, self.redraw)
        self.sources = SourceControls(
            loop, say=self._say, changed=self._sync_controls,
            config=self.parameters.current_config, seeked=lambda: self.traces.clear(),
            time_s=lambda: self.frame.time_s if self.frame is not None else 0.0,
        )  # fmt: skip
        self.calibration = GuidedCalibration()
        self.sessions = SessionBrowser(lambda: self.ctx)
        self.reports = ReportPages(lambda: self.ctx)
        self.scene = Scene(server, context.reference is not None)
        self._stop = threading.Event()
        self.attach(pipeline, context)
        warnings.filterwarnings("ignore", CLOSED_CONNECTION_WARNING, UserWarning)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        self._thread = threading.Thread(target=self._refresh_loop, name="legcap-dashboard")
        self._thread.daemon = True
        self._thread.start()

    def attach(self, pipeline: Pipeline, context: DashboardContext) -> None:
        """Show `pipeline` (a first one, or another recording opened from the Session panel):
        its sink is added here, parameters start from its configuration, panels are rebuilt."""
        self.pipeline, self.ctx = pipeline, context
        self.rate_hz = pipeline.config.rate_hz
        self.frame = None
        self.sources.attach(pipeline, context)
        self.parameters.attach(pipeline, context)
        self.traces = TraceWindow(int(TRACE_CAPACITY_S * self.rate_hz))
        self.handover = pipeline.add_sink(self.on_frame)
        self.scene.show_reference(context.reference is not None)
        for panel in self._panel_list():
            panel.client.gui.reset()
            panel.handles.clear()
            build_panel(self, panel)

    @property
    def open_request(self) -> Path | None:
        """A recording the operator asked to open next (the runner replays it)."""
        return self.sources.open_request

    @property
    def statistics(self) -> RunningStatistics:
        return self.pipeline.statistics

    # -- the sink (pipeline loop) ---------------------------------------------------------------
    def on_frame(self, frame: PipelineFrame) -> None:
        """Every frame goes into the traces; the scene is drawn for the newest of a burst."""
        self.frame = frame
        ref = self._reference_at(frame)
        self.traces.append(frame, ref)
        self.calibration.feed(frame)
        if self.handover is None or self.handover.queue.empty():
            body = self.parameters.body
            self.scene.draw(
                frame.positions_filtered, frame.positions_raw, frame.q_filtered, ref, body
            )
            self.frames_shown += 1

    def _reference_tick(self, frame: PipelineFrame) -> int | None:
        s = self.parameters.scores
        if s is None:
            return None
        period_us = s.period_s * 1e6
        k = round((frame.time_us - s.t0_us) / period_us) % max(1, s.n_ticks)  # loops repeat
        return int(k)

    def _reference_at(self, frame: PipelineFrame) -> Array | None:
        k = self._reference_tick(frame)
        s = self.parameters.scores
        return None if k is None or s is None else s.reference_at(k)

    @property
    def affected_side(self) -> str:
        return self.sources.affected_side

    def playhead_tick(self) -> int | None:
        return None if self.frame is None else self._reference_tick(self.frame)

    # -- the scene ------------------------------------------------------------------------------
    def redraw(self) -> None:
        """Draw the last frame again with the current body model (e.g. while paused)."""
        # Two browser changes may redraw at once (viser's pool): one at a time, each with the
        # body model current when it starts, so that the last one drawn shows the last change.
        with self._redraw_lock:
            f, body = self.frame, self.parameters.body
            if f is None:
                return
            p_f = joint_positions(f.q_filtered, body)
            p_r = joint_positions(f.q_raw, body)
            self.frame = replace(f, positions_filtered=p_f, positions_raw=p_r, body=body)
            self.scene.draw(p_f, p_r, f.q_filtered, self._reference_at(f), body)

    def shown(self, part: str) -> bool:
        return self.scene.shown(part)

    def show(self, part: str, visible: bool) -> None:
        self.scene.show(part, visible)
        self.redraw()

    # -- actions that need more than one concern ------------------------------------------------
    def apply_calibration(self) -> str:
        recording = self.pipeline.recorder is not None
        return self.calibration.apply(self.pipeline.set_calibration, recording)

    def _say(self, message: str | None) -> None:
        if message:
            log.warning("dashboard: %s", message)
            self.messages = [*self.messages[-4:], message]

    # -- clients --------------------------------------------------------------------------------
    def _role_of(self, client: viser.ClientHandle) -> str:
        """The role the access proxy said with its key (legcap.dashboard.upstream_gate); any
        other connection is a viewer."""
        if self.tokens is None:
            return VIEWER
        role = claimed_role(self.server, client.client_id, self.tokens.upstream)
        return OPERATOR if role == OPERATOR else VIEWER

    def _on_connect(self, client: viser.ClientHandle) -> None:
        panel = ClientPanel(client, self._role_of(client))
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
            self.calibration.tick()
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

    def sample_rates(self) -> Array:
        """Samples/s per sensor since the previous call (from the pipeline's counters)."""
        f, now = self.frame, time.monotonic()
        received = np.array([c.received for c in f.health], float) if f else np.zeros(5)
        prev_t, prev = self._rate_state or (now, received)
        self._rate_state = (now, received)
        dt = now - prev_t
        return (received - prev) / dt if dt > 0 else np.full(5, np.nan)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.parameters.close()
        self.sources.close()
        self.sessions.close()
