"""The guided session as the therapist sees it, without viser: which step is current and what
each step says ("what to do now", "what it found").

    sensors → calibrate (stand still, then move) → record → finish

The calibration itself is legcap.dashboard.guided_calibration's state machine; this module reads
it, the live sensors' health (legcap.ble.acquisition.SensorHealth) and the recording's state, and
puts them into words a clinician reads: anatomical names ("left thigh strap 21° from the
segment"), degrees, seconds. Every text is markdown for legcap.dashboard.guided_panel, and
every string in it that comes from a file, a device or a browser is escaped here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from legcap import escaping
from legcap import quaternion as quat
from legcap.calibration import MAX_AXIS_SE_DEG, Calibration
from legcap.config import SEGMENTS, SIDES
from legcap.names import SEGMENT_NAMES, in_words
from legcap.session_index import SessionEntry

if TYPE_CHECKING:  # guided_calibration keeps the finished summary: no cycle at run time
    from legcap.dashboard.guided_calibration import GuidedCalibration

#: The steps in order and their titles (the panel's folders).
STEPS = ("sensors", "calibrate", "record", "finish")
TITLES = {
    "sensors": "1. Sensors",
    "calibrate": "2. Stand still, then move",
    "record": "3. Record",
    "finish": "4. Finish",
}
#: A strap turned further than this from its segment is flagged (°): a DOT put on sideways or
#: upside down, or a pose that was not the standing pose.
STRAP_WARN_DEG = 60.0
#: A knee axis less certain than this is flagged (°): half the refusal limit of legcap.calibration.
AXIS_WARN_DEG = 0.5 * MAX_AXIS_SE_DEG


#: How a replay that ended plays again (the Recording control beside the source's line).
REPLAY_AGAIN = "to play it again: Recording, then Open this recording"


class SensorHealthLike(Protocol):
    """What the Sensors step reads of one live sensor (legcap.ble.acquisition.SensorHealth)."""

    @property
    def segment(self) -> str: ...
    @property
    def address(self) -> str | None: ...
    @property
    def connected(self) -> bool: ...
    @property
    def battery_percent(self) -> int | None: ...


@dataclass(frozen=True)
class GuidedInputs:
    """The state the steps are read from. `live`: the live sensors' health (None on a replay);
    `recording`: the folder being recorded to (None when not recording); `finished`: the summary
    of the recording that stopped last in this run (None before); `progress`: the subject's
    progress line (`progress_line`)."""

    calibration: GuidedCalibration
    live: Sequence[SensorHealthLike] | None
    recording: str | None
    finished: SessionEntry | None
    progress: str = ""
    pending: bool = False  # a stopped recording is being summarised
    record_problem: str = ""  # why the last Start recording was refused (plain text)


def current_step(s: GuidedInputs) -> str:
    """The step to do now (one of STEPS)."""
    cal = s.calibration
    if cal.phase != "idle":
        return "calibrate"
    if s.recording is not None:
        return "record"
    if s.finished is not None or s.pending:
        return "finish"
    if s.live is not None and missing(s.live) and not cal.applied:
        return "sensors"
    return "record" if cal.applied else "calibrate"


def missing(live: Sequence[SensorHealthLike]) -> list[str]:
    """The segments (SEGMENTS order) whose DOT is not connected."""
    connected = {h.segment for h in live if h.connected}
    return [seg for seg in SEGMENTS if seg not in connected]


def sensors_text(live: Sequence[SensorHealthLike] | None) -> str:
    """The Sensors step: each segment's DOT, battery and signal, and which are missing."""
    if live is None:
        return (
            "**Found:** a replay: the sensors are the recording's. On live sensors this step "
            "shows each DOT, its battery and signal."
        )
    lines = ["| Segment | DOT | Connected | Battery | Signal |", "|---|---|---|---|---|"]
    for h in live:
        battery = "?" if h.battery_percent is None else f"{h.battery_percent} %"
        rssi = getattr(h, "rssi_dbm", None)  # the BLE layer reports it where it can
        signal = "–" if rssi is None else f"{rssi} dBm"
        lines.append(
            f"| {SEGMENT_NAMES.get(h.segment, h.segment)} | {escaping.markdown(h.address or '–')} | "
            f"{'yes' if h.connected else '**no**'} | {battery} | {signal} |"
        )
    gone = missing(live)
    found = (
        f"**Missing:** {', '.join(SEGMENT_NAMES[s] for s in gone)}."
        if gone
        else "**Found:** all five DOTs."
    )
    return found + "\n\n" + "\n".join(lines)


def strap_angles_deg(result: Calibration) -> dict[str, float]:
    """Each strap's turn from its segment (°), SEGMENTS order."""
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    return {
        seg: float(np.degrees(quat.angle_between(result.mounting[j], identity)))
        for j, seg in enumerate(SEGMENTS)
    }


def calibration_words(result: Calibration) -> list[str]:
    """The calibration's result as sentences: each strap's angle off its segment, the heading
    turns, where forward came from, and warnings (each starting with "⚠") when something looks
    implausible."""
    angles = strap_angles_deg(result)
    lines = [
        "Straps: "
        + "; ".join(
            f"{SEGMENT_NAMES[s]} strap {a:.0f}° from the segment" for s, a in angles.items()
        )
        + "."
    ]
    turned = [
        f"{SEGMENT_NAMES[seg]} {math.degrees(float(result.heading[j])):+.0f}°"
        for j, seg in enumerate(SEGMENTS)
        if abs(float(result.heading[j])) > 1e-9
    ]
    lines.append(
        "Headings turned: " + ", ".join(turned) + "."
        if turned
        else "Headings: the sensors share one heading (no turn needed)."
    )
    lines.append(f"Forward taken from {result.forward_from}.")
    if result.functional_motion:
        lines.append(
            f"Motion seen: {result.functional_motion}"
            + (f", knee axes within ±{result.axis_se_deg:.1f}°." if result.axis_se_deg else ".")
        )
    lines += [f"⚠ {w}" for w in warnings(result, angles)]
    return lines


