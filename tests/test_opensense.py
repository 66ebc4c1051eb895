"""Our joint angles against OpenSim OpenSense (IMU placer + IMU IK) on the same simulated data."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from conftest import require, shared_file
from legcap.alignment import align
from legcap.calibration import calibrate
from legcap.export import opensense_sto
from legcap.formats.session import append_calibration, read_session
from legcap.kinematics import joint_angles
from legcap.processing import process_session, read_recordings
from legcap.sources.simulator import SimulationSettings, simulate, write_simulation
from legcap.writing import write_text

pytestmark = [pytest.mark.opensim, pytest.mark.slow]


@pytest.mark.parametrize("heading_offset_deg", [0.0, 90.0])  # 90: DOTs without a heading reset
def test_knee_and_hip_flexion_agree_with_opensense_within_two_degrees(tmp_path, heading_offset_deg):
    require(
        importlib.util.find_spec("opensim") is not None,
        "opensim not installed (pip install -e '.[opensim]')",
    )
    from legcap.opensense import run_opensense

    model = shared_file("data/opensense/Rajagopal2015_opensense.osim")
    sim = simulate(
        SimulationSettings(
            seconds=16,
            seed=12,
            standing_s=4.0,
            mounting_error_deg=20.0,
            heading_offset_deg=heading_offset_deg,
            loss=0.02,
        )
    )
    path = write_simulation(tmp_path / "s", sim)
    session = read_session(path)
    recordings = read_recordings(session)
    a = align(recordings, session.config)
    standing, pedalling = slice(30, 230), slice(420, 900)  # 0.5–3.8 s still, 7–15 s pedalling
    c = calibrate(
        a.Z[standing],
        a.omega[standing],
        q_pedalling=a.Z[pedalling],
        omega_pedalling=a.omega[pedalling],
    )
    append_calibration(path, c.to_mapping((0.5, 3.83), (7.0, 15.0)))
    run = process_session(recordings, read_session(path).config)
    sto = write_text(tmp_path / "orientations.sto", opensense_sto(run, standing), force=False)
    theirs = run_opensense(
        model, sto, tmp_path / "opensense", c.forward, run.aligned.n_ticks / 60 - 0.02
    )
    ours = joint_angles(run.q_filtered)
    k = np.round(theirs["time"] * 60).astype(int)
    pedal = theirs["time"] > 7.0
    for their_name, our_name in (
        ("knee_angle_l", "knee_flexion_left"), ("knee_angle_r", "knee_flexion_right"),
        ("hip_flexion_l", "hip_flexion_left"), ("hip_flexion_r", "hip_flexion_right"),
    ):  # fmt: skip
        d = theirs[their_name][pedal] - np.degrees(ours[our_name][k[pedal]])
        assert np.sqrt(np.mean(d**2)) < 2.0, (their_name, np.sqrt(np.mean(d**2)))
    assert Path(tmp_path / "opensense" / "calibrated.osim").is_file()
