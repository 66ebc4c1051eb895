"""Xsens/Movella DOT CSV files: the reader for DOT exports and the writer of our session files.

Layout (docs/dot_protocol.md §5): optional `sep=,` and `Key:,value` header lines (or the PC SDK's
single `Key: value,Key: value` line, or none), then the column row — the first line starting with
`PacketCounter` or `SampleTimeFine` — then one sample per line. Our session files use the app's
real-time export layout ("Variant A") with `Measurement Mode:,Custom Mode 3` and the columns
PacketCounter,SampleTimeFine,Quat_W..Z,Gyr_X..Z (µs, deg/s), so any DOT-CSV reader opens them.

Producers told apart (`SensorRecording.producer`):

* ``legcap``: our own files (`AppVersion:,legcap …`);
* ``dot-pc-sdk``: PC SDK `enableLogging` logs — no `sep=,`, one metadata line or none, no
  PacketCounter column, SampleTimeFine in 100 µs ticks;
* ``dot-app-b``: the app's "Variant B" — header values padded with commas, data fields separated
  by ", ";
* ``dot-app-recording``: the app's export of an on-sensor recording — no OutputRate or Measurement
  Mode lines, PacketCounter from 0, typically 120 Hz;
* ``dot-app-a``: the app's real-time export "Variant A" (everything else with a PacketCounter).

Quirks every producer or a crash can leave, all handled: a UTF-8 BOM, CRLF or CR line ends, no
trailing newline, header values and data rows padded with empty fields, ", " separators, blank
lines, a torn last line (a partial row), a bad line anywhere (skipped and listed in `bad_lines`),
a Latin-1 copyright sign (a file re-saved by a spreadsheet). A `nan` cell is a missing value, not
a bad line (the recorder writes `nan` gyroscope cells for a sensor that sends none); an infinity
or a counter that is not a whole number is a bad line.

The sample clock (docs/conventions.md "Time base") is a uint32 µs counter (PC SDK: µs / 100): a step
that is huge *forward* modulo 2³² is a wrap and is unwrapped. A backward step of at most
`REBOOT_BACKSTEP_US` is a line out of order (dropped, listed as a bad line); a larger one is a
sensor reboot and starts a new clock segment (`clock_segments`) — unless it is a single stray line
the clock comes straight back from. A reboot's duration cannot be known from the file: the new
segment is placed one nominal period after the previous segment's last sample.

This module only parses text; nothing here touches the clock mapping or the filter.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from legcap import __version__
from legcap.ble.configuration import OUTPUT_RATES_HZ  # an inferred rate snaps to these
from legcap.errors import UserError
from legcap.formats.csvrows import parse_rows
from legcap.quaternion import from_rotation
from legcap.stream import WRAP_US
from legcap.types import Array, BoolArray, IntArray

#: PC SDK logs count SampleTimeFine in 100 µs ticks (docs/dot_protocol.md §5.4, §7.3).
PC_SDK_TICK_US = 100
#: A backward clock step longer than this (µs) is a reboot, shorter ones are lines out of order.
#: One second is 60 samples at 60 Hz: far more than any reordering, far less than a boot takes.
REBOOT_BACKSTEP_US = 1_000_000
#: The column row must appear within this many lines (every known header has at most 11).
HEADER_SCAN_LINES = 40

QUAT_COLUMNS = ("Quat_W", "Quat_X", "Quat_Y", "Quat_Z")
EULER_COLUMNS = ("Euler_X", "Euler_Y", "Euler_Z")
GYR_COLUMNS = ("Gyr_X", "Gyr_Y", "Gyr_Z")
SESSION_COLUMNS = ("PacketCounter", "SampleTimeFine", *QUAT_COLUMNS, *GYR_COLUMNS)
PRODUCERS = ("dot-app-a", "dot-app-b", "dot-app-recording", "dot-pc-sdk", "legcap")

#: Every column name a DOT producer is known to write (§5.2 column rows and recording fragments).
KNOWN_COLUMNS = frozenset(
    {"PacketCounter", "SampleTimeFine", "Status", "ClipCountAcc", "ClipCountGyr"}
    | set(QUAT_COLUMNS) | set(EULER_COLUMNS) | set(GYR_COLUMNS)
    | {f"{p}_{a}" for p in ("FreeAcc", "Acc", "Mag", "iq", "iv") for a in "XYZ"}
    | {f"dq_{a}" for a in "WXYZ"} | {"dv[1]", "dv[2]", "dv[3]"} | {"iq_W"}
)  # fmt: skip

#: The two DOT Bluetooth OUIs (§7.5): D4:CA:6E (DOT v1) and D4:22:CD; file names carry the address.
_ADDRESS = re.compile(
    r"(?<![0-9A-Fa-f])(D4([-:]?)(?:CA\2?6E|22\2?CD)(?:\2?[0-9A-F]{2}){3})(?![0-9A-Fa-f])",
    re.IGNORECASE,
)
_START_TIME = re.compile(
    r"(\d{4})-(\d{2})-(\d{2})[ _T](\d{2}):(\d{2}):(\d{2})(?:[._,](\d{1,6}))?\s*(.*)$"
)
#: Zone names seen in (or likely in) DOT app start times (hours east of UTC; "" = none given);
#: other names leave the start time unparsed rather than guessed.
_ZONE_HOURS: dict[str, int | None] = {
    "": None, "Z": 0, "UTC": 0, "GMT": 0, "WET": 0, "WEST": 1, "CET": 1, "CEST": 2, "EET": 2,
    "EEST": 3,
}  # fmt: skip


def _key(name: str) -> str:
    """A metadata key without spaces and case: `Measurement Mode` = `MeasurementMode`."""
    return "".join(name.split()).lower()


@dataclass(frozen=True)
class SensorRecording:
    """One sensor's samples as read from a CSV file.

    time_us: `(N,)` the sample clock unwrapped (µs, int64, first sample at its raw value; later
    clock segments continue one nominal period after the previous one);
    quat: `(N, 4)` w, x, y, z (from Euler angles when the file has only those; NaN where a row
    has `nan`), or None when the file has no orientation (or only `nan`);
    gyr_rad_s: `(N, 3)` body-frame angular rate (rad/s), or None when the file has no gyroscope
    (or only `nan` in its Gyr columns);
    packet_counter: `(N,)` or None; columns: every parsed column by its raw name (file units;
    SampleTimeFine as written, i.e. wrapped and in the file's ticks);
    bad_lines: (line number, reason) for each data line that was skipped;
    clock_segments: row index where each sample-clock segment starts (a new one after a reboot);
    tick_us: the file's SampleTimeFine unit (µs; 100 in PC SDK logs).
    """

    path: Path
    producer: str
    metadata: dict[str, str]
    column_names: tuple[str, ...]
    columns: dict[str, Array]
    time_us: IntArray
    packet_counter: IntArray | None
    quat: Array | None
    gyr_rad_s: Array | None
    bad_lines: list[tuple[int, str]] = field(default_factory=list)
    clock_segments: tuple[int, ...] = (0,)
    tick_us: int = 1

    @property
    def rows(self) -> int:
        return int(self.time_us.size)

    # -- metadata ----------------------------------------------------------------------------
    def meta(self, key: str) -> str | None:
        """A header value by key, ignoring case and spaces (`StartTime: ,` = `StartTime:`), or
        None when the header lacks it or leaves it empty."""
        want = _key(key)
        for k, v in self.metadata.items():
            if _key(k) == want:
                return v or None
        return None

    @property
    def device_tag(self) -> str | None:
        return self.meta("DeviceTag")

    @property
    def firmware(self) -> str | None:
        return self.meta("FirmwareVersion")

    @property
    def app_version(self) -> str | None:
        return self.meta("AppVersion")

    @property
    def measurement_mode(self) -> str | None:
        """Free-form payload title, e.g. `Sensor fusion Mode - Extended (Quaternion)`."""
        return self.meta("Measurement Mode")

    @property
    def filter_profile(self) -> str | None:
        return self.meta("FilterProfile")

    @property
    def sync_status(self) -> str | None:
        """As written: `Synced`, `Un-synced`, or the PC SDK's `Unknown (Synced/Un-synced)`."""
        return self.meta("SyncStatus")

    @property
    def synced(self) -> bool | None:
        """True for `Synced`, False for `Un-synced`, None when unknown."""
        status = _key(self.sync_status or "")
        return {"synced": True, "un-synced": False, "unsynced": False}.get(status)

    @property
    def start_time(self) -> str | None:
        """The header's start time as written (each producer has its own format)."""
        return self.meta("StartTime")

    @property
    def start_datetime(self) -> datetime | None:
        """The start time parsed: timezone-aware when the file names a known zone (`GMT+8`,
        `+0100`, `CET`, `UTC`), naive when it names none, None when it does not parse."""
        return _parse_start_time(self.start_time)

    @property
    def address(self) -> str | None:
        """The sensor's Bluetooth address when the file name carries it (recording exports,
        PC SDK logs), as `D4:CA:6E:F1:78:60`; else None."""
        m = _ADDRESS.search(self.path.name)
        if m is None:
            return None
        hexdigits = re.sub(r"[-:]", "", m.group(1)).upper()
        return ":".join(hexdigits[i : i + 2] for i in range(0, 12, 2))

    # -- rate and gaps -----------------------------------------------------------------------
    @property
    def nominal_rate_hz(self) -> float | None:
        """The rate the header states (`OutputRate:,60Hz`, PC SDK `OutputRate: 60`), else None."""
        return _header_rate_hz(self.metadata)

    @property
    def rate_hz(self) -> float | None:
        """The nominal rate: the header's, else from the median sample interval (snapped to the
        nearest DOT rate within 2 %), else None (fewer than two samples). Without a header rate a
        file that lost more than half its samples reads as a lower rate."""
        nominal = self.nominal_rate_hz
        if nominal is not None:
            return nominal
        step = _typical_step_us(self._steps_us(), None)
        return None if step is None else _snap_rate(1e6 / step)

    @property
    def period_us(self) -> float | None:
        """The clock step of one sample (µs): the mean of the single-sample steps (within ±25 %
        of the nominal period), else the nominal period; None without a rate.

        The DOT's own step is what gap counting must use: at 60 Hz it steps 16667 µs, not
        16666.67, which would miscount gaps longer than about 7 minutes."""
        rate = self.rate_hz
        return None if rate is None else _typical_step_us(self._steps_us(), 1e6 / rate)

    def _steps_us(self) -> IntArray:
        """Clock steps between consecutive samples of the same clock segment (µs)."""
        steps = np.diff(self.time_us)
        if len(self.clock_segments) > 1:
            inside = np.ones(steps.size, bool)
            inside[np.asarray(self.clock_segments[1:]) - 1] = False
            steps = steps[inside]
        return steps

    def gaps(self) -> list[tuple[int, int]]:
        """(row index of the last sample before the gap, samples missing) for every gap inside a
        clock segment; the unknown time of a reboot is not a gap."""
        period = self.period_us
        if period is None:
            return []
        steps = np.diff(self.time_us)
        missing = np.rint(steps / period).astype(np.int64) - 1
        if len(self.clock_segments) > 1:
            missing[np.asarray(self.clock_segments[1:]) - 1] = 0
        rows = np.flatnonzero(missing > 0)
        return [(int(i), int(missing[i])) for i in rows]

    @property
    def missing_samples(self) -> int:
        """Ticks of the nominal rate with no sample, between the first and last sample."""
        return sum(n for _, n in self.gaps())


def _header_rate_hz(metadata: dict[str, str]) -> float | None:
    """`OutputRate` (`60Hz`, `60`, `60 Hz`) in Hz, or None when absent or not a positive number."""
    text = next((v for k, v in metadata.items() if _key(k) == "outputrate"), "")
    try:
        rate = float(text.strip().lower().removesuffix("hz").strip())
    except ValueError:
        return None
    return rate if rate > 0 and math.isfinite(rate) else None


def _typical_step_us(steps: IntArray, around: float | None) -> float | None:
    """The mean of the steps within ±25 % of `around` (default: the median positive step), or
    `around` when none are; None when there is no step at all."""
    positive = steps[steps > 0]
    if around is None:
        if positive.size == 0:
            return None
        around = float(np.median(positive))
    near = positive[(positive > 0.75 * around) & (positive < 1.25 * around)]
    return float(near.mean()) if near.size else around


def _snap_rate(rate_hz: float) -> float:
    """The nearest DOT output rate when within 2 % (PC SDK ticks make 60 Hz read 59.9–60.2)."""
    best = min(OUTPUT_RATES_HZ, key=lambda r: abs(r - rate_hz))
    return best if abs(best - rate_hz) <= 0.02 * best else rate_hz


def _parse_start_time(text: str | None) -> datetime | None:
    """`2021-08-20_20:21:13_829 GMT+8`, `2024-12-09 11:37:39.631 +0100`, `2024-05-07 18:55:41.397`,
    `2024-12-10_14:33:40_194 CET` → datetime (see `SensorRecording.start_datetime`)."""
    m = _START_TIME.match((text or "").strip())
    if m is None:
        return None
    y, mo, d, h, mi, s = (int(g) for g in m.groups()[:6])
    frac = m.group(7) or "0"
    micro = int(frac.ljust(6, "0"))
    zone = m.group(8).strip()
    tz: timezone | None
    named = re.fullmatch(r"(?:(UTC|GMT|Z)\s*)?([+-])(\d{1,2})(?::?(\d{2}))?", zone, re.IGNORECASE)
    if named is not None:
        sign = -1 if named.group(2) == "-" else 1
        offset = timedelta(hours=int(named.group(3)), minutes=int(named.group(4) or 0))
        if offset >= timedelta(hours=24):
            return None
        tz = timezone(sign * offset)
    elif zone.upper() in _ZONE_HOURS:
        hours = _ZONE_HOURS[zone.upper()]
        tz = None if hours is None else timezone(timedelta(hours=hours))
    else:
        return None  # a zone we cannot interpret: no time rather than a wrong one
    try:
        return datetime(y, mo, d, h, mi, s, micro, tzinfo=tz)
    except ValueError:
        return None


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
        if sep and key.strip():
            pairs.append((key.strip(), value.strip()))
    return pairs


def _unwrap_clock(
    raw_us: IntArray, line_numbers: IntArray, period_us: float
) -> tuple[IntArray, BoolArray, tuple[int, ...], list[tuple[int, str]]]:
    """Raw uint32 clock values (µs) → (unwrapped times of the kept rows, keep mask over the
    input rows, clock segment starts as indices into the kept rows, dropped lines)."""
    step = np.diff(raw_us) % WRAP_US
    if not np.any(step > WRAP_US // 2):  # the common case: every step forward (wraps included)
        time_us = raw_us[0] + np.concatenate([[0], np.cumsum(step)])
        return time_us, np.ones(raw_us.size, bool), (0,), []

    def forward(a: int, b: int) -> int:
        """Forward distance from clock value a to b (µs), modulo the wrap."""
        return (b - a) % WRAP_US

    raw = [int(v) for v in raw_us]
    n = len(raw)
    keep = np.ones(n, bool)
    time_us = np.empty(n, np.int64)
    time_us[0] = raw[0]
    starts = [0]
    dropped: list[tuple[int, str]] = []
    last, prev = 0, -1  # the last kept row, and the kept row before it (-1: unknown)
    last_jumped = False  # whether the last kept row came after a forward step > the tolerance
    for i in range(1, n):
        fwd = forward(raw[last], raw[i])
        if fwd > WRAP_US // 2:
            back = WRAP_US - fwd
            if back <= REBOOT_BACKSTEP_US:
                keep[i] = False
                dropped.append((i, f"sample clock went back {back / 1e3:.1f} ms (out of order)"))
                continue
            # A long way back: a single stray line, or a reboot. A stray line is one the clock
            # comes straight back from: the next line (a stray low value), or this line relative
            # to the row before the last (a stray high value, kept so far as a gap).
            if i + 1 < n and forward(raw[last], raw[i + 1]) <= REBOOT_BACKSTEP_US:
                keep[i] = False
                dropped.append((i, f"sample clock jumped back {back / 1e6:.3f} s for one line"))
                continue
            if last_jumped and prev >= 0 and forward(raw[prev], raw[i]) <= REBOOT_BACKSTEP_US:
                keep[last] = False
                ahead = forward(raw[prev], raw[last]) / 1e6
                dropped.append((last, f"sample clock jumped ahead {ahead:.3f} s for one line"))
                last, prev = prev, -1
                fwd = forward(raw[last], raw[i])
            else:  # a reboot: its duration is unknown, continue one nominal period later
                starts.append(i)
                time_us[i] = time_us[last] + round(period_us)
                last, prev, last_jumped = i, last, False
                continue
        time_us[i] = time_us[last] + fwd
        last_jumped = fwd > REBOOT_BACKSTEP_US
        last, prev = i, last
    kept_index = np.cumsum(keep) - 1
    segments = tuple(int(kept_index[i]) for i in starts if keep[i])
    if not segments or segments[0] != 0:
        segments = (0, *segments)
    reasons = [(int(line_numbers[i]), why) for i, why in dropped]
    return time_us[keep], keep, tuple(sorted(set(segments))), reasons


def _decode(path: Path, raw: bytes) -> str:
    """Bytes → text with `\\n` line ends; UTF-8 (BOM or not), else Latin-1 for text files."""
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        if b"\x00" in raw[:4096]:
            line = raw[: exc.start].count(b"\n") + 1
            raise UserError(
                f"{path}: line {line}: not a text file (expected a DOT CSV export)"
            ) from None
        text = raw.decode("latin-1")  # e.g. © saved as one byte by a spreadsheet
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


def _read_text(path: Path) -> str:
    """The file's text (`_decode`); an unreadable or empty file is a `UserError`."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise UserError(f"{path}: cannot read ({exc.strerror or exc})") from None
    text = _decode(path, raw)
    if not text or text.isspace():  # (isspace stops at the first character that is not)
        raise UserError(f"{path}: line 1: empty file (expected a DOT CSV export)")
    return text


@dataclass(frozen=True)
class _Header:
    """What precedes the samples: the metadata, its layout, and where the data block starts.

    column_line: the column row's line number (1-based); data_start: the offset of the first
    data line in the text; padded: header values padded with commas (Variant B)."""

    metadata: dict[str, str]
    has_sep: bool
    padded: bool
    names: tuple[str, ...]
    column_line: int
    data_start: int


def _read_header(path: Path, text: str) -> _Header:
    """The header lines up to the column row, scanned line by line without splitting the
    (possibly large) data block; the column row is checked by `_column_names`."""
    metadata: dict[str, str] = {}
    has_sep = padded = False
    pos = 0
    for i in range(HEADER_SCAN_LINES):
        end = text.find("\n", pos)
        line = text[pos:] if end < 0 else text[pos:end]
        stripped = line.strip()
        if stripped.startswith(("PacketCounter", "SampleTimeFine")):
            names = _column_names(path, stripped, i + 1)
            data_start = len(text) if end < 0 else end + 1
            return _Header(metadata, has_sep, padded, names, i + 1, data_start)
        if stripped.lower().startswith("sep="):
            if stripped[4:5] != ",":
                raise UserError(
                    f"{path}: line {i + 1}: separator {stripped[4:]!r} is not supported "
                    "(DOT exports use ',')"
                )
            has_sep = True
        else:
            padded = padded or stripped.endswith(",,")
            for key, value in _header_pairs(stripped):
                metadata.setdefault(key, value)
        if end < 0:
            break
        pos = end + 1
    first = text.lstrip().split("\n", 1)[0].strip()
    raise UserError(
        f"{path}: not a DOT export: no column row starting with PacketCounter or "
        f"SampleTimeFine in lines 1–{HEADER_SCAN_LINES} (line 1 reads {first[:60]!r})"
    )


def _column_names(path: Path, column_row: str, column_line: int) -> tuple[str, ...]:
    """The column row's names; unknown, repeated or incomplete columns are a `UserError`."""
    names = tuple(c.strip() for c in column_row.split(","))
    while names and names[-1] == "":
        names = names[:-1]
    unknown = [c for c in names if c not in KNOWN_COLUMNS]
    if unknown:
        raise UserError(
            f"{path}: line {column_line}: unknown column {unknown[0]!r} "
            "(expected DOT export columns such as SampleTimeFine, Quat_W, Gyr_X)"
        )
    twice = sorted({c for c in names if names.count(c) > 1})
    if twice:
        raise UserError(f"{path}: line {column_line}: column {twice[0]!r} appears twice")
    if "SampleTimeFine" not in names:
        raise UserError(f"{path}: line {column_line}: no SampleTimeFine column")
    for group in (QUAT_COLUMNS, EULER_COLUMNS, GYR_COLUMNS):
        have = [c for c in group if c in names]
        if have and len(have) != len(group):
            lacking = next(c for c in group if c not in names)
            raise UserError(f"{path}: line {column_line}: {have[0]} without {lacking}")
    return names


def _producer(header: _Header, text: str) -> str:
    """Which program wrote the file, from the header's shape (see the module docstring)."""
    keys = {_key(k): v for k, v in header.metadata.items()}
    if keys.get("appversion", "").startswith("legcap"):
        return "legcap"
    if not header.has_sep and "PacketCounter" not in header.names:
        return "dot-pc-sdk"
    spaced = ", " in text[header.data_start : header.data_start + 4096]  # Variant B's data
    if header.padded or spaced:
        return "dot-app-b"
    if "outputrate" not in keys and "measurementmode" not in keys:
        return "dot-app-recording"
    return "dot-app-a"


def _read_rows(
    path: Path, text: str, header: _Header, tick_us: int
) -> tuple[Array, IntArray, list[tuple[int, str]]]:
    """The data rows (`parse_rows`) whose counters are valid: (table, their line numbers, bad
    lines with reasons, in line order). A file without one such row is a `UserError`."""
    names = header.names
    table, line_numbers, bad = parse_rows(text, header.column_line + 1, names, header.data_start)
    if table.shape[0] == 0 and not bad:
        raise UserError(f"{path}: line {header.column_line}: no data rows after the column row")
    if table.shape[0] > 0:
        table, line_numbers, bad = _drop_bad_counters(table, line_numbers, bad, names, tick_us)
    if table.shape[0] == 0:
        no, why = bad[0]
        raise UserError(f"{path}: line {no}: {why}; no readable data rows")
    return table, line_numbers, bad


def _drop_bad_counters(
    table: Array,
    line_numbers: IntArray,
    bad: list[tuple[int, str]],
    names: tuple[str, ...],
    tick_us: int,
) -> tuple[Array, IntArray, list[tuple[int, str]]]:
    """Rows whose counters are not counters become bad lines: SampleTimeFine must be a uint32
    (in ticks of `tick_us` µs), PacketCounter a whole number ≥ 0."""
    stf = table[:, names.index("SampleTimeFine")]
    valid = (stf == np.floor(stf)) & (stf >= 0) & (stf < WRAP_US / tick_us)
    why_not = {"SampleTimeFine": "SampleTimeFine is not a uint32 clock value"}
    if "PacketCounter" in names:
        pc_col = table[:, names.index("PacketCounter")]
        pc_ok = (pc_col == np.floor(pc_col)) & (pc_col >= 0)
        why_not["PacketCounter"] = "PacketCounter is not a whole number ≥ 0"
    else:
        pc_ok = np.ones(stf.size, bool)
    if (valid & pc_ok).all():
        return table, line_numbers, bad
    for k in np.flatnonzero(~(valid & pc_ok)):
        which = "SampleTimeFine" if not valid[k] else "PacketCounter"
        bad.append((int(line_numbers[k]), why_not[which]))
    bad.sort()
    return table[valid & pc_ok], line_numbers[valid & pc_ok], bad


def _sample_clock(
    table: Array, line_numbers: IntArray, header: _Header, tick_us: int
) -> tuple[IntArray, BoolArray, tuple[int, ...], list[tuple[int, str]]]:
    """The samples' clock in µs, unwrapped (`_unwrap_clock`, which needs the nominal period for a
    reboot: the header's rate, else the median forward step, else the DOT default of 60 Hz)."""
    # PC SDK ticks are the µs clock / 100, so ×100 and unwrap mod 2³².
    raw_us = table[:, header.names.index("SampleTimeFine")].astype(np.int64) * tick_us
    header_rate = _header_rate_hz(header.metadata)
    if header_rate is not None:
        period_us = 1e6 / header_rate
    else:
        fwd = np.diff(raw_us) % WRAP_US
        fwd = fwd[(fwd > 0) & (fwd <= WRAP_US // 2)]
        period_us = float(np.median(fwd)) if fwd.size else 1e6 / 60
    return _unwrap_clock(raw_us, line_numbers, period_us)


def _orientation(columns: dict[str, Array], table: Array, names: tuple[str, ...]) -> Array | None:
    """`(N, 4)` w, x, y, z from the Quat or else the Euler columns; None without either, or when
    they are NaN on every row (our session files write `nan` for what a sensor does not send)."""
    quat = None
    at = names.index("Quat_W") if "Quat_W" in names else -1
    if names[at : at + 4] == QUAT_COLUMNS:  # side by side, as every DOT layout has them
        quat = table[:, at : at + 4]  # a view: `columns` keeps the table anyway
    elif "Quat_W" in columns:
        quat = np.stack([columns[c] for c in QUAT_COLUMNS], axis=1)
    elif "Euler_X" in columns:
        # DOT Euler angles (§2.3): X roll, Y pitch, Z yaw, degrees, ZYX (aerospace) sequence, i.e.
        # q = q_z(yaw) ⊗ q_y(pitch) ⊗ q_x(roll): scipy's intrinsic "ZYX".
        e = np.stack([columns["Euler_Z"], columns["Euler_Y"], columns["Euler_X"]], axis=1)
        quat = from_rotation(Rotation.from_euler("ZYX", e, degrees=True))
    if quat is not None and np.isnan(quat).all():
        return None
    return quat


def _gyroscope(columns: dict[str, Array]) -> Array | None:
    """`(N, 3)` body-frame rate (rad/s) from the Gyr columns (deg/s); None as for `_orientation`."""
    if "Gyr_X" not in columns:
        return None
    gyr = np.radians(np.stack([columns[c] for c in GYR_COLUMNS], axis=1))
    return None if np.isnan(gyr).all() else gyr


def read_dot_csv(path: Path | str) -> SensorRecording:
    """Read a DOT export (any producer of the module docstring) or one of our session files.

    A file that is not a DOT export (no column row), has no data, an unknown or duplicated column,
    no time column, or no readable data row raises one `UserError` naming the file and line; a
    bad line inside a good file is skipped and listed in `bad_lines`.
    """
    path = Path(path)
    text = _read_text(path)
    header = _read_header(path, text)
    producer = _producer(header, text)
    tick_us = PC_SDK_TICK_US if producer == "dot-pc-sdk" else 1
    table, line_numbers, bad = _read_rows(path, text, header, tick_us)
    time_us, keep, segments, dropped = _sample_clock(table, line_numbers, header, tick_us)
    if dropped:
        bad = sorted(bad + dropped)
        table = table[keep]
    columns = {name: table[:, i] for i, name in enumerate(header.names)}
    pc = columns["PacketCounter"].astype(np.int64) if "PacketCounter" in columns else None
    return SensorRecording(
        path=path,
        producer=producer,
        metadata=header.metadata,
        column_names=header.names,
        columns=columns,
        time_us=time_us,
        packet_counter=pc,
        quat=_orientation(columns, table, header.names),
        gyr_rad_s=_gyroscope(columns),
        bad_lines=bad,
        clock_segments=segments,
        tick_us=tick_us,
    )


def summarize(rec: SensorRecording) -> dict[str, Any]:
    """One file's `legcap inspect --json` object (plain JSON types).

    rate_hz: nominal (header, else the median sample interval); measured_rate_hz: samples
    received per second, (rows − 1) / duration; duration_s: first to last sample on the unwrapped
    clock (s); missing_samples: nominal ticks with no sample inside the clock segments (a reboot's
    unknown gap is not counted); gaps: [start_s, n_missing] with start_s the time of the first
    missing tick, seconds from the file's first sample; columns: the raw column names.
    """
    duration_s = float(rec.time_us[-1] - rec.time_us[0]) / 1e6 if rec.rows else 0.0
    period = rec.period_us
    gaps = []
    if period is not None:
        t0 = int(rec.time_us[0])
        for row, n in rec.gaps():
            start_s = (float(rec.time_us[row] - t0) + period) / 1e6
            gaps.append([round(start_s, 6), n])
    rate = rec.rate_hz
    return {
        "producer": rec.producer,
        "device_tag": rec.device_tag,
        "rate_hz": None if rate is None else float(rate),
        "measured_rate_hz": round((rec.rows - 1) / duration_s, 4) if duration_s > 0 else None,
        "rows": rec.rows,
        "bad_lines": len(rec.bad_lines),
        "duration_s": round(duration_s, 6),
        "missing_samples": sum(n for _, n in gaps),
        "gaps": gaps,
        "columns": list(rec.column_names),
    }


def summary_table(summaries: Iterable[tuple[str, dict[str, Any]]]) -> str:
    """`legcap inspect`'s table: one row per (name, `summarize` object)."""
    lines = [
        f"{'':<14} {'producer':<17} {'tag':<12} {'rate Hz':>7} {'rows':>7} {'missing':>7} "
        f"{'gaps':>5} {'bad':>4} {'duration s':>10}"
    ]
    for name, r in summaries:
        lines.append(
            f"{name:<14} {r['producer']:<17} {str(r['device_tag'])[:12]:<12} {r['rate_hz']:>7.3g} "
            f"{r['rows']:>7} {r['missing_samples']:>7} {len(r['gaps']):>5} {r['bad_lines']:>4} "
            f"{r['duration_s']:>10.2f}"
        )
    return "\n".join(lines)


def session_csv_header(
    device_tag: str, rate_hz: float, start_time: str, *, gyro: bool = True
) -> str:
    """The header our sensor files carry: the DOT app's Variant A, Custom Mode 3 (quaternion +
    gyroscope); without a gyroscope the Gyr columns are left out."""
    mode = "Custom Mode 3" if gyro else "Sensor fusion Mode - Extended (Quaternion)"
    columns = SESSION_COLUMNS if gyro else SESSION_COLUMNS[:6]
    return (
        "sep=,\n"
        f"DeviceTag:,{device_tag}\n"
        "FirmwareVersion:,unknown\n"
        f"AppVersion:,legcap {__version__}\n"
        "SyncStatus:,Synced\n"
        f"OutputRate:,{round(rate_hz)}Hz\n"
        "FilterProfile:,General\n"
        f"Measurement Mode:,{mode}\n"
        f"StartTime: ,{start_time}\n"
        f"legcap {__version__} session file\n"
        "\n" + ",".join(columns) + "\n"
    )


def format_session_rows(
    packet_counter: IntArray,
    sample_time_us: IntArray,
    quat: Array,
    gyr_rad_s: Array | None,
) -> str:
    """Data lines for a session file: SampleTimeFine wrapped like the sensor's uint32 clock;
    quaternions with 9 decimals, the gyroscope in deg/s with 6 (omitted when None)."""
    stf = np.asarray(sample_time_us, dtype=np.int64) % WRAP_US
    if gyr_rad_s is None:
        body = "\n".join(
            f"{int(pc)},{int(t)}," + ",".join(f"{v:.9f}" for v in q)
            for pc, t, q in zip(packet_counter, stf, quat, strict=True)
        )
    else:
        rows = np.column_stack([quat, np.degrees(gyr_rad_s)])
        body = "\n".join(
            f"{int(pc)},{int(t)}," + ",".join(f"{v:.9f}" for v in r[:4]) + ","
            + ",".join(f"{v:.6f}" for v in r[4:])
            for pc, t, r in zip(packet_counter, stf, rows, strict=True)
        )  # fmt: skip
    return body + "\n" if body else ""