def warnings(result: Calibration, angles: dict[str, float] | None = None) -> list[str]:
    """What looks implausible in a calibration, one sentence each."""
    angles = angles or strap_angles_deg(result)
    out = [
        f"The {SEGMENT_NAMES[s]} strap sits {a:.0f}° off its segment (more than "
        f"{STRAP_WARN_DEG:.0f}°): check that the DOT is on the right segment and the right way up."
        for s, a in angles.items()
        if a > STRAP_WARN_DEG
    ]
    if result.axis_se_deg is not None and result.axis_se_deg > AXIS_WARN_DEG:
        out.append(
            f"The knees' hinge axes are uncertain by {result.axis_se_deg:.1f}° (good bouts give "
            f"under {AXIS_WARN_DEG:.1f}°): move longer or bend the knees more, and repeat."
        )
    if result.warning:
        out.append(result.warning[0].upper() + result.warning[1:] + ".")
    return out


def calibrate_text(cal: GuidedCalibration) -> tuple[str, str]:
    """The calibrate step's "what to do now" and "what it found"."""
    if cal.phase.startswith("countdown-"):  # the countdown's own words
        now = escaping.markdown(in_words(cal.status))
    elif cal.phase in ("standing", "functional"):
        now = f"{escaping.markdown(in_words(cal.status))} ({100 * cal.progress():.0f} % recorded)"
    elif cal.applied:
        now = "Calibrated. Go on to Record (or calibrate again)."
    elif cal.result is not None and cal.functional is None:
        now = (
            f"Now press Move and pedal (or bend and straighten the knees) for "
            f"{cal.timing[2]:.0f} s; or Apply to use the standing pose alone."
        )
    elif cal.result is not None:
        now = "Check the result below, then press Apply."
    else:
        now = "Subject standing, legs straight, facing forward: press Stand still."
    found = (
        escaping.markdown(in_words(cal.status))
        if cal.phase == "idle" and cal.result is None
        else ""
    )
    if cal.result is not None:
        found = "  \n".join(calibration_words(cal.result))
    return now, found


def record_text(s: GuidedInputs, sessions_dir: Path) -> str:
    """The record step: whether it records and where it is saved."""
    if s.recording is not None:
        return f"Recording to {escaping.markdown(s.recording)}. Add markers as you go; press Stop when done."
    refused = (
        f"**✗ Not started:** {escaping.markdown(s.record_problem)}  \n" if s.record_problem else ""
    )
    return (
        f"{refused}Enter the subject's pseudonym, affected side and notes, then Start. Saved "
        f"under {escaping.markdown(str(sessions_dir))}."
    )


def finish_text(summary: SessionEntry | None, progress: str = "", pending: bool = False) -> str:
    """The finish step: the session's summary (duration, cadence and knee ROM when pedalling)
    and the subject's progress line; `pending` while the stopped recording is being summarised."""
    if summary is None:
        return "Summarising the recording …" if pending else "Nothing recorded yet in this run."
    if summary.problem:
        return f"{escaping.markdown(summary.name)}: {escaping.markdown(summary.problem)}"
    parts = [f"{escaping.markdown(summary.name)}: {summary.duration_s:.0f} s"]
    if math.isfinite(summary.cadence_rpm):
        parts.append(f"pedalling at {summary.cadence_rpm:.0f} rpm")
    roms = [
        f"{side} knee flexion ROM {math.degrees(summary.knee_rom_rad[side]):.0f}°"
        for side in SIDES
        if math.isfinite(summary.knee_rom_rad.get(side, math.nan))
    ]
    text = "; ".join(parts + roms) + "."
    return text + (f"  \n{progress}" if progress else "")


def step_texts(s: GuidedInputs, sessions_dir: Path) -> dict[str, tuple[str, str]]:
    """Every step's ("what to do now", "what it found"), markdown; `s.progress` is markdown
    already (legcap.dashboard.guided_panel escapes it)."""
    now, found = calibrate_text(s.calibration)
    sensors_now = (
        "Check that every DOT is found and charged; Identify blinks one; a swap moves it to "
        "another segment; Heading reset before calibrating."
        if s.live is not None
        else "Nothing to do on a replay."
    )
    return {
        "sensors": (sensors_now, sensors_text(s.live)),
        "calibrate": (now, found),
        "record": (record_text(s, sessions_dir), ""),
        "finish": (
            "Open the report, or record another session." if s.finished else "Record first.",
            finish_text(s.finished, s.progress, s.pending),
        ),
    }


def progress_line(subject: str, points: Sequence[SessionEntry]) -> str:
    """A short markdown line on `subject`'s progress over their sessions `points` (oldest first,
    legcap.progress.subject_progress): the mean knee flexion ROM of each."""
    if not subject:
        return ""
    roms = [
        math.degrees(float(np.nanmean(list(p.knee_rom_rad.values()) or [math.nan]))) for p in points
    ]
    shown = [f"{r:.0f}°" for r in roms if math.isfinite(r)]
    who = escaping.markdown(subject)
    if not shown:
        return f"Progress of {who}: {len(points)} session(s), no knee ROM yet."
    return (
        f"Progress of {who}: {len(points)} session(s); mean knee flexion ROM "
        + " → ".join(shown[-6:])
        + "."
    )
