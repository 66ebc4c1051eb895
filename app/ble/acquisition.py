"""Live acquisition from Xsens DOT sensors with bleak, as a source for the pipeline.

What field tools get wrong (users of other DOT tools report these) and how this module avoids it:

- several connects at once make BlueZ answer "Operation already in progress": scan once, keep the
  `BLEDevice` objects, and connect one sensor at a time under one lock; stream in parallel after;
- reconnects that double the callbacks: every connection is a new `BleakClient` whose
  notifications are armed exactly once, after the connect, and never on an old client;
- silent loss: every sensor's samples go through the pipeline's aligner, which counts missing,
  late and duplicate samples; malformed notifications are counted here, with one log line each;
- a lost sensor never stops the others: each runs in its own task and reconnects with backoff.

The notification order follows the spec: subscribe to the payload characteristic first, then
write the start command (Custom mode 3: quaternion + gyroscope, the two inputs of the paper's
filter).

On Linux the measurement characteristic is subscribed with BlueZ's AcquireNotify (bleak's
`bluez={"use_start_notify": False}`): BlueZ hands over a socket and each notification is one
read, instead of a D-Bus PropertiesChanged signal that bleak and dbus-fast must parse (about a
quarter of the live path's CPU at 5 × 60 Hz, bench/bench_live.py). bleak defaults to StartNotify
because some devices misbehave with AcquireNotify, so a sensor falls back to StartNotify (one
log line, and for the rest of the session) when BlueZ does not offer AcquireNotify, refuses it,
or when no measurement arrives within FIRST_SAMPLE_TIMEOUT_S of the start command;
`DotSource(start_notify=True)` (`legcap live --start-notify`) uses StartNotify throughout. The
battery characteristic, read and notified rarely, always uses StartNotify. Each sensor's health
says which one it uses (`notify`).
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, replace
from typing import Any, TypeVar

import numpy as np

from legcap.ble import configuration, gatt, measurement, messages
from legcap.ble.configuration import STREAMING_RATES_HZ
from legcap.ble.timebase import (
    SETTLE_AFTER_REBOOT_S,
    SETTLE_AFTER_SUBSCRIBE_S,
    SensorTicks,
    Spacing,
    TickGrid,
)
from legcap.ble.transport import BlueZNotifyArgs, Client, ClientFactory, Device, Scanner
from legcap.clock import Clock, MonotonicClock, first_of
from legcap.config import SEGMENTS, Config
from legcap.errors import UserError
from legcap.stream import ClockUnwrapper, Discontinuity, Sample

log = logging.getLogger("legcap.ble")

#: Backoff between reconnect attempts (s): doubles from the first to the last value.
RECONNECT_BACKOFF_S = (0.5, 8.0)
#: A connect that takes longer is given up (the other sensors wait for the connect lock meanwhile).
CONNECT_TIMEOUT_S = 10.0
#: After StartSync the sensors need ≈ 12 s, disconnected, to agree on the root's clock (§3.5).
SYNC_WAIT_S = 14.0
#: A subscription through AcquireNotify that brings no measurement notification for this long
#: after the start command is replaced by StartNotify (s; a DOT at 1 Hz still sends within it,
#: and BLE's backlog after subscribing, up to 2 s, arrives within it).
FIRST_SAMPLE_TIMEOUT_S = 3.0
#: AcquireNotify is a local D-Bus call (ms); BlueZ can leave it unanswered when enabling the
#: notifications fails, so it is given up after this long (s) and StartNotify used instead.
ACQUIRE_NOTIFY_TIMEOUT_S = 5.0
#: Right after our end of an acquired socket is closed, BlueZ may not yet have seen the hang-up
#: and answers StartNotify with NotPermitted ("Notify acquired"): retry this often, this far apart.
START_NOTIFY_RETRIES, START_NOTIFY_RETRY_S = 20, 0.05
#: bleak's BlueZ arguments for start_notify: AcquireNotify (a socket), StartNotify (D-Bus signals).
ACQUIRE_NOTIFY: BlueZNotifyArgs = {"use_start_notify": False}
START_NOTIFY: BlueZNotifyArgs = {"use_start_notify": True}

T = TypeVar("T")


@dataclass(frozen=True)
class Discovered:
    """A DOT seen in an advertisement: its address, name, signal strength and bleak's device."""

    address: str
    name: str | None
    rssi: int | None
    device: Device


