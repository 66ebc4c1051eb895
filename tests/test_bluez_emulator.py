"""The emulated BlueZ (legcap.emulation.bluez) driven by plain, unmodified bleak.

The `bluez` tests start a private dbus-daemon and the emulator process with five DOTs, point
bleak's BlueZ backend at that bus with DBUS_SYSTEM_BUS_ADDRESS and run the whole life of an
acquisition: scan, connect one at a time, read Device Info, notifications on, start Custom
mode 3, stream, a forced disconnect and a reconnect, stop, disconnect, emulator exit. Each test
body runs in its own `asyncio.run` loop: bleak keeps one BlueZ manager (and one D-Bus
connection) per event loop, so a fresh loop connects to the fresh bus; the test closes that
connection itself before the loop ends (bleak never does), or `-W error` would see it leak.

Notifications come either way BlueZ delivers them: StartNotify (D-Bus PropertiesChanged signals,
bleak's default) or AcquireNotify (a socket handed over by D-Bus fd passing, what the project's
acquisition asks for); the emulator's faults make AcquireNotify refused, unoffered or silent so
that the acquisition's fallbacks to StartNotify can be seen working through real bleak.
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import itertools
import logging
import math
import os
import socket
import struct
import time
from collections import Counter
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass, field

import pytest

from conftest import require_executable
from dot_codec import CUSTOM_MODE_3_PAYLOAD
from legcap.ble.gatt import dot_uuid
from legcap.ble.measurement import encode_custom_mode_3
from legcap.emulation.bluez import EmulatorProcess
from legcap.emulation.bluez_control import EmulatorControl
from legcap.emulation.bluez_dot import BluezDot, SyntheticMotion
from legcap.emulation.private_bus import private_bus

DEVICE_INFO = dot_uuid(0x1001)
DEVICE_CONTROL = dot_uuid(0x1002)
CONTROL = dot_uuid(0x2001)
MEDIUM_PAYLOAD = dot_uuid(0x2003)
BATTERY = dot_uuid(0x3001)
START_CUSTOM_MODE_3 = b"\x01\x01\x18"
STOP = b"\x01\x00\x18"
RATE_HZ = 60
PERIOD_US = 1e6 / RATE_HZ
ACQUIRE = {"use_start_notify": False}  # bleak: AcquireNotify where BlueZ offers it
BLUEZ = "org.bluez"
CHARACTERISTIC = "org.bluez.GattCharacteristic1"


# --- without a bus ---------------------------------------------------------------------------


def test_custom_mode_3_layout_and_timestamp_wrap() -> None:
    """Reference §2.4: uint32 µs, float32 w,x,y,z, float32 gyr x,y,z, 8 zero bytes."""
    payload = encode_custom_mode_3((1 << 32) + 5, (1.0, 0.0, -0.5, 0.25), (10.0, -20.0, 30.5))
    assert len(payload) == CUSTOM_MODE_3_PAYLOAD.size == 40
    assert struct.unpack_from("<I", payload, 0) == (5,)  # wrapped at 2³²
    assert struct.unpack_from("<4f", payload, 4) == (1.0, 0.0, -0.5, 0.25)
    assert struct.unpack_from("<3f", payload, 20) == (10.0, -20.0, 30.5)
    assert payload[32:] == bytes(8)


def test_synthetic_motion_gyroscope_matches_quaternion_rate() -> None:
    """ω_body = 2 · vec(q* ⊗ q̇): the rates the emulator sends belong to its quaternions."""
    for index in range(1, 6):
        motion = SyntheticMotion.for_device(index)
        for t in (0.0, 0.37, 1.9):
            h = 1e-6
            q, gyr = motion(t)
            q_plus, _ = motion(t + h)
            q_minus, _ = motion(t - h)
            assert math.isclose(math.fsum(c * c for c in q), 1.0, abs_tol=1e-12)
            dq = [(a - b) / (2 * h) for a, b in zip(q_plus, q_minus, strict=True)]
            w, x, y, z = q
            conj = (w, -x, -y, -z)
            rate = _quat_mul(conj, dq)
            assert rate[0] == pytest.approx(0.0, abs=1e-6)
            omega_deg = [math.degrees(2 * c) for c in rate[1:]]
            assert omega_deg == pytest.approx(list(gyr), abs=1e-4)


def test_device_info_layout() -> None:
    """Reference §3.1: 34 bytes, MAC little-endian first, product code at 28."""
    dot = BluezDot(3)
    info = dot.device_info()
    assert len(info) == 34
    assert info[:6] == bytes.fromhex(dot.address.replace(":", ""))[::-1]
    assert info[28:34] == b"XS-T02"
    control = dot.device_control()
    assert len(control) == 32
    assert struct.unpack_from("<H", control, 24) == (60,)


def _quat_mul(
    p: tuple[float, ...] | list[float], q: tuple[float, ...] | list[float]
) -> list[float]:
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return [
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ]


# --- through bleak ---------------------------------------------------------------------------


@dataclass
class Bus:
    """A private bus with the emulator on it."""

    address: str
    emulator: EmulatorProcess


def _start_bus_and_emulator(
    monkeypatch: pytest.MonkeyPatch, devices: int, args: tuple[str, ...] = ()
) -> Iterator[Bus]:
    require_executable("dbus-daemon", "dbus")
    with private_bus() as address, EmulatorProcess(address, devices, args=args) as emulator:
        # Read by dbus-fast whenever bleak opens a system-bus connection.
        monkeypatch.setenv("DBUS_SYSTEM_BUS_ADDRESS", address)
        yield Bus(address, emulator)


@pytest.fixture
def five_dots(monkeypatch: pytest.MonkeyPatch) -> Iterator[Bus]:
    """A private bus with the emulator serving five DOTs."""
    yield from _start_bus_and_emulator(monkeypatch, 5)


@pytest.fixture
def one_dot(monkeypatch: pytest.MonkeyPatch) -> Iterator[Bus]:
    """A private bus with the emulator serving one DOT."""
    yield from _start_bus_and_emulator(monkeypatch, 1, ("--seed", "7"))


@pytest.fixture
def two_dots(monkeypatch: pytest.MonkeyPatch) -> Iterator[Bus]:
    """A private bus with the emulator serving two DOTs."""
    yield from _start_bus_and_emulator(monkeypatch, 2)


@dataclass
class Link:
    """What the test records of one device: notifications (arrival time, bytes) per link."""

    device: object  # bleak's BLEDevice
    notifications: list[tuple[float, bytes]] = field(default_factory=list)
    lost: asyncio.Event = field(default_factory=asyncio.Event)

    def on_notification(self, _char: object, data: bytearray) -> None:
        self.notifications.append((time.monotonic(), bytes(data)))


async def _release_bleak_manager() -> None:
    """Close the D-Bus connection of bleak's per-loop BlueZ manager.

    bleak keeps it for the life of the event loop and never closes it; a test that leaves it
    open leaks a socket. This reaches into bleak 3.1 internals (pinned: bleak>=3.1,<3.2).
    """
    from bleak.backends.bluezdbus import manager as bluez_manager

    loop = asyncio.get_running_loop()
    manager = bluez_manager._global_instances.pop(loop, None)
    if manager is None or manager._bus is None:
        return
    manager._bus.disconnect()
    await manager._bus.wait_for_disconnect()
    if manager._bus_watcher_task is not None:
        await manager._bus_watcher_task


def _decode(payload: bytes) -> tuple[int, tuple[float, ...], tuple[float, ...]]:
    assert len(payload) == 40 and payload[32:] == bytes(8)
    values = struct.unpack_from("<I4f3f", payload)
    return values[0], values[1:5], values[5:8]


def _check_stream(payloads: list[bytes]) -> None:
    """Unit quaternions, consecutive samples one period apart (mod 2³², no loss, no doubles)."""
    timestamps = []
    for payload in payloads:
        timestamp, quat, _gyr = _decode(payload)
        assert math.fsum(c * c for c in quat) == pytest.approx(1.0, abs=1e-5)
        timestamps.append(timestamp)
    steps = {(b - a) % (1 << 32) for a, b in itertools.pairwise(timestamps)}
    assert steps <= {math.floor(PERIOD_US), math.ceil(PERIOD_US)}, steps


@pytest.mark.bluez
def test_bleak_scans_connects_streams_reconnects_and_shuts_down(five_dots: Bus) -> None:
    asyncio.run(_end_to_end(five_dots))
    assert five_dots.emulator.stop() == 0  # SIGTERM: a clean exit


async def _end_to_end(bus: Bus) -> None:
    from bleak import BleakClient, BleakScanner

    try:
        found = await BleakScanner.discover(timeout=1.0, return_adv=True)
        dots = {
            device.address: Link(device)
            for device, adv in found.values()
            if adv.local_name == "Xsens DOT" and 2182 in adv.manufacturer_data
        }
        assert sorted(dots) == bus.emulator.addresses

        connect_lock = asyncio.Lock()

        async def open_link(address: str) -> BleakClient:
            link = dots[address]
            client = BleakClient(link.device, disconnected_callback=lambda _c: link.lost.set())
            async with connect_lock:  # one connection attempt at a time, as BlueZ prefers
                await client.connect()
            info = await client.read_gatt_char(DEVICE_INFO)
            assert len(info) == 34
            assert info[:6] == bytes.fromhex(address.replace(":", ""))[::-1]
            # the spec's order: notifications on, then start
            await client.start_notify(MEDIUM_PAYLOAD, link.on_notification)
            await client.write_gatt_char(CONTROL, START_CUSTOM_MODE_3, response=True)
            return client

        opened = await asyncio.gather(*(open_link(a) for a in dots))
        clients: dict[str, BleakClient] = dict(zip(dots, opened, strict=True))

        # ≥ 2 s of data from all five: count arrivals inside the window
        window_start = time.monotonic()
        await asyncio.sleep(2.0)
        window_end = time.monotonic()
        expected = RATE_HZ * (window_end - window_start)
        for address, link in dots.items():
            in_window = [t for t, _ in link.notifications if window_start <= t < window_end]
            assert abs(len(in_window) - expected) <= 0.1 * expected, (address, len(in_window))
            _check_stream([p for _, p in link.notifications])

        # a forced disconnect: bleak's disconnected_callback fires, the data stops
        victim = bus.emulator.addresses[2]
        async with EmulatorControl(bus.address) as control:
            await control.force_disconnect(victim)
            await asyncio.wait_for(dots[victim].lost.wait(), timeout=2.0)
            old = clients[victim]
            assert not old.is_connected
            before = len(dots[victim].notifications)
            await old.disconnect()  # releases the dead link's D-Bus connection
            first_link = list(dots[victim].notifications)
            assert len(first_link) == before

            # reconnect with a new client, notifications re-armed once
            dots[victim].lost.clear()
            reconnect_at = time.monotonic()
            clients[victim] = await open_link(victim)
            await asyncio.sleep(1.0)
            second_link = [p for t, p in dots[victim].notifications if t >= reconnect_at]
            assert len(second_link) >= 0.8 * RATE_HZ
            assert len(dots[victim].notifications) == len(first_link) + len(second_link)
            _check_stream(second_link)
            doubles = Counter(_decode(p)[0] for _, p in dots[victim].notifications)
            assert max(doubles.values()) == 1

            # clean shutdown: stop, notifications off, disconnect
            for client in clients.values():
                await client.write_gatt_char(CONTROL, STOP, response=True)
            await asyncio.sleep(0.1)  # notifications already on the bus still arrive
            for client in clients.values():
                await client.stop_notify(MEDIUM_PAYLOAD)
                await client.disconnect()
                assert not client.is_connected

            # bleak delivered every notification the emulator sent, each once
            sent = await control.sent_counts()
            assert sent == {a: len(link.notifications) for a, link in dots.items()}
            assert not any(d["Connected"] for d in (await control.devices()).values())
    finally:
        await _release_bleak_manager()


@pytest.mark.bluez
def test_rate_loss_battery_and_shutdown_through_bleak(one_dot: Bus) -> None:
    asyncio.run(_settings_and_faults(one_dot))
    # Shutdown() was called: the process ends by itself, cleanly
    assert one_dot.emulator.process is not None
    assert one_dot.emulator.process.wait(timeout=10) == 0


async def _connected(address: str):  # type: ignore[no-untyped-def]
    """(Link, BleakClient): the emulator's DOT found by a scan and connected through bleak;
    `link.lost` is set when the link drops."""
    from bleak import BleakClient, BleakScanner

    device = await BleakScanner.find_device_by_address(address, timeout=2.0)
    assert device is not None
    link = Link(device)
    client = BleakClient(device, disconnected_callback=lambda _c: link.lost.set())
    await client.connect()
    return link, client


async def _settings_and_faults(bus: Bus) -> None:

    address = bus.emulator.addresses[0]
    try:
        link, client = await _connected(address)
        battery: list[bytes] = []
        async with EmulatorControl(bus.address) as control:
            # output rate 30 Hz through Device Control (visit bit 4, rate at 24..25)
            setting = bytearray(32)
            setting[0] = 0x10
            setting[24:26] = struct.pack("<H", 30)
            await client.write_gatt_char(DEVICE_CONTROL, setting, response=True)
            readback = await client.read_gatt_char(DEVICE_CONTROL)
            assert struct.unpack_from("<H", readback, 24) == (30,)

            assert bytes(await client.read_gatt_char(BATTERY))[1] == 0
            await client.start_notify(BATTERY, lambda _c, d: battery.append(bytes(d)))
            await control.set_battery(address, 42, True)

            await control.set_loss(address, 0.5)
            await client.start_notify(MEDIUM_PAYLOAD, link.on_notification)
            await client.write_gatt_char(CONTROL, START_CUSTOM_MODE_3, response=True)
            assert bytes(await client.read_gatt_char(CONTROL)) == START_CUSTOM_MODE_3
            await asyncio.sleep(1.0)
            await client.write_gatt_char(CONTROL, STOP, response=True)
            await asyncio.sleep(0.1)

            sent = (await control.sent_counts())[address]
            dropped = (await control.dropped_counts())[address]
            assert sent == len(link.notifications)
            assert 25 <= sent + dropped <= 35  # 30 Hz for about one second
            assert 0.2 < dropped / (sent + dropped) < 0.8
            assert battery == [bytes((42, 1))]

            # the emulator shuts down: it drops the link first, as bluetoothd would
            await control.shutdown()
            await asyncio.wait_for(link.lost.wait(), timeout=5.0)
            assert not client.is_connected
            await client.disconnect()
    finally:
        await _release_bleak_manager()


@pytest.mark.bluez
def test_private_bus_cleans_up() -> None:
    require_executable("dbus-daemon", "dbus")
    with private_bus() as address:
        socket_path = address.split("unix:path=", 1)[1].split(",", 1)[0]
        folder = socket_path.rsplit("/", 1)[0]
        assert socket_path.endswith("/bus")
    assert not os.path.exists(folder)


# --- AcquireNotify ----------------------------------------------------------------------------


async def _wait_until(condition: Callable[[], object], timeout_s: float = 2.0) -> None:
    """Poll a condition (a function, or a coroutine function) every 20 ms until it holds;
    AssertionError after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while True:
        held = condition()
        if inspect.isawaitable(held):
            held = await held
        if held:
            return
        assert time.monotonic() < deadline, "condition not met in time"
        await asyncio.sleep(0.02)


