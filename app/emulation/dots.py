"""Emulated Xsens DOTs, in process, behind the same interface as bleak.

A device model streams byte-exact Custom mode 3 notifications (legcap.ble.measurement) from a motion
source at the configured rate, with injectable faults: packet loss, disconnect/reconnect windows,
wrong-length packets, delayed or reordered delivery, a draining battery, a reboot (the sample
clock back to 0), a sensor that never answers, and connection-event delivery (`Radio`: bursts,
a backlog after subscribing, crystal drift, jitter). `EmulatedScanner` and `EmulatedClient` offer the
part of bleak's `BleakScanner`/`BleakClient` API that legcap.ble.acquisition uses, so
`legcap live --emulate` runs the unmodified acquisition code on five emulated sensors. (The
emulated BlueZ of legcap.emulation.bluez runs the same code through real bleak.)
"""

from __future__ import annotations

import asyncio
import random
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from legcap.ble import configuration, gatt, measurement, messages
from legcap.ble.transport import NotifyCallback
from legcap.clock import Clock, MonotonicClock
from legcap.config import SEGMENTS


@dataclass(frozen=True)
class Radio:
    """Connection-event delivery, as real BLE does it: the notifications wait for the next
    connection event (every `interval_s`, plus up to `jitter_s` late) and go out together, at
    most `burst_max` per event; after subscribing, nothing is delivered for `backlog_s` (the
    samples queue up); the sensor's crystal runs `drift_ppm` fast (its 1 s lasts
    1/(1 + drift·1e−6) s of host time; negative: slow)."""

    interval_s: float = 0.030
    backlog_s: float = 0.0
    drift_ppm: float = 0.0
    jitter_s: float = 0.0
    burst_max: int = 20

    @classmethod
    def typical(cls, rng: random.Random, *, backlog: bool = True, drift: bool = True) -> Radio:
        """A random but plausible radio: interval 7.5–50 ms (1.25 ms steps), backlog up to
        2 s, drift within ±100 ppm, jitter up to 2 ms."""
        return cls(
            interval_s=1.25e-3 * rng.randint(6, 40),
            backlog_s=rng.uniform(0.0, 2.0) if backlog else 0.0,
            drift_ppm=rng.uniform(-100.0, 100.0) if drift else 0.0,
            jitter_s=rng.uniform(0.0, 0.002),
        )


@dataclass
class Faults:
    """What can go wrong with one emulated DOT (times on the emulator's clock, s)."""

    loss: float = 0.0  # probability that a notification is not delivered
    disconnects: list[tuple[float, float]] = field(default_factory=list)  # (start, duration)
    malformed_every: int = 0  # every n-th notification is cut short (0: never)
    max_delay_s: float = 0.0  # deliver each notification up to this late (reorders them)
    battery_drain_per_min: float = 0.0  # percentage points
    reboot_at_s: float | None = None  # the sample clock restarts at 0
    unreachable: bool = False  # never answers a connect
    radio: Radio | None = None  # connection-event delivery (else each sample when taken)


#: After StartSync the sensors agree on the root's clock, disconnected, in about this long (s).
SYNC_SETTLE_S = 12.0


@dataclass
class DotSync:
    """A DOT's side of the message service's sync (reference §3.5), for both emulations: the
    last acknowledgement (0x7002), and a StartSync in progress (the root's address, and when it
    came, in emulator seconds)."""

    synced: bool = False
    ack: bytes = b""
    root: str | None = None
    started_at: float | None = None

    def command(self, data: bytes, now: float) -> None:
        """A write to the message control characteristic 0x7001 (other messages are ignored)."""
        m = messages.parse_message(data)
        if m.mid != messages.MID_SYNC:
            return
        if m.rid == messages.SyncId.GET_SYNC_STATUS:
            self.ack = messages.encode_sync_status(self.synced)
        elif m.rid == messages.SyncId.STOP_SYNC:
            self.synced, self.root = False, None
            self.ack = messages.encode_stop_sync_result(True)
        elif m.rid == messages.SyncId.START_SYNC:
            self.root, self.started_at = messages.parse_start_sync(data), now

    def on_connect(self, now: float, root_clock_start_us: int | None) -> bool:
        """The connect after a StartSync: synced if the sensors were left alone for
        SYNC_SETTLE_S and the root exists (its clock start, µs, is then adopted by the caller);
        the acknowledgement says how it went. Returns whether the clock is now the root's."""
        if self.root is None or self.started_at is None:
            return False
        ok = root_clock_start_us is not None and now - self.started_at >= SYNC_SETTLE_S
        self.synced = self.synced or ok
        self.ack = messages.encode_sync_ack(
            messages.SyncResult.SUCCESS if ok else messages.SyncResult.START_TIMING_ERROR
        )
        self.root = self.started_at = None
        return ok


