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

import math
import os
import shutil
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from legcap.config import (
    SEGMENTS,
    SIDES,
    Config,
    config_to_mapping,
    load_config,
    parse_config_mapping,
    read_yaml,
)
from legcap.errors import UserError
from legcap.formats.dotcsv import (
    SensorRecording,
    format_session_rows,
    read_dot_csv,
    session_csv_header,
    summarize,
)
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
    """Read `path/session.yaml` (every sensor file is read lazily, by `Session.read_sensor`)."""
    path = Path(path)
    if not path.is_dir():
        raise UserError(f"{path}: not a session folder (no such directory)")
    yaml_path = path / "session.yaml"
    if not yaml_path.is_file():
        raise UserError(f"{path}: not a session folder (no session.yaml)")
    data = read_yaml(yaml_path)
    fmt = data.get("format")
    if fmt != FORMAT:
        raise UserError(f"{yaml_path}: format: expected {FORMAT!r}, got {fmt!r}")
    if "sensors" not in data:
        raise UserError(f"{yaml_path}: sensors: expected the five segments {', '.join(SEGMENTS)}")
    cfg = parse_config_mapping(
        data, str(yaml_path), base if base is not None else load_config(), in_session=True
    )
    files = {seg: s.file or f"{seg}.csv" for seg, s in cfg.sensors.items()}
    sensors = {seg: replace(s, file=files[seg]) for seg, s in cfg.sensors.items()}
    for seg in SEGMENTS:
        if not (path / files[seg]).is_file():
            raise UserError(
                f"{yaml_path}: sensors.{seg}.file: {files[seg]} does not exist in {path}"
            )
    cfg = replace(cfg, sensors=sensors)
    ref = data.get("reference")
    if ref is not None and (not isinstance(ref, str) or not (path / ref).is_file()):
        raise UserError(
            f"{yaml_path}: reference: expected the name of a file in {path}, got {ref!r}"
        )
    for key, kind in (("recording", dict), ("calibrations", list), ("events", list)):
        if key in data and not isinstance(data[key], kind):
            what = "a mapping" if kind is dict else "a list"
            raise UserError(f"{yaml_path}: {key}: expected {what}, got {data[key]!r}")
    calibrations = list(data.get("calibrations") or [])
    if calibrations:  # the latest calibration's mountings are the session's own values
        cfg = _apply_calibration(
            cfg, calibrations[-1], f"{yaml_path}: calibrations[{len(calibrations) - 1}]"
        )
    return Session(
        path=path,
        config=cfg,
        reference_file=ref,
        recording=data.get("recording") or {},
        calibrations=calibrations,
        events=list(data.get("events") or []),
    )


def _apply_calibration(cfg: Config, entry: Any, where: str) -> Config:
    mounting = entry.get("mounting") if isinstance(entry, dict) else None
    if not isinstance(mounting, dict) or set(mounting) != set(SEGMENTS):
        raise UserError(
            f"{where}: mounting: expected [w, x, y, z] for each of {', '.join(SEGMENTS)}"
        )
    sensors = {}
    for seg in SEGMENTS:
        q = mounting[seg]
        if not (isinstance(q, list) and len(q) == 4 and all(isinstance(v, int | float) for v in q)):
            raise UserError(f"{where}: mounting.{seg}: expected [w, x, y, z], got {q!r}")
        n = float(np.linalg.norm(q))
        if abs(n - 1.0) > 1e-3:
            raise UserError(f"{where}: mounting.{seg}: expected a unit quaternion, norm {n:.4f}")
        w, x, y, z = (float(v) / n for v in q)
        sensors[seg] = replace(cfg.sensors[seg], mounting=(w, x, y, z), heading_rad=0.0)
    # Mountings and heading turns are found together: an entry without turns (older ones) had
    # the sensors share a heading.
    heading = entry.get("heading_rad")
    if heading is not None:
        if not isinstance(heading, dict) or not set(heading) <= set(SEGMENTS):
            raise UserError(f"{where}: heading_rad: expected a mapping of segment to radians")
        for seg, v in heading.items():
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise UserError(
                    f"{where}: heading_rad.{seg}: expected an angle in radians, got {v!r}"
                )
            sensors[seg] = replace(sensors[seg], heading_rad=float(v))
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
    body = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, allow_unicode=True)
    write_text(yaml_path, head + body, force=True)  # atomic; OS errors as one line
    return len(calibrations) - 1


def read_reference(path: Path) -> Reference:
    """Read reference.csv by column name (see the module docstring)."""
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read ({exc})") from None
    lines = [ln for ln in lines if ln.strip()]
    if not lines:
        raise UserError(f"{path}: empty reference file")
    names = [c.strip() for c in lines[0].split(",")]
    needed = ["SampleTimeFine"] + [f"{j}_{a}" for j in REFERENCE_JOINTS for a in "xyz"]
    missing = [c for c in needed if c not in names]
    if missing:
        raise UserError(f"{path}: line 1: missing column {missing[0]!r}")
    rows = []
    for no, ln in enumerate(lines[1:], start=2):
        parts = ln.split(",")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise UserError(f"{path}: line {no}: a field is not a number") from None
        if len(values) != len(names):
            raise UserError(f"{path}: line {no}: expected {len(names)} fields, found {len(values)}")
        rows.append(values)
    if not rows:
        raise UserError(f"{path}: no data rows")
    table = np.array(rows)
    col = {n: table[:, i] for i, n in enumerate(names)}
    stf = col["SampleTimeFine"].astype(np.int64)
    time_us = stf[0] + np.concatenate([[0], np.cumsum(np.diff(stf) % WRAP_US)])
    positions = {j: np.stack([col[f"{j}_{a}"] for a in "xyz"], axis=1) for j in REFERENCE_JOINTS}
    flex = {
        side: col[f"knee_flexion_{side}_deg"] for side in SIDES if f"knee_flexion_{side}_deg" in col
    }
    return Reference(time_us=time_us, positions=positions, knee_flexion_deg=flex)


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
            yaml.safe_dump(doc, fh, sort_keys=False, default_flow_style=None, allow_unicode=True)
        os.rename(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path
