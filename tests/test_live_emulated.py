"""The live path on five in-process emulated DOTs: loss accounting, reconnects, bad sensors,
and how the measurement notifications are subscribed (AcquireNotify, its fallbacks to StartNotify).

Everything runs on a virtual clock, so 15 s of streaming take well under a second.
"""

from __future__ import annotations

import asyncio
import json
import logging
import subprocess
import sys
from dataclasses import replace
from typing import ClassVar

import numpy as np
import pytest

from conftest import ROOT
from legcap.ble import gatt
from legcap.ble.acquisition import FIRST_SAMPLE_TIMEOUT_S, DotSource
from legcap.clock import VirtualClock
from legcap.config import SEGMENTS, load_config
from legcap.emulation.dots import EmulatedClient, EmulatedScanner, Faults, emulated_set
from legcap.pipeline import Pipeline
from legcap.recorder import SessionRecorder


def run_live(
    faults=None,
    seconds=15.0,
    record=None,
    extra_unknown=False,
    unconfigured=(),
    absent=(),
    sync=False,
    client_factory=EmulatedClient,
    start_notify=False,
):
    clock = VirtualClock()
    dots = emulated_set(seconds=30, seed=1, faults=faults, clock=clock)
    cfg = load_config()
    sensors = {
        seg: replace(cfg.sensors[seg], address=None if seg in unconfigured else d.address)
        for seg, d in dots.items()
    }
    cfg = replace(cfg, sensors=sensors)
    for seg in absent:  # switched off, out of range
        del EmulatedClient.registry[dots[seg].address]
    if extra_unknown:  # a DOT nearby that is not ours
        stranger = next(iter(dots.values()))
        EmulatedClient.registry["D4:22:CD:00:00:99"] = stranger
    source = DotSource(
        cfg, scanner=EmulatedScanner, client_factory=client_factory, clock=clock,
        scan_timeout_s=0.1, sync=sync, start_notify=start_notify,
    )  # fmt: skip
    recorder = (
        SessionRecorder(record, cfg, source="test", time_base="host receive times").open()
        if record
        else None
    )
    pipeline = Pipeline(source, cfg, recorder=recorder, clock=clock)
    frames = []
    pipeline.add_sink(frames.append, maxsize=10**6)
    asyncio.run(pipeline.run(duration_s=seconds))
    return dots, source, pipeline, frames


def test_loss_and_a_five_second_disconnect_are_all_accounted_for(tmp_path):
    faults = {seg: Faults(loss=0.02) for seg in SEGMENTS}
    faults["thigh_left"] = Faults(loss=0.02, disconnects=[(3.0, 5.0)])
    dots, source, pipeline, frames = run_live(faults, seconds=15.0, record=tmp_path / "rec")
    health = {h.segment: h for h in source.health}
    assert health["thigh_left"].connects == 2 and health["pelvis"].connects == 1
    for j, seg in enumerate(SEGMENTS):
        d, c = dots[seg], pipeline.aligner.counters[j]
        assert d.sent == d.delivered + d.lost
        assert c.received == d.delivered == health[seg].samples  # nothing vanished on the way
        assert c.duplicates == 0 and c.late == 0
    # The recorded files show every lost sample as missing (legcap inspect's count).
    out = subprocess.run([sys.executable, "-m", "legcap", "inspect", str(tmp_path / "rec"), "--json"],
                         cwd=ROOT, capture_output=True, text=True)  # fmt: skip
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)["sensors"]
    from legcap.formats.session import read_session

    assert read_session(tmp_path / "rec").recording["time_base"] == "host receive times"
    for seg in SEGMENTS:
        d, r = dots[seg], report[seg]
        assert r["rows"] == d.delivered
        span = r["rows"] + r["missing_samples"]
        assert r["missing_samples"] == span - d.delivered
    gap = report["thigh_left"]["gaps"]
    assert max(n for _, n in gap) >= 5 * 60  # the disconnect: at least 5 s of ticks missing
    for seg in SEGMENTS:
        if seg != "thigh_left":  # every lost packet is a missing sample (bar one at either end)
            assert dots[seg].lost - 2 <= report[seg]["missing_samples"] <= dots[seg].lost


