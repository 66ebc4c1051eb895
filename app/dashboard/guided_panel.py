"""The "Guided session" panel of one browser (viser GUI): four folders, one per step of
legcap.dashboard.guided_session, the current one marked and expanded.

1. Sensors: each segment's DOT, battery, signal, the missing ones; identify, swap, scan, heading
   reset (live sensors only; on a replay the sensors are the recording's).
2. Stand still, then move: the guided calibration's buttons, countdown, progress and result.
3. Record: subject pseudonym, affected side, notes; start, stop, markers; where it is saved.
4. Finish: the summary of the session just recorded, a link to its report (served by the
   dashboard at `reports/<folder name>`), the subject's progress.

Every callback goes through legcap.dashboard.callbacks' `acting` (a viewer changes nothing).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from urllib.parse import quote

from legcap.config import SEGMENTS
from legcap.dashboard.access import OPERATOR
from legcap.dashboard.callbacks import ClientPanel, Event, acting, notify, notifying
from legcap.dashboard.guided_calibration import GuidedCalibration
from legcap.dashboard.guided_session import (
    REPLAY_AGAIN,
    STEPS,
    TITLES,
    GuidedInputs,
    current_step,
    progress_line,
    step_texts,
)
from legcap.dashboard.panel_state import PanelState
from legcap.dashboard.sessions_panel import reload
from legcap.errors import UserError
from legcap.names import SEGMENT_NAMES
from legcap.progress import subject_progress
from legcap.session_index import SessionEntry, SessionIndex
from legcap.session_summary import summarise


def build_guided_session(d: PanelState, p: ClientPanel, viewer: bool) -> None:
    """The four steps' folders, their controls and texts (`refresh_guided` fills the texts)."""
    gui, h = p.client.gui, p.handles
    h["guided_now"] = gui.add_markdown("")
    for step in STEPS:
        # all open: viser does not reopen a folder the user has not opened (expand_by_default
        # is read once), and a therapist must not have to hunt for the step marked now
        folder = gui.add_folder(TITLES[step], expand_by_default=True)
        h[f"guided_folder_{step}"] = folder
        with folder:
            h[f"guided_{step}_now"] = gui.add_markdown("")
            {"sensors": _sensors, "calibrate": _calibrate, "record": _record, "finish": _finish}[
                step
            ](d, p, viewer)
            h[f"guided_{step}_found"] = gui.add_markdown("")
    refresh_guided(d, p)


def _sensors(d: PanelState, p: ClientPanel, viewer: bool) -> None:
    """Which DOT is on which segment (choosing swaps two sensors), identify by blinking, scan,
    heading reset: live sensors only."""
    if d.ctx.live is None:
        return
    gui, h, src = p.client.gui, p.handles, d.sources
    mapping = d.ctx.live.mapping()
    addresses = tuple(sorted(mapping.values())) or ("none connected",)

    def reassign(segment: str) -> Callable[[Event], None]:
        def handler(e: Event) -> None:
            notify(e, "Sensor", lambda: src.reassign(segment, e.target.value))

        return handler

    for seg in SEGMENTS:
        pick = gui.add_dropdown(
            SEGMENT_NAMES[seg], addresses, initial_value=mapping.get(seg, addresses[0]),
            disabled=viewer, hint="choosing another DOT swaps the two sensors",
        )  # fmt: skip
        pick.on_update(acting(p, reassign(seg)))
        blink = gui.add_button(f"Identify {SEGMENT_NAMES[seg]}", disabled=viewer)
        blink.on_click(notifying(p, "Identify", functools.partial(src.identify, seg)))
        h[f"sensor_{seg}"] = pick
    scan = gui.add_button("Scan for DOTs nearby", disabled=viewer)
    scan.on_click(notifying(p, "Scan", src.scan))
    reset = gui.add_button("Heading reset (all DOTs)", disabled=viewer,
                           hint="gives every sensor one heading; do it before calibrating")  # fmt: skip
    reset.on_click(notifying(p, "Heading reset", src.heading_reset))
    gui.add_markdown("Save the mapping with *Save current values* (Filter & signals).")


def _calibrate(d: PanelState, p: ClientPanel, viewer: bool) -> None:
    gui, cal = p.client.gui, d.calibration
    for label, step in (
        (f"Stand still ({cal.timing[1]:.0f} s)", "standing"),
        (f"Move: pedal, walk or extend the knees ({cal.timing[2]:.0f} s)", "functional"),
    ):
        b = gui.add_button(label, disabled=viewer)
        b.on_click(notifying(p, "Calibration", functools.partial(_start_step, d, step)))
    apply = gui.add_button("Apply calibration", disabled=viewer)
    apply.on_click(notifying(p, "Calibration", d.apply_calibration))


