"""Live placement by the sensor's own clock (legcap.ble.timebase): each scenario's expected ticks
are worked out here from the scenario itself (sample k at sensor time k·P, received at its true
host time plus a delay), not by the code under test."""

from __future__ import annotations

import itertools

from legcap.ble.timebase import HYSTERESIS_TICKS, PERSIST_S, STABLE_S, SensorTicks, TickGrid

P = 1e6 / 60  # µs


def run(sensor_times, receive_s, settle_s=0.0, grid=None):
    grid = grid or TickGrid(P)
    ticks = SensorTicks(grid)
    ticks.new_segment(receive_s[0], settle_s)
    placed = {}
    for k, (s, h) in enumerate(zip(sensor_times, receive_s, strict=True)):
        for t, item in ticks.push(s, h, k):
            placed[item] = round((t - grid.anchor_us) / P)
    return ticks, placed


def test_bursts_and_a_falling_least_delay_never_put_two_samples_on_one_tick():
    # 600 samples; delivered in bursts every 45 ms, the first 100 of them 0.5 s late
    # (a backlog): the least delay falls by ~30 ticks while streaming.
    n = 600
    true_s = [10.0 + k / 60 for k in range(n)]
    receive = []
    for k, t in enumerate(true_s):
        event = 10.0 + (int((t - 10.0) / 0.045) + 1) * 0.045
        receive.append(max(event, 10.5 if k < 100 else 0.0))
    receive = [max(receive[: k + 1]) for k in range(n)]  # delivery in order
    ticks, placed = run([1_000_000 + round(k * P) for k in range(n)], receive, settle_s=1.0)
    assert sorted(placed) == list(range(n))  # none dropped
    assert [placed[k] - placed[0] for k in range(n)] == list(range(n))  # consecutive ticks
    assert ticks.slips == 0
    # tick 0 is sample 0's true time plus the smallest delay (< one burst interval)
    assert placed[0] == 0


def _drifting(ppm, seconds, delay_s=0.004):
    n = int(seconds * 60)
    host_period_s = 1 / 60 / (1 + ppm * 1e-6)  # a fast crystal samples more often
    true_s = [5.0 + k * host_period_s for k in range(n)]
    return [round(k * P) for k in range(n)], [t + delay_s for t in true_s], true_s


def test_a_slow_crystal_skips_one_tick_per_slip_and_a_fast_one_drops_one_sample():
    seconds = 600.0
    for ppm in (-100, 100):
        sensor, receive, true_s = _drifting(ppm, seconds)
        ticks, placed = run(sensor, receive)
        drift_ticks = abs(ppm) * 1e-6 * seconds * 60  # 3.6 ticks in 10 min
        # slips start once the error passes the hysteresis (and has persisted)
        expected = int(drift_ticks - HYSTERESIS_TICKS) + 1
        assert ticks.slips == expected, ppm
        order = sorted(placed)
        got = [placed[k] for k in order]
        assert len(set(got)) == len(got)  # never two samples on one tick
        steps = [b - a for a, b in itertools.pairwise(got)]
        if ppm < 0:  # slow: all samples placed, `slips` ticks skipped
            assert len(placed) == len(sensor) and steps.count(2) == expected
        else:  # fast: `slips` samples dropped, no tick skipped
            assert len(placed) == len(sensor) - expected and set(steps) == {1}
        # every sample within one tick of its true time (on the grid of sample 0's)
        for k in order:
            true_tick = round((true_s[k] - true_s[0]) * 1e6 / P)
            assert abs(placed[k] - true_tick) <= 1, (ppm, k)


def test_a_short_disagreement_does_not_move_the_offset():
    # the least delay leaves the window for less than PERSIST_S: one busy radio spell
    n = 60 * 30
    sensor = [round(k * P) for k in range(n)]
    receive = [1.0 + k / 60 + (0.002 if k % 600 else 0.0) for k in range(n)]
    for k in range(900, 900 + int(60 * PERSIST_S) - 60):
        receive[k] += 0.030  # 1.8 ticks late for 4 s
    ticks, placed = run(sensor, receive)
    assert ticks.slips == 0 and [placed[k] for k in range(n)] == list(range(n))


