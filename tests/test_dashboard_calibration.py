"""The dashboard's guided calibration as a state machine, fed simulated frames (no viser, no
pipeline): countdown, recording, the computed result, its failures and what Apply hands over."""

from types import SimpleNamespace

import numpy as np
import pytest

from conftest import FakeClock
from legcap import quaternion as quat
from legcap.dashboard.guided_calibration import GuidedCalibration
from legcap.errors import UserError
from legcap.sources.simulator import SimulationSettings, simulate


@pytest.fixture(scope="module")
def crooked():
    """Crooked straps on DOTs that never had a common heading reset; 6 s standing, then pedalling."""
    return simulate(
        SimulationSettings(
            seconds=20, seed=12, standing_s=6.0, mounting_error_deg=20.0, heading_offset_deg=40.0
        )
    )


def _run_step(run: GuidedCalibration, clock: FakeClock, sim, start_s: float) -> None:
    """Tick through the countdown, then feed the frames from `start_s` for the step's length."""
    rate = sim.settings.rate_hz
    step = run.phase.split("-", 1)[1]
    clock.now += run.timing[0]
    run.tick()  # countdown over: recording
    assert run.phase == step and "recording" in run.status
    seconds = run.timing[1 if step == "standing" else 2]
    first = round(start_s * rate)
    for i in range(first, first + round(seconds * rate)):
        run.feed(SimpleNamespace(q_sensor=sim.q_meas[i], omega=sim.gyr_meas[i], time_s=i / rate))
        clock.now += 1.0 / rate
        if i % 6 == 0:
            run.tick()
    clock.now += 0.1
    run.tick()


def test_standing_then_a_functional_bout_finds_the_straps_and_applies_both_windows(crooked):
    clock = FakeClock()
    run = GuidedCalibration(clock)
    run.timing = (1.0, 3.0, 8.0)
    with pytest.raises(UserError, match="standing pose first"):
        run.start("functional")
    with pytest.raises(UserError, match="unknown step"):
        run.start("jumping")
    assert "starting in 1 s" in run.start("standing")
    run.feed(SimpleNamespace(q_sensor=crooked.q_meas[0], omega=crooked.gyr_meas[0], time_s=0.0))
    assert run.q == []  # the countdown records nothing
    _run_step(run, clock, crooked, start_s=1.0)
    assert run.phase == "idle" and "Passed" in run.status, run.status
    assert "the functional step refines the heading" in run.status
    assert run.standing is not None and run.standing.q.shape == (180, 5, 4)

    run.start("pedalling")  # the older name of the functional step
    _run_step(run, clock, crooked, start_s=9.0)
    assert "Passed" in run.status and "headings differed" in run.status, run.status
    assert "Motion seen: pedalling" in run.status
    legs = slice(1, 5)  # the pelvis's heading comes from its x-axis: its strap's yaw stays
    found = run.result.mounting
    assert np.degrees(quat.angle_between(found[legs], crooked.mounting[legs])).max() < 2.0
    entries = []
    assert "to this run" in run.apply(entries.append, recording=False)
    assert run.status == "Applied to this run (record to keep it)."
    (entry,) = entries
    assert entry["standing_s"] == [1.0, pytest.approx(1.0 + 179 / 60, abs=1e-3)]
    assert entry["functional_s"][0] == 9.0


def test_too_few_frames_or_a_moving_subject_fail_and_leave_nothing_to_apply(crooked):
    clock = FakeClock()
    run = GuidedCalibration(clock)
    run.timing = (0.5, 1.0, 1.0)
    run.start("standing")
    clock.now += 0.5
    run.tick()
    clock.now += 1.0
    run.tick()  # no frame arrived
    assert run.status == "✗ Failed: only 0 frames arrived during the standing step."
    with pytest.raises(UserError, match="nothing to apply"):
        run.apply(lambda _entry: None, recording=True)
    run.start("standing")
    _run_step(run, clock, crooked, start_s=10.0)  # pedalling, not standing
    assert "Refused" in run.status and "moved during the standing pose" in run.status
    assert run.result is None