@dataclass
class SensorHealth:
    """What the dashboard shows per sensor (connected, battery, …); samples/s and loss come from
    the pipeline's counters."""

    segment: str
    address: str | None = None
    connected: bool = False
    samples: int = 0
    rejected: int = 0  # malformed notifications
    connects: int = 0
    battery_percent: int | None = None
    charging: bool | None = None
    firmware: str | None = None
    last_sample_s: float | None = None  # host clock
    clock: str = "host"  # "host": its clock mapped by receive times; "synced": the shared DOT clock
    # How measurement notifications arrive on the current (last) connection: "acquire" (BlueZ
    # AcquireNotify, a socket) or "start" (StartNotify, D-Bus signals); None before the first.
    notify: str | None = None
    # Whole-tick corrections of the sensor's clock offset (crystal drift; legcap.ble.timebase):
    # each one skipped tick (a slow crystal) or one dropped sample (a fast one).
    clock_slips: int = 0


def _offers_acquire_notify(client: Client, uuid: str) -> bool | None:
    """Whether BlueZ offers AcquireNotify on a characteristic (it exports `NotifyAcquired`),
    from the properties bleak's BlueZ backend keeps as the characteristic's `obj` (path,
    properties); None where the client does not tell (another backend, the in-process
    emulation): then AcquireNotify is asked for and the backend decides."""
    try:
        # `services` is bleak's alone: the emulation has none (None here, caught below).
        services: Any = getattr(client, "services", None)
        obj = services.get_characteristic(uuid).obj
    except Exception:
        return None
    if isinstance(obj, tuple) and len(obj) == 2 and isinstance(obj[1], dict):
        return "NotifyAcquired" in obj[1]
    return None


async def scan(timeout_s: float = 5.0, scanner: Scanner | None = None) -> list[Discovered]:
    """DOTs from advertisements alone (name "Xsens DOT"/"Movella DOT" or manufacturer id 2182)."""
    if scanner is None:
        from bleak import BleakScanner

        scanner = BleakScanner
    try:
        found = await scanner.discover(timeout=timeout_s, return_adv=True)
    except (OSError, EOFError) as exc:  # no system D-Bus socket, BlueZ not running
        raise UserError(
            f"Bluetooth is not available here ({type(exc).__name__}: {exc}); is bluetoothd "
            "running and an adapter present? Try `legcap live --emulate` without sensors"
        ) from None
    except Exception as exc:
        if type(exc).__module__.startswith("bleak"):  # BleakError, BleakDBusError: no adapter …
            raise UserError(f"Bluetooth scan failed: {exc}") from None
        raise
    out = []
    for device, adv in found.values():
        name = adv.local_name or device.name
        if gatt.is_dot_advertisement(name, adv.manufacturer_data.keys()):
            out.append(Discovered(device.address, name, adv.rssi, device))
    return sorted(out, key=lambda d: d.address)


class HostClockMapping:
    """A sample clock → the host clock (µs): one shared by the sensors a DOT sync succeeded on
    (the others are placed by their own clocks, legcap.ble.timebase).

    The offset is the smallest (host − sensor) time over the last `window_s`: the sample that
    travelled fastest shows the clock difference plus the shortest transport delay, and a window
    follows a slow drift of the root's crystal.
    """

    def __init__(self, window_s: float = 10.0) -> None:
        self.window_us = window_s * 1e6
        self._recent: deque[tuple[float, float]] = deque()  # (host µs, host − sensor µs)
        self._min: deque[tuple[float, float]] = deque()  # monotonic queue of the window's minimum

    def __call__(self, sensor_us: int, host_s: float) -> int:
        host_us = host_s * 1e6
        d = host_us - sensor_us
        while self._min and self._min[-1][1] >= d:
            self._min.pop()
        self._min.append((host_us, d))
        while self._min[0][0] < host_us - self.window_us:
            self._min.popleft()
        return round(sensor_us + self._min[0][1])


