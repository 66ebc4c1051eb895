"""The simulated motions (legcap.sources.motions) and the DOT-like output preset: each motion's
truth moves as that motion does, the reference follows the truth's kinematics, the same seed
gives the same session, the DOT-like noise is as documented, and pedalling is what it was."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from legcap import quaternion as quat
from legcap.cli import main
from legcap.config import JOINTS, SEGMENTS, SIDES
from legcap.kinematics import joint_angles
from legcap.sources.motions import MOTIONS
from legcap.sources.simulator import Simulation, SimulationSettings, simulate, write_simulation

ROOT = Path(__file__).resolve().parent.parent
STANDING_S = 4.0
#: After the standing pose and the 2 s into the motion.
MOVING = slice(int((STANDING_S + 2.0) * 60), None)

# Per motion: knee flexion (min, max) and hip flexion (min, max) in degrees, each ±3°, and the
# range the knees' main-axis share (of the relative angular velocity's energy) falls in.
EXPECTED = {
    "pedalling": ((30, 110), (20, 60), (0.9, 1.0)),
    "walking": ((5, 60), (-10, 30), (0.7, 0.85)),
    "knee-extension": ((5, 90), (85, 89), (0.9, 1.0)),
    "sit-to-stand": ((3, 90), (0, 83), (0.9, 1.0)),
    "squats": ((5, 90), (0, 90), (0.9, 1.0)),
}


@pytest.fixture(scope="module")
def sessions() -> dict[str, Simulation]:
    """25 s of each motion after a 4 s standing pose, straps and headings off."""
    crooked = {"mounting_error_deg": 20.0, "heading_offset_deg": 40.0}
    return {
        m: simulate(
            SimulationSettings(seconds=25, seed=4, motion=m, standing_s=STANDING_S, **crooked)
        )
        for m in MOTIONS
    }


def _hinge_share(sim: Simulation, side: str) -> float:
    """The fraction of the shank's angular velocity relative to the thigh (thigh frame) that is
    about its main direction, from the truth."""
    t, s = SEGMENTS.index(f"thigh_{side}"), SEGMENTS.index(f"shank_{side}")
    q, w = sim.q_true[MOVING], sim.omega_true[MOVING]
    rel = quat.rotate(quat.conjugate(q[:, t]), quat.rotate(q[:, s], w[:, s])) - w[:, t]
    vals = np.linalg.eigvalsh(rel.T @ rel)
    return float(vals[-1] / vals.sum())


def test_every_motion_is_offered_and_pedalling_is_the_default():
    assert MOTIONS[0] == "pedalling" == SimulationSettings().motion
    assert set(EXPECTED) == set(MOTIONS)


@pytest.mark.parametrize("motion", MOTIONS)
def test_each_motions_truth_moves_as_that_motion_does(sessions, motion):
    sim = sessions[motion]
    (k_lo, k_hi), (h_lo, h_hi), (share_lo, share_hi) = EXPECTED[motion]
    angles = {k: np.degrees(v) for k, v in joint_angles(sim.q_true).items()}
    for side in SIDES:
        knee, hip = angles[f"knee_flexion_{side}"], angles[f"hip_flexion_{side}"]
        assert abs(knee[MOVING].min() - k_lo) < 3 and abs(knee[MOVING].max() - k_hi) < 3
        assert abs(hip[MOVING].min() - h_lo) < 3 and abs(hip[MOVING].max() - h_hi) < 3
        # Standing first: legs straight, hips neutral.
        assert np.abs(knee[: int(STANDING_S * 60)]).max() < 1e-6
        assert np.abs(hip[: int(STANDING_S * 60)]).max() < 1e-6
        assert share_lo < _hinge_share(sim, side) <= share_hi, side


def test_walking_moves_the_pelvis_a_few_degrees_and_keeps_the_heading(sessions):
    sim = sessions["walking"]
    x = quat.rotate(sim.q_true[MOVING, 0], np.array([1.0, 0.0, 0.0]))  # pelvis forward axis
    heading = np.degrees(np.unwrap(np.arctan2(x[:, 1], x[:, 0])))
    assert 2 < np.ptp(heading) < 12  # the pelvis turns with the steps …
    assert abs(heading[:60].mean() - heading[-60:].mean()) < 2  # … about one walking direction
    for name in ("pelvis_pitch", "pelvis_roll"):
        assert 2 < np.ptp(np.degrees(sim.angles[name][MOVING])) < 12
    # Legs half a stride apart.
    left, right = (sim.angles[f"hip_flexion_{side}"][MOVING] for side in SIDES)
    assert np.corrcoef(left, right)[0, 1] < -0.9


def test_walking_turns_the_whole_body_and_leaves_the_joint_angles_alone(sessions):
    straight = sessions["walking"]
    turned = simulate(replace(straight.settings, turn_deg=-150.0))
    x = quat.rotate(turned.q_true[:, 0], np.array([1.0, 0.0, 0.0]))
    heading = np.degrees(np.unwrap(np.arctan2(x[:, 1], x[:, 0])))
    before, after = heading[MOVING][:60].mean(), heading[-60:].mean()
    assert abs(after - before + 150.0) < 3  # in the middle of the motion, 2 s long
    for name, value in straight.angles.items():
        if name != "pelvis_yaw":
            np.testing.assert_allclose(turned.angles[name], value, atol=1e-12)
    np.testing.assert_allclose(turned.positions, straight.positions, atol=1e-12)


def test_knee_extension_is_seated_and_alternates_the_legs(sessions):
    sim = sessions["knee-extension"]
    hip = np.degrees(sim.angles["hip_flexion_left"][MOVING])
    assert hip.min() > 80  # seated throughout
    assert np.degrees(sim.angles["pelvis_pitch"][MOVING]).max() < 0  # tilted back
    ext = {side: np.degrees(sim.angles[f"knee_flexion_{side}"][MOVING]) < 45 for side in SIDES}
    assert ext["left"].any() and ext["right"].any() and not (ext["left"] & ext["right"]).any()


@pytest.mark.parametrize("motion", MOTIONS)
def test_the_reference_positions_follow_the_truth_angles(sessions, motion):
    """Knees and ankles from the truth angles by the definitions in legcap.kinematics'
    docstrings (not its code): the thigh axis in C is [sin f cos a, sin a, −cos f cos a]
    (a = abduction, mirrored on the right), and the shank makes the angle
    arccos(cos(flexion)·cos(ab/adduction)) with the thigh."""
    sim = sessions[motion]
    body, a = sim.settings.body, sim.angles
    for i, side in enumerate(SIDES):
        f, ab = a[f"hip_flexion_{side}"], a[f"hip_abduction_{side}"] * (1 if i == 0 else -1)
        d = np.stack([np.sin(f) * np.cos(ab), np.sin(ab), -np.cos(f) * np.cos(ab)], axis=1)
        hip = sim.positions[:, JOINTS.index(f"hip_{side}")]
        knee = sim.positions[:, JOINTS.index(f"knee_{side}")]
        ankle = sim.positions[:, JOINTS.index(f"ankle_{side}")]
        np.testing.assert_allclose(knee, hip + body.thigh_length_m[side] * d, atol=1e-9)
        shank = ankle - knee
        np.testing.assert_allclose(
            np.linalg.norm(shank, axis=1), body.shank_length_m[side], atol=1e-9
        )
        between = np.arccos(np.clip(np.sum(shank * d, axis=1) / body.shank_length_m[side], -1, 1))
        expected = np.arccos(
            np.cos(a[f"knee_flexion_{side}"]) * np.cos(a[f"knee_abduction_{side}"])
        )
        np.testing.assert_allclose(between, expected, atol=1e-6)
        np.testing.assert_allclose(sim.knee_flexion[:, i], a[f"knee_flexion_{side}"])


@pytest.mark.parametrize("motion", MOTIONS)
def test_the_true_angular_rate_integrates_to_the_true_orientation(motion):
    """The gyroscope's truth is the derivative of each motion's orientations (2–3 s: across a
    knee extension's change of leg and into the motion from the standing pose)."""
    from legcap.sources import simulator

    turn = 90.0 if motion == "walking" else 0.0  # from 1.75 s to 3.75 s
    settings = SimulationSettings(seconds=4, motion=motion, standing_s=1.5, turn_deg=turn)
    draws = {"heading": 0.3, "tilt": 0.05, "wander": (0.03, 1.0)}
    t = 2.0 + np.arange(2001) / 2000  # finer than the sensors: integration error is negligible
    q_true, _ = simulator._orientations(t, settings, draws)
    omega = simulator._body_rates(t, settings, draws)
    q = q_true[0]
    for i in range(1, t.size):  # exponential map of the midpoint rate
        w = 0.5 * (omega[i - 1] + omega[i]) / 2000
        angle = np.linalg.norm(w, axis=1)
        q = quat.multiply(q, quat.from_axis_angle(w / angle[:, None], angle))
    assert np.degrees(np.max(quat.angle_between(q, q_true[-1]))) < 0.01


def test_the_same_seed_gives_the_same_motion_and_another_seed_another():
    s = SimulationSettings.dot_like(seconds=6, seed=11, motion="walking", mounting_error_deg=15)
    a, b = simulate(s), simulate(s)
    c = simulate(SimulationSettings.dot_like(seconds=6, seed=12, motion="walking"))
    for name in ("q_true", "q_meas", "gyr_meas", "positions", "mounting"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.allclose(a.q_meas, c.q_meas)


def test_pedalling_still_writes_the_bundled_demo_recording(tmp_path):
    """The demo in recordings/ was simulated before motions existed: the same settings must
    give the same sensor files and reference, number for number."""
    demo = ROOT / "recordings" / "sim_pedalling_60s"
    sim = yaml.safe_load((demo / "session.yaml").read_text())["recording"]["simulation"]
    settings = SimulationSettings(seconds=sim["seconds"], seed=sim["seed"], loss=sim["loss"])
    out = write_simulation(tmp_path / "again", simulate(settings))

    def strip(p: Path) -> list[str]:  # everything but the write time
        return [ln for ln in p.read_text().splitlines() if not ln.startswith("StartTime")]

    for name in [f"{seg}.csv" for seg in SEGMENTS] + ["reference.csv"]:
        assert strip(out / name) == strip(demo / name), name


def _errors_deg(sim: Simulation, part: slice) -> np.ndarray:
    """Per-axis orientation error of the output (sensor frame, degrees), `(M, 5, 3)`."""
    q_sensor = quat.multiply(sim.q_true[part], quat.conjugate(sim.mounting))
    err = quat.multiply(quat.conjugate(q_sensor), sim.q_meas[part])
    return np.degrees(quat.to_rotation(err).as_rotvec().reshape(err.shape[0], 5, 3))


def test_dot_like_output_is_a_few_tenths_of_a_degree_and_lags_a_few_tens_of_ms():
    still = simulate(SimulationSettings.dot_like(seconds=31, seed=5, standing_s=30))
    rms = np.sqrt(np.mean(_errors_deg(still, slice(0, 30 * 60)) ** 2))
    assert 0.3 < rms < 0.5  # white 0.25° and correlated 0.3° per axis: √(0.25² + 0.3²) = 0.39°
    paper = simulate(SimulationSettings(seconds=31, seed=5, standing_s=30))
    assert np.sqrt(np.mean(_errors_deg(paper, slice(0, 30 * 60)) ** 2)) > 1.5

    walk = simulate(SimulationSettings.dot_like(seconds=20, seed=5, motion="walking"))
    t = np.arange(walk.time_us.size) / 60.0
    truth = np.degrees(walk.knee_flexion[:, 0])
    measured = np.degrees(joint_angles(walk.q_meas)["knee_flexion_left"])
    delays = np.arange(0.0, 0.1, 0.002)
    rmse = [np.sqrt(np.mean((np.interp(t - d, t, truth) - measured)[120:] ** 2)) for d in delays]
    # The device's low-pass (τ = 30 ms) delays slow motion by τ − half a sample (22 ms at 60 Hz).
    assert 0.015 <= delays[int(np.argmin(rmse))] <= 0.03

    gyro_error = walk.gyr_meas - quat.rotate(walk.mounting, walk.omega_true)
    assert 0.0015 < np.std(gyro_error - gyro_error.mean(axis=0)) < 0.0025  # 0.002 rad/s


def test_simulate_writes_the_motion_and_the_output_preset_into_session_yaml(tmp_path, capsys):
    status = main([
        "simulate", str(tmp_path / "s"), "--seconds", "8", "--standing", "3", "--motion",
        "knee-extension", "--dot-like", "--mounting-error", "20", "--cycle", "3",
    ])  # fmt: skip
    err = capsys.readouterr().err
    assert status == 0, err
    assert "8 s of knee-extension (DOT-like output)" in err  # the progress line
    rec = yaml.safe_load((tmp_path / "s" / "session.yaml").read_text())["recording"]
    assert rec["simulation"]["motion"] == "knee-extension"
    assert rec["simulation"]["output"] == "dot-like" and rec["simulation"]["cycle_s"] == 3.0
    assert len(rec["true_mounting"]) == 5


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--motion", "running"], "--motion: invalid choice: 'running'"),
        (["--motion", "walking", "--cycle", "nan"], "--cycle: expected a number"),
        (["--motion", "walking", "--cycle", "0.1"], "--cycle: expected a number from 0.3"),
        (["--cadence", "inf"], "--cadence: expected a number from 20"),
        (["--motion", "walking", "--cadence", "80"], "--cadence: does not apply here"),
        (["--cycle", "2"], "--cycle: does not apply here (pedalling's pace is --cadence)"),
        (["--turn", "90"], "--turn: does not apply here (only walking turns)"),
        (["--motion", "walking", "--turn", "400"], "--turn: expected a number from -360 to 360"),
        (["--dot-like", "--white-noise"], "not allowed with argument"),
    ],
)
def test_simulate_refuses_a_wrong_motion_option_in_one_line(tmp_path, capsys, args, message):
    status = main(["simulate", str(tmp_path / "s"), "--seconds", "3", "--quiet", *args])
    err = capsys.readouterr().err
    assert status == 2 and message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "s").exists()


def test_simulate_pedals_at_the_cadence_given(tmp_path):
    assert (
        main(["simulate", str(tmp_path / "s"), "--seconds", "20", "--cadence", "85", "--quiet"])
        == 0
    )
    reference = np.loadtxt(tmp_path / "s" / "reference.csv", delimiter=",", skiprows=1)
    header = (tmp_path / "s" / "reference.csv").read_text().splitlines()[0].split(",")
    knee = reference[:, header.index("knee_flexion_left_deg")]
    # One knee-flexion minimum per revolution: 85 rpm over 20 s is ~28 revolutions.
    minima = np.sum((knee[1:-1] < knee[:-2]) & (knee[1:-1] <= knee[2:]))
    assert 26 <= minima <= 30


@pytest.mark.parametrize(
    "bad",
    [
        {"motion": "running"},
        {"cycle_s": float("nan")},
        {"cycle_s": -1.0},
        {"device_smoothing_s": -0.1},
    ],
)
def test_the_simulator_refuses_an_unknown_motion_or_a_bad_cycle_or_smoothing(bad):
    with pytest.raises(ValueError, match="motion one of pedalling, walking"):
        simulate(SimulationSettings(seconds=2, **bad))