@pytest.mark.bluez
def test_bleak_with_acquire_notify_reads_every_sample_from_the_socket_and_sees_the_hang_up(
    one_dot: Bus,
) -> None:
    asyncio.run(_acquire_through_bleak(one_dot))


async def _acquire_through_bleak(bus: Bus) -> None:

    address = bus.emulator.addresses[0]
    try:
        link, client = await _connected(address)
        char = client.services.get_characteristic(MEDIUM_PAYLOAD)
        assert char.obj[1]["NotifyAcquired"] is False  # offered, not yet taken
        async with EmulatorControl(bus.address) as control:

            async def state() -> dict:
                return (await control.devices())[address]

            await client.start_notify(MEDIUM_PAYLOAD, link.on_notification, bluez=ACQUIRE)
            # bleak holds the socket; BlueZ signals the lock; Notifying stays false, as in BlueZ
            assert list(client._backend._notification_fds) == [char.obj[0]]  # bleak 3.1 internal
            await _wait_until(lambda: char.obj[1].get("NotifyAcquired") is True)
            now = await state()
            assert now["NotifyAcquired"] and not now["Notifying"] and now["Acquisitions"] == 1

            await client.write_gatt_char(CONTROL, START_CUSTOM_MODE_3, response=True)
            await asyncio.sleep(1.0)
            await client.write_gatt_char(CONTROL, STOP, response=True)
            await asyncio.sleep(0.1)
            now = await state()
            assert now["Sent"] == len(link.notifications) >= 0.9 * RATE_HZ
            assert now["StartNotifies"] == 0 and now["SocketFull"] == 0
            _check_stream([p for _, p in link.notifications])

            # closing our end (bleak's stop_notify) releases the lock: it can be taken again
            await client.stop_notify(MEDIUM_PAYLOAD)
            await _wait_until(lambda: _not_acquired(state()))
            await client.start_notify(MEDIUM_PAYLOAD, link.on_notification, bluez=ACQUIRE)
            assert (await state())["Acquisitions"] == 2

            # a dropped link: the emulated BlueZ closes the socket, bleak sees the hang-up and
            # closes its end
            await control.force_disconnect(address)
            await asyncio.wait_for(link.lost.wait(), timeout=2.0)
            await _wait_until(lambda: not client._backend._notification_fds)
            assert not (await state())["NotifyAcquired"]
            await client.disconnect()
    finally:
        await _release_bleak_manager()


