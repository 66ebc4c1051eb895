"""What the panels read and which actions they call: the dashboard as its panels see it.

`legcap.dashboard.view.Dashboard` is one; the panels (legcap.dashboard.panels) know only this,
never the dashboard's scene, threads or clients.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

from legcap.dashboard.context import DashboardContext
from legcap.dashboard.guided_calibration import GuidedCalibration
from legcap.dashboard.parameters import Parameters
from legcap.dashboard.source_controls import SourceControls
from legcap.dashboard.traces import TraceWindow
from legcap.pipeline import PipelineFrame
from legcap.statistics import RunningStatistics
from legcap.types import Array

if TYPE_CHECKING:  # the Sessions panel's module imports this one
    from legcap.dashboard.reports import ReportPages
    from legcap.dashboard.sessions_panel import SessionBrowser


class PanelState(Protocol):
    """The shown pipeline's state and the operator's actions on it (any thread)."""

    @property
    def ctx(self) -> DashboardContext: ...

    @property
    def rate_hz(self) -> float: ...

    @property
    def parameters(self) -> Parameters:
        """Body lengths, noises, saving, tuning, whole-session scores."""
        ...

    @property
    def sources(self) -> SourceControls:
        """Replay, live-sensor and recording actions."""
        ...

    @property
    def calibration(self) -> GuidedCalibration:
        """The guided calibration (its `status`, `start`)."""
        ...

    @property
    def traces(self) -> TraceWindow: ...

    @property
    def sessions(self) -> SessionBrowser:
        """The data folder's session index (Sessions panel)."""
        ...

    @property
    def reports(self) -> ReportPages:
        """The sessions' reports (built, kept, served behind the token)."""
        ...

    @property
    def frame(self) -> PipelineFrame | None:
        """The newest frame shown, None before the first."""
        ...

    @property
    def messages(self) -> Sequence[str]:
        """The last refused or clamped values."""
        ...

    @property
    def rates(self) -> Array:
        """Samples/s per sensor `(5,)` over the last second."""
        ...

    @property
    def statistics(self) -> RunningStatistics:
        """The pipeline's running statistics (no reference needed)."""
        ...

    @property
    def affected_side(self) -> str:
        """The subject's affected side ("left", "right", "both") from the recording in progress
        or the replayed session's subject; "" when unknown."""
        ...

    def playhead_tick(self) -> int | None:
        """The reference's tick at the newest frame (None without scores or frames)."""
        ...

    def apply_calibration(self) -> str:
        """Hand the guided calibration's result to the pipeline."""
        ...

    def shown(self, part: str) -> bool:
        """Whether a scene part ("axes", "raw") is visible."""
        ...

    def show(self, part: str, visible: bool) -> None:
        """Show or hide a scene part ("axes", "raw") and draw the last frame again."""
        ...
