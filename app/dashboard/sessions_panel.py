"""The Sessions tab (operators only): the data folder's sessions, a subject's progress, and the
actions on one session (open it in the replay, open or rebuild its report).

The list comes from the session index (legcap.session_index, `<data folder>/index.sqlite`),
rechecked against the folders' modification times when the tab is built and by "Refresh list".
Every index call runs on the `SessionBrowser`'s one worker thread, never on viser's callback
threads or the pipeline's loop: summarising a changed session takes seconds and the stream must
not wait for it (and one thread keeps the SQLite connection in the thread that made it).
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TYPE_CHECKING, Any
from urllib.parse import quote

import numpy as np
from viser.uplot import Series

from legcap import escaping
from legcap.config import SIDES
from legcap.dashboard.callbacks import ClientPanel, Event, acting, notify, notifying
from legcap.dashboard.context import DashboardContext
from legcap.dashboard.panel_state import PanelState
from legcap.dashboard.reports import PREFIX
from legcap.progress import UNCALIBRATED_NOTE, mixed, subject_progress
from legcap.session_index import SessionEntry, SessionIndex

if TYPE_CHECKING:
    from legcap.types import Array

log = logging.getLogger("legcap.dashboard")

ALL = "all subjects"
NONE = "(no session)"
STATES = {
    "ok": "usable",
    "broken": "broken",
    "recording": "recording",
    "interrupted": "interrupted",
}


class SessionBrowser:
    """The session index of the dashboard's data folder, used from one worker thread."""

    def __init__(self, context: Callable[[], DashboardContext]) -> None:
        self._context = context
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="legcap-sessions")
        self._index: SessionIndex | None = None

    @property
    def index(self) -> SessionIndex:
        """The index (made on first use, on the worker thread: call only from `submit`'s jobs)."""
        if self._index is None:
            self._index = SessionIndex(self._context().data.root)
        return self._index

    def submit(self, job: Callable[[SessionIndex], object]) -> Future[object]:
        """Run `job(index)` on the worker thread; a failure is logged in one line."""

        def run() -> object:
            try:
                return job(self.index)
            except Exception as exc:  # a panel's refresh must not end the worker
                log.warning("dashboard: session list: %s: %s", type(exc).__name__, exc)
                return None

        try:
            return self._pool.submit(run)
        except RuntimeError:  # closed: a browser's panel still being built as the dashboard ends
            done: Future[object] = Future()
            done.set_result(None)
            return done

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


def _fmt(v: float, digits: int = 0) -> str:
    return "–" if not math.isfinite(v) else f"{v:.{digits}f}"


def _deg(v: float) -> str:
    return _fmt(math.degrees(v)) if math.isfinite(v) else "–"


def _date(iso: str) -> str:
    """An ISO 8601 time as "2026-12-17 13:05" (UTC, said in the column's head)."""
    return iso[:16].replace("T", " ") if iso else "–"


#: Longer names are cut in the table (with "…") so that every column stays on the panel.
SHOWN_NAME_CHARS, SHOWN_PROBLEM_CHARS = 24, 80


def _cut(text: str, n: int) -> str:
    return escaping.markdown(text if len(text) <= n else text[: n - 1] + "…")


