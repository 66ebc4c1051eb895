"""Streaming alignment, the clock unwrapper, replay pacing, the pipeline, and the recorder."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest

from conftest import ROOT
from legcap.alignment import StreamAligner
from legcap.clock import VirtualClock
from legcap.config import SEGMENTS, load_config
from legcap.formats.session import read_session
from legcap.pipeline import Pipeline
from legcap.processing import process_session, read_recordings
from legcap.recorder import SessionRecorder
from legcap.sources.replay import ReplaySource
from legcap.stream import WRAP_US, ClockUnwrapper, Discontinuity, Sample

P = 1e6 / 60
Q1 = np.array([1.0, 0, 0, 0])
W0 = np.zeros(3)


def s(sensor: int, tick: int, jitter_us: float = 0.0) -> Sample:
    return Sample(sensor, round(1_000_000 + tick * P + jitter_us), Q1, W0)


# -- StreamAligner -----------------------------------------------------------------------------


def test_samples_out_of_order_across_sensors_make_complete_ticks_in_order():
    a = StreamAligner(3, 60)
    frames = []
    for tick in range(5):
        for sensor in (2, 0, 1):  # BLE delivers the sensors in any order
            frames += a.push(s(sensor, tick, jitter_us=300 * sensor))
    assert [f.tick for f in frames] == [0, 1, 2, 3, 4]
    assert all(f.valid.all() for f in frames)
    assert sum(c.missing for c in a.counters) == 0


def test_a_tick_waits_for_a_missing_sensor_only_until_the_lateness_deadline():
    a = StreamAligner(2, 60, lateness_s=0.04)  # 2.4 ticks
    out = []
    for tick in range(6):
        out += a.push(s(0, tick))
    assert [f.tick for f in out] == [0, 1, 2]  # ticks 0..2 are > 2.4 periods old: out without 1
    assert not any(f.valid[1] for f in out) and a.counters[1].missing == 3
    late = a.push(s(1, 1))  # sensor 1's sample for tick 1 arrives after tick 1 went out
    assert late == [] and a.counters[1].late == 1
    out = a.push(s(1, 3)) + a.push(s(1, 4))
    assert [f.tick for f in out] == [3, 4] and all(f.valid.all() for f in out)


def test_duplicates_and_out_of_order_samples_are_counted():
    a = StreamAligner(2, 60, lateness_s=0.5)  # sensor 1 silent: every tick waits
    a.push(s(0, 0))
    a.push(s(0, 2))
    a.push(s(0, 1))  # earlier than the previous sample of the same sensor
    a.push(s(0, 2, jitter_us=1000))  # a second sample on tick 2
    c = a.counters[0]
    assert (c.received, c.out_of_order, c.duplicates, c.late) == (4, 1, 1, 0)
    frames = a.flush()
    assert [f.tick for f in frames] == [0, 1, 2] and all(f.valid[0] for f in frames)


def test_the_interval_is_measured_between_consecutive_samples_and_nominal_after_a_gap():
    a = StreamAligner(1, 60, lateness_s=1.0)
    frames = []
    for tick, jitter in ((0, 0), (1, 500), (2, 0), (4, 0), (5, 0)):
        frames += a.push(s(0, tick, jitter_us=jitter))
    frames += a.flush()
    T = {f.tick: f.T[0] for f in frames}
    assert T[1] == pytest.approx((P + 500) * 1e-6, abs=1e-6)
    assert T[2] == pytest.approx((P - 500) * 1e-6, abs=1e-6)
    assert not frames[3].valid[0] and T[4] == pytest.approx(1 / 60)


def test_a_quiet_stream_is_flushed_by_time():
    a = StreamAligner(2, 60, lateness_s=0.1)
    a.push(s(0, 0))
    assert a.flush_until(1_000_000 + 0.05e6) == []
    frames = a.flush_until(1_000_000 + 0.2e6)
    assert [f.tick for f in frames] == [0] and frames[0].valid.tolist() == [True, False]


# -- ClockUnwrapper ----------------------------------------------------------------------------


def test_the_sample_clock_unwraps_across_2_to_the_32():
    u = ClockUnwrapper(P)
    raw = [WRAP_US - 20_000, WRAP_US - 3_333, 13_334, 30_000]
    out = [u(r) for r in raw]
    assert np.all(np.diff(out) > 0) and out[2] - out[1] == 16_667 and u.segments == 0


def test_a_large_backward_jump_is_a_reboot_not_a_71_minute_wrap():
    u = ClockUnwrapper(P)
    out = [u(r) for r in (500_000_000, 500_016_667, 1_234, 17_901)]
    assert u.segments == 1
    assert out[2] == out[1] + 16_667 and out[3] - out[2] == 16_667


def test_a_small_backward_step_is_returned_as_is():
    u = ClockUnwrapper(P)
    out = [u(r) for r in (100_000, 116_667, 110_000)]
    assert out[2] == 110_000 and u.segments == 0


# -- Replay ------------------------------------------------------------------------------------


async def collect(source: ReplaySource, limit: int | None = None) -> list:
    items = []
    async for item in source.samples():
        items.append(item)
        if limit is not None and len(items) >= limit:
            break
    return items


def test_replay_plays_every_sample_in_time_order_at_the_requested_speed(simulated_session):
    sess = read_session(simulated_session)
    recs = read_recordings(sess)
    clock = VirtualClock()
    src = ReplaySource(recs, sess.config, speed=4.0, clock=clock)
    assert not src.ended
    items = asyncio.run(collect(src))
    assert src.ended  # the dashboard says so (it said "playing")
    assert len(items) == sum(r.rows for r in recs.values())
    t = [i.time_us for i in items]
    assert t == sorted(t)
    assert clock.now() == pytest.approx(src.duration_s / 4.0, abs=0.05)


def test_a_looping_replay_continues_the_clock(simulated_session):
    sess = read_session(simulated_session)
    recs = read_recordings(sess)
    n = sum(r.rows for r in recs.values())
    src = ReplaySource(recs, sess.config, loop=True, clock=VirtualClock())
    items = asyncio.run(collect(src, limit=n + 50))
    assert not src.ended
    t = [i.time_us for i in items]
    assert t == sorted(t) and t[n] - t[0] == pytest.approx(src.duration_s * 1e6, abs=1)


def test_seek_and_pause_control_the_playhead(simulated_session):
    sess = read_session(simulated_session)
    recs = read_recordings(sess)
    clock = VirtualClock()
    src = ReplaySource(recs, sess.config, clock=clock)

    async def run():
        got = []
        async for item in src.samples():
            got.append(item)
            if len(got) == 10:
                src.seek(5.0)
            if isinstance(item, Discontinuity):
                src.pause()
                t_paused = clock.now()
                asyncio.get_running_loop().call_soon(src.resume)
                got.append(("paused", t_paused))
            if len(got) > 20:
                break
        return got

    got = asyncio.run(run())
    jump = next(i for i, x in enumerate(got) if isinstance(x, Discontinuity))
    assert jump == 10 and got[jump].at_s == pytest.approx(5.0, abs=0.02)
    assert (got[jump + 2].time_us - got[0].time_us) / 1e6 == pytest.approx(5.0, abs=0.02)
    with pytest.raises(Exception, match="speed"):
        src.set_speed(20)


# -- Pipeline ----------------------------------------------------------------------------------


@pytest.mark.parametrize("lateness", ["live default", "replay: half a period"])
def test_the_streamed_filter_equals_the_batch_pass_on_the_same_session(simulated_session, lateness):
    sess = read_session(simulated_session)
    recs = read_recordings(sess)
    frames = []
    src = ReplaySource(recs, sess.config, speed=8, clock=VirtualClock())
    extra = {"lateness_s": src.lateness_s} if lateness.startswith("replay") else {}
    pipe = Pipeline(src, sess.config, **extra)
    pipe.add_sink(frames.append, maxsize=100_000)
    asyncio.run(pipe.run())
    causal = replace(sess.config, filter=replace(sess.config.filter, smoother=False))
    batch = process_session(recs, causal)  # the live path is the causal filter
    assert len(frames) == batch.aligned.n_ticks
    q = np.stack([f.q_filtered for f in frames])
    np.testing.assert_allclose(q, batch.q_filtered, atol=1e-12, equal_nan=True)
    pos = np.stack([f.positions_filtered for f in frames])
    np.testing.assert_allclose(pos, batch.positions_filtered, atol=1e-12, equal_nan=True)
    missing = [c.missing for c in pipe.aligner.counters]
    assert missing == list(np.sum(~batch.aligned.valid, axis=0))


def test_a_slow_sink_never_stalls_the_pipeline(simulated_session):
    sess = read_session(simulated_session)
    recs = read_recordings(sess)
    fast, slow = [], []
    pipe = Pipeline(ReplaySource(recs, sess.config, speed=8, clock=VirtualClock()), sess.config)

    async def run():
        everything_delivered = asyncio.Event()

        def quick(frame):
            fast.append(frame)
            if len(fast) == 1200:  # 20 s at 60 Hz
                everything_delivered.set()

        async def stuck(frame):
            await everything_delivered.wait()  # held until the stream has passed it by
            slow.append(frame)

        pipe.add_sink(quick, maxsize=100_000)
        h = pipe.add_sink(stuck, maxsize=2)
        # A hang guard, not a timing claim: a pipeline that waited for `stuck` would never end.
        await asyncio.wait_for(pipe.run(), 60.0)
        return h

    h = asyncio.run(run())
    assert len(fast) == pipe.frames == 1200
    assert h.dropped > 0 and len(slow) + h.dropped == 1200


def test_stop_ends_a_paused_replay_and_finalises_its_recording(simulated_session, tmp_path):
    """Regression: stop() used to be seen only with the next sample, so Ctrl-C hung a paused
    replay (and the dashboard's shutdown waited for ever)."""
    sess = read_session(simulated_session)
    clock = VirtualClock()
    src = ReplaySource(read_recordings(sess), sess.config, clock=clock)
    recorder = SessionRecorder(tmp_path / "rec", sess.config, source="test").open()
    pipe = Pipeline(src, sess.config, recorder=recorder, clock=clock)

    async def run() -> None:
        task = asyncio.create_task(pipe.run())
        while pipe.frames < 30:
            await asyncio.sleep(0)
        src.pause()
        await clock.sleep(5.0)  # five (virtual) seconds paused: nothing flows
        pipe.stop()
        await asyncio.wait_for(task, 10.0)  # a hang guard, not a timing claim

    asyncio.run(run())
    back = read_session(tmp_path / "rec")
    assert back.recording["state"] == "complete"
    assert sum(back.read_sensor(s).rows for s in SEGMENTS) == pipe.samples


def test_parameter_changes_apply_at_the_next_frame_and_are_recorded(simulated_session, tmp_path):
    sess = read_session(simulated_session)
    recs = read_recordings(sess)
    rec = SessionRecorder(tmp_path / "rec", sess.config, source="test").open()
    pipe = Pipeline(
        ReplaySource(recs, sess.config, speed=8, clock=VirtualClock()), sess.config, recorder=rec
    )
    seen = []

    def sink(frame):
        seen.append(frame.body.thigh_length_m["left"])
        if frame.tick == 100:
            from dataclasses import replace

            pipe.set_body(replace(frame.body, thigh_length_m={"left": 0.5, "right": 0.45}))
            pipe.set_noise(R=1e-3)

    pipe.add_sink(sink, maxsize=100_000)
    asyncio.run(pipe.run())
    assert 0.45 in seen and seen[-1] == 0.5
    recorded = read_session(tmp_path / "rec")
    assert recorded.recording["state"] == "complete"
    assert (
        recorded.events
        and recorded.events[0]["kind"] == "parameters"
        and recorded.events[0]["R"] == 1e-3
    )


# -- Recorder ----------------------------------------------------------------------------------


def test_the_recorder_keeps_every_sample_even_late_ones(simulated_session, tmp_path):
    sess = read_session(simulated_session)
    recs = read_recordings(sess)

    class WithStraggler:
        """The replay, with one pelvis sample held back by 0.5 s (later than the deadline)."""

        config = sess.config

        def __init__(self):
            self.inner = ReplaySource(recs, sess.config, speed=8, clock=VirtualClock())

        async def drain(self):
            return await self.inner.drain()

        async def samples(self):
            held = None
            n = 0
            async for item in self.inner.samples():
                n += 1
                if n == 200 and item.sensor == 0:
                    held = item
                    continue
                if n == 200:
                    held = item
                    continue
                yield item
                if held is not None and n == 350:
                    yield held

    rec = SessionRecorder(tmp_path / "rec", sess.config, source="test").open()
    pipe = Pipeline(WithStraggler(), sess.config, recorder=rec)
    asyncio.run(pipe.run())
    assert sum(c.late for c in pipe.aligner.counters) == 1
    back = read_session(tmp_path / "rec")
    for seg in SEGMENTS:
        r = back.read_sensor(seg)
        assert r.rows == recs[seg].rows and not r.bad_lines
        np.testing.assert_array_equal(r.time_us % WRAP_US, recs[seg].time_us % WRAP_US)


def test_recording_into_an_existing_folder_is_refused(tmp_path):
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "keep.txt").write_text("precious")
    with pytest.raises(Exception, match="already exists"):
        SessionRecorder(tmp_path / "taken", load_config(), source="test").open()
    assert (tmp_path / "taken" / "keep.txt").read_text() == "precious"