async def _not_acquired(state: Awaitable[dict]) -> bool:
    return not (await state)["NotifyAcquired"]


@pytest.mark.bluez
def test_acquire_notify_follows_bluez_locking_drops_when_the_socket_is_full_and_stop_notify_releases(
    one_dot: Bus,
) -> None:
    asyncio.run(_acquire_rules(one_dot))


async def _acquire_rules(bus: Bus) -> None:
    from bleak.exc import BleakDBusError
    from dbus_fast import Message, MessageType
    from dbus_fast.aio import MessageBus

    address = bus.emulator.addresses[0]
    raw = MessageBus(bus_address=bus.address, negotiate_unix_fd=True)
    await raw.connect()
    sock = None
    try:
        _, client = await _connected(address)
        path = client.services.get_characteristic(MEDIUM_PAYLOAD).obj[0]

        def call(member: str, signature: str = "", body: list | None = None) -> Message:
            return Message(
                destination=BLUEZ,
                path=path,
                interface=CHARACTERISTIC,
                member=member,
                signature=signature,
                body=body or [],
            )

        # a client that takes the socket and does not read it
        reply = await raw.call(call("AcquireNotify", "a{sv}", [{}]))
        assert reply.message_type is MessageType.METHOD_RETURN, reply.body
        assert reply.signature == "hq" and reply.body[1] == 247 and len(reply.unix_fds) == 1
        sock = socket.socket(fileno=reply.unix_fds[0])
        assert sock.type == socket.SOCK_SEQPACKET
        acquired = await raw.call(
            Message(
                destination=BLUEZ,
                path=path,
                interface="org.freedesktop.DBus.Properties",
                member="Get",
                signature="ss",
                body=[CHARACTERISTIC, "NotifyAcquired"],
            )
        )
        assert acquired.body[0].value is True

        # locked: neither a second AcquireNotify nor a StartNotify (from anyone) is permitted
        again = await raw.call(call("AcquireNotify", "a{sv}", [{}]))
        assert again.error_name == "org.bluez.Error.NotPermitted" and not again.unix_fds
        with pytest.raises(BleakDBusError, match="NotPermitted"):
            await client.start_notify(MEDIUM_PAYLOAD, lambda _c, _d: None)

        # 120 Hz for 3.5 s is more than the socket buffer holds (≈ 280 packets of 40 bytes):
        # the rest is dropped without blocking the emulator, and counted
        rate = bytearray(32)
        rate[0] = 0x10
        rate[24:26] = struct.pack("<H", 120)
        await client.write_gatt_char(DEVICE_CONTROL, rate, response=True)
        async with EmulatorControl(bus.address) as control:
            await client.write_gatt_char(CONTROL, START_CUSTOM_MODE_3, response=True)
            await asyncio.sleep(3.5)
            await client.write_gatt_char(CONTROL, STOP, response=True)
            now = (await control.devices())[address]
            assert now["SocketFull"] > 50 and 100 < now["Sent"] < 1000
            assert 0.9 * 3.5 * 120 < now["Sent"] + now["SocketFull"] < 1.1 * 3.5 * 120
            sock.setblocking(False)
            packets = []
            with contextlib.suppress(BlockingIOError):
                while True:
                    packets.append(sock.recv(1024))
            assert len(packets) == now["Sent"]  # every packet that went out is there, whole
            assert {len(p) for p in packets} == {40}

            # StopNotify (any client's) releases the socket: our end sees the hang-up
            stopped = await raw.call(call("StopNotify"))
            assert stopped.message_type is MessageType.METHOD_RETURN
            sock.setblocking(True)
            sock.settimeout(2.0)
            assert sock.recv(1024) == b""
            assert not (await control.devices())[address]["NotifyAcquired"]
            await client.start_notify(MEDIUM_PAYLOAD, lambda _c, _d: None)  # allowed again
            assert (await control.devices())[address]["Notifying"]
        await client.disconnect()
    finally:
        if sock is not None:
            sock.close()
        raw.disconnect()
        await raw.wait_for_disconnect()
        await _release_bleak_manager()


