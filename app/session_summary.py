"""One session folder summed up for the session list and a subject's progress: its state, subject,
start, duration, and the knee/hip numbers a clinician follows from one session to the next.

`summarise(path)` reads the folder (legcap.formats.session.read_session), runs the batch data path
(legcap.processing.process_session) and the pedalling metrics (legcap.pedalling), and never
raises for a folder that cannot be read: that folder is a `SessionEntry` with state "broken" and
the one-line reason. A folder still being recorded (`recording.state: in_progress`) is listed as
"recording" without being processed (its files are growing); an interrupted one is summarised
from what was kept. Angles are radians, durations seconds (SI inside; screens convert).
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from legcap.config import SIDES
from legcap.errors import UserError
from legcap.escaping import excerpt, terminal
from legcap.types import Array

log = logging.getLogger(__name__)

#: The states a listed folder can be in.
STATES = ("ok", "broken", "recording", "interrupted")

NAN = float("nan")


def _nan_sides() -> dict[str, float]:
    return {side: NAN for side in SIDES}


@dataclass(frozen=True)
class SessionEntry:
    """One folder under `<data folder>/sessions` (the shared contract of docs/dashboard.md).

    started: ISO 8601 UTC ("2026-12-17T13:05:00Z") or "" when unknown; duration_s (s), NaN when
    unknown; knee_peak_rad / knee_rom_rad / hip_peak_rad: side ("left", "right") → rad, NaN when
    unknown; knee_rom_rad is the mean ROM per revolution when pedalling, else the whole
    session's range; symmetry_index_pct = (R − L) / (0.5 (R + L)) × 100 of the knee ROM;
    cadence_rpm NaN when not pedalling."""

    name: str
    path: Path
    state: str
    problem: str = ""
    subject: str = ""
    affected_side: str = ""
    started: str = ""
    duration_s: float = NAN
    calibrated: bool = False
    cadence_rpm: float = NAN
    knee_peak_rad: dict[str, float] = field(default_factory=_nan_sides)
    knee_rom_rad: dict[str, float] = field(default_factory=_nan_sides)
    hip_peak_rad: dict[str, float] = field(default_factory=_nan_sides)
    symmetry_index_pct: float = NAN

    @property
    def usable(self) -> bool:
        """Whether it has numbers to follow (a complete or an interrupted, summarised session)."""
        return self.state in ("ok", "interrupted") and math.isfinite(self.duration_s)

    @property
    def date(self) -> str:
        """The start's date, YYYY-MM-DD ("" when unknown)."""
        return self.started[:10]

    def to_mapping(self) -> dict[str, Any]:
        """Plain data (JSON; NaN kept as NaN), without the path (rebuilt from the name)."""
        return {
            "name": self.name,
            "state": self.state,
            "problem": self.problem,
            "subject": self.subject,
            "affected_side": self.affected_side,
            "started": self.started,
            "duration_s": self.duration_s,
            "calibrated": self.calibrated,
            "cadence_rpm": self.cadence_rpm,
            "knee_peak_rad": dict(self.knee_peak_rad),
            "knee_rom_rad": dict(self.knee_rom_rad),
            "hip_peak_rad": dict(self.hip_peak_rad),
            "symmetry_index_pct": self.symmetry_index_pct,
        }

    @classmethod
    def from_mapping(cls, data: Any, path: Path) -> SessionEntry:
        """The inverse of `to_mapping` for a folder at `path`; anything of the wrong type (an
        index file written by someone else) raises ValueError."""
        if not isinstance(data, dict):
            raise ValueError("not a mapping")

        def text(key: str) -> str:
            value = data.get(key, "")
            if not isinstance(value, str):
                raise ValueError(key)
            return value

        def real(value: Any) -> float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError("not a number")
            return float(value)

        def sides(key: str) -> dict[str, float]:
            value = data.get(key)
            if not isinstance(value, dict):
                raise ValueError(key)
            return {side: real(value.get(side, NAN)) for side in SIDES}

        state = text("state")
        if state not in STATES:
            raise ValueError("state")
        return cls(
            name=path.name,
            path=path,
            state=state,
            problem=text("problem"),
            subject=text("subject"),
            affected_side=text("affected_side"),
            started=text("started"),
            duration_s=real(data.get("duration_s", NAN)),
            calibrated=bool(data.get("calibrated") is True),
            cadence_rpm=real(data.get("cadence_rpm", NAN)),
            knee_peak_rad=sides("knee_peak_rad"),
            knee_rom_rad=sides("knee_rom_rad"),
            hip_peak_rad=sides("hip_peak_rad"),
            symmetry_index_pct=real(data.get("symmetry_index_pct", NAN)),
        )


#: The longest subject pseudonym accepted (characters).
MAX_SUBJECT_CHARS = 64
AFFECTED_SIDES = ("left", "right", "both")