def test_after_sigkill_the_recording_reads_back_with_at_most_a_second_lost(
    simulated_session, tmp_path
):
    out = tmp_path / "killed"
    log = open(tmp_path / "stderr.txt", "w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "legcap", "replay", str(simulated_session), "--record", str(out), "--port", "0", "--quiet", "--loop"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=log,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        pelvis = out / "pelvis.csv"
        while time.monotonic() < deadline:  # wait for the first data rows
            if pelvis.exists() and pelvis.read_text().count("\n") > 14:
                break
            time.sleep(0.02)
        else:
            pytest.fail(f"no data recorded: {(tmp_path / 'stderr.txt').read_text()}")
        t_first = time.monotonic()
        time.sleep(3.0)
        elapsed = time.monotonic() - t_first
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        log.close()
    inspected = subprocess.run(
        [sys.executable, "-m", "legcap", "inspect", str(out), "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert inspected.returncode == 0, inspected.stderr
    report = json.loads(inspected.stdout)
    assert report["recording"] == "in_progress"
    for seg in SEGMENTS:
        r = report["sensors"][seg]
        # 60 Hz, 3 % loss; everything older than ~1 s before the kill must be there
        assert r["rows"] >= (elapsed - 1.0) * 60 * 0.9, (seg, r, elapsed)
        assert r["bad_lines"] <= 1  # at most the torn last line, ignored and counted
