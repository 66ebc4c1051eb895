"""What a dashboard shows besides frames: where they come from and what can be done with them."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from legcap.ble.acquisition import SensorHealth
from legcap.datafolder import DataFolder
from legcap.formats.dotcsv import SensorRecording
from legcap.formats.session import Reference
from legcap.sources.replay import ReplaySource


class LiveSensors(Protocol):
    """What the dashboard calls on live sensors (legcap.ble.acquisition.DotSource)."""

    @property
    def health(self) -> Sequence[SensorHealth]:
        """One entry per segment, in SEGMENTS order."""
        ...

    @property
    def scanner(self) -> Any:
        """The scanner `legcap.ble.acquisition.scan` takes (None: bleak's)."""
        ...

    def mapping(self) -> dict[str, str]:
        """segment → address of the connected DOTs."""
        ...

    def reassign(self, segment: str, address: str) -> None:
        """Put the DOT at `address` on `segment` (a swap); call on the pipeline's loop."""
        ...

    async def identify(self, segment: str) -> None:
        """Blink the LED of the DOT on `segment`."""
        ...

    async def heading_reset(self) -> None:
        """The DOTs' own heading reset, on every connected sensor."""
        ...


@dataclass
class DashboardContext:
    """What the dashboard shows besides frames: where they come from and what can be done."""

    title: str
    replay: ReplaySource | None = None
    recordings: dict[str, SensorRecording] | None = None
    reference: Reference | None = None
    data: DataFolder = field(default_factory=DataFolder.choose)  # recordings, saved configs
    session_path: Path | None = None  # the replayed session
    recordings_dir: Path | None = None  # replays: sessions that can be opened from the panel
    live: LiveSensors | None = None  # live: the DotSource (health, identify, reassign, mapping)
    affected_side: str = ""  # the replayed session's subject's ("left", "right", "both", "")
    loss_alert_percent: float = 5.0
    low_battery_percent: float = 15.0
