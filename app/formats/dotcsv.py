"""Xsens/Movella DOT CSV files: the reader for DOT exports and the writer of our session files.

Layout (xsens_dot_ble_and_csv.md §5): optional `sep=,` and `Key:,value` header lines (or the PC SDK's
single `Key: value,Key: value` line), then the column row — the first line starting with
`PacketCounter` or `SampleTimeFine` — then one sample per line. Our session files use the app's
real-time export layout ("Variant A") with `Measurement Mode:,Custom Mode 3` and the columns
PacketCounter,SampleTimeFine,Quat_W..Z,Gyr_X..Z (µs, deg/s), so any DOT-CSV reader opens them.

This module only parses text; nothing here touches the clock mapping or the filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from app import __version__
from app.errors import UserError

WRAP_US = 2**32  # SampleTimeFine is a uint32
QUAT_COLUMNS = ("Quat_W", "Quat_X", "Quat_Y", "Quat_Z")
EULER_COLUMNS = ("Euler_X", "Euler_Y", "Euler_Z")
GYR_COLUMNS = ("Gyr_X", "Gyr_Y", "Gyr_Z")
SESSION_COLUMNS = ("PacketCounter", "SampleTimeFine", *QUAT_COLUMNS, *GYR_COLUMNS)

#: Every column name a DOT producer is known to write (§5.2 column rows and recording fragments).
KNOWN_COLUMNS = frozenset(
    {"PacketCounter", "SampleTimeFine", "Status", "ClipCountAcc", "ClipCountGyr"}
    | set(QUAT_COLUMNS) | set(EULER_COLUMNS) | set(GYR_COLUMNS)
    | {f"{p}_{a}" for p in ("FreeAcc", "Acc", "Mag", "iq", "iv") for a in "XYZ"}
    | {f"dq_{a}" for a in "WXYZ"} | {"dv[1]", "dv[2]", "dv[3]"} | {"iq_W"}
)  # fmt: skip


@dataclass(frozen=True)
class SensorRecording:
    """One sensor's samples as read from a CSV file.

    time_us: `(N,)` the sample clock unwrapped (µs, int64, first sample at its raw value);
    quat: `(N, 4)` w, x, y, z (from Euler angles when the file has only those), or None;
    gyr_rad_s: `(N, 3)` body-frame angular rate (rad/s), or None when the file has no gyroscope;
    packet_counter: `(N,)` or None; columns: every parsed column by its raw name;
    bad_lines: (line number, reason) for each data line that was skipped.
    """

    path: Path
    producer: str
    metadata: dict[str, str]
    column_names: tuple[str, ...]
    columns: dict[str, NDArray[np.float64]]
    time_us: NDArray[np.int64]
    packet_counter: NDArray[np.int64] | None
    quat: NDArray[np.float64] | None
    gyr_rad_s: NDArray[np.float64] | None
    bad_lines: list[tuple[int, str]] = field(default_factory=list)

    @property
    def rows(self) -> int:
        return int(self.time_us.size)

    @property
    def nominal_rate_hz(self) -> float | None:
        """The rate the header states, else None."""
        text = self.metadata.get("OutputRate", "").strip().lower().removesuffix("hz").strip()
        try:
            rate = float(text)
        except ValueError:
            return None
        return rate if rate > 0 else None


def _header_pairs(line: str) -> list[tuple[str, str]]:
    """`Key:,value,,,` (app) or `Key: value,Key: value` (PC SDK) → [(key, value)]."""
    fields = [f.strip() for f in line.split(",")]
    while fields and fields[-1] == "":
        fields.pop()
    if not fields:
        return []
    if fields[0].endswith(":"):
        return [(fields[0][:-1].strip(), ",".join(fields[1:]).strip())]
    pairs = []
    for f in fields:
        key, sep, value = f.partition(":")
        if sep:
            pairs.append((key.strip(), value.strip()))
    return pairs


def _parse_rows(
    numbered: list[tuple[int, str]], n_cols: int
) -> tuple[NDArray[np.float64], NDArray[np.int64], list[tuple[int, str]]]:
    """(line number, text) data lines → `(rows, n_cols)` floats, the kept lines' numbers, and
    (line number, reason) for each line that does not parse."""
    numbers = np.array([no for no, _ in numbered], dtype=np.int64)
    try:  # fast path: every line well formed
        table = np.array([ln.split(",") for _, ln in numbered], dtype=float)
        if table.ndim == 2 and table.shape[1] == n_cols and np.all(np.isfinite(table)):
            return table, numbers, []
    except ValueError:
        pass
    bad: list[tuple[int, str]] = []
    out = np.empty((len(numbered), n_cols))
    keep = np.zeros(len(numbered), bool)
    for i, (no, ln) in enumerate(numbered):
        parts = ln.split(",")
        if len(parts) != n_cols:
            bad.append((no, f"expected {n_cols} fields, found {len(parts)}"))
            continue
        try:
            values = [float(p) for p in parts]
        except ValueError:
            bad.append((no, "a field is not a number"))
            continue
        if not all(math.isfinite(v) for v in values):
            bad.append((no, "a field is not a finite number"))
            continue
        out[i], keep[i] = values, True
    return out[keep], numbers[keep], bad


def _producer(metadata: dict[str, str], has_sep: bool, padded: bool) -> str:
    if metadata.get("AppVersion", "").startswith("legcap"):
        return "legcap"
    if not has_sep:
        return "dot-pc-sdk"
    if padded:
        return "dot-app-b"
    if "OutputRate" not in metadata and "Measurement Mode" not in metadata:
        return "dot-app-recording"
    return "dot-app-a"


def read_dot_csv(path: Path) -> SensorRecording:
    """Read a DOT export or one of our session files.

    A file that is not a DOT export (no column row), has no data, an unknown column or no time
    column raises `UserError` naming the file and line; a bad line inside a good file is skipped
    and listed in `bad_lines`.
    """
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise UserError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise UserError(f"{path}: not a text file (expected a DOT CSV export)") from None
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")

    metadata: dict[str, str] = {}
    header_end = None
    has_sep = padded = False
    for i, line in enumerate(lines[:40]):
        stripped = line.strip()
        if stripped.startswith(("PacketCounter", "SampleTimeFine")):
            header_end = i
            break
        if stripped.lower() == "sep=,":
            has_sep = True
            continue
        if stripped.endswith(",,"):
            padded = True
        for key, value in _header_pairs(stripped):
            metadata.setdefault(key, value)
    if header_end is None:
        raise UserError(
            f"{path}: not a DOT export: no column row starting with PacketCounter or "
            "SampleTimeFine in the first 40 lines"
        )
    names = tuple(c.strip() for c in lines[header_end].split(","))
    while names and names[-1] == "":
        names = names[:-1]
    unknown = [c for c in names if c not in KNOWN_COLUMNS]
    if unknown:
        raise UserError(
            f"{path}: line {header_end + 1}: unknown column {unknown[0]!r} "
            "(expected DOT export columns such as SampleTimeFine, Quat_W, Gyr_X)"
        )
    if "SampleTimeFine" not in names:
        raise UserError(f"{path}: line {header_end + 1}: no SampleTimeFine column")

    numbered = [(i + 1, ln) for i, ln in enumerate(lines) if i > header_end and ln.strip()]
    if not numbered:
        raise UserError(f"{path}: no data rows after the column row (line {header_end + 1})")
    table, line_numbers, bad = _parse_rows(numbered, len(names))
    if table.shape[0] == 0:
        no, why = bad[0]
        raise UserError(f"{path}: line {no}: {why}; no readable data rows")
    columns = {name: table[:, i] for i, name in enumerate(names)}
    producer = _producer(metadata, has_sep, padded)

    # The sample clock: µs, or 100 µs ticks in PC SDK logs (xsens_dot_ble_and_csv.md §5.4).
    tick_us = 100 if producer == "dot-pc-sdk" else 1
    wrap = WRAP_US // tick_us
    stf = columns["SampleTimeFine"].astype(np.int64)
    step = np.diff(stf) % wrap
    if np.any(step > wrap // 2):
        # The clock went backwards (a reboot, or a line out of order): keep it monotonic and
        # report the lines dropped. Reboots as new clock segments are the recordings issue's.
        keep = np.ones(stf.size, bool)
        last = stf[0]
        for i in range(1, stf.size):
            if (stf[i] - last) % wrap > wrap // 2:
                keep[i] = False
            else:
                last = stf[i]
        bad = sorted(bad + [(int(no), "sample clock went backwards") for no in line_numbers[~keep]])
        columns = {k: v[keep] for k, v in columns.items()}
        stf = stf[keep]
        step = np.diff(stf) % wrap
    time_us = (stf[0] + np.concatenate([[0], np.cumsum(step)])) * tick_us

    quat = None
    if all(c in columns for c in QUAT_COLUMNS):
        quat = np.stack([columns[c] for c in QUAT_COLUMNS], axis=1)
    elif all(c in columns for c in EULER_COLUMNS):
        # DOT Euler angles: ZYX order (yaw about z, pitch about y, roll about x), degrees.
        e = np.stack([columns["Euler_Z"], columns["Euler_Y"], columns["Euler_X"]], axis=1)
        quat = Rotation.from_euler("ZYX", e, degrees=True).as_quat(scalar_first=True)
    gyr = None
    if all(c in columns for c in GYR_COLUMNS):
        gyr = np.radians(np.stack([columns[c] for c in GYR_COLUMNS], axis=1))
    pc = columns["PacketCounter"].astype(np.int64) if "PacketCounter" in columns else None
    return SensorRecording(
        path=path,
        producer=producer,
        metadata=metadata,
        column_names=names,
        columns=columns,
        time_us=time_us,
        packet_counter=pc,
        quat=quat,
        gyr_rad_s=gyr,
        bad_lines=bad,
    )


def session_csv_header(device_tag: str, rate_hz: float, start_time: str) -> str:
    """The header our sensor files carry: the DOT app's Variant A with Custom Mode 3."""
    return (
        "sep=,\n"
        f"DeviceTag:,{device_tag}\n"
        "FirmwareVersion:,unknown\n"
        f"AppVersion:,legcap {__version__}\n"
        "SyncStatus:,Synced\n"
        f"OutputRate:,{round(rate_hz)}Hz\n"
        "FilterProfile:,General\n"
        "Measurement Mode:,Custom Mode 3\n"
        f"StartTime: ,{start_time}\n"
        f"legcap {__version__} session file\n"
        "\n" + ",".join(SESSION_COLUMNS) + "\n"
    )


def format_session_rows(
    packet_counter: NDArray[np.int64],
    sample_time_us: NDArray[np.int64],
    quat: NDArray[np.float64],
    gyr_rad_s: NDArray[np.float64],
) -> str:
    """Data lines for a session file: SampleTimeFine wrapped like the sensor's uint32 clock."""
    stf = np.asarray(sample_time_us, dtype=np.int64) % WRAP_US
    gyr_deg = np.degrees(gyr_rad_s)
    rows = np.column_stack([quat, gyr_deg])
    body = "\n".join(
        f"{int(pc)},{int(t)}," + ",".join(f"{v:.9f}" for v in r[:4]) + ","
        + ",".join(f"{v:.6f}" for v in r[4:])
        for pc, t, r in zip(packet_counter, stf, rows, strict=True)
    )  # fmt: skip
    return body + "\n" if body else ""