class DotLink:
    """One sensor: connect, configure, stream, and reconnect with backoff until stopped."""

    def __init__(
        self,
        index: int,
        segment: str,
        device: Device,
        *,
        rate_hz: int,
        emit: Callable[[Sample], None],
        connect_lock: asyncio.Lock,
        clock: Clock,
        client_factory: ClientFactory,
        synced_clock: HostClockMapping | None = None,
        acquire_notify: bool = True,
        grid: TickGrid | None = None,
    ) -> None:
        self.index, self.segment, self.device = index, segment, device
        self.rate_hz, self.emit, self.lock, self.clock = rate_hz, emit, connect_lock, clock
        self.client_factory = client_factory
        self.health = SensorHealth(segment, address=device.address)
        self._unwrap = ClockUnwrapper(1e6 / rate_hz)
        # This sensor's own clock → ticks of the source's grid (legcap.ble.timebase); the
        # sensors a DOT sync succeeded on share one host mapping of the root's clock instead.
        self._ticks: SensorTicks[Sample] = SensorTicks(grid or TickGrid(1e6 / rate_hz))
        self._map: HostClockMapping | None = None
        self._spacing = Spacing()  # on the shared mapping: no two samples on one tick
        self._clock_segments = -1  # the unwrapper's segment count the placement is for
        self._synced_clock = synced_clock
        self._disconnected = asyncio.Event()
        self._client: Client | None = None  # the connected client while streaming
        self._closing = False
        # AcquireNotify for the measurement characteristic until it fails once on this sensor:
        # then StartNotify for the rest of the session (a misbehaving DOT or BlueZ stays so).
        self._acquire_notify = acquire_notify
        self._notifications_before = 0  # samples + rejected when this connection subscribed

    async def run(self, stop: asyncio.Event) -> None:
        backoff = RECONNECT_BACKOFF_S[0]
        while not stop.is_set():
            client = watchdog = None
            try:
                async with self.lock:  # one connect at a time, across all sensors
                    self._disconnected.clear()
                    client = self.client_factory(self.device, disconnected_callback=self._on_lost)
                    await self._connect(client)
                await self._start(client)
                self._client = client
                self.health.connected = True
                self.health.connects += 1
                backoff = RECONNECT_BACKOFF_S[0]
                log.info("%s: streaming from %s", self.segment, self.health.address)
                if self.health.notify == "acquire":
                    watchdog = asyncio.create_task(self._fall_back_if_silent(client))
                await first_of(stop.wait(), self._disconnected.wait())
            except Exception as exc:  # a sensor that fails never takes the others down
                log.warning(
                    "%s (%s): %s: %s", self.segment, self.health.address, type(exc).__name__, exc
                )
            finally:
                if watchdog is not None:
                    watchdog.cancel()
                    await asyncio.gather(watchdog, return_exceptions=True)
                self.health.connected = False
                self._client = None
                if client is not None:
                    await self._close(client, stopping=stop.is_set())
            if not stop.is_set():
                log.info("%s: reconnecting in %.1f s", self.segment, backoff)
                await first_of(stop.wait(), self.clock.sleep(backoff))
                backoff = min(2 * backoff, RECONNECT_BACKOFF_S[1])

    async def heading_reset(self) -> None:
        """Zero this sensor's heading (while measuring); a reset already applied is reverted
        first, as the DOT requires."""
        client = self._client
        if client is None or not client.is_connected:
            raise ConnectionError(f"{self.segment}: not connected")
        state = measurement.parse_orientation_reset_control(
            bytes(await client.read_gatt_char(gatt.ORIENTATION_RESET_CONTROL))
        )
        if state == measurement.HeadingStatus.HEADING:
            await client.write_gatt_char(
                gatt.ORIENTATION_RESET_CONTROL, measurement.heading_revert(), response=True
            )
        await client.write_gatt_char(
            gatt.ORIENTATION_RESET_CONTROL, measurement.heading_reset(), response=True
        )
        log.info("%s: heading reset", self.segment)

    async def identify(self) -> None:
        """Make the sensor blink its LED (Device Control, read-modify-write)."""
        client = self._client
        if client is None or not client.is_connected:
            raise ConnectionError(f"{self.segment}: not connected")
        current = bytes(await client.read_gatt_char(gatt.DEVICE_CONTROL))
        await client.write_gatt_char(
            gatt.DEVICE_CONTROL,
            configuration.device_control_write(current, identify=True),
            response=True,
        )
        log.info("%s: identify (LED blinks)", self.segment)

    async def _connect(self, client: Client) -> None:
        """`client.connect()`, given up after CONNECT_TIMEOUT_S on the pipeline's clock."""
        await self._within(client.connect(), CONNECT_TIMEOUT_S, "connect")

    async def _within(self, aw: Awaitable[T], seconds: float, what: str) -> T:
        """The result of `aw`, given up (cancelled, TimeoutError) after `seconds` (s) on the
        pipeline's clock."""
        task = asyncio.ensure_future(aw)
        timer = asyncio.ensure_future(self.clock.sleep(seconds))
        await asyncio.wait({task, timer}, return_when=asyncio.FIRST_COMPLETED)
        timer.cancel()
        if not task.done():
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            raise TimeoutError(f"no answer to {what} within {seconds:g} s")
        return task.result()

    async def _start(self, client: Client) -> None:
        info = configuration.parse_device_info(bytes(await client.read_gatt_char(gatt.DEVICE_INFO)))
        self.health.firmware = info.firmware
        if self._synced_clock is not None and self.health.clock == "host":
            await self._check_sync(client, self._synced_clock)
        control = bytes(await client.read_gatt_char(gatt.DEVICE_CONTROL))
        write = configuration.device_control_write(control, output_rate_hz=self.rate_hz)
        await client.write_gatt_char(gatt.DEVICE_CONTROL, write, response=True)
        self._battery(None, await client.read_gatt_char(gatt.BATTERY))
        # A few notifications an hour: the D-Bus signal costs nothing worth a socket.
        await client.start_notify(gatt.BATTERY, self._battery, bluez=START_NOTIFY)
        # Subscribe first, then start: the order the spec asks for.
        await self._subscribe_measurement(client)
        start = measurement.start_measurement(measurement.PayloadMode.CUSTOM_MODE_3)
        if self._clock_segments < 0:  # the first start: no sample is older than this instant
            now = self.clock.now()
            self._ticks.new_segment(now, SETTLE_AFTER_SUBSCRIBE_S, earliest_s=now)
            self._clock_segments = 0
        await client.write_gatt_char(gatt.MEASUREMENT_CONTROL, start, response=True)

    async def _subscribe_measurement(self, client: Client) -> None:
        """Measurement notifications on, once on this connection: AcquireNotify while this sensor
        takes it, else (or when it is not offered or fails) StartNotify."""
        self._notifications_before = self.health.samples + self.health.rejected
        if self._acquire_notify and _offers_acquire_notify(client, gatt.MEDIUM_PAYLOAD) is False:
            # bleak would quietly use StartNotify; say so, and record what is really used.
            log.info(
                "%s: BlueZ offers no AcquireNotify for the measurement characteristic; "
                "using StartNotify",
                self.segment,
            )
            self._acquire_notify = False
        if self._acquire_notify:
            try:
                await self._within(
                    client.start_notify(
                        gatt.MEDIUM_PAYLOAD, self._on_measurement, bluez=ACQUIRE_NOTIFY
                    ),
                    ACQUIRE_NOTIFY_TIMEOUT_S,
                    "AcquireNotify",
                )
            except Exception as exc:
                if not client.is_connected:
                    raise  # the link is gone, not AcquireNotify: reconnect as usual
                log.warning(
                    "%s: AcquireNotify failed (%s: %s); using StartNotify from now on",
                    self.segment,
                    type(exc).__name__,
                    exc,
                )
                self._acquire_notify = False
            else:
                self.health.notify = "acquire"
                return
        await self._start_notify_measurement(client)

    async def _start_notify_measurement(self, client: Client) -> None:
        """StartNotify on the measurement characteristic; a NotPermitted answer (BlueZ has not
        yet seen our acquired socket close) is retried for up to ≈ 1 s."""
        for attempt in range(START_NOTIFY_RETRIES):
            try:
                await client.start_notify(
                    gatt.MEDIUM_PAYLOAD, self._on_measurement, bluez=START_NOTIFY
                )
                break
            except Exception as exc:
                not_permitted = "NotPermitted" in str(getattr(exc, "dbus_error", ""))
                if not not_permitted or attempt == START_NOTIFY_RETRIES - 1:
                    raise
                await self.clock.sleep(START_NOTIFY_RETRY_S)
        self.health.notify = "start"

    async def _fall_back_if_silent(self, client: Client) -> None:
        """Runs while connected with AcquireNotify: when no measurement notification (good or
        malformed) arrives within FIRST_SAMPLE_TIMEOUT_S of the start command, the socket is
        given back and StartNotify armed instead — still one subscription at a time."""
        await self.clock.sleep(FIRST_SAMPLE_TIMEOUT_S)
        if self.health.samples + self.health.rejected > self._notifications_before:
            return
        log.warning(
            "%s: no measurement notification %g s after AcquireNotify; "
            "using StartNotify from now on",
            self.segment,
            FIRST_SAMPLE_TIMEOUT_S,
        )
        self._acquire_notify = False
        try:
            await client.stop_notify(gatt.MEDIUM_PAYLOAD)  # closes the socket
            await self._start_notify_measurement(client)
        except Exception as exc:
            # Without notifications the link is useless: reconnect (with StartNotify).
            log.warning(
                "%s: could not switch to StartNotify (%s: %s); reconnecting",
                self.segment,
                type(exc).__name__,
                exc,
            )
            self._disconnected.set()

    async def _check_sync(self, client: Client, synced_clock: HostClockMapping) -> None:
        """After a DOT sync: read its acknowledgement; on success this sensor's clock is the
        shared one (one host mapping for all synced sensors keeps their µs timing)."""
        try:
            reply = messages.parse_sync_reply(bytes(await client.read_gatt_char(gatt.MESSAGE_ACK)))
        except Exception as exc:
            self.health.clock = f"host (sync not confirmed: {exc})"
            log.warning("%s: sync not confirmed (%s); using host receive times", self.segment, exc)
            return
        if reply.rid == messages.SyncId.ACK and reply.code == messages.SyncResult.SUCCESS:
            self.health.clock = "synced"
            self._map = synced_clock
            self._clock_segments = 0  # the shared mapping times it: no settling here
        else:
            self.health.clock = f"host (sync failed: code {reply.code:#04x})"
            log.warning(
                "%s: sync failed (code %#04x); using host receive times", self.segment, reply.code
            )

    async def _close(self, client: Client, *, stopping: bool) -> None:
        self._closing = stopping
        try:
            if stopping and client.is_connected:
                stop = measurement.stop_measurement(measurement.PayloadMode.CUSTOM_MODE_3)
                await client.write_gatt_char(gatt.MEASUREMENT_CONTROL, stop, response=True)
                await client.stop_notify(gatt.MEDIUM_PAYLOAD)
        except Exception as exc:
            log.debug("%s: while stopping: %s", self.segment, exc)
        try:
            # Always: after a lost link bleak still holds the client's own D-Bus connection.
            await client.disconnect()
        except Exception as exc:
            log.debug("%s: while disconnecting: %s", self.segment, exc)

    def _on_lost(self, _client: object) -> None:
        if not self._closing:  # our own disconnect at the end is no news
            log.warning("%s (%s): disconnected", self.segment, self.health.address)
        self._disconnected.set()

    def _battery(self, _char: object, data: bytes | bytearray) -> None:
        try:
            b = configuration.parse_battery(bytes(data))
        except gatt.PayloadError as exc:
            log.warning("%s: battery value rejected: %s", self.segment, exc)
            return
        self.health.battery_percent, self.health.charging = b.level_percent, b.charging

    def _on_measurement(self, _char: object, data: bytes | bytearray) -> None:
        now = self.clock.now()
        try:
            m = measurement.parse_measurement(measurement.PayloadMode.CUSTOM_MODE_3, bytes(data))
        except gatt.PayloadError as exc:
            self.health.rejected += 1
            log.warning(
                "%s: notification rejected (%d so far): %s", self.segment, self.health.rejected, exc
            )
            return
        t = self._unwrap(m.timestamp_us)
        self.health.samples += 1
        self.health.last_sample_s = now
        quat, gyr = np.asarray(m.quat, float), np.asarray(m.gyr_rad_s, float)
        if self._map is not None:
            placed = self._spacing(t, self._map(t, now))
            self.emit(Sample(self.index, placed, quat, gyr, now))
            return
        if self._unwrap.segments != self._clock_segments:  # a reboot: the clock restarted
            self._ticks.new_segment(now, SETTLE_AFTER_REBOOT_S)
            self._clock_segments = self._unwrap.segments
        for placed, sample in self._ticks.push(t, now, Sample(self.index, t, quat, gyr, now)):
            self.emit(replace(sample, time_us=placed))
        self.health.clock_slips = self._ticks.slips

    def flush(self) -> list[Sample]:
        """Samples still held while the clock offset settles (end of the session)."""
        return [replace(s, time_us=t) for t, s in self._ticks.flush()]