class InProcessDot:
    """One DOT: its identity, its motion (quaternion + gyroscope per sample) and its faults."""

    def __init__(
        self,
        address: str,
        tag: str,
        quat: np.ndarray,
        gyr_rad_s: np.ndarray,
        *,
        rate_hz: int = 60,
        faults: Faults | None = None,
        clock_start_us: int = 0,
        seed: int = 0,
        clock: Clock | None = None,
    ) -> None:
        self.address, self.tag = address, tag
        self.clock = clock or MonotonicClock()
        self.quat, self.gyr_deg_s = quat, np.degrees(gyr_rad_s)
        self.rate_hz = rate_hz
        self.faults = faults or Faults()
        self.clock_start_us = clock_start_us
        self.battery = 87.0
        self.heading = measurement.HeadingStatus.NONE
        self.heading_resets = 0
        self.sync = DotSync()
        self.rng = random.Random(seed)
        self.client: EmulatedClient | None = None
        self.identified = 0  # identify (LED blink) commands received
        self.sent = 0  # notifications generated while measuring (before loss)
        self.delivered = 0
        self.lost = 0
        # When a list (tests and benches set one: it grows with the session): per delivered
        # measurement (delivery time, true sample time, both emulator time s, the sensor clock
        # µs it carries, the sample's index), to check the placement against.
        self.deliveries: list[tuple[float, float, int, int]] | None = None
        self.stream_starts: list[float] = []  # emulator time of each start command (s)
        # Emulator time 0 for this device; one epoch for a set, so that the sensors sample at the
        # same instants (as DOTs do, synced or not).
        self.epoch = self.clock.now()

    @property
    def synced(self) -> bool:
        return self.sync.synced

    def down(self, t: float) -> bool:
        return any(a <= t < a + d for a, d in self.faults.disconnects)

    def sample_clock_us(self, k: int, t: float) -> int:
        """The sensor clock (µs) of the k-th sample, taken at emulator time t."""
        reboot = self.faults.reboot_at_s
        if reboot is not None and t >= reboot:
            return round((t - reboot) * 1e6)
        return self.clock_start_us + round(k * 1e6 / self.rate_hz)

    def notification(self, k: int, t: float) -> bytes:
        """The k-th sample's Custom mode 3 notification at emulator time t."""
        i = k % self.quat.shape[0]
        clock_us = self.sample_clock_us(k, t)
        data = measurement.encode_custom_mode_3(clock_us, self.quat[i], self.gyr_deg_s[i])
        n = self.faults.malformed_every
        if n and k % n == n - 1:
            data = data[:17]
        return data


