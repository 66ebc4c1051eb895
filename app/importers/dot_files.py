"""Import five DOT CSV exports (one per segment) into a session folder.

The file → segment mapping comes from the command line or is guessed from the file names
(Pelvis, LFemur, RTibia, thigh_left, …). Sensors exported with `SyncStatus: Synced` share one
sample clock; for others the clock offsets are estimated from the files' StartTime headers
(millisecond resolution) and stored per sensor in session.yaml.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import replace
from datetime import datetime
from pathlib import Path

from legcap.alignment import common_clock_origin
from legcap.config import SEGMENTS, Config, checked_rate
from legcap.errors import UserError
from legcap.formats.dotcsv import SensorRecording, read_dot_csv
from legcap.formats.session import SensorSamples, write_session
from legcap.stream import near_origin
from legcap.types import Array

_KIND = (
    ("pelvis", r"pelvis|pelv|sacrum|waist|abdomen|trunk|hip(?!_)"),
    ("thigh", r"femur|thigh|upper[_ -]?leg|oberschenkel"),
    ("shank", r"tibia|shank|lower[_ -]?leg|calf|shin|unterschenkel"),
)
_SIDE = (("left", r"left|links|(^|[^a-z])l(?=[^a-z]|femur|tibia|thigh|shank)"),
         ("right", r"right|rechts|(^|[^a-z])r(?=[^a-z]|femur|tibia|thigh|shank)"))  # fmt: skip


def guess_segment(path: Path) -> str | None:
    """The segment a file name suggests (`LFemur_2021….csv` → thigh_left), or None."""
    name = path.stem.lower()
    kind = next((k for k, pattern in _KIND if re.search(pattern, name)), None)
    if kind is None:
        return None
    if kind == "pelvis":
        return "pelvis"
    sides = [s for s, pattern in _SIDE if re.search(pattern, name)]
    return f"{kind}_{sides[0]}" if len(sides) == 1 else None


def resolve_mapping(files: list[Path], explicit: dict[str, str]) -> dict[str, Path]:
    """segment → file from `--map FILE=SEGMENT` pairs, guessing the rest from the names."""
    mapping: dict[str, Path] = {}
    for f in files:
        seg = explicit.get(f.name) or explicit.get(str(f)) or guess_segment(f)
        if seg is None:
            raise UserError(f"{f}: cannot tell which segment this is; give --map {f.name}=SEGMENT")
        if seg not in SEGMENTS:
            raise UserError(f"--map {f.name}={seg}: expected one of {', '.join(SEGMENTS)}")
        if seg in mapping:
            raise UserError(f"{f} and {mapping[seg]} both map to {seg}; give --map for one of them")
        mapping[seg] = f
    missing = [s for s in SEGMENTS if s not in mapping]
    if missing:
        raise UserError(
            f"no file for {', '.join(missing)} (five files are needed, one per segment)"
        )
    return mapping


def describe_mapping(mapping: dict[str, Path]) -> str:
    """The segment → file mapping as the user confirms it (file names only)."""
    return "\n".join(
        ["file → segment:"] + [f"  {f.name:<40} → {seg}" for seg, f in mapping.items()]
    )


def _start_time_s(rec: SensorRecording) -> float | None:
    """The StartTime header as POSIX seconds (the app writes `2021-08-20_20:21:13_829 GMT+8`)."""
    text = rec.metadata.get("StartTime", "").strip()
    m = re.match(r"(\d{4}-\d\d-\d\d)[_ ](\d\d:\d\d:\d\d)[_.](\d{3})", text)
    if not m:
        return None
    return datetime.strptime(f"{m[1]} {m[2]}", "%Y-%m-%d %H:%M:%S").timestamp() + int(m[3]) / 1000


def _clock_offsets_us(recordings: dict[str, SensorRecording]) -> tuple[dict[str, float], str]:
    """Per-sensor offsets onto a common clock, and how they were found."""
    if all(r.metadata.get("SyncStatus", "").lower() == "synced" for r in recordings.values()):
        return {seg: 0.0 for seg in recordings}, "synced sensors (one shared sample clock)"
    read = {seg: _start_time_s(r) for seg, r in recordings.items()}
    starts = {seg: s for seg, s in read.items() if s is not None}
    if len(starts) < len(read):
        return {
            seg: 0.0 for seg in recordings
        }, "unsynced and no StartTime: clocks taken as they are"
    ref = SEGMENTS[0]
    origin = common_clock_origin(recordings)
    first = {seg: float(near_origin(r.time_us, origin)[0]) for seg, r in recordings.items()}
    offsets = {
        seg: (starts[seg] - starts[ref]) * 1e6 - (first[seg] - first[ref]) for seg in recordings
    }
    return offsets, "unsynced: offsets from the StartTime headers (±1 ms)"


def import_dot_files(
    mapping: dict[str, Path],
    out: Path,
    config: Config,
    *,
    mountings: dict[str, tuple[float, float, float, float]] | None = None,
    progress: Callable[[str], None] | None = None,
    subject: dict[str, str] | None = None,
) -> Path:
    """Write a session at `out` from one DOT CSV per segment (of `subject`: id, affected_side)."""
    say = progress or (lambda _m: None)
    recordings = {}
    quats: dict[str, Array] = {}
    for seg in SEGMENTS:
        rec = read_dot_csv(mapping[seg])
        if rec.quat is None:
            raise UserError(f"{mapping[seg]}: no orientation columns (Quat_* or Euler_*)")
        recordings[seg], quats[seg] = rec, rec.quat
        gyr = "with gyroscope" if rec.gyr_rad_s is not None else "no gyroscope"
        say(f"{seg:<12} ← {mapping[seg].name}: {rec.rows} rows, {rec.producer}, {gyr}")
    offsets, how = _clock_offsets_us(recordings)
    say(f"time base: {how}")
    rates = {r.nominal_rate_hz for r in recordings.values() if r.nominal_rate_hz is not None}
    rate = rates.pop() if len(rates) == 1 else config.rate_hz
    rate = checked_rate(rate, "the DOT files", "OutputRate")
    sensors = dict(config.sensors)
    for seg in SEGMENTS:
        m = (mountings or {}).get(seg, config.sensors[seg].mounting)
        tag = recordings[seg].metadata.get("DeviceTag") or seg
        sensors[seg] = replace(
            sensors[seg], device_tag=tag, mounting=m, clock_offset_us=offsets[seg]
        )
    cfg = replace(config, rate_hz=float(rate), sensors=sensors)
    origin = common_clock_origin(recordings)
    samples = {
        seg: SensorSamples(near_origin(rec.time_us, origin), quats[seg], rec.gyr_rad_s)
        for seg, rec in recordings.items()
    }
    source = {seg: str(mapping[seg]) for seg in SEGMENTS}
    recording: dict[str, object] = {"source": "legcap import", "files": source, "time_base": how}
    if subject:
        recording["subject"] = dict(subject)
    return write_session(out, cfg, samples, recording=recording)