def _start_step(d: PanelState, step: str) -> str:
    """Begin a calibration step, unless a replay would feed it nothing (issue 15 trial: the
    countdown ran and failed with "0 frames" on a replay that had ended)."""
    replay = d.ctx.replay
    if replay is not None and replay.ended:  # a paused one may be played during the countdown
        raise UserError(f"calibration: the replay has ended; {REPLAY_AGAIN}")
    return d.calibration.start(step)


def _record(d: PanelState, p: ClientPanel, viewer: bool) -> None:
    gui, src, cal = p.client.gui, d.sources, d.calibration
    name = gui.add_text("Session name", "", disabled=viewer, hint="empty: a time stamp")
    subject = gui.add_text("Subject ID (pseudonym)", "", disabled=viewer,
                           hint="a pseudonym, never the patient's name")  # fmt: skip
    side = gui.add_dropdown("Affected side", ("none", "left", "right", "both"), disabled=viewer)
    notes = gui.add_text("Notes", "", disabled=viewer)
    start = gui.add_button("Start recording", disabled=viewer)
    stop = gui.add_button("Stop recording", disabled=viewer)
    marker_text = gui.add_text("Marker", "", disabled=viewer)
    marker = gui.add_button("Add marker", disabled=viewer)

    def record() -> str:
        details = {"id": subject.value, "affected_side": side.value, "notes": notes.value}
        try:
            path = src.start_recording(name.value, details)
        except UserError as exc:  # stays on the step until the next Start, beside the notice
            cal.record_problem = str(exc)
            raise
        cal.finished, cal.subject, cal.record_problem = None, str(subject.value).strip(), ""
        return path

    def finish() -> str:
        path = src.stop_recording()
        if path is None:
            raise UserError("stop: not recording")
        cal.finished, cal.progress_text, cal.summarising = None, "", True
        d.sessions.submit(functools.partial(_summarise, cal, Path(path)))
        if "sessions_status" in p.handles:  # then this operator's Sessions tab lists it
            reload(d, p, refresh=False)
        return path

    def mark() -> str:
        src.add_marker(marker_text.value)
        return str(marker_text.value) or "marker"

    start.on_click(notifying(p, "Recording", record))
    stop.on_click(notifying(p, "Recording stopped", finish))
    marker.on_click(notifying(p, "Marker", mark))


def _summarise(cal: GuidedCalibration, path: Path, index: SessionIndex) -> None:
    """The Finish step's summary of the session recorded at `path`, through the data folder's
    session index (so the Sessions tab lists it too), and the subject's progress after it; runs
    on the session browser's worker thread."""
    try:
        entry = index.update(path)
    except UserError:  # not a folder of the data folder's sessions/: summarised on its own
        entry = summarise(path)
    if cal.subject:
        cal.progress_text = progress_line(cal.subject, subject_progress(index, cal.subject))
    cal.finished, cal.summarising = entry, False


def _finish(d: PanelState, p: ClientPanel, viewer: bool) -> None:
    p.handles["guided_report"] = p.client.gui.add_markdown("")


def report_link(name: str) -> str:
    """A markdown link to the report of the session folder `name` (a relative URL, the name
    percent-encoded so that it cannot break out of the link)."""
    return f"[Open the report of this session](reports/{quote(name, safe='')})"


def finish_link(finished: SessionEntry | None, role: str) -> str:
    """The Finish step's link to the new session's report: operators only (a viewer may open
    the replayed session's report alone, so the link would be dead for them)."""
    if role != OPERATOR or finished is None or finished.problem:
        return ""
    return report_link(finished.name)


def refresh_guided(d: PanelState, p: ClientPanel) -> None:
    """The steps' texts, and the current step marked (called from panels.refresh_text)."""
    h, cal = p.handles, d.calibration
    recording, _failures = d.sources.recording_status()
    inputs = GuidedInputs(
        calibration=cal,
        live=d.ctx.live.health if d.ctx.live is not None else None,
        recording=recording,
        finished=cal.finished,
        progress=cal.progress_text,
        pending=cal.summarising,
        record_problem=cal.record_problem,
    )
    now = current_step(inputs)
    texts = step_texts(inputs, d.ctx.data.sessions)
    for step in STEPS:
        folder = h[f"guided_folder_{step}"]
        label = ("▶ " if step == now else "") + TITLES[step] + (" (now)" if step == now else "")
        if folder.label != label:
            folder.label = label
        what, found = texts[step]
        h[f"guided_{step}_now"].content = f"**Now:** {what}" if step == now else what
        h[f"guided_{step}_found"].content = found
    h["guided_now"].content = f"**{TITLES[now]}** — {texts[now][0]}"
    finished = cal.finished
    h["guided_report"].content = finish_link(finished, p.role)