# --- the project's acquisition through bleak --------------------------------------------------


def _config_for(addresses: list[str]):  # type: ignore[no-untyped-def]
    """The default configuration with the emulator's DOTs on the first len(addresses) segments
    (the others unassigned)."""
    from dataclasses import replace

    from legcap.config import SEGMENTS, load_config

    cfg = load_config()
    return replace(
        cfg,
        sensors={
            s: replace(cfg.sensors[s], address=addresses[j] if j < len(addresses) else None)
            for j, s in enumerate(SEGMENTS)
        },
    )


@pytest.mark.bluez
@pytest.mark.slow
def test_the_project_acquisition_streams_five_dots_through_real_bleak(
    five_dots: Bus, tmp_path
) -> None:
    """DotSource (unmodified) over bleak's BlueZ backend: scan, connect all five one at a time,
    Custom mode 3 for 11 s through AcquireNotify, one forced disconnect and its reconnect, a
    recording, clean stop — and every notification sent arrives once, in the aligner and in the
    file."""

    from legcap.ble.acquisition import DotSource
    from legcap.config import SEGMENTS
    from legcap.formats.session import read_session
    from legcap.pipeline import Pipeline
    from legcap.recorder import SessionRecorder

    addresses = five_dots.emulator.addresses
    cfg = _config_for(addresses)

    async def run() -> tuple[DotSource, Pipeline, dict[str, dict]]:
        try:
            source = DotSource(cfg, scan_timeout_s=1.0)
            recorder = SessionRecorder(tmp_path / "rec", cfg, source="bluez test").open()
            pipeline = Pipeline(source, cfg, recorder=recorder)

            async def disturb() -> None:
                await asyncio.sleep(5.0)
                async with EmulatorControl(five_dots.address) as control:
                    await control.force_disconnect(addresses[1])

            disturbance = asyncio.create_task(disturb())
            await pipeline.run(duration_s=12.0)
            await disturbance
            async with EmulatorControl(five_dots.address) as control:
                devices = await control.devices()
            return source, pipeline, devices
        finally:
            await _release_bleak_manager()

    source, pipeline, devices = asyncio.run(run())
    assert five_dots.emulator.stop() == 0
    health = {h.segment: h for h in source.health}
    assert health["thigh_left"].connects == 2 and health["pelvis"].connects == 1
    back = read_session(tmp_path / "rec")
    for j, seg in enumerate(SEGMENTS):
        counters, device = pipeline.aligner.counters[j], devices[addresses[j]]
        assert counters.received == device["Sent"] == back.read_sensor(seg).rows, seg
        assert counters.duplicates == 0 and health[seg].rejected == 0
        assert counters.received > 9 * 60  # ≥ 10 s of data but the reconnect
        # one AcquireNotify per connection, never a StartNotify
        assert health[seg].notify == "acquire"
        assert (device["Acquisitions"], device["StartNotifies"]) == (health[seg].connects, 0)