def test_a_reconnect_never_doubles_the_notifications():
    faults = {"shank_right": Faults(disconnects=[(2.0, 1.0), (5.0, 1.0), (8.0, 1.0)])}
    dots, source, pipeline, frames = run_live(faults, seconds=12.0)
    j = SEGMENTS.index("shank_right")
    assert source.health[j].connects == 4
    c = pipeline.aligner.counters[j]
    assert c.duplicates == 0 and c.received == dots["shank_right"].delivered


def test_a_malformed_notification_is_counted_and_the_stream_goes_on(caplog):
    faults = {"pelvis": Faults(malformed_every=100)}
    with caplog.at_level(logging.WARNING, logger="legcap.ble"):
        dots, source, pipeline, frames = run_live(faults, seconds=5.0)
    pelvis = source.health[0]
    assert pelvis.rejected == dots["pelvis"].delivered // 100 > 0
    assert pelvis.samples == dots["pelvis"].delivered - pelvis.rejected
    rejections = [r for r in caplog.records if "notification rejected" in r.getMessage()]
    assert len(rejections) == pelvis.rejected and "pelvis" in rejections[0].getMessage()


def test_a_sensor_that_never_answers_and_an_unknown_dot_do_not_stop_the_others(caplog):
    faults = {"shank_left": Faults(unreachable=True)}
    with caplog.at_level(logging.WARNING, logger="legcap.ble"):
        dots, source, pipeline, frames = run_live(faults, seconds=25.0, extra_unknown=True)
    j = SEGMENTS.index("shank_left")
    assert source.health[j].connects == 0 and pipeline.aligner.counters[j].received == 0
    others = [pipeline.aligner.counters[i].received for i in range(5) if i != j]
    # the rest streamed; the one queued behind the silent sensor waited one connect timeout
    assert min(others) > (25 - 10 - 1) * 60 and max(others) > 24 * 60
    assert any("no answer to connect" in r.getMessage() for r in caplog.records)


def test_a_configured_sensor_missing_nearby_is_reported_and_the_rest_stream(caplog):
    with caplog.at_level(logging.WARNING, logger="legcap.ble"):
        dots, source, pipeline, frames = run_live(seconds=3.0, absent=("thigh_right",))
    assert source.not_found == ["thigh_right"]
    assert any("configured sensor not found: thigh_right" in r.getMessage() for r in caplog.records)
    assert pipeline.aligner.counters[0].received > 150


def test_a_sensor_configured_by_tag_is_found_by_asking_each_dot_in_turn():
    dots, source, pipeline, frames = run_live(seconds=3.0, unconfigured=("thigh_right", "pelvis"))
    assert source.not_found == []
    by_segment = {h.segment: h.address for h in source.health}
    assert by_segment["thigh_right"] == dots["thigh_right"].address
    assert by_segment["pelvis"] == dots["pelvis"].address