def test_two_sensors_share_the_grid_and_keep_their_offset():
    grid = TickGrid(P)
    a_sensor = [round(k * P) for k in range(300)]
    b_sensor = [7_000_123 + round(k * P) for k in range(300)]
    a_recv = [2.0 + k / 60 + 0.003 for k in range(300)]
    b_recv = [2.0 + 0.1 + k / 60 + 0.003 for k in range(300)]  # b samples 6 ticks after a
    _, pa = run(a_sensor, a_recv, grid=grid)
    _, pb = run(b_sensor, b_recv, grid=grid)
    assert [pb[k] - pa[k] for k in range(300)] == [6] * 300


def test_held_samples_come_out_at_the_end_of_the_settling_or_on_flush():
    grid = TickGrid(P)
    ticks: SensorTicks[int] = SensorTicks(grid)
    ticks.new_segment(0.0, 1.0)
    # 0.25 s of samples, shorter than STABLE_S: nothing is known yet
    out = [ticks.push(round(k * P), k / 60 + 0.01, k) for k in range(15)]
    assert all(o == [] for o in out)
    assert [item for _, item in ticks.flush()] == list(range(15))
    # a delay that stayed put for STABLE_S releases everything held
    ticks.new_segment(10.0, 1.0)
    n = int(STABLE_S * 60) + 2
    out = [ticks.push(round(k * P), 10.0 + k / 60 + 0.01, k) for k in range(n)]
    assert all(o == [] for o in out[:-2]) and [i for _, i in out[-2]] == list(range(n - 1))


def test_a_sensors_clock_slips_are_shown_in_the_status_and_on_the_dashboard():
    from types import SimpleNamespace

    from legcap.ble.acquisition import SensorHealth
    from legcap.config import SEGMENTS
    from legcap.dashboard.panels import health_text
    from legcap.status import health_table
    from legcap.stream import SensorCounters

    assert "clock slips 3" in health_table([SensorHealth("pelvis", clock_slips=3)])
    live = SimpleNamespace(
        health=[SensorHealth(s, clock_slips=2 * (s == "pelvis")) for s in SEGMENTS]
    )
    ctx = SimpleNamespace(live=live, loss_alert_percent=5.0, low_battery_percent=20)
    frame = SimpleNamespace(health=[SensorCounters() for _ in SEGMENTS])
    text = health_text(SimpleNamespace(frame=frame, ctx=ctx, rates=[60.0] * 5))
    assert text.count("clock slips") == 1 and "host, 2 clock slips" in text


def test_a_synced_sensors_samples_keep_their_own_step_when_the_shared_mapping_jumps_earlier():
    """DOT-synced sensors share one host mapping (HostClockMapping); its smallest delay fell by
    more than half a period between two samples, and the later one landed on its predecessor's
    tick: a duplicate, lost (seen in the `--sync` test through real bleak)."""
    from legcap.ble.acquisition import HostClockMapping
    from legcap.ble.timebase import Spacing

    period = 1e6 / 60
    mapping, spacing = HostClockMapping(), Spacing()
    delays_s = [0.030, 0.030, 0.030, 0.010, 0.010, 0.010]  # 20 ms faster: 1.2 periods
    sensor = [round(k * period) for k in range(len(delays_s))]
    placed = [
        spacing(s, mapping(s, 100.0 + s / 1e6 + d)) for s, d in zip(sensor, delays_s, strict=True)
    ]
    ticks = [round(p / period) for p in placed]
    assert len(set(ticks)) == len(ticks)  # without Spacing, samples 2 and 3 share a tick
    assert all(b - a == 1 for a, b in itertools.pairwise(ticks))
    assert spacing(0, 5) == 5  # a reboot (the clock stepped back) starts afresh