#: What a live recording's time base is, as session.yaml's `recording.time_base` says it.
HOST_TIME_BASE = (
    "sensor clock, host-aligned offset: each sensor's samples on consecutive ticks by its own "
    "clock, its whole-tick offset from the shortest receive delay, corrected one tick at a time "
    "for crystal drift (clock slips, in each sensor's health; no DOT sync)"
)


SYNC_TIME_BASE = (
    "DOT sync: the synced sensors share the root's clock, mapped to host time as one; a sensor "
    "whose sync failed uses its own host mapping (see each sensor's health)"
)


class DotSource:
    """The configured DOTs as one stream of samples for the pipeline.

    Scans once, matches the configured sensors by address (or by tag, read from each unmatched
    DOT one at a time), reports configured sensors that were not found, then runs one `DotLink`
    per sensor.
    """

    def __init__(
        self,
        config: Config,
        *,
        scanner: Scanner | None = None,
        client_factory: ClientFactory | None = None,
        clock: Clock | None = None,
        scan_timeout_s: float = 5.0,
        sync: bool = False,
        start_notify: bool = False,
    ) -> None:
        if config.rate_hz not in STREAMING_RATES_HZ:
            rates = ", ".join(str(r) for r in STREAMING_RATES_HZ)
            raise UserError(f"rate_hz: a DOT streams at 1–60 Hz ({rates}), got {config.rate_hz:g}")
        self.config = config
        self.scanner, self.client_factory = scanner, client_factory
        self.clock = clock or MonotonicClock()
        self.scan_timeout_s, self.sync = scan_timeout_s, sync
        # StartNotify for the measurements throughout, for DOTs or BlueZ versions that misbehave
        # with AcquireNotify (the default, which costs less CPU; see the module docstring).
        self.start_notify = start_notify
        self.links: list[DotLink] = []
        self.not_found: list[str] = []

    @property
    def time_base(self) -> str:
        """What a recording of this source's samples is timed by (`recording.time_base`)."""
        return SYNC_TIME_BASE if self.sync else HOST_TIME_BASE

    @property
    def health(self) -> list[SensorHealth]:
        by_segment = {link.segment: link.health for link in self.links}
        return [by_segment.get(seg, SensorHealth(seg)) for seg in SEGMENTS]

    async def _match(self) -> dict[str, Discovered]:
        found = await scan(self.scan_timeout_s, self.scanner)
        log.info("found %d DOT(s): %s", len(found), ", ".join(d.address for d in found))
        by_address = {d.address.upper(): d for d in found}
        matched: dict[str, Discovered] = {}
        wanted_tags: dict[str, str] = {}
        for seg in SEGMENTS:
            s = self.config.sensors[seg]
            if s.address and s.address.upper() in by_address:
                matched[seg] = by_address.pop(s.address.upper())
            elif s.device_tag and not s.address:
                wanted_tags[s.device_tag] = seg
        for d in list(by_address.values()):  # tags are not advertised: ask each DOT in turn
            if not wanted_tags:
                break
            try:
                tag = await read_tag(d.device, self.client_factory)
            except Exception as exc:
                log.warning("%s: could not read its tag: %s", d.address, exc)
                continue
            if tag in wanted_tags:
                matched[wanted_tags.pop(tag)] = d
        self.not_found = [seg for seg in SEGMENTS if seg not in matched]
        for seg in self.not_found:
            s = self.config.sensors[seg]
            log.warning(
                "configured sensor not found: %s (%s)", seg, s.address or f"tag {s.device_tag}"
            )
        if not matched:
            raise UserError(
                "no configured DOT found (are they on, charged and not connected elsewhere?)"
            )
        return matched

    async def samples(self) -> AsyncIterator[Sample | Discontinuity]:
        matched = await self._match()
        self._queue: asyncio.Queue[Sample | Discontinuity] = asyncio.Queue()
        lock, self._stop = asyncio.Lock(), asyncio.Event()
        factory = _or_bleak_client(self.client_factory)
        synced_clock = None
        grid = TickGrid(1e6 / self.config.rate_hz)  # one tick grid for all the sensors
        if self.sync:
            await self._synchronize(matched, factory)
            synced_clock = HostClockMapping()
        self.links = [
            DotLink(
                SEGMENTS.index(seg), seg, matched[seg].device, rate_hz=int(self.config.rate_hz),
                emit=self._queue.put_nowait, connect_lock=lock, clock=self.clock,
                client_factory=factory, synced_clock=synced_clock,
                acquire_notify=not self.start_notify, grid=grid,
            )
            for seg in SEGMENTS if seg in matched
        ]  # fmt: skip
        self._tasks = [asyncio.create_task(link.run(self._stop)) for link in self.links]
        try:
            while True:
                yield await self._queue.get()
        finally:
            await self.drain()

    async def _synchronize(self, matched: dict[str, Discovered], factory: ClientFactory) -> None:
        """The DOT sync procedure (docs/dot_protocol.md §3.5): one sensor at a time, stop an
        old sync, set the output rate (fixed once synced), send StartSync with the root's MAC (the
        first sensor), disconnect so that all hear the root; after SYNC_WAIT_S the links connect
        and read each sensor's acknowledgement (`DotLink._check_sync`)."""
        root_mac = None
        for seg in SEGMENTS:
            if seg not in matched:
                continue
            client = factory(matched[seg].device)
            try:
                await client.connect()
                info = configuration.parse_device_info(
                    bytes(await client.read_gatt_char(gatt.DEVICE_INFO))
                )
                root_mac = root_mac or info.mac
                await client.write_gatt_char(
                    gatt.MESSAGE_CONTROL, messages.get_sync_status(), response=True
                )
                if messages.parse_sync_status(bytes(await client.read_gatt_char(gatt.MESSAGE_ACK))):
                    await client.write_gatt_char(
                        gatt.MESSAGE_CONTROL, messages.stop_sync(), response=True
                    )
                control = bytes(await client.read_gatt_char(gatt.DEVICE_CONTROL))
                rate = configuration.device_control_write(
                    control, output_rate_hz=int(self.config.rate_hz)
                )
                await client.write_gatt_char(gatt.DEVICE_CONTROL, rate, response=True)
                await client.write_gatt_char(
                    gatt.MESSAGE_CONTROL, messages.start_sync(root_mac), response=True
                )
                await self.clock.sleep(0.8)
                log.info("%s: sync started (root %s)", seg, root_mac)
            except Exception as exc:
                log.warning("%s: could not start the sync: %s: %s", seg, type(exc).__name__, exc)
            finally:
                try:
                    await client.disconnect()
                except Exception as exc:
                    log.debug("%s: while disconnecting: %s", seg, exc)
        log.info("waiting %.0f s for the sensors to synchronise", SYNC_WAIT_S)
        await self.clock.sleep(SYNC_WAIT_S)

    async def heading_reset(self) -> None:
        """Zero the heading of every connected sensor (one line per sensor that refuses)."""
        for link in self.links:
            try:
                await link.heading_reset()
            except Exception as exc:
                log.warning("%s: heading reset failed: %s", link.segment, exc)

    def _link(self, segment: str) -> DotLink:
        for link in self.links:
            if link.segment == segment:
                return link
        raise UserError(f"{segment}: no sensor is connected for this segment")

    async def identify(self, segment: str) -> None:
        await self._link(segment).identify()

    def reassign(self, segment: str, address: str) -> None:
        """Put the DOT at `address` on `segment`; the segment's previous DOT takes the other's
        place (a swap, so every segment keeps one sensor). The pipeline restarts its filters."""
        mine = self._link(segment)
        other = next((lk for lk in self.links if lk.health.address == address), None)
        if other is None:
            raise UserError(f"{address}: not one of the connected DOTs")
        if other is mine:
            return
        mine.index, other.index = other.index, mine.index
        mine.segment, other.segment = other.segment, mine.segment
        mine.health.segment, other.health.segment = mine.segment, other.segment
        self._queue.put_nowait(Discontinuity(0.0))
        log.info("%s ← %s, %s ← %s", segment, address, mine.segment, mine.health.address)

    def mapping(self) -> dict[str, str]:
        """segment → address of the connected DOTs (to save as the configuration)."""
        return {lk.segment: lk.health.address for lk in self.links if lk.health.address}

    async def drain(self) -> list[Sample]:
        """Stop every link (measurement stopped, disconnected) and return the samples that had
        arrived but were not yet taken: at the end of a session they still belong in the file."""
        if not hasattr(self, "_stop"):
            return []
        self._stop.set()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        rest = []
        while not self._queue.empty():
            item = self._queue.get_nowait()
            if isinstance(item, Sample):  # a reassignment's restart mark is not data
                rest.append(item)
        for link in self.links:
            rest.extend(link.flush())
        return rest


async def read_tag(device: Device, client_factory: ClientFactory | None = None) -> str:
    """Connect, read the Device Control tag, disconnect (used one DOT at a time)."""
    client = _or_bleak_client(client_factory)(device)
    await client.connect()
    try:
        return configuration.parse_device_control(
            bytes(await client.read_gatt_char(gatt.DEVICE_CONTROL))
        ).tag
    finally:
        await client.disconnect()


def _or_bleak_client(factory: ClientFactory | None) -> ClientFactory:
    """`factory`, or bleak's `BleakClient` (imported only then: the emulation needs no bleak)."""
    if factory is not None:
        return factory
    from bleak import BleakClient

    return BleakClient
