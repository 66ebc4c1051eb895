"""Batch alignment onto the session's tick grid: clock offsets, wraps, duplicates, late starts."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from legcap.alignment import align
from legcap.config import SEGMENTS, load_config
from legcap.formats.dotcsv import SensorRecording
from legcap.stream import WRAP_US


def recording(time_us) -> SensorRecording:
    t = np.asarray(time_us, dtype=np.int64)
    q = np.tile([1.0, 0, 0, 0], (t.size, 1))
    return SensorRecording(
        path=Path("x.csv"), producer="legcap", metadata={}, column_names=(), columns={},
        time_us=t, packet_counter=None, quat=q, gyr_rad_s=np.zeros((t.size, 3)),
    )  # fmt: skip


def grid(start, n):
    return start + np.round(np.arange(n) * 1e6 / 60).astype(np.int64)


def test_a_sensor_that_starts_late_is_missing_until_its_first_sample():
    recs = {s: recording(grid(1_000_000, 60)) for s in SEGMENTS}
    recs["shank_left"] = recording(grid(1_000_000 + 10 * 16667, 50))
    a = align(recs, load_config())
    j = SEGMENTS.index("shank_left")
    assert a.n_ticks == 60 and not a.valid[:10, j].any() and a.valid[10:, j].all()


def test_files_unwrapped_on_either_side_of_the_clock_wrap_share_one_clock():
    before = grid(WRAP_US - 5 * 16667, 20) % WRAP_US  # raw values, wrapping inside the file
    after = grid(WRAP_US + 3 * 16667, 20) % WRAP_US  # a file that starts after the wrap
    unwrap = lambda raw: raw[0] + np.concatenate([[0], np.cumsum(np.diff(raw) % WRAP_US)])  # noqa: E731
    recs = {s: recording(unwrap(before)) for s in SEGMENTS}
    recs["pelvis"] = recording(unwrap(after))
    a = align(recs, load_config())
    assert np.flatnonzero(a.valid[:, 0])[0] == 8  # 8 ticks after the others, not 71 minutes
    assert a.n_ticks == 28


def test_a_clock_offset_moves_a_sensor_onto_the_common_grid():
    recs = {s: recording(grid(5_000_000, 30)) for s in SEGMENTS}
    recs["thigh_right"] = recording(grid(5_000_000 + 250_000, 30))  # its clock runs 0.25 s ahead
    cfg = load_config()
    sensors = dict(cfg.sensors)
    sensors["thigh_right"] = replace(sensors["thigh_right"], clock_offset_us=-250_000.0)
    a = align(recs, replace(cfg, sensors=sensors))
    assert a.n_ticks == 30 and a.valid.all()


def test_a_second_sample_on_a_tick_is_counted_as_a_duplicate_and_dropped():
    t = grid(2_000_000, 20)
    t = np.sort(np.append(t, t[5] + 2000))  # 2 ms after tick 5: same tick
    recs = {s: recording(grid(2_000_000, 20)) for s in SEGMENTS}
    recs["pelvis"] = recording(t)
    a = align(recs, load_config())
    assert a.duplicates.tolist() == [1, 0, 0, 0, 0] and a.valid.all()
    # The first one is kept: the interval into tick 6 starts at it (t[6] is the second one).
    assert a.T[6, 0] == pytest.approx((t[7] - t[5]) * 1e-6, abs=1e-12)
