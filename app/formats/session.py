"""The session folder (`format: legcap-session/1`): reader and writer.

```
<session>/session.yaml   format, rate_hz, sensors, body, filter, reference, recording,
                         calibrations (append-only), events
<session>/<segment>.csv  one DOT-CSV file per sensor (app/formats/dotcsv.py)
<session>/reference.csv  optional truth: SampleTimeFine, <joint>_x/_y/_z (m, frame C),
                         knee_flexion_<side>_deg
```
A session is written into a hidden sibling folder and renamed into place when complete, so a
failure never leaves a half-written session, and an existing folder is never overwritten.
"""

from __future__ import annotations

import io
import math
import os
import re
import shutil
import stat
from dataclasses import dataclass, field, replace
from datetime import UTC, date, datetime
from pathlib import Path
from typing import Any

import numpy as np

from legcap.config import (
    SEGMENTS,
    SIDES,
    Config,
    Where,
    config_to_mapping,
    load_config,
    number,
    parse_config_mapping,
    unit_quaternion,
)
from legcap.errors import UserError
from legcap.escaping import excerpt
from legcap.formats.csvrows import parse_rows
from legcap.formats.dotcsv import (
    SensorRecording,
    format_session_rows,
    read_dot_csv,
    session_csv_header,
    summarize,
)
from legcap.formats.yamlfile import dump_yaml, read_yaml
from legcap.stream import WRAP_US
from legcap.types import Array, IntArray
from legcap.writing import write_text

FORMAT = "legcap-session/1"
REFERENCE_JOINTS: tuple[str, ...] = ("knee_left", "knee_right", "ankle_left", "ankle_right")


@dataclass(frozen=True)
class SensorSamples:
    """Samples to write for one sensor: time_us `(N,)` sample clock (µs, int), quat `(N, 4)`
    w,x,y,z, gyr_rad_s `(N, 3)` body-frame rate (rad/s), or None for a sensor without one."""

    time_us: IntArray
    quat: Array
    gyr_rad_s: Array | None


@dataclass(frozen=True)
class Reference:
    """Truth for evaluation: time_us `(M,)` on the sensors' common clock (µs, unwrapped like the
    sensor files), positions {joint: `(M, 3)` m in frame C}, knee_flexion_deg {side: `(M,)`}."""

    time_us: IntArray
    positions: dict[str, Array]
    knee_flexion_deg: dict[str, Array] = field(default_factory=dict)


@dataclass(frozen=True)
class Session:
    """A session folder as read: its configuration (defaults < config file < session.yaml) and
    the rest of session.yaml as plain data."""

    path: Path
    config: Config
    reference_file: str | None = None
    recording: dict[str, Any] = field(default_factory=dict)
    calibrations: list[Any] = field(default_factory=list)
    events: list[Any] = field(default_factory=list)

    def sensor_file(self, segment: str) -> Path:
        return self.path / (self.config.sensors[segment].file or f"{segment}.csv")

    def read_sensor(self, segment: str) -> SensorRecording:
        return read_dot_csv(self.sensor_file(segment))

    def read_reference(self) -> Reference | None:
        if not self.reference_file:
            return None
        return read_reference(self.path / self.reference_file)

    def summary(self) -> dict[str, Any]:
        """`legcap inspect --json` of the folder: its format, recording state, and each sensor
        file's `summarize` object."""
        return {
            "format": FORMAT,
            "recording": self.recording.get("state"),
            "sensors": {seg: summarize(self.read_sensor(seg)) for seg in self.config.sensors},
        }


