"""Exports of a processed session: joint angles and positions as CSV, and the sensors' filtered
orientations as an OpenSense orientation file (.sto), so that users can go on in OpenSim.

The .sto follows docs/opensense.md: `DataType=Quaternion`, one Z-up world for
all sensors (the DOTs' navigation frame is Z-up), `<body>_imu` labels of the Rajagopal model, and
a standing first row — OpenSense's IMU placer calibrates from the first row only, so when the
session has a calibration, that row is the mean orientation over its standing window. Missing
samples hold the last orientation (OpenSense cannot read NaN).

Targets are written atomically and never over an existing file unless `force`, nor over a file
the session uses (legcap.writing).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from legcap import quaternion as quat
from legcap.calibration import mean_orientation
from legcap.config import JOINTS, SEGMENTS
from legcap.errors import UserError
from legcap.kinematics import joint_angles
from legcap.processing import ProcessedSession
from legcap.types import Array
from legcap.writing import write_text

#: SEGMENTS → the Rajagopal2015 OpenSense model's IMU labels.
OPENSENSE_LABELS = {
    "pelvis": "pelvis_imu", "thigh_left": "femur_l_imu", "thigh_right": "femur_r_imu",
    "shank_left": "tibia_l_imu", "shank_right": "tibia_r_imu",
}  # fmt: skip
ANGLE_COLUMNS = (
    "knee_flexion_left", "knee_flexion_right", "hip_flexion_left", "hip_flexion_right",
    "hip_abduction_left", "hip_abduction_right",
)  # fmt: skip


def write_new(path: Path, text: str, force: bool, keep: Iterable[tuple[Path, str]] = ()) -> Path:
    """Write `text` to `path` atomically; an existing file only with `force`, never one of `keep`
    (legcap.writing)."""
    return write_text(path, text, force=force, keep=keep)


def joints_csv(run: ProcessedSession) -> str:
    """One row per tick: time (s), filtered joint positions in frame C (m), angles (°)."""
    N = run.aligned.n_ticks
    t = np.arange(N) * run.aligned.period_s
    angles = joint_angles(run.q_filtered)
    cols = [t]
    names = ["time_s"]
    for j, joint in enumerate(JOINTS):
        for a, axis in enumerate("xyz"):
            names.append(f"{joint}_{axis}_m")
            cols.append(run.positions_filtered[:, j, a])
    for name in ANGLE_COLUMNS:
        names.append(f"{name}_deg")
        cols.append(np.degrees(angles[name]))
    data = np.column_stack(cols)
    lines = [",".join(names)]
    for row in data:
        lines.append(",".join("" if not np.isfinite(v) else f"{v:.6g}" for v in row))
    return "\n".join(lines) + "\n"


def _hold(q: Array) -> Array:
    """NaN rows take the previous valid orientation (the first valid one before it)."""
    q = q.copy()
    ok = np.all(np.isfinite(q), axis=-1)
    if not ok.any():
        raise UserError("export: a sensor has no filtered orientation at all")
    idx = np.where(ok, np.arange(len(q)), -1)
    idx = np.maximum.accumulate(idx)
    idx[idx < 0] = np.flatnonzero(ok)[0]
    return q[idx]


def opensense_sto(run: ProcessedSession, standing_ticks: slice | None = None) -> str:
    """The sensors' filtered orientations (sensor → world) as an OpenSense orientation table, all
    in the shared navigation frame (the calibration's heading turns applied)."""
    Q = quat.multiply(run.config.headings(), run.filtered.Q)
    Q = np.stack([_hold(Q[:, j]) for j in range(len(SEGMENTS))], axis=1)
    rate = 1.0 / run.aligned.period_s
    t = np.arange(Q.shape[0]) / rate
    if standing_ticks is not None:  # a first row OpenSense's placer can calibrate from
        first = np.stack([mean_orientation(Q[standing_ticks, j]) for j in range(len(SEGMENTS))])
        Q = np.concatenate([first[None], Q[1:]])
    labels = [OPENSENSE_LABELS[s] for s in SEGMENTS]
    head = [
        f"DataRate={rate:.6f}", "DataType=Quaternion", "version=3", "OpenSimVersion=4.1",
        "endheader", "\t".join(["time", *labels]),
    ]  # fmt: skip
    rows = []
    for k in range(Q.shape[0]):
        cells = [",".join(f"{v:.9f}" for v in Q[k, j]) for j in range(len(SEGMENTS))]
        rows.append("\t".join([f"{t[k]:.6f}", *cells]))
    return "\n".join(head + rows) + "\n"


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
        return write_new(out, joints_csv(run), force, keep)
    if kind == "sto":
        return write_new(out, opensense_sto(run, standing_ticks), force, keep)
    raise UserError(f"--to: expected csv or sto, got {kind!r}")
