"""Sensor-to-segment calibration on simulated sessions with crooked straps."""

from dataclasses import replace

import numpy as np
import pytest

from app import quaternion as quat
from app.alignment import align
from app.calibration import calibrate, standing_targets
from app.config import SEGMENTS
from app.errors import UserError
from app.evaluation import evaluate, read_recordings
from app.formats.session import read_session
from app.sources.simulator import SimulationSettings, simulate, write_simulation
from conftest import ROOT

STANDING, PEDALLING = slice(30, 290), slice(600, 1500)  # ticks at 60 Hz: 0.5–4.8 s, 10–25 s


def _crooked(tmp_path, error_deg: float, seed: int):
    sim = simulate(
        SimulationSettings(
            seconds=40, seed=seed, standing_s=5.0, mounting_error_deg=error_deg, loss=0.02
        )
    )
    session = read_session(write_simulation(tmp_path / f"s{seed}", sim))
    recordings = read_recordings(session)
    return sim, session, recordings, align(recordings, session.config)


def _with_mounting(cfg, mounting):
    return replace(
        cfg,
        sensors={
            s: replace(cfg.sensors[s], mounting=tuple(mounting[j])) for j, s in enumerate(SEGMENTS)
        },
    )


def test_a_straight_standing_subject_gets_upright_segment_frames():
    q = standing_targets(np.array([0.0, 1.0, 0.0]))  # facing +y
    x = quat.rotate(q, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(x[0], [0, 1, 0], atol=1e-12)  # pelvis x forward
    np.testing.assert_allclose(x[1:], np.tile([0, 0, -1], (4, 1)), atol=1e-12)  # legs x down
    np.testing.assert_allclose(
        quat.rotate(q, [0.0, 1.0, 0.0]), np.tile([-1, 0, 0], (5, 1)), atol=1e-12
    )


@pytest.mark.parametrize(("error_deg", "seed"), [(10.0, 11), (20.0, 12), (30.0, 13)])
def test_calibration_recovers_simulated_mountings_within_two_degrees(tmp_path, error_deg, seed):
    sim, _, _, a = _crooked(tmp_path, error_deg, seed)
    c = calibrate(
        a.Z[STANDING],
        a.omega[STANDING],
        q_pedalling=a.Z[PEDALLING],
        omega_pedalling=a.omega[PEDALLING],
    )
    err = np.degrees(quat.angle_between(c.mounting, sim.mounting))
    assert err.max() < 2.0, err
    assert "knees' flexion axis" in c.forward_from


def test_after_calibration_knee_flexion_is_within_two_degrees_of_the_truth(tmp_path):
    _, session, recordings, a = _crooked(tmp_path, 25.0, 11)
    before = evaluate(session, recordings=recordings).knee_flexion_rmse_deg
    c = calibrate(
        a.Z[STANDING],
        a.omega[STANDING],
        q_pedalling=a.Z[PEDALLING],
        omega_pedalling=a.omega[PEDALLING],
    )
    after = evaluate(session, _with_mounting(session.config, c.mounting), recordings=recordings)
    for side in ("left", "right"):
        assert after.knee_flexion_rmse_deg[side]["after"] < 2.0
    assert max(v["after"] for v in before.values()) > 5.0  # uncalibrated it was far off


def test_a_pose_taken_while_the_subject_moved_is_rejected_with_that_reason(tmp_path):
    _, _, _, a = _crooked(tmp_path, 20.0, 12)
    with pytest.raises(UserError, match="moved during the standing pose"):
        calibrate(a.Z[PEDALLING], a.omega[PEDALLING])
    with pytest.raises(UserError, match="moved during the standing pose"):
        calibrate(a.Z[PEDALLING], None)  # no gyroscope: the orientation's spread says so


def test_calibrations_are_appended_and_the_latest_one_is_applied(tmp_path):
    import subprocess
    import sys

    sim, session, _, _ = _crooked(tmp_path, 20.0, 12)

    def run(*args):
        return subprocess.run(
            [sys.executable, "-m", "app", *args], capture_output=True, text=True, cwd=ROOT
        )

    out = run("calibrate", str(session.path), "--standing", "0.5,4.8", "--quiet")
    assert out.returncode == 0, out.stderr
    out = run(
        "calibrate", str(session.path), "--standing", "0.5,4.8", "--pedalling", "10,25", "--quiet"
    )
    assert out.returncode == 0 and "calibration 1 appended" in out.stdout
    back = read_session(session.path)
    assert len(back.calibrations) == 2 and back.calibrations[0]["functional_s"] is None
    applied = np.array([back.config.sensors[s].mounting for s in SEGMENTS])
    assert np.degrees(quat.angle_between(applied, sim.mounting)).max() < 2.0
    out = run("calibrate", str(session.path), "--standing", "10,25", "--quiet")  # pedalling
    assert out.returncode == 2 and "moved during the standing pose" in out.stderr
    assert len(read_session(session.path).calibrations) == 2  # nothing appended


def test_calibration_runs_on_the_real_qmt_recording_and_reports_plausible_mountings():
    session = read_session(ROOT / "recordings" / "qmt_legs")
    a = align(read_recordings(session), session.config)
    c = calibrate(a.Z[:120], a.omega[:120])  # the recording starts standing still
    assert np.all(np.isfinite(c.mounting))
    np.testing.assert_allclose(np.linalg.norm(c.mounting, axis=1), 1.0)


def test_sensors_whose_headings_differ_are_flagged_after_the_pedalling_step(tmp_path):
    """A standing pose cannot see per-sensor heading offsets; the knees bending 'sideways' while
    pedalling can (and a clean calibration is not flagged)."""
    results = {}
    for offset in (0.0, 40.0):
        sim = simulate(
            SimulationSettings(
                seconds=30,
                seed=13,
                standing_s=5.0,
                mounting_error_deg=20.0,
                heading_offset_deg=offset,
            )
        )
        a = align(
            read_recordings(
                session := read_session(write_simulation(tmp_path / f"h{offset:g}", sim))
            ),
            session.config,
        )
        results[offset] = calibrate(
            a.Z[STANDING],
            a.omega[STANDING],
            q_pedalling=a.Z[PEDALLING],
            omega_pedalling=a.omega[PEDALLING],
        )
    assert results[0.0].warning is None and results[0.0].knee_sideways_deg < 4.0
    assert results[40.0].warning is not None and "heading reset" in results[40.0].warning