class EmulatedClient:
    """The subset of `bleak.BleakClient` used by legcap.ble.acquisition, on an `InProcessDot`."""

    #: address → device, filled by `emulated_set` (the emulated radio neighbourhood)
    registry: ClassVar[dict[str, InProcessDot]] = {}

    def __init__(
        self,
        device: str | Advertised,
        disconnected_callback: Callable[[EmulatedClient], None] | None = None,
        **_: Any,
    ) -> None:
        address = device if isinstance(device, str) else device.address
        self.dot = self.registry[address]
        self.address = address
        self._on_disconnect = disconnected_callback
        self._connected = False
        self._callbacks: dict[str, list[NotifyCallback]] = {}
        self._task: asyncio.Task[None] | None = None
        self._late: set[asyncio.Task[None]] = set()  # delayed deliveries in flight
        self.clock = self.dot.clock

    @property
    def is_connected(self) -> bool:
        return self._connected

    async def connect(self, **_: Any) -> None:
        d = self.dot
        if d.faults.unreachable:
            await self.clock.sleep(3600.0)  # the caller's timeout ends this
        if d.down(self._now()):
            raise ConnectionError(f"{self.address}: device not reachable")
        self._connected = True
        d.client = self
        root = next((o for o in self.registry.values() if o.address == d.sync.root), None)
        if d.sync.on_connect(self._now(), None if root is None else root.clock_start_us):
            d.clock_start_us = root.clock_start_us  # type: ignore[union-attr]

    async def disconnect(self) -> None:
        self._drop(notify=False)

    async def read_gatt_char(self, uuid: str) -> bytearray:
        d = self.dot
        if uuid == gatt.DEVICE_INFO:
            return bytearray(configuration.encode_device_info(address=d.address, firmware="2.4.0"))
        if uuid == gatt.DEVICE_CONTROL:
            return bytearray(
                configuration.encode_device_control(tag=d.tag, output_rate_hz=d.rate_hz)
            )
        if uuid == gatt.BATTERY:
            return bytearray(configuration.encode_battery(int(d.battery), charging=False))
        if uuid == gatt.ORIENTATION_RESET_CONTROL:
            return bytearray(measurement.encode_orientation_reset_control(d.heading))
        if uuid == gatt.MESSAGE_ACK:
            return bytearray(d.sync.ack)
        raise KeyError(uuid)

    async def write_gatt_char(self, uuid: str, data: bytes, response: bool | None = None) -> None:
        if uuid == gatt.MEASUREMENT_CONTROL:
            if data == measurement.start_measurement(measurement.PayloadMode.CUSTOM_MODE_3):
                if self._task is None:
                    self._task = asyncio.create_task(self._stream())
            elif data[:2] == b"\x01\x00" and self._task is not None:
                self._task.cancel()
                self._task = None
        elif uuid == gatt.MESSAGE_CONTROL:
            self.dot.sync.command(bytes(data), self._now())
        elif uuid == gatt.ORIENTATION_RESET_CONTROL:
            command = measurement.parse_orientation_reset_control(bytes(data))
            if (
                command == measurement.HeadingStatus.HEADING
                and self.dot.heading == measurement.HeadingStatus.HEADING
            ):
                return  # the DOT ignores a second reset until it is reverted
            self.dot.heading = command
            self.dot.heading_resets += command == measurement.HeadingStatus.HEADING
        elif uuid == gatt.DEVICE_CONTROL:
            control = configuration.parse_device_control(bytes(data))
            self.dot.rate_hz = control.output_rate_hz or self.dot.rate_hz
            self.dot.identified += control.identify

    async def start_notify(self, uuid: str, callback: NotifyCallback, **_: Any) -> None:
        # bleak's backend arguments (bluez={"use_start_notify": …}) change nothing here: the
        # in-process DOTs call back directly, there is no BlueZ to choose a transport.
        self._callbacks.setdefault(uuid, []).append(callback)

    async def stop_notify(self, uuid: str) -> None:
        self._callbacks.pop(uuid, None)

    def _now(self) -> float:
        return self.clock.now() - self.dot.epoch

    def _drop(self, *, notify: bool) -> None:
        if self._task is not None:
            self._task.cancel()
            self._task = None
        for task in self._late:
            task.cancel()
        self._late.clear()
        was = self._connected
        self._connected = False
        self._callbacks.clear()
        if notify and was and self._on_disconnect is not None:
            self._on_disconnect(self)

    async def _deliver_later(self, delay: float, data: bytes) -> None:
        await self.clock.sleep(delay)
        if self._connected:
            self._deliver(gatt.MEDIUM_PAYLOAD, data)
            self.dot.delivered += 1
        else:
            self.dot.lost += 1  # still in the air when the link went down

    def _deliver(self, uuid: str, data: bytes) -> None:
        for cb in list(self._callbacks.get(uuid, [])):
            cb(None, bytearray(data))

    def _measured(self, data: bytes, taken: float, clock_us: int, k: int) -> None:
        """Deliver the k-th measurement now and log when it was taken (emulator time, s)."""
        self._deliver(gatt.MEDIUM_PAYLOAD, data)
        self.dot.delivered += 1
        if self.dot.deliveries is not None:
            self.dot.deliveries.append((self._now(), taken, clock_us, k))

    async def _stream(self) -> None:
        self.dot.stream_starts.append(self._now())
        if self.dot.faults.radio is not None:
            await self._stream_by_events(self.dot.faults.radio)
            return
        d = self.dot
        period = 1.0 / d.rate_hz
        start = self._now()
        k0 = k = round(start * d.rate_hz)  # the sensor's clock kept running while disconnected
        while True:
            t = self._now()
            if d.down(t):
                self._drop(notify=True)
                return
            data = d.notification(k, t)
            d.sent += 1
            if d.rng.random() < d.faults.loss:
                d.lost += 1
            elif d.faults.max_delay_s > 0:
                delay = d.rng.uniform(0, d.faults.max_delay_s)
                self._late.add(asyncio.create_task(self._deliver_later(delay, data)))
            else:
                self._measured(data, t, d.sample_clock_us(k, t), k)
            if d.faults.battery_drain_per_min:
                d.battery = max(0.0, d.battery - d.faults.battery_drain_per_min * period / 60)
            k += 1
            await self.clock.sleep(start + (k - k0) * period - self._now())

    async def _stream_by_events(self, radio: Radio) -> None:
        """Sample by the drifting crystal, deliver at connection events (see `Radio`)."""
        d = self.dot
        period = 1.0 / d.rate_hz / (1 + radio.drift_ppm * 1e-6)  # host s between samples
        start = self._now()
        k = round(start / period) + 1  # the sensor's clock kept running while disconnected
        base = start + radio.backlog_s + d.rng.uniform(0.0, radio.interval_s)
        event = base
        queue: deque[tuple[bytes, float, int, int]] = deque()
        while True:
            taken = k * period
            if taken <= event:
                await self.clock.sleep(taken - self._now())
                if d.down(taken):
                    self._drop(notify=True)
                    return
                d.sent += 1
                if d.rng.random() < d.faults.loss:
                    d.lost += 1
                else:
                    clock_us = d.sample_clock_us(k, taken)
                    queue.append((d.notification(k, taken), taken, clock_us, k))
                k += 1
                continue
            await self.clock.sleep(event - self._now())
            for _ in range(min(radio.burst_max, len(queue))):
                self._measured(*queue.popleft())
            base += radio.interval_s
            event = base + d.rng.uniform(0.0, radio.jitter_s)