@pytest.mark.bluez
@pytest.mark.slow
def test_the_dot_sync_runs_through_real_bleak_and_puts_all_sensors_on_the_root_clock(
    five_dots: Bus, tmp_path
) -> None:
    """`legcap live --sync` over bleak: StartSync with the root's address to each DOT (message
    service 0x7001), the sensors left alone to agree, then every acknowledgement read (0x7002):
    one shared clock, and the recording says so."""

    from legcap.ble.acquisition import SYNC_TIME_BASE, DotSource
    from legcap.config import SEGMENTS
    from legcap.formats.session import read_session
    from legcap.pipeline import Pipeline
    from legcap.recorder import SessionRecorder

    addresses = five_dots.emulator.addresses
    cfg = _config_for(addresses)

    async def run() -> tuple[DotSource, Pipeline, dict[str, dict]]:
        try:
            source = DotSource(cfg, scan_timeout_s=1.0, sync=True)
            recorder = SessionRecorder(
                tmp_path / "rec", cfg, source="bluez test", time_base=SYNC_TIME_BASE
            ).open()
            pipeline = Pipeline(source, cfg, recorder=recorder)
            await pipeline.run(duration_s=4.0)  # from the first sample: after the sync
            async with EmulatorControl(five_dots.address) as control:
                devices = await control.devices()
            return source, pipeline, devices
        finally:
            await _release_bleak_manager()

    source, pipeline, devices = asyncio.run(run())
    assert five_dots.emulator.stop() == 0
    for h in source.health:
        assert h.clock == "synced", (h.segment, h.clock)
    assert all(devices[a]["Synced"] for a in addresses)
    back = read_session(tmp_path / "rec")
    assert back.recording["time_base"] == SYNC_TIME_BASE
    for j, seg in enumerate(SEGMENTS):
        assert pipeline.aligner.counters[j].received == back.read_sensor(seg).rows > 3 * 60
        assert pipeline.aligner.counters[j].duplicates == 0