def subject_id(text: object, what: str = "--subject") -> str:
    """`text` as a subject's pseudonym: printable characters, at most MAX_SUBJECT_CHARS, not
    empty once stripped; else one UserError line naming `what`."""
    if not isinstance(text, str):
        raise UserError(f"{what}: expected a pseudonym, got {excerpt(text)}")
    name = text.strip()
    why = None
    if not name:
        why = "a pseudonym, not an empty one"
    elif len(name) > MAX_SUBJECT_CHARS:
        why = f"at most {MAX_SUBJECT_CHARS} characters (got {len(name)})"
    elif not name.isprintable():
        why = "printable characters only (no control characters or line breaks)"
    elif "/" in name or "\\" in name or ".." in name:
        why = "a pseudonym, not a path (no /, \\ or ..)"
    if why is not None:
        raise UserError(f"{what}: expected {why}, got {excerpt(name)}")
    return name


#: How the recorder, write_session and the importers write a time: "2026-12-17_13:05:00_123 UTC".
_LEGCAP_TIME = re.compile(r"^(\d{4}-\d{2}-\d{2})[_T ](\d{2}:\d{2}:\d{2})(?:[_.]\d+)?(?: ?UTC|Z)?$")


def iso_started(text: object) -> str:
    """`recording.started` as ISO 8601 UTC ("2026-12-17T13:05:00Z"), or "" when it is not a time
    legcap or ISO 8601 writes (a hand-edited file)."""
    if not isinstance(text, str) or len(text) > 64:
        return ""
    text = text.strip()
    m = _LEGCAP_TIME.match(text)
    try:
        if m:
            when = datetime.fromisoformat(f"{m.group(1)}T{m.group(2)}+00:00")
        else:
            when = datetime.fromisoformat(text)
            if when.tzinfo is None:
                when = when.replace(tzinfo=UTC)
    except ValueError:
        return ""
    return when.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _one_line(text: object) -> str:
    return " ".join(terminal(text).split())


def _peaks(angles: dict[str, Array], joint: str) -> dict[str, float]:
    out = {}
    for side in SIDES:
        x = angles[f"{joint}_flexion_{side}"]
        out[side] = float(np.nanmax(x)) if np.isfinite(x).any() else NAN
    return out


def _ranges(angles: dict[str, Array]) -> dict[str, float]:
    out = {}
    for side in SIDES:
        x = angles[f"knee_flexion_{side}"]
        out[side] = float(np.nanmax(x) - np.nanmin(x)) if np.isfinite(x).any() else NAN
    return out


def summarise(path: Path) -> SessionEntry:
    """The entry of the session folder `path` (never raises for what the folder holds)."""
    path = Path(path)
    if path.is_symlink():  # a session is a folder of the data folder, not a way elsewhere
        return SessionEntry(
            name=path.name, path=path, state="broken",
            problem="a symbolic link, not a session folder; refused",
        )  # fmt: skip
    try:
        return _summarise(path)
    except UserError as exc:
        return SessionEntry(name=path.name, path=path, state="broken", problem=_one_line(exc))
    except Exception as exc:  # a folder the data path cannot take must not break the list
        log.warning("%s: cannot be summarised: %s: %s", path, type(exc).__name__, exc)
        return SessionEntry(
            name=path.name,
            path=path,
            state="broken",
            problem=_one_line(f"cannot be summarised ({type(exc).__name__}: {exc})")[:300],
        )


def _summarise(path: Path) -> SessionEntry:
    from legcap.formats.session import read_session
    from legcap.kinematics import joint_angles
    from legcap.pedalling import pedalling_metrics
    from legcap.processing import process_session, read_recordings

    session = read_session(path)
    rec = session.recording
    subject = rec.get("subject") if isinstance(rec.get("subject"), dict) else {}
    assert isinstance(subject, dict)
    side = str(subject.get("affected_side", ""))
    base = {
        "name": path.name,
        "path": path,
        "subject": _one_line(subject.get("id", "")),
        "affected_side": side if side in AFFECTED_SIDES else "",
        "started": iso_started(rec.get("started")),
        "calibrated": bool(session.calibrations),
    }
    state = rec.get("state", "complete")
    if state == "in_progress":
        return SessionEntry(state="recording", **base)  # type: ignore[arg-type]
    problem = ""
    if state == "interrupted":
        problem = _one_line(f"recording interrupted: {rec.get('reason') or 'no reason given'}")
    run = process_session(read_recordings(session), session.config)
    angles = joint_angles(run.q_filtered)
    _check, revs = pedalling_metrics(angles, run.config.rate_hz)
    rom, cadence, si = _ranges(angles), NAN, NAN
    if revs is not None and revs.cadence_rpm.size:
        cadence = float(np.mean(revs.cadence_rpm))
        rom = {s: float(np.mean(revs.rom[f"knee_flexion_{s}"])) for s in SIDES}
        si = float(np.mean(revs.symmetry_index("knee")))
    elif rom["left"] + rom["right"] > 0:
        si = (rom["right"] - rom["left"]) / (0.5 * (rom["right"] + rom["left"])) * 100.0
    return SessionEntry(
        state="interrupted" if problem else "ok",
        problem=problem,
        duration_s=run.aligned.n_ticks / run.config.rate_hz,
        cadence_rpm=cadence,
        knee_peak_rad=_peaks(angles, "knee"),
        knee_rom_rad=rom,
        hip_peak_rad=_peaks(angles, "hip"),
        symmetry_index_pct=si,
        **base,  # type: ignore[arg-type]
    )