def sessions_table(entries: list[SessionEntry]) -> str:
    """The markdown table of `entries` (every value from a folder escaped; long names cut)."""
    if not entries:
        return "*No sessions in the data folder yet.*"
    lines = [
        "| Session | Subject | Date (UTC) | Length (s) | Calibrated | Cadence (rpm) "
        "| Knee ROM left / right (°) | State |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for e in entries:
        state = escaping.markdown(STATES.get(e.state, e.state))
        if e.problem:  # the folder is in the row already: its path is left out of the reason
            problem = e.problem.replace(f"{e.path}/", "").replace(str(e.path), "")
            state = f"**{state}**: {_cut(problem, SHOWN_PROBLEM_CHARS)}"
        lines.append(
            f"| {_cut(e.name, SHOWN_NAME_CHARS)} | {_cut(e.subject, SHOWN_NAME_CHARS) or '–'} "
            f"| {escaping.markdown(_date(e.started))} | {_fmt(e.duration_s)} "
            f"| {'yes' if e.calibrated else 'no'} | {_fmt(e.cadence_rpm, 1)} "
            f"| {_deg(e.knee_rom_rad.get('left', math.nan))} / "
            f"{_deg(e.knee_rom_rad.get('right', math.nan))} | {state} |"
        )
    return "\n".join(lines)


#: The progress chart's series after x, with the value each reads from an entry (rad).
PROGRESS_SERIES: tuple[tuple[str, str, Callable[[SessionEntry], float]], ...] = tuple(
    (f"{side} knee {what} (°)", colour, getter)
    for side, colours in zip(SIDES, (("#1f77b4", "#9ecae1"), ("#d62728", "#f4a6a6")), strict=True)
    for what, colour, getter in (
        ("peak flexion", colours[0], lambda e, s=side: e.knee_peak_rad.get(s, math.nan)),
        ("flexion ROM", colours[1], lambda e, s=side: e.knee_rom_rad.get(s, math.nan)),
    )
)


def progress_series(points: list[SessionEntry]) -> tuple[Array, ...]:
    """The chart's data: x = session number (1 = oldest), then each PROGRESS_SERIES in degrees."""
    x = np.arange(1, len(points) + 1, dtype=float)
    ys = [np.degrees([get(e) for e in points]) for _, _, get in PROGRESS_SERIES]
    return (x, *(np.asarray(y, float) for y in ys))


def progress_scales(series: tuple[Array, ...]) -> dict[str, Any]:
    """Fixed x and y ranges for `progress_series`' data: half a session beyond the first and the
    last, and the finite values' extent padded by 5° on 10° steps (0–180° when none is finite).

    Why fixed (legcap.dashboard.charts): uPlot's auto y range is NaN when a series starts with
    NaN (a first session without that knee's value), which left the chart empty. A chart whose
    scales change is re-created, which costs nothing at one update per subject."""
    x, ys = series[0], np.asarray(series[1:], float)
    finite = ys[np.isfinite(ys)]
    lo, hi = (finite.min() - 5.0, finite.max() + 5.0) if finite.size else (0.0, 180.0)
    return {
        "x": {"time": False, "range": (0.5, float(x.size) + 0.5)},
        "y": {"range": (10.0 * math.floor(lo / 10.0), 10.0 * math.ceil(hi / 10.0))},
    }


def progress_text(subject: str, points: list[SessionEntry]) -> str:
    """The progress chart's numbers as a markdown table."""
    if not points:
        return f"*No usable session of {escaping.markdown(subject)} yet.*"
    lines = [
        f"**Progress of {escaping.markdown(subject)}** (session 1 = the oldest)",
        "",
        "| Session | Date (UTC) | Calibrated | Knee peak flexion left / right (°) "
        "| Knee flexion ROM left / right (°) | Knee symmetry index (%) | Cadence (rpm) |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, e in enumerate(points, start=1):
        lines.append(
            f"| {i} | {escaping.markdown(_date(e.started))} | {'yes' if e.calibrated else 'no'} "
            f"| {_deg(e.knee_peak_rad.get('left', math.nan))} / "
            f"{_deg(e.knee_peak_rad.get('right', math.nan))} "
            f"| {_deg(e.knee_rom_rad.get('left', math.nan))} / "
            f"{_deg(e.knee_rom_rad.get('right', math.nan))} "
            f"| {_fmt(e.symmetry_index_pct, 1)} | {_fmt(e.cadence_rpm, 1)} |"
        )
    if mixed(points):
        lines += ["", f"*Note: {escaping.markdown(UNCALIBRATED_NOTE)}.*"]
    return "\n".join(lines)


def report_link(name: str) -> str:
    """A link to the session's report through the access proxy (a new browser tab)."""
    href = escaping.html(PREFIX + quote(name, safe=""))
    return (
        f'<a href="{href}" target="_blank" rel="noopener noreferrer">'
        f"Open the report of {escaping.markdown(name)}</a> (built first when missing or older "
        "than the session)"
    )


def build_sessions(d: PanelState, p: ClientPanel) -> None:
    """The Sessions tab's controls for an operator's browser (a viewer gets no such tab)."""
    gui, h = p.client.gui, p.handles
    h["sessions_status"] = gui.add_markdown("*reading the data folder …*")
    subject = gui.add_dropdown("Subject", (ALL,), initial_value=ALL)
    refresh = gui.add_button("Refresh list", hint="recheck the data folder's sessions")
    h["sessions_table"] = gui.add_markdown("")
    pick = gui.add_dropdown("Session", (NONE,), initial_value=NONE)
    open_replay = gui.add_button("Open in replay")
    h["sessions_link"] = gui.add_markdown("")
    rebuild = gui.add_button("Rebuild report", hint=f"into {d.ctx.data.root / 'reports'}")
    h["progress_head"] = gui.add_markdown("")
    series: list[Series] = [{"label": "session (1 = oldest)"}]
    series += [
        {"label": label, "stroke": colour, "width": 2} for label, colour, _ in PROGRESS_SERIES
    ]
    h["progress_chart"] = gui.add_uplot(
        data=(np.zeros(2),) * (1 + len(PROGRESS_SERIES)), series=tuple(series),
        title="Knee flexion by session (°; x: session number, 1 = the oldest)",
        scales={"x": {"time": False}}, aspect=1.6, visible=False,
        axes=({"label": "session (1 = the oldest)", "incrs": (1.0, 2.0, 5.0, 10.0, 20.0)},
              {"label": "knee flexion (°)"}),
    )  # fmt: skip
    h["progress_table"] = gui.add_markdown("")
    h["sessions_subject"], h["sessions_pick"] = subject, pick

    def chosen() -> str | None:
        return pick.value if pick.value != NONE else None

    def open_in_replay() -> str:
        name = chosen()
        if name is None:
            return "choose a session first"
        return d.sources.open_recording(d.ctx.data.sessions / name)

    def on_pick(_e: Event) -> None:
        name = chosen()
        h["sessions_link"].content = "" if name is None else report_link(name)

    subject.on_update(acting(p, lambda _e: reload(d, p, refresh=False)))
    refresh.on_click(acting(p, lambda _e: reload(d, p, refresh=True)))
    pick.on_update(acting(p, on_pick))
    open_replay.on_click(notifying(p, "Open", open_in_replay))
    rebuild.on_click(acting(p, lambda e: _rebuild(d, e, chosen())))
    reload(d, p, refresh=True)


def _rebuild(d: PanelState, e: Event, name: str | None) -> None:
    """Build the report on a thread of its own (seconds), then tell the browser."""
    if name is None:
        notify(e, "Report", lambda: "choose a session first")
        return
    threading.Thread(
        target=notify, args=(e, "Report", lambda: f"wrote {d.reports.rebuild(name)}"),
        name="legcap-report", daemon=True,
    ).start()  # fmt: skip


def reload(d: PanelState, p: ClientPanel, *, refresh: bool) -> Future[object]:
    """Recheck the index (with `refresh`), then show the list, the picker and the progress of the
    chosen subject; runs on the browser's worker thread (returns its future)."""
    h = p.handles

    def job(index: SessionIndex) -> None:
        if refresh:
            h["sessions_status"].content = "*rechecking the data folder …*"

            def told(done: int, total: int) -> None:
                h["sessions_status"].content = f"*rechecking the data folder: {done}/{total} …*"

            index.refresh(told)
        subjects = index.subjects()
        wanted = h["sessions_subject"].value
        subject = wanted if wanted in subjects else None
        entries = index.entries(subject)
        _show_list(d, p, subjects, subject, entries)
        _show_progress(p, subject, subject_progress(index, subject) if subject else [])

    return d.sessions.submit(job)


def _show_list(
    d: PanelState,
    p: ClientPanel,
    subjects: list[str],
    subject: str | None,
    entries: list[SessionEntry],
) -> None:
    h = p.handles
    h["sessions_subject"].options = (ALL, *subjects)
    h["sessions_subject"].value = subject or ALL
    h["sessions_table"].content = sessions_table(entries)
    names = tuple(e.name for e in entries) or (NONE,)
    pick: Any = h["sessions_pick"]
    keep = pick.value if pick.value in names else names[0]
    pick.options = names
    pick.value = keep
    h["sessions_link"].content = "" if keep == NONE else report_link(keep)
    where = escaping.markdown(str(d.ctx.data.sessions))
    shown = f"{len(entries)} session{'s' if len(entries) != 1 else ''}"
    h["sessions_status"].content = f"{shown} in {where}" + (
        f" of {escaping.markdown(subject)}" if subject else ""
    )


def _show_progress(p: ClientPanel, subject: str | None, points: list[SessionEntry]) -> None:
    h = p.handles
    if subject is None:
        h["progress_head"].content = "*Choose a subject to see their progress.*"
        h["progress_chart"].visible = False
        h["progress_table"].content = ""
        return
    h["progress_head"].content = ""
    h["progress_table"].content = progress_text(subject, points)
    if points:
        series = progress_series(points)
        if h["progress_chart"].scales != (scales := progress_scales(series)):
            h["progress_chart"].scales = scales
        h["progress_chart"].data = series
    h["progress_chart"].visible = bool(points)
