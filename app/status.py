"""The stream's terminal output: a status line a second while it runs, and at the end a summary
of the pipeline's counters and (live) of each sensor's health. Text from outside (a path, a
device's answers) goes through `legcap.escaping.terminal`."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING, TextIO

import numpy as np

from legcap.config import SEGMENTS
from legcap.escaping import terminal

if TYPE_CHECKING:  # bleak and the data path: only the types are needed here
    from legcap.ble.acquisition import SensorHealth
    from legcap.pipeline import Pipeline, PipelineFrame


class TerminalStatus:
    """A pipeline sink printing the playhead, knee/hip flexion and per-sensor loss (degrees on
    screen) at most every `every_s` seconds, unless `quiet`."""

    def __init__(self, *, quiet: bool = False, stream: TextIO | None = None, every_s: float = 1.0):
        self.quiet, self.stream, self.every_s = quiet, stream or sys.stderr, every_s
        self._last = -np.inf
        self.last_frame: PipelineFrame | None = None

    def __call__(self, frame: PipelineFrame) -> None:
        self.last_frame = frame
        now = time.monotonic()
        if self.quiet or now - self._last < self.every_s:
            return
        self._last = now
        a = {k: np.degrees(v) for k, v in frame.angles.items()}
        loss = " ".join(
            f"{seg}:{100 * c.missing / max(1, c.missing + c.received - c.late - c.duplicates):.0f}%"
            for seg, c in zip(SEGMENTS, frame.health, strict=True)
        )
        print(
            f"t = {frame.time_s:7.2f} s  knee L {a['knee_flexion_left']:6.1f}° R "
            f"{a['knee_flexion_right']:6.1f}°  hip L {a['hip_flexion_left']:6.1f}° R "
            f"{a['hip_flexion_right']:6.1f}°  missing {loss}",
            file=self.stream,
            flush=True,
        )

    def summary(self, pipeline: Pipeline) -> str:
        """Frames and samples, each sensor's counters, dropped display frames, the recording."""
        lines = [
            f"{pipeline.frames} frames from {pipeline.samples} samples "
            f"({pipeline.frames / pipeline.config.rate_hz:.1f} s of stream)",
            f"{'sensor':<12} {'received':>9} {'missing':>8} {'late':>5} {'dupl.':>5} {'out of order':>12}",
        ]
        for seg, c in zip(SEGMENTS, pipeline.aligner.counters, strict=True):
            lines.append(
                f"{seg:<12} {c.received:>9} {c.missing:>8} {c.late:>5} {c.duplicates:>5} {c.out_of_order:>12}"
            )
        dropped = sum(h.dropped for h in pipeline.handovers)
        if dropped:
            lines.append(f"display frames dropped (slow sink): {dropped}")
        if pipeline.recorder is not None:
            lines.append(
                f"recorded {sum(pipeline.recorder.rows_written)} samples to "
                f"{terminal(pipeline.recorder.path)}"
            )
        for failed in pipeline.failed_recordings:
            lines.append(
                f"recorded {sum(failed.rows_written)} samples, then {failed.failure_message}"
            )
        return "\n".join(lines)


def health_table(health: Iterable[SensorHealth]) -> str:
    """One line per live sensor: address, connections, rejected notifications, battery, clock
    and how its notifications arrive (what a device or the configuration says, escaped)."""
    lines = []
    for h in health:
        battery = "?" if h.battery_percent is None else h.battery_percent
        lines.append(
            f"{h.segment:<12} {terminal(h.address or 'not found'):<18} connects {h.connects}, "
            f"rejected notifications {h.rejected}, battery {terminal(battery)} %, "
            f"clock {terminal(h.clock)}, clock slips {h.clock_slips}, "
            f"notify {terminal(h.notify or '-')}"
        )
    return "\n".join(lines)
