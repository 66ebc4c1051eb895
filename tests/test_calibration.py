"""Sensor-to-segment calibration on simulated sessions with crooked straps."""

from dataclasses import replace

import numpy as np
import pytest

from conftest import ROOT
from legcap import quaternion as quat
from legcap.alignment import align
from legcap.calibration import Calibration, calibrate, knee_sideways_rms_deg, standing_targets
from legcap.config import SEGMENTS
from legcap.errors import UserError
from legcap.evaluation import evaluate
from legcap.formats.session import read_session
from legcap.processing import read_recordings
from legcap.sources.simulator import SimulationSettings, simulate, write_simulation

UP = np.array([0.0, 0.0, 1.0])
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
            [sys.executable, "-m", "legcap", *args], capture_output=True, text=True, cwd=ROOT
        )

    out = run("calibrate", str(session.path), "--standing", "0.5,4.8", "--quiet")
    assert out.returncode == 0, out.stderr
    out = run(
        "calibrate", str(session.path), "--standing", "0.5,4.8", "--functional", "10,25", "--quiet"
    )
    assert out.returncode == 0 and "calibration 1 appended" in out.stdout
    assert "functional motion seen: pedalling" in out.stdout
    assert "axis within ±" in out.stdout
    back = read_session(session.path)
    assert len(back.calibrations) == 2 and back.calibrations[0]["functional_s"] is None
    assert back.calibrations[1]["motion"] == "pedalling"
    assert 0 < back.calibrations[1]["axis_uncertainty_deg"] < 3.0
    applied = np.array([back.config.sensors[s].mounting for s in SEGMENTS])
    assert np.degrees(quat.angle_between(applied, sim.mounting)).max() < 2.0
    out = run("calibrate", str(session.path), "--standing", "10,25", "--quiet")  # pedalling
    assert out.returncode == 2 and "moved during the standing pose" in out.stderr
    assert len(read_session(session.path).calibrations) == 2  # nothing appended
    out = run("calibrate", str(session.path), "--standing", "0.5,4.8", "--pedalling", "0.5,4.8")
    assert out.returncode == 2 and "knee hardly bent" in out.stderr  # the older name, still
    assert len(read_session(session.path).calibrations) == 2


def test_calibration_runs_on_the_real_qmt_recording_and_reports_plausible_mountings():
    session = read_session(ROOT / "recordings" / "qmt_legs")
    a = align(read_recordings(session), session.config)
    c = calibrate(a.Z[:120], a.omega[:120])  # the recording starts standing still
    assert np.all(np.isfinite(c.mounting))
    np.testing.assert_allclose(np.linalg.norm(c.mounting, axis=1), 1.0)


def _offset_headings(tmp_path, offset_deg: float, seed: int):
    sim = simulate(
        SimulationSettings(
            seconds=30,
            seed=seed,
            standing_s=5.0,
            mounting_error_deg=20.0,
            heading_offset_deg=offset_deg,
            loss=0.02,
        )
    )
    session = read_session(write_simulation(tmp_path / f"h{offset_deg:g}_{seed}", sim))
    recordings = read_recordings(session)
    a = align(recordings, session.config)
    c = calibrate(
        a.Z[STANDING],
        a.omega[STANDING],
        q_pedalling=a.Z[PEDALLING],
        omega_pedalling=a.omega[PEDALLING],
    )
    return sim, session, recordings, c


def _calibrated(cfg, c):
    return replace(
        cfg,
        sensors={
            s: replace(cfg.sensors[s], mounting=tuple(c.mounting[j]), heading_rad=c.heading[j])
            for j, s in enumerate(SEGMENTS)
        },
    )


@pytest.mark.parametrize(("offset_deg", "seed"), [(30.0, 11), (180.0, 13)])
def test_calibration_removes_heading_differences_between_the_dots(tmp_path, offset_deg, seed):
    """DOTs without a common heading reset: the pedalling step finds each leg sensor's heading
    against the others (the pelvis's is not observable on a bicycle: it comes from its x-axis),
    and the knee angles are right again."""
    sim, session, recordings, c = _offset_headings(tmp_path, offset_deg, seed)
    legs = [SEGMENTS.index(s) for s in SEGMENTS[1:]]
    true_turn = -sim.heading_offset  # the simulator turned each navigation frame by the offset
    error = np.angle(np.exp(1j * ((c.heading - c.heading[1]) - (true_turn - true_turn[1]))))
    assert np.degrees(np.abs(error[legs])).max() < 2.0, np.degrees(error)
    leg_mounting_error = np.degrees(quat.angle_between(c.mounting[legs], sim.mounting[legs]))
    assert leg_mounting_error.max() < 2.0
    assert c.heading_note is not None and "heading reset" in c.heading_note
    assert c.warning is None
    uncorrected = evaluate(session, recordings=recordings).knee_flexion_rmse_deg
    after = evaluate(session, _calibrated(session.config, c), recordings=recordings)
    for side in ("left", "right"):
        assert after.knee_flexion_rmse_deg[side]["after"] < 2.0
    assert max(v["after"] for v in uncorrected.values()) > 5.0