def test_legcap_live_emulate_runs_the_whole_live_path():
    out = subprocess.run([sys.executable, "-m", "legcap", "live", "--emulate", "--duration", "3", "--port", "0", "--quiet"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "frames from" in out.stdout and "pelvis" in out.stdout
    assert "connects 1" in out.stdout


@pytest.fixture(autouse=True)
def _clean_registry():
    yield
    EmulatedClient.registry.clear()


def test_heading_reset_reverts_an_earlier_reset_first():
    clock = VirtualClock()
    dots = emulated_set(seconds=10, seed=2, clock=clock)
    cfg = load_config()
    cfg = replace(
        cfg, sensors={s: replace(cfg.sensors[s], address=d.address) for s, d in dots.items()}
    )
    source = DotSource(
        cfg, scanner=EmulatedScanner, client_factory=EmulatedClient, clock=clock, scan_timeout_s=0.1
    )

    async def run():
        stream = source.samples()
        for _ in range(300):  # every sensor connected and streaming
            await stream.__anext__()
        await source.heading_reset()
        await source.heading_reset()
        await stream.aclose()

    asyncio.run(run())
    assert all(d.heading_resets == 2 for d in dots.values())


def test_a_sensor_reboot_starts_a_new_clock_segment_and_streaming_goes_on():
    faults = {"shank_left": Faults(reboot_at_s=4.0)}
    dots, source, pipeline, frames = run_live(faults, seconds=8.0)
    j = SEGMENTS.index("shank_left")
    link = next(link for link in source.links if link.segment == "shank_left")
    assert link._unwrap.segments == 1  # the clock went back to 0: a reboot, not a 71-minute wrap
    c = pipeline.aligner.counters[j]
    assert c.received == dots["shank_left"].delivered and c.late == 0
    assert c.missing < 10  # the host-time mapping keeps the sensor on the common clock
    assert all(np.isfinite(f.q_filtered[j]).all() for f in frames[-60:])


def test_delayed_and_reordered_notifications_are_placed_on_their_ticks():
    faults = {"thigh_right": Faults(max_delay_s=0.05)}
    dots, source, pipeline, frames = run_live(faults, seconds=6.0)
    c = pipeline.aligner.counters[SEGMENTS.index("thigh_right")]
    assert c.out_of_order > 0  # they did arrive out of order …
    assert c.received == dots["thigh_right"].delivered and c.late == 0
    # … and still found their ticks (lateness deadline 100 ms); the host-time mapping may move
    # once or twice while it learns the shortest delay, which can put two samples on one tick.
    assert c.duplicates <= 2 and c.missing <= 5


@pytest.mark.parametrize("sync", [False, True])
def test_the_dot_sync_puts_all_sensors_on_the_root_clock(tmp_path, sync):
    # Receive delays jitter by up to 10 ms; with sync one host mapping serves the shared clock,
    # so all five sensors stamp a tick with the same time.
    faults = {seg: Faults(max_delay_s=0.01) for seg in SEGMENTS}
    dots, source, pipeline, frames = run_live(
        faults, seconds=5.0, record=tmp_path / "rec", sync=sync
    )
    assert [h.clock for h in source.health] == (["synced"] * 5 if sync else ["host"] * 5)
    from legcap.formats.session import read_session
    from legcap.stream import WRAP_US

    back = read_session(tmp_path / "rec")
    stamps = [set((back.read_sensor(seg).time_us % WRAP_US).tolist()) for seg in SEGMENTS]
    shared = len(set.intersection(*stamps)) / min(len(t) for t in stamps)
    root = dots["pelvis"]  # the first sensor is the root
    if sync:
        assert all(d.synced and d.clock_start_us == root.clock_start_us for d in dots.values())
        assert shared > 0.9, shared
    else:
        assert not any(d.synced for d in dots.values())
        assert len({d.clock_start_us for d in dots.values()}) == 5
    assert all(c.received > 250 for c in pipeline.aligner.counters)


# --- how the measurements are subscribed ------------------------------------------------------


class BlueZLikeClient(EmulatedClient):
    """The in-process client with BlueZ's two notification methods told apart: it logs each
    subscription (class-wide: every connection is a new client), refuses to arm a characteristic
    twice on one connection, and answers AcquireNotify per `acquire` — "accept", "refuse" (an
    error, as bleak raises BleakDBusError) or "silent" (armed, but nothing ever arrives)."""

    acquire = "accept"
    log: ClassVar[list[tuple[str, str, str]]] = []  # (address, characteristic, "acquire"|"start")
    swallowed: ClassVar[dict[str, int]] = {}  # address → notifications lost to a silent socket

    def __init__(self, device, disconnected_callback=None, **kwargs):
        super().__init__(device, disconnected_callback, **kwargs)
        self._silent: set[str] = set()

    async def start_notify(self, uuid, callback, **kwargs):
        method = "acquire" if kwargs.get("bluez", {}).get("use_start_notify") is False else "start"
        if uuid in self._callbacks:
            raise AssertionError(f"{uuid} armed twice on one connection")
        self.log.append((self.address, uuid, method))
        if method == "acquire" and self.acquire == "refuse":
            raise RuntimeError("[org.bluez.Error.NotSupported] Operation is not supported")
        if method == "acquire" and self.acquire == "silent":
            self._silent.add(uuid)
        await super().start_notify(uuid, callback)

    async def stop_notify(self, uuid):
        self._silent.discard(uuid)
        await super().stop_notify(uuid)

    def _deliver(self, uuid, data):
        if uuid in self._silent:
            self.swallowed[self.address] = self.swallowed.get(self.address, 0) + 1
            return
        super()._deliver(uuid, data)


@pytest.fixture
def bluez_like():
    BlueZLikeClient.log.clear()
    BlueZLikeClient.swallowed.clear()
    yield BlueZLikeClient
    BlueZLikeClient.acquire = "accept"


def _methods(log, address, uuid=gatt.MEDIUM_PAYLOAD):
    return [m for a, u, m in log if a == address and u == uuid]


def test_measurements_are_subscribed_with_acquire_notify_and_the_battery_with_start_notify(
    bluez_like,
):
    faults = {"thigh_left": Faults(disconnects=[(2.0, 1.0)])}
    dots, source, pipeline, frames = run_live(faults, seconds=5.0, client_factory=bluez_like)
    for seg, h in zip(SEGMENTS, source.health, strict=True):
        address = dots[seg].address
        # once per connection, also after the reconnect
        assert _methods(bluez_like.log, address) == ["acquire"] * h.connects
        assert _methods(bluez_like.log, address, gatt.BATTERY) == ["start"] * h.connects
        assert h.notify == "acquire"
    assert source.health[SEGMENTS.index("thigh_left")].connects == 2


def test_a_refused_acquire_notify_is_said_once_and_start_notify_used_for_the_whole_session(
    bluez_like, caplog
):
    bluez_like.acquire = "refuse"
    faults = {"thigh_left": Faults(disconnects=[(2.0, 1.0)])}
    with caplog.at_level(logging.WARNING, logger="legcap.ble"):
        dots, source, pipeline, frames = run_live(faults, seconds=6.0, client_factory=bluez_like)
    for j, (seg, h) in enumerate(zip(SEGMENTS, source.health, strict=True)):
        # tried once; after the refusal StartNotify, on this connection and the next
        assert _methods(bluez_like.log, dots[seg].address) == ["acquire"] + ["start"] * h.connects
        assert h.notify == "start"
        assert pipeline.aligner.counters[j].received == dots[seg].delivered == h.samples
        said = [r.getMessage() for r in caplog.records if r.getMessage().startswith(seg + ":")]
        assert len(said) == 1 and "AcquireNotify failed" in said[0], said


def test_a_silent_acquire_notify_is_replaced_by_start_notify_once_after_the_timeout(
    bluez_like, caplog
):
    bluez_like.acquire = "silent"
    with caplog.at_level(logging.WARNING, logger="legcap.ble"):
        dots, source, pipeline, frames = run_live(seconds=6.0, client_factory=bluez_like)
    for j, (seg, h) in enumerate(zip(SEGMENTS, source.health, strict=True)):
        d = dots[seg]
        assert _methods(bluez_like.log, d.address) == ["acquire", "start"] and h.connects == 1
        assert h.notify == "start"
        # the first FIRST_SAMPLE_TIMEOUT_S went into the silent socket, the rest arrived once
        swallowed = bluez_like.swallowed[d.address]
        assert swallowed == pytest.approx(FIRST_SAMPLE_TIMEOUT_S * 60, abs=2)
        assert pipeline.aligner.counters[j].received == d.delivered - swallowed == h.samples
        said = [r.getMessage() for r in caplog.records if r.getMessage().startswith(seg + ":")]
        assert len(said) == 1 and "no measurement notification" in said[0], said


def test_start_notify_can_be_forced_for_the_measurements(bluez_like):
    dots, source, pipeline, frames = run_live(
        seconds=3.0, client_factory=bluez_like, start_notify=True
    )
    for seg, h in zip(SEGMENTS, source.health, strict=True):
        assert _methods(bluez_like.log, dots[seg].address) == ["start"]
        assert h.notify == "start" and h.samples > 2 * 60


def test_legcap_live_start_notify_reports_the_method_per_sensor():
    command = [sys.executable, "-m", "legcap", "live", "--emulate", "--start-notify", "--duration", "2", "--port", "0", "--quiet"]  # fmt: skip
    out = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("notify start") == 5
