"""Exports of a processed session: joint angles and positions as CSV, and the sensors' filtered
orientations as an OpenSense orientation file (.sto), so that users can go on in OpenSim.

The .sto follows docs/opensense.md: `DataType=Quaternion`, one Z-up world for
all sensors (the DOTs' navigation frame is Z-up), `<body>_imu` labels of the Rajagopal model, and
a standing first row — OpenSense's IMU placer calibrates from the first row only, so when the
session has a calibration, that row is the mean orientation over its standing window. Missing
samples hold the last orientation (OpenSense cannot read NaN).

Targets are written atomically and never over an existing file unless `force`, nor over a file
the session uses (legcap.writing). The text is made and written a block of ticks at a time
(EXPORT_BLOCK_TICKS), so a long session's export needs a few MB beyond the processed session.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import numpy as np

from legcap import quaternion as quat
from legcap.calibration import mean_orientation
from legcap.config import JOINTS, SEGMENTS
from legcap.errors import UserError
from legcap.kinematics import joint_angles
from legcap.processing import ProcessedSession
from legcap.types import Array, BoolArray, IntArray
from legcap.writing import write_chunks

#: SEGMENTS → the Rajagopal2015 OpenSense model's IMU labels.
OPENSENSE_LABELS = {
    "pelvis": "pelvis_imu", "thigh_left": "femur_l_imu", "thigh_right": "femur_r_imu",
    "shank_left": "tibia_l_imu", "shank_right": "tibia_r_imu",
}  # fmt: skip
ANGLE_COLUMNS = (
    "knee_flexion_left", "knee_flexion_right", "hip_flexion_left", "hip_flexion_right",
    "hip_abduction_left", "hip_abduction_right",
)  # fmt: skip


#: Ticks per block of an export: each block's numbers, as Python floats and as text, take ~3 MB.
EXPORT_BLOCK_TICKS = 1 << 12


def _blocks(n_ticks: int) -> Iterator[slice]:
    """An export is made and written one block of ticks at a time, so its text and temporaries
    take a few MB whatever the session's length."""
    step = EXPORT_BLOCK_TICKS
    return (slice(a, min(a + step, n_ticks)) for a in range(0, n_ticks, step))


def _format_rows(row_format: str, values: Array) -> str:
    """`values` `(rows, columns)` as text, one `row_format` line per row: one `%` for the block,
    far faster than a format call per value."""
    text: str = (row_format * values.shape[0]) % tuple(values.ravel().tolist())
    return text


def joints_csv_chunks(run: ProcessedSession) -> Iterator[str]:
    """`joints_csv` as text blocks: the header, then a block of ticks at a time."""
    names = ["time_s"]
    names += [f"{joint}_{axis}_m" for joint in JOINTS for axis in "xyz"]
    names += [f"{name}_deg" for name in ANGLE_COLUMNS]
    yield ",".join(names) + "\n"
    row_format = ",".join(["%.6g"] * len(names)) + "\n"
    for b in _blocks(run.aligned.n_ticks):
        angles = joint_angles(run.q_filtered[b])
        t = np.arange(b.start, b.stop) * run.aligned.period_s
        cols = [t[:, None], run.positions_at(b).reshape(len(t), -1)]
        cols += [np.degrees(angles[name])[:, None] for name in ANGLE_COLUMNS]
        text = _format_rows(row_format, np.concatenate(cols, axis=1))
        # Digits, '.', 'e', '+' and '-' make every finite cell: these words are whole cells.
        yield text.replace("nan", "").replace("-inf", "").replace("inf", "")


def joints_csv(run: ProcessedSession) -> str:
    """One row per tick: time (s), filtered joint positions in frame C (m), angles (°); an empty
    cell where a value is missing."""
    return "".join(joints_csv_chunks(run))


def _hold_index(ok: BoolArray) -> IntArray:
    """`(N, n)` the tick whose orientation each tick shows: itself when `ok`, else the previous
    `ok` one (the first `ok` one before it)."""
    if not ok.any(axis=0).all():
        raise UserError("export: a sensor has no filtered orientation at all")
    idx = np.where(ok, np.arange(len(ok))[:, None], -1)
    np.maximum.accumulate(idx, axis=0, out=idx)
    np.copyto(idx, np.argmax(ok, axis=0), where=idx < 0)  # argmax: the first `ok` tick
    return idx


def opensense_sto_chunks(
    run: ProcessedSession, standing_ticks: slice | None = None
) -> Iterator[str]:
    """`opensense_sto` as text blocks. Checked before the first block: a sensor without any
    orientation raises `UserError` here, before anything is written."""
    Q = run.filtered.Q
    n = len(SEGMENTS)
    ok = np.all(np.isfinite(Q), axis=-1)  # the heading turns are finite: NaN where Q is
    idx = _hold_index(ok)
    del ok
    sensors = np.arange(n)
    headings = run.config.headings()

    def held(ticks: slice) -> Array:  # (ticks, n, 4) in the shared navigation frame
        return quat.multiply(headings, Q[idx[ticks], sensors])

    rate = 1.0 / run.aligned.period_s
    first = None
    if standing_ticks is not None:  # a first row OpenSense's placer can calibrate from
        standing = held(standing_ticks)
        first = np.stack([mean_orientation(standing[:, j]) for j in range(n)])
    return _sto_text(run.aligned.n_ticks, rate, held, first)


def _sto_text(
    N: int, rate: float, held: Callable[[slice], Array], first: Array | None
) -> Iterator[str]:
    labels = [OPENSENSE_LABELS[s] for s in SEGMENTS]
    head = [
        f"DataRate={rate:.6f}", "DataType=Quaternion", "version=3", "OpenSimVersion=4.1",
        "endheader", "\t".join(["time", *labels]),
    ]  # fmt: skip
    yield "\n".join(head) + "\n"
    row_format = "\t".join(["%.6f", *[",".join(["%.9f"] * 4)] * len(SEGMENTS)]) + "\n"
    for b in _blocks(N):
        Q = held(b)
        if b.start == 0 and first is not None:
            Q[0] = first
        t = np.arange(b.start, b.stop) / rate
        yield _format_rows(row_format, np.concatenate([t[:, None], Q.reshape(len(t), -1)], axis=1))


def opensense_sto(run: ProcessedSession, standing_ticks: slice | None = None) -> str:
    """The sensors' filtered orientations (sensor → world) as an OpenSense orientation table, all
    in the shared navigation frame (the calibration's heading turns applied)."""
    return "".join(opensense_sto_chunks(run, standing_ticks))


def export(
    run: ProcessedSession,
    kind: str,
    out: Path,
    *,
    force: bool,
    standing_ticks: slice | None = None,
    keep: Iterable[tuple[Path, str]] = (),
) -> Path:
    """Write the `kind` ("csv" or "sto") export of `run` to `out`; `keep`: files never replaced."""
    if kind == "csv":
        return write_chunks(out, joints_csv_chunks(run), force=force, keep=keep)
    if kind == "sto":
        chunks = opensense_sto_chunks(run, standing_ticks)  # its checks before the write
        return write_chunks(out, chunks, force=force, keep=keep)
    raise UserError(f"--to: expected csv or sto, got {kind!r}")
