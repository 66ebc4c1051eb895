"""The sessions' reports as the dashboard serves them: `GET /reports/<folder name>` through the
access proxy (legcap.dashboard.access), and the Sessions panel's "Rebuild report".

A report is built from `<data folder>/sessions/<name>/` with legcap.report.build_report and kept
in `<data folder>/reports/<name>.html` (never inside the session folder: a recording is not
changed by looking at it). A kept report newer than every file of its session is served as it is;
otherwise it is built again first. The name in the address must be a bare child of `sessions/`
(legcap.datafolder.bare_name): anything else is 404, whatever it would name. An operator may
fetch any session's report, a viewer only the session the dashboard shows.
"""

from __future__ import annotations

import http
import logging
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import unquote, urlsplit

from legcap import escaping
from legcap.dashboard.access import OPERATOR, VIEWER
from legcap.dashboard.context import DashboardContext
from legcap.datafolder import MAX_NAME_CHARS, bare_name
from legcap.errors import UserError
from legcap.writing import write_text

if TYPE_CHECKING:
    from legcap.formats.session import Session

log = logging.getLogger("legcap.dashboard")

#: The address prefix the proxy hands to `ReportPages.answer`.
PREFIX = "/reports/"


def report_html(session_dir: Path, data_root: Path) -> str:
    """The report page of the session in `session_dir` of the data folder `data_root` (the
    configuration it was recorded with; the smoother as that configuration says; the subject's
    progress up to this session), built in memory."""
    from legcap.config import load_config
    from legcap.evaluation import evaluate
    from legcap.formats.session import read_session
    from legcap.kinematics import joint_angles
    from legcap.pedalling import pedalling_metrics
    from legcap.processing import process_session, read_recordings
    from legcap.report import build_report
    from legcap.session_scores import score_session

    session = read_session(session_dir, load_config())
    cfg = session.config
    run = process_session(read_recordings(session), cfg)  # the files go after the alignment
    evaluation = cdf = None
    if (reference := session.read_reference()) is not None:
        evaluation = evaluate(session, cfg, run=run, reference=reference)
        cdf = score_session(None, reference, cfg, run=run).cdf
    cycling = pedalling_metrics(joint_angles(run.q_filtered), cfg.rate_hz)
    section = _progress(session, data_root)
    return build_report(
        session, run, evaluation, cycling, cdf, extra_sections=[section] if section else []
    )


def _progress(session: Session, data_root: Path) -> str:
    """The report's progress section ("" without a subject; the index never fails a report)."""
    from legcap.progress import progress_html, subject_progress
    from legcap.session_index import SessionIndex

    subject = session.recording.get("subject")
    who = subject.get("id", "").strip() if isinstance(subject, dict) else ""
    if not who:
        return ""
    try:
        points = subject_progress(SessionIndex(data_root), who)
    except Exception as exc:  # a cache: the report is whole without it
        log.warning("dashboard: session index of %s: %s", data_root, exc)
        return ""
    here = next((e for e in points if e.name == session.path.name), None)
    if here is not None and here.started:
        points = [e for e in points if e.started <= here.started]
    return progress_html(points, current=here.name if here else None)


def _newest_mtime(folder: Path) -> float:
    """The newest modification time (s) of the folder and the files directly in it."""
    times = [folder.stat().st_mtime]
    times += [f.stat().st_mtime for f in folder.iterdir() if f.is_file()]
    return max(times)


def error_page(status: int, text: str) -> str:
    """A small page saying `text` (escaped)."""
    phrase = http.HTTPStatus(status).phrase
    return (
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>legcap: "
        f"{phrase}</title></head><body><p>legcap: {escaping.html(text)}</p></body></html>"
    )


class ReportPages:
    """The reports of `context().data`'s sessions (`context` is the dashboard's current one:
    which session a viewer may see follows the replay)."""

    def __init__(self, context: Callable[[], DashboardContext]) -> None:
        self._context = context
        self._build_lock = threading.Lock()  # one build at a time: the stream keeps its cores

    @property
    def sessions(self) -> Path:
        return self._context().data.sessions

    def kept(self, name: str) -> Path:
        """Where the report of session `name` (a checked bare name) is kept."""
        return self._context().data.root / "reports" / f"{name}.html"

    def session_dir(self, name: object) -> Path | None:
        """The session folder `sessions/<name>` when `name` names one directly, else None: never
        through a symlink (the session index lists one as broken; its report is not served)."""
        try:
            checked = bare_name(name, "report")
        except UserError:
            return None
        if checked is None or checked != name:
            return None
        folder = self.sessions / checked
        try:
            inside = not folder.is_symlink() and folder.resolve().parent == self.sessions.resolve()
            return folder if inside and (folder / "session.yaml").is_file() else None
        except OSError:
            return None

    def current(self) -> str | None:
        """The name of the session the dashboard shows, when it is one of the data folder's."""
        path = self._context().session_path
        if path is None or self.session_dir(path.name) is None:
            return None
        try:
            same = path.resolve() == (self.sessions / path.name).resolve()
        except OSError:
            return None
        return path.name if same else None

    def rebuild(self, name: object) -> Path:
        """Build the report of session `name` now and keep it; returns the kept file."""
        folder = self.session_dir(name)
        if folder is None:
            raise UserError(f"report: no session named {escaping.excerpt(name)} in {self.sessions}")
        with self._build_lock:
            page = report_html(folder, self._context().data.root)
            target = self.kept(folder.name)
            self._context().data.ensure(target.parent)
            return write_text(target, page, force=True)

    def page(self, name: str) -> str:
        """The report of session `name`: the kept one when it is newer than the session."""
        folder = self.session_dir(name)
        assert folder is not None
        target = self.kept(name)
        try:
            if target.is_file() and target.stat().st_mtime >= _newest_mtime(folder):
                return target.read_text(encoding="utf-8")
        except OSError:
            pass  # built again below
        return self.rebuild(name).read_text(encoding="utf-8")

    def answer(self, path: str, role: str) -> tuple[int, str]:
        """(HTTP status, HTML) for the request path `path` (`/reports/<name>`, URL-encoded) of a
        browser with `role`. Never raises: a failed build is a small page saying why."""
        raw = urlsplit(path).path
        if not raw.startswith(PREFIX) or len(raw) > len(PREFIX) + 3 * 4 * MAX_NAME_CHARS:
            return 404, error_page(404, "no such report")
        try:
            name = unquote(raw[len(PREFIX) :], errors="strict")
        except UnicodeDecodeError:
            return 404, error_page(404, "no such report")
        allowed = role == OPERATOR or (role == VIEWER and name == self.current())
        if not allowed or self.session_dir(name) is None:
            return 404, error_page(404, "no such report")
        try:
            return 200, self.page(name)
        except UserError as exc:
            log.warning("dashboard: report of %s: %s", escaping.excerpt(name), exc)
            return 500, error_page(500, f"the report could not be built: {exc}")
        except Exception as exc:  # a session the readers accepted but the analysis did not
            log.warning("dashboard: report of %s failed: %s", escaping.excerpt(name), exc)
            return 500, error_page(500, f"the report could not be built ({type(exc).__name__})")