@dataclass(frozen=True)
class Advertised:
    """A device as `EmulatedScanner` finds it (in place of bleak's `BLEDevice`)."""

    address: str
    name: str | None


@dataclass(frozen=True)
class Advertisement:
    """What it advertised (in place of bleak's `AdvertisementData`)."""

    local_name: str | None
    rssi: int
    manufacturer_data: dict[int, bytes]


class EmulatedScanner:
    """`BleakScanner.discover(return_adv=True)` over the registered emulated DOTs."""

    @staticmethod
    async def discover(
        timeout: float = 5.0, *, return_adv: bool = False, **_: Any
    ) -> dict[str, tuple[Advertised, Advertisement]]:
        await asyncio.sleep(0)
        adv = Advertisement("Xsens DOT", -60, {gatt.MANUFACTURER_ID: b"\x00"})
        return {a: (Advertised(a, "Xsens DOT"), adv) for a in EmulatedClient.registry}


def emulated_set(
    *,
    seconds: float = 60.0,
    seed: int = 0,
    rate_hz: int = 60,
    faults: dict[str, Faults] | None = None,
    clock: Clock | None = None,
) -> dict[str, InProcessDot]:
    """Five emulated DOTs (addresses D4:22:CD:00:00:01…05, tags = segment names) streaming a
    simulated pedalling session, registered for `EmulatedClient` / `EmulatedScanner`."""
    from legcap.sources.simulator import SimulationSettings, simulate

    sim = simulate(SimulationSettings(seconds=seconds, seed=seed, rate_hz=float(rate_hz)))
    EmulatedClient.registry.clear()
    dots = {}
    for j, seg in enumerate(SEGMENTS):
        address = f"D4:22:CD:00:00:{j + 1:02X}"
        d = InProcessDot(
            address, seg, sim.q_meas[:, j], sim.gyr_meas[:, j], rate_hz=rate_hz,
            faults=(faults or {}).get(seg), seed=seed + j,
            clock_start_us=int(sim.time_us[0]) + 1_234_567 * j,  # unsynced: clocks differ
            clock=clock,
        )  # fmt: skip
        EmulatedClient.registry[address] = d
        dots[seg] = d
    return dots