def _stream_with_dot_source(
    bus: Bus,
    seconds: float,
    *,
    mode: str = "accept",
    start_notify: bool = False,
    disconnect_at_s: float | None = None,
) -> tuple[list, list, dict[str, dict]]:
    """DotSource over real bleak on the emulator's DOTs (the first len(addresses) segments) for
    `seconds`, AcquireNotify answered per `mode`, optionally one forced disconnect of the first
    DOT; the sensors' health, the aligner's counters and the emulator's device states.

    Callers compare the samples received with the notifications the emulator sent: equal means
    none lost and none doubled (notifications armed twice would count each one twice). The
    aligner's `duplicates` (two samples on one tick) is not that: for unsynced sensors it can
    count one when the host-time mapping moves while it learns the shortest delay.
    """

    from legcap.ble.acquisition import DotSource
    from legcap.pipeline import Pipeline

    addresses = bus.emulator.addresses
    cfg = _config_for(addresses)

    async def run() -> tuple[list, list, dict[str, dict]]:
        try:
            async with EmulatorControl(bus.address) as control:
                await control.set_acquire_notify("", mode)
                source = DotSource(cfg, scan_timeout_s=1.0, start_notify=start_notify)
                pipeline = Pipeline(source, cfg)

                async def disturb() -> None:
                    if disconnect_at_s is not None:
                        await asyncio.sleep(disconnect_at_s)
                        await control.force_disconnect(addresses[0])

                disturbance = asyncio.create_task(disturb())
                await pipeline.run(duration_s=seconds)
                await disturbance
                devices = await control.devices()
            health = [h for h in source.health if h.address in addresses]
            return health, pipeline.aligner.counters[: len(addresses)], devices
        finally:
            await _release_bleak_manager()

    return asyncio.run(run())