def read_session(path: Path, base: Config | None = None) -> Session:
    """Read `path/session.yaml` (every sensor file is read lazily, by `Session.read_sensor`).

    Every value later code uses is checked here, so a wrong one is one `UserError` now: the
    configuration keys (legcap.config), each sensor file and the reference (a regular file inside
    the folder, symlinks resolved), `recording`, every `calibrations` entry and `events`."""
    path = Path(path)
    if not path.is_dir():
        what = "a file, not a folder" if path.exists() else "no such directory"
        raise UserError(f"{path}: not a session folder ({what})")
    yaml_path = path / "session.yaml"
    if not yaml_path.is_file():
        raise UserError(f"{path}: not a session folder (no session.yaml)")
    data = read_yaml(yaml_path)
    at = Where(str(yaml_path))
    fmt = data.get("format")
    if fmt != FORMAT:
        raise (at / "format").fail(repr(FORMAT), fmt)
    if "sensors" not in data:
        raise (at / "sensors").fail(f"the five segments {', '.join(SEGMENTS)}", show_got=False)
    cfg = parse_config_mapping(
        data, str(yaml_path), base if base is not None else load_config(), in_session=True
    )
    sensors = {
        seg: replace(s, file=_inside(path, s.file or f"{seg}.csv", at / "sensors" / seg / "file"))
        for seg, s in cfg.sensors.items()
    }
    cfg = replace(cfg, sensors=sensors)
    ref = data.get("reference")
    if ref is not None:
        ref = _inside(path, ref, at / "reference")
    recording = _recording(data.get("recording"), at / "recording")
    calibrations = _list(data.get("calibrations"), at / "calibrations")
    for i, entry in enumerate(calibrations):
        _check_calibration(entry, at / f"calibrations[{i}]")
    if calibrations:  # the latest calibration's mountings are the session's own values
        cfg = _apply_calibration(cfg, calibrations[-1])
    events = _list(data.get("events"), at / "events")
    for i, event in enumerate(events):
        _check_event(event, at / f"events[{i}]")
    return Session(
        path=path,
        config=cfg,
        reference_file=ref,
        recording=recording,
        calibrations=calibrations,
        events=events,
    )


def _inside(folder: Path, name: Any, at: Where) -> str:
    """`name` if it is a regular file directly inside `folder` (after resolving symlinks)."""
    what = f"the name of a file in {folder} (a plain name: no folder, no '..')"
    bad = not isinstance(name, str) or name in ("", ".", "..")
    if bad or "/" in name or "\\" in name or "\0" in name:
        raise at.fail(what, name)
    shown = name if len(name) <= 80 and name.isprintable() else excerpt(name)
    try:
        real = (folder / name).resolve(strict=True)
    except FileNotFoundError:
        raise at.error(f"{shown} does not exist in {folder}") from None
    except (OSError, RuntimeError):  # a symlink loop is a RuntimeError before 3.13
        raise at.error(f"{shown}: cannot be resolved (a symlink loop?)") from None
    if not real.is_relative_to(folder.resolve()):
        raise at.error(f"{shown} leads outside {folder} (a symlink); refused")
    if not stat.S_ISREG(real.stat().st_mode):
        raise at.error(f"{shown} is not a regular file (a device, a FIFO or a folder); refused")
    return str(name)


def _list(value: Any, at: Where) -> list[Any]:
    if value is None:
        return []
    if not isinstance(value, list):
        raise at.fail("a list", value)
    return value


def _mapping_of(value: Any, at: Where) -> dict[str, Any]:
    if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
        raise at.fail("a mapping of names to values", value)
    return value


def _text(value: Any, at: Where) -> str:
    """A text field; a date or a number written without quotes is taken as its text."""
    if isinstance(value, bool) or not isinstance(value, str | int | float | date):
        raise at.fail("a text value", value)
    return value if isinstance(value, str) else str(value)


#: recording's text fields (written by the recorder, the simulator and the importers).
_RECORDING_TEXT = ("state", "started", "ended", "source", "time_base", "reason")


def _recording(value: Any, at: Where) -> dict[str, Any]:
    rec = dict(_mapping_of(value, at)) if value is not None else {}
    for key in _RECORDING_TEXT:
        if rec.get(key) is not None:
            rec[key] = _text(rec[key], at / key)
    if rec.get("subject") is not None:
        subject = _mapping_of(rec["subject"], at / "subject")
        rec["subject"] = {k: _text(v, at / "subject" / k) for k, v in subject.items()}
    if rec.get("true_mounting") is not None:
        _numbers(rec["true_mounting"], at / "true_mounting", (len(SEGMENTS), 4))
    if rec.get("true_heading_offset_deg") is not None:
        _numbers(rec["true_heading_offset_deg"], at / "true_heading_offset_deg", (len(SEGMENTS),))
    return rec


def _numbers(value: Any, at: Where, shape: tuple[int, ...]) -> None:
    """Nested lists of finite numbers of `shape`."""
    what = "×".join(map(str, shape)) + " finite numbers"
    if not isinstance(value, list) or len(value) != shape[0]:
        raise at.fail(f"a list of {what}", value)
    for i, v in enumerate(value):
        if len(shape) > 1:
            _numbers(v, at / str(i), shape[1:])
        else:
            number(v, at / str(i), "a finite number")


def _interval(value: Any, at: Where) -> None:
    """`[start, end]` seconds, 0 ≤ start < end."""
    what = "[start, end] in seconds, 0 ≤ start < end"
    if not isinstance(value, list) or len(value) != 2:
        raise at.fail(what, value)
    a, b = (number(v, at, what, low=0.0) for v in value)
    if a >= b:
        raise at.fail(what, value)


