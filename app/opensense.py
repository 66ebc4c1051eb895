"""Run OpenSim's OpenSense (IMU placer + IMU inverse kinematics) on our orientation export, as an
independent reference for joint angles (optional: the `opensim` extra; facts and pitfalls from
docs/opensense.md).

The export's world is Z-up with the subject facing `forward`; OpenSim's ground is Y-up with X
anterior. The rotation from ours to OpenSim's, folded into `sensor_to_opensim_rotations` as the
notes advise: −90° about X (Z-up → Y-up), then the subject's heading about the new vertical.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from legcap.types import Array


def run_opensense(
    model_file: Path, orientations_sto: Path, out_dir: Path, forward: Array, end_time_s: float
) -> dict[str, Array]:
    """Calibrate the model on the file's first row, run IMU IK over [0, end_time_s]; returns the
    output coordinates (degrees) by name, with "time"."""
    import opensim as osim

    osim.Logger.removeFileSink()
    osim.Logger.setLevelString("error")
    heading = math.atan2(float(forward[1]), float(forward[0]))
    rotations = osim.Vec3(-math.pi / 2, -heading, 0.0)
    out_dir.mkdir(parents=True, exist_ok=True)
    placer = osim.IMUPlacer()
    placer.set_model_file(str(model_file))
    placer.set_orientation_file_for_calibration(str(orientations_sto))
    placer.set_sensor_to_opensim_rotations(rotations)
    calibrated = out_dir / "calibrated.osim"
    placer.set_output_model_file(str(calibrated))
    placer.run(False)
    ik = osim.IMUInverseKinematicsTool()
    ik.set_model_file(str(calibrated))
    ik.set_orientations_file(str(orientations_sto))
    ik.set_sensor_to_opensim_rotations(rotations)
    ik.set_time_range(0, 0.0)
    ik.set_time_range(1, float(end_time_s))
    ik.set_results_directory(str(out_dir))
    ik.run(False)
    mot = next(out_dir.glob("ik_*.mot"))
    return _read_mot(mot)


def _read_mot(path: Path) -> dict[str, Array]:
    lines = path.read_text().splitlines()
    end = next(i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader")
    names = lines[end + 1].split("\t")
    data = np.array([[float(v) for v in ln.split("\t")] for ln in lines[end + 2 :] if ln.strip()])
    return {n.strip(): data[:, i] for i, n in enumerate(names)}