@pytest.mark.bluez
def test_a_reconnect_acquires_the_notifications_again_exactly_once(two_dots: Bus) -> None:
    health, counters, devices = _stream_with_dot_source(two_dots, 6.0, disconnect_at_s=2.5)
    assert [h.connects for h in health] == [2, 1]
    for h, c, address in zip(health, counters, two_dots.emulator.addresses, strict=True):
        device = devices[address]
        assert h.notify == "acquire"
        assert device["Acquisitions"] == h.connects and device["StartNotifies"] == 0
        assert h.samples == c.received == device["Sent"] > 3 * RATE_HZ


@pytest.mark.bluez
@pytest.mark.parametrize("mode", ["refuse", "unexported"])
def test_acquire_notify_refused_or_not_offered_falls_back_to_start_notify_and_loses_nothing(
    two_dots: Bus, mode: str, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.INFO, logger="legcap.ble"):
        health, counters, devices = _stream_with_dot_source(two_dots, 4.0, mode=mode)
    for h, c, address in zip(health, counters, two_dots.emulator.addresses, strict=True):
        device = devices[address]
        assert h.notify == "start"
        assert (device["Acquisitions"], device["StartNotifies"]) == (0, 1)
        assert h.samples == c.received == device["Sent"] > 3 * RATE_HZ
        said = [r.getMessage() for r in caplog.records if "AcquireNotify" in r.getMessage()]
        assert len([m for m in said if m.startswith(h.segment + ":")]) == 1, said  # one line


