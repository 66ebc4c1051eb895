"""Pedalling metrics against the simulator's truth, and only where the motion is cycling."""

import numpy as np
import pytest

from conftest import ROOT
from legcap.formats.session import read_session
from legcap.kinematics import joint_angles
from legcap.pedalling import ANGLES, check_cycling, pedalling_metrics
from legcap.processing import process_session, read_recordings
from legcap.sources.simulator import SimulationSettings, simulate, write_simulation


@pytest.fixture(scope="module")
def pedalled(tmp_path_factory):
    """60 s of simulated pedalling (2 % loss, the simulator's noise) through the batch path."""
    sim = simulate(SimulationSettings(seconds=60, seed=5, loss=0.02, cadence_rpm=55.0))
    path = write_simulation(tmp_path_factory.mktemp("ped") / "s", sim)
    session = read_session(path)
    run = process_session(read_recordings(session), session.config)
    check, revs = pedalling_metrics(joint_angles(run.q_filtered), session.config.rate_hz)
    return sim, check, revs


def test_simulated_pedalling_is_recognised_as_cycling(pedalled):
    _, check, revs = pedalled
    assert check.cycling and revs is not None
    assert check.period_s == pytest.approx(60 / 55, rel=0.05)


def test_cadence_is_within_one_rpm_of_the_truth(pedalled):
    sim, _, revs = pedalled
    truth = np.array(
        [sim.cadence_rpm[a:b].mean() for a, b in zip(revs.start, revs.end, strict=True)]
    )
    assert revs.cadence_rpm.size >= 50  # ~55 revolutions in 60 s
    assert abs(revs.cadence_rpm.mean() - truth.mean()) < 1.0
    assert np.sqrt(np.mean((revs.cadence_rpm - truth) ** 2)) < 1.0


def test_range_of_motion_is_within_two_degrees_of_the_truth(pedalled):
    sim, _, revs = pedalled
    truth = joint_angles(sim.q_true)
    for name in ANGLES:
        rom = np.array(
            [np.ptp(truth[name][a:b]) for a, b in zip(revs.start, revs.end, strict=True)]
        )
        assert abs(np.degrees(np.mean(revs.rom[name] - rom))) < 2.0, name


def test_the_symmetry_index_of_a_symmetric_rider_is_near_zero_and_follows_its_formula(pedalled):
    _, _, revs = pedalled
    si = revs.symmetry_index("knee")
    left, right = revs.rom["knee_flexion_left"], revs.rom["knee_flexion_right"]
    np.testing.assert_allclose(si, (right - left) / (0.5 * (right + left)) * 100)
    assert abs(np.mean(si)) < 3.0
    assert revs.summary()["revolutions"] == revs.cadence_rpm.size


def test_the_real_qmt_recording_is_not_cycling():
    session = read_session(ROOT / "recordings" / "qmt_legs")
    run = process_session(read_recordings(session), session.config)
    check, revs = pedalling_metrics(joint_angles(run.q_filtered), session.config.rate_hz)
    assert not check.cycling and revs is None and check.reason


def test_still_legs_and_short_signals_are_not_cycling():
    t = np.arange(600) / 60.0
    still = np.radians(20.0) + 0.001 * np.sin(t)
    assert "hardly move" in check_cycling(still, still, 60.0).reason
    assert "3 s" in check_cycling(still[:60], still[:60], 60.0).reason
    in_phase = np.radians(40.0) + np.radians(20.0) * np.sin(2 * np.pi * t)
    assert "anti-phase" in check_cycling(in_phase, in_phase, 60.0).reason


def test_only_the_pedalling_stretch_of_a_session_that_starts_standing_is_measured():
    sim = simulate(SimulationSettings(seconds=40, seed=6, standing_s=8.0))
    check, revs = pedalling_metrics(joint_angles(sim.q_true), 60.0)
    assert check.cycling and "of 40 s" in check.reason
    assert revs.start.min() >= 8 * 60 - 2.5 * 60  # nothing counted while standing
    assert abs(revs.cadence_rpm.mean() - 60.0) < 2.0
