"""Calibration from each functional motion against a perfect calibration (issue 13): crooked
straps (10–30° about random axes), DOTs with their own headings (within ±40°), a short session
that starts with a still standing pose. "Perfect" is the simulator's true mountings and headings
through the same filter and kinematics; the calibration may add at most 0.5° to the knee flexion
RMSE and 1° to the hip flexion RMSE, on every seed."""

import numpy as np
import pytest

from legcap import quaternion as quat
from legcap.calibration import calibrate
from legcap.config import Config
from legcap.kinematics import joint_angles, segment_orientations
from legcap.processing import filter_settings
from legcap.qkf import run_batch
from legcap.sources.simulator import SimulationSettings, simulate

UP = np.array([0.0, 0.0, 1.0])
SEEDS = range(5)
STANDING_S = 4.0
#: The motions a therapist calibrates with that must work (issue 13), and walking with a turn
#: (°, halfway), as on the real trial.
MOTIONS = (("pedalling", 0.0), ("walking", 0.0), ("walking", 90.0), ("knee-extension", 0.0))


def _rmse_deg(angles, truth, ticks):
    return {
        k: float(np.degrees(np.sqrt(np.mean(np.angle(np.exp(1j * (v - truth[k])))[ticks] ** 2))))
        for k, v in angles.items()
        if "flexion" in k
    }


def _calibrated_and_perfect(motion: str, seed: int, turn_deg: float = 0.0):
    settings = SimulationSettings(
        seconds=30, seed=seed, standing_s=STANDING_S, mounting_error_deg=10.0 + 5.0 * seed,
        heading_offset_deg=40.0, motion=motion, turn_deg=turn_deg,
    )  # fmt: skip
    sim = simulate(settings)
    rate, n = settings.rate_hz, sim.q_meas.shape[0]
    filtered = run_batch(
        sim.q_meas, sim.gyr_meas, np.ones((n, 5), bool), 1 / rate, filter_settings(Config())
    ).Q
    standing = slice(round(0.5 * rate), round((STANDING_S - 0.3) * rate))
    functional = slice(round((STANDING_S + 3.0) * rate), n)  # after the 2 s rise into the motion
    c = calibrate(
        sim.q_meas[standing], sim.gyr_meas[standing],
        q_functional=sim.q_meas[functional], omega_functional=sim.gyr_meas[functional],
        rate_hz=rate,
    )  # fmt: skip
    truth = joint_angles(sim.q_true)
    moving = np.arange(n) >= STANDING_S * rate

    def scored(mounting, heading_rad):
        q = segment_orientations(filtered, mounting, quat.from_axis_angle(UP, heading_rad))
        return _rmse_deg(joint_angles(q), truth, moving)

    # The simulator turned each DOT's navigation frame by its offset: the right turn undoes it.
    return c, scored(c.mounting, c.heading), scored(sim.mounting, -sim.heading_offset)


@pytest.fixture(scope="module", params=MOTIONS, ids=lambda m: f"{m[0]}-turn{m[1]:g}")
def results(request):
    motion, turn_deg = request.param
    return motion, [_calibrated_and_perfect(motion, s, turn_deg) for s in SEEDS]


@pytest.mark.slow
def test_the_calibration_adds_little_to_a_perfect_one_on_each_motion(results):
    motion, runs = results
    for c, got, perfect in runs:
        assert c.functional_motion == motion.replace("-", " "), c.summary()
        assert c.axis_se_deg is not None and c.axis_se_deg < 3.0
        for side in ("left", "right"):
            knee, hip = f"knee_flexion_{side}", f"hip_flexion_{side}"
            assert got[knee] <= perfect[knee] + 0.5, (motion, side, got, perfect)
            assert got[hip] <= perfect[hip] + 1.0, (motion, side, got, perfect)