def test_dots_that_share_a_heading_get_no_heading_turn(tmp_path):
    _, _, _, c = _offset_headings(tmp_path, 0.0, 12)
    assert c.heading_found is not None and np.all(c.heading == 0.0)
    assert c.heading_note is None and c.warning is None and c.knee_sideways_deg < 4.0


def test_a_calibration_without_the_pedalling_step_leaves_the_headings_alone(tmp_path):
    _, _, _, a = _crooked(tmp_path, 20.0, 12)
    c = calibrate(a.Z[STANDING], a.omega[STANDING])
    assert np.all(c.heading == 0.0) and c.heading_found is None
    assert c.to_mapping((0.5, 4.8), None)["heading_found_deg"] is None


def test_heading_turns_are_stored_with_the_calibration_and_applied_on_read(tmp_path):
    from legcap.formats.session import append_calibration

    sim, session, _, c = _offset_headings(tmp_path, 90.0, 14)
    append_calibration(session.path, c.to_mapping((0.5, 4.8), (10.0, 25.0)))
    back = read_session(session.path)
    np.testing.assert_allclose(
        back.config.headings(), quat.from_axis_angle(UP, c.heading), atol=1e-6
    )
    older = {"mounting": back.calibrations[0]["mounting"]}  # an entry from before heading turns
    append_calibration(session.path, older)
    assert all(read_session(session.path).config.sensors[s].heading_rad == 0.0 for s in SEGMENTS)


def test_a_knee_seen_bending_sideways_is_flagged_with_what_to_check():
    legs = standing_targets(np.array([1.0, 0.0, 0.0]))
    q = np.tile(legs, (100, 1, 1))
    sideways = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(10.0))  # z: anterior
    q[:, 3] = quat.multiply(q[:, 3], sideways)  # the left shank out of the thigh's plane
    assert knee_sideways_rms_deg(q) == pytest.approx(10.0 / np.sqrt(2), rel=1e-6)  # 1 of 2 knees
    c = Calibration(np.tile([1.0, 0, 0, 0], (5, 1)), np.zeros(3), "test", {}, 7.1)
    assert c.warning is not None and "strap" in c.warning and "heading reset" in c.warning


def test_a_functional_window_where_the_knees_do_not_move_like_hinges_is_refused():
    """The real qmt recording's 'various movements' are not pedalling: no heading turns are
    guessed from them."""
    session = read_session(ROOT / "recordings" / "qmt_legs")
    a = align(read_recordings(session), session.config)
    with pytest.raises(
        UserError, match=r"(did not turn like a hinge|hardly bent) in the functional window"
    ):
        calibrate(
            a.Z[10:190],
            a.omega[10:190],
            q_pedalling=a.Z[500:2000],
            omega_pedalling=a.omega[500:2000],
        )


def test_a_bout_of_random_tumbling_is_refused_and_walking_is_accepted_with_its_uncertainty():
    """The hinge rule: walking's knees (~78 % about one axis) pass and say how sure the axis is;
    legs tumbling about random axes do not, with the reason."""
    sim = simulate(
        SimulationSettings(
            seconds=20, seed=5, standing_s=4.0, motion="walking", mounting_error_deg=20.0
        )
    )
    standing, bout = slice(30, 220), slice(400, 1200)
    c = calibrate(
        sim.q_meas[standing], sim.gyr_meas[standing], q_functional=sim.q_meas[bout],
        omega_functional=sim.gyr_meas[bout], rate_hz=60.0,
    )  # fmt: skip
    assert c.functional_motion == "walking" and 0.0 < c.axis_se_deg < 3.0
    assert f"±{c.axis_se_deg:.1f}°" in c.summary()
    rng = np.random.default_rng(3)
    rates = np.cumsum(rng.normal(0.0, 0.3, (800, 5, 3)), axis=0)  # rad/s, wandering axes
    q = np.empty((800, 5, 4))
    q[0] = sim.q_meas[220]
    turns = np.linalg.norm(rates, axis=-1)
    steps = quat.from_axis_angle(rates / turns[..., None], turns / 60.0)
    for i in range(1, 800):
        q[i] = quat.normalize(quat.multiply(q[i - 1], steps[i]))
    with pytest.raises(UserError, match=r"did not turn like a hinge in the functional window"):
        calibrate(
            sim.q_meas[standing], sim.gyr_meas[standing], q_functional=q,
            omega_functional=rates, rate_hz=60.0,
        )  # fmt: skip