def _check_calibration(entry: Any, at: Where) -> None:
    """A `calibrations` entry (legcap.calibration.CalibrationResult.to_mapping)."""
    entry = _mapping_of(entry, at)
    mounting = entry.get("mounting")
    if not isinstance(mounting, dict) or set(mounting) != set(SEGMENTS):
        raise (at / "mounting").fail(
            f"[w, x, y, z] for each of {', '.join(SEGMENTS)}", show_got=False
        )
    for seg in SEGMENTS:
        unit_quaternion(mounting[seg], at / "mounting" / seg)
    heading = entry.get("heading_rad")
    if heading is not None:
        if not isinstance(heading, dict) or not set(heading) <= set(SEGMENTS):
            raise (at / "heading_rad").fail("a mapping of segment to radians", heading)
        for seg, v in heading.items():
            number(v, at / "heading_rad" / seg, "an angle in radians")
    if entry.get("standing_s") is not None:
        _interval(entry["standing_s"], at / "standing_s")
    if entry.get("functional_s") is not None:
        _interval(entry["functional_s"], at / "functional_s")
    for key in ("forward_from", "heading_note", "motion"):
        if entry.get(key) is not None:
            _text(entry[key], at / key)
    for key in ("knee_sideways_deg", "axis_uncertainty_deg"):
        if entry.get(key) is not None:
            number(entry[key], at / key, "an angle in degrees")
    found = entry.get("heading_found_deg")
    if found is not None:
        for seg, v in _mapping_of(found, at / "heading_found_deg").items():
            number(v, at / "heading_found_deg" / seg, "an angle in degrees")


def _check_event(event: Any, at: Where) -> None:
    """An `events` entry: a mapping with a time `t_s` (s) and a `marker` or a `kind`."""
    event = _mapping_of(event, at)
    if event.get("t_s") is not None:
        number(event["t_s"], at / "t_s", "a time in seconds")
    for key in ("marker", "kind"):
        if event.get(key) is not None:
            _text(event[key], at / key)


def _apply_calibration(cfg: Config, entry: dict[str, Any]) -> Config:
    """`cfg` with the mountings and heading turns of a checked calibration entry."""
    sensors = {}
    heading = entry.get("heading_rad") or {}
    for seg in SEGMENTS:
        w, x, y, z = unit_quaternion(entry["mounting"][seg], Where("calibration"))
        # Mountings and heading turns are found together: an entry without turns (older ones)
        # had the sensors share a heading.
        turn = float(heading.get(seg, 0.0))
        sensors[seg] = replace(cfg.sensors[seg], mounting=(w, x, y, z), heading_rad=turn)
    return replace(cfg, sensors=sensors)


def append_calibration(path: Path, entry: dict[str, Any]) -> int:
    """Append a calibration to a session's `calibrations` (earlier ones are kept), atomically.
    Returns its index."""
    yaml_path = Path(path) / "session.yaml"
    data = read_yaml(yaml_path)
    calibrations = list(data.get("calibrations") or [])
    calibrations.append(entry)
    data["calibrations"] = calibrations
    head = f"# legcap session ({FORMAT}); calibration {len(calibrations) - 1} appended.\n"
    body = io.StringIO()
    dump_yaml(data, body)
    write_text(yaml_path, head + body.getvalue(), force=True)  # atomic; OS errors as one line
    return len(calibrations) - 1


