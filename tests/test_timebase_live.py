"""The live time base on five in-process emulated DOTs under real radio timing (virtual clock):
connection-event bursts, a 2 s backlog after subscribing, crystals ±100 ppm off, jitter, all at
once, a reboot. The truth is the emulator's own record of when each sample was taken
(`InProcessDot.deliveries`); legcap.emulation.timing compares the live path's placement to it."""

from __future__ import annotations

import pytest

from legcap.emulation.timing import CONDITIONS, SETTLED_AFTER_S, run_condition

SECONDS = 10.0


@pytest.mark.parametrize("condition", CONDITIONS)
def test_every_settled_sample_reaches_the_filter_on_its_true_tick(condition):
    timings, pipeline, source = run_condition(condition, SECONDS, seed=3)
    for t in timings:
        assert t.sent_after > (SECONDS - SETTLED_AFTER_S - 1) * 60, t  # the sensor streamed
        assert t.reached + t.dropped_after == t.sent_after, t  # nothing late, nothing lost
        assert t.late_after == 0 and t.duplicate_after == 0, t
        assert t.dropped_after <= t.slips <= t.slip_bound, t
        assert t.missing_ticks <= t.slips, t
        assert t.worst_error <= 1 and t.off_by_more == 0, t
        assert t.holds
    assert all(c.duplicates == 0 for c in pipeline.aligner.counters)  # the first 3 s too
    if condition == "reboot":
        rebooted = next(link for link in source.links if link.segment == timings[2].segment)
        assert rebooted._unwrap.segments == 1  # the clock did restart


def test_a_backlog_is_recorded_as_late_and_the_recording_says_its_time_base():
    timings, pipeline, source = run_condition("backlog", 6.0, seed=4)
    # the first sensor to settle sets the pace; the others' backlog arrives behind it
    assert sum(t.late > 0 for t in timings) >= 3
    assert all(t.late_after == 0 for t in timings)
    assert source.time_base.startswith("sensor clock, host-aligned offset")


@pytest.mark.bluez
@pytest.mark.slow
def test_through_real_bleak_and_the_emulated_bluez_with_connection_events():
    from conftest import require_executable
    from legcap.emulation.timing import run_bluez

    require_executable("dbus-daemon", "dbus")
    # Real time on a shared machine: samples may come late or still be on their way at the end
    # (bench/bench_timebase.py --bluez counts them), so the placement alone is asserted here.
    timings, pipeline, source = run_bluez(12.0, "typical", seed=2)
    assert all(c.duplicates == 0 for c in pipeline.aligner.counters)
    for t in timings:
        assert t.reached > 0 and t.duplicate_after == 0, t
        assert t.slips <= t.slip_bound and t.off_by_more == 0, t