@pytest.mark.bluez
def test_a_silent_acquire_notify_is_replaced_by_start_notify_after_two_seconds(
    two_dots: Bus, caplog: pytest.LogCaptureFixture
) -> None:
    from legcap.ble.acquisition import FIRST_SAMPLE_TIMEOUT_S

    with caplog.at_level(logging.WARNING, logger="legcap.ble"):
        health, counters, devices = _stream_with_dot_source(two_dots, 5.0, mode="silent")
    for h, c, address in zip(health, counters, two_dots.emulator.addresses, strict=True):
        device = devices[address]
        assert h.notify == "start" and h.connects == 1
        assert (device["Acquisitions"], device["StartNotifies"]) == (1, 1)
        # what went into the silent socket is lost, everything after the switch arrives once
        assert device["Silenced"] >= 0.9 * FIRST_SAMPLE_TIMEOUT_S * RATE_HZ
        assert h.samples == c.received == device["Sent"] > 1.5 * RATE_HZ
        said = [r.getMessage() for r in caplog.records if r.getMessage().startswith(h.segment)]
        assert len(said) == 1 and "no measurement notification" in said[0], said


@pytest.mark.bluez
def test_start_notify_can_be_forced_and_streams_through_d_bus_signals(two_dots: Bus) -> None:
    health, counters, devices = _stream_with_dot_source(two_dots, 3.0, start_notify=True)
    for h, c, address in zip(health, counters, two_dots.emulator.addresses, strict=True):
        device = devices[address]
        assert h.notify == "start"
        assert (device["Acquisitions"], device["StartNotifies"]) == (0, 1)
        assert h.samples == c.received == device["Sent"] > 2 * RATE_HZ