def read_reference(path: Path) -> Reference:
    """Read reference.csv by column name (see the module docstring).

    The data rows go to numpy in blocks (legcap.formats.csvrows.parse_rows), not through a Python
    float per cell (a 1-hour reference is 3 M cells); a file with any bad line is read again line
    by line for the first bad line's message (the file is refused, not repaired)."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read ({exc})") from None
    first_text = re.search(r"\S", text)  # blank lines before the column row are layout
    if first_text is None:
        raise UserError(f"{path}: empty reference file")
    start = first_text.start()
    end = text.find("\n", start) % (len(text) + 1)  # the column row ends at a newline or EOF
    names = [c.strip() for c in text[start:end].split(",")]
    needed = ["SampleTimeFine"] + [f"{j}_{a}" for j in REFERENCE_JOINTS for a in "xyz"]
    missing = [c for c in needed if c not in names]
    if missing:
        raise UserError(f"{path}: line 1: missing column {missing[0]!r}")
    table, _lines, bad = parse_rows(text, 2, tuple(names), end + 1)
    # parse_rows forgives rows padded with empty fields (DOT exports have them), a reference does
    # not: a padded row has more commas than a row of len(names) fields.
    if bad or text.count(",", end + 1) != table.shape[0] * (len(names) - 1):
        table = _reference_rows(path, text[end + 1 :], names)
    del text
    if not table.shape[0]:
        raise UserError(f"{path}: no data rows")
    col = {n: table[:, i] for i, n in enumerate(names)}
    stf = col["SampleTimeFine"].astype(np.int64)
    time_us = stf[0] + np.concatenate([[0], np.cumsum(np.diff(stf) % WRAP_US)])
    positions = {j: np.stack([col[f"{j}_{a}"] for a in "xyz"], axis=1) for j in REFERENCE_JOINTS}
    flex = {
        side: col[f"knee_flexion_{side}_deg"].copy()  # not a view that keeps the whole table
        for side in SIDES
        if f"knee_flexion_{side}_deg" in col
    }
    return Reference(time_us=time_us, positions=positions, knee_flexion_deg=flex)


def _reference_rows(path: Path, body: str, names: list[str]) -> Array:
    """The data rows line by line: the first bad line is a `UserError` naming it."""
    rows = []
    lines = [ln for ln in body.splitlines() if ln.strip()]
    for no, ln in enumerate(lines, start=2):
        parts = ln.split(",")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise UserError(f"{path}: line {no}: a field is not a number") from None
        if any(math.isinf(v) for v in values):  # e.g. a 5000-digit number
            raise UserError(f"{path}: line {no}: a field is not a finite number")
        if len(values) != len(names):
            raise UserError(f"{path}: line {no}: expected {len(names)} fields, found {len(values)}")
        rows.append(values)
    return np.array(rows).reshape(len(rows), len(names))


def _reference_csv(ref: Reference) -> str:
    names = ["SampleTimeFine"] + [f"{j}_{a}" for j in REFERENCE_JOINTS for a in "xyz"]
    cols: list[Array | IntArray] = [np.asarray(ref.time_us, dtype=np.int64) % WRAP_US]
    cols += [ref.positions[j][:, i] for j in REFERENCE_JOINTS for i in range(3)]
    for side in SIDES:
        if side in ref.knee_flexion_deg:
            names.append(f"knee_flexion_{side}_deg")
            cols.append(ref.knee_flexion_deg[side])
    table = np.column_stack(cols)
    body = "\n".join(
        f"{int(r[0])}," + ",".join(f"{v:.6f}" for v in r[1:]) for r in table
    )  # fmt: skip
    return ",".join(names) + "\n" + body + "\n"


def write_session(
    path: Path,
    config: Config,
    sensors: dict[str, SensorSamples],
    *,
    reference: Reference | None = None,
    recording: dict[str, Any] | None = None,
    events: list[Any] | None = None,
    device_tags: dict[str, str] | None = None,
) -> Path:
    """Write a complete session folder at `path` (which must not exist)."""
    path = Path(path)
    if path.exists():
        raise UserError(
            f"{path}: already exists; choose a new folder name (sessions are never overwritten)"
        )
    missing = [s for s in SEGMENTS if s not in sensors]
    if missing:
        raise ValueError(f"write_session: no samples for {', '.join(missing)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.partial-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        now = datetime.now(UTC).strftime("%Y-%m-%d_%H:%M:%S_%f")[:-3] + " UTC"
        for seg in SEGMENTS:
            s = sensors[seg]
            t = np.asarray(s.time_us, dtype=np.int64)
            pc = 1 + np.round((t - t[0]) * config.rate_hz / 1e6).astype(np.int64)
            tag = (device_tags or {}).get(seg) or config.sensors[seg].device_tag or seg
            gyr = s.gyr_rad_s
            if gyr is not None and not np.isfinite(gyr).any():
                gyr = None
            with open(tmp / f"{seg}.csv", "w", encoding="utf-8", newline="\n") as fh:
                fh.write(session_csv_header(tag, config.rate_hz, now, gyro=gyr is not None))
                fh.write(format_session_rows(pc, t, s.quat, gyr))
        doc: dict[str, Any] = {"format": FORMAT}
        doc.update(config_to_mapping(config, in_session=True))
        if reference is not None:
            (tmp / "reference.csv").write_text(_reference_csv(reference), encoding="utf-8")
            doc["reference"] = "reference.csv"
        doc["recording"] = {"state": "complete", "started": now, "ended": now, **(recording or {})}
        doc["calibrations"] = []
        doc["events"] = list(events or [])
        with open(tmp / "session.yaml", "w", encoding="utf-8") as fh:
            fh.write(f"# legcap session ({FORMAT}); see README.md for the keys.\n")
            dump_yaml(doc, fh)
        os.rename(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path
