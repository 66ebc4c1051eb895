"""The GATT side of the emulated BlueZ: a connected DOT's services, characteristics and CCCDs
as D-Bus objects, what reads and writes of its characteristics do, and its measurement stream.

The object paths are bluetoothd's (`.../serviceNNNN/charNNNN/descNNNN`: bleak takes handles from
the last four hex digits and the device path by cutting the characteristic path). Writing
`01 01 18` to the measurement control characteristic 0x2001 starts Custom mode 3 notifications
on 0x2003 (legcap.ble.measurement.encode_custom_mode_3) at the DOT's output rate; they reach the
clients through `Notifications` (legcap.emulation.bluez_notify). A read updates the
characteristic's `Value` property, as in BlueZ (so, with StartNotify, a read of a notifying
characteristic is also seen as a notification, as bleak warns).
"""

from __future__ import annotations

import asyncio
import logging
import struct
import time
from collections import deque
from collections.abc import Awaitable, Callable
from typing import Any

from dbus_fast import Message, Variant

from legcap import quaternion
from legcap.ble.configuration import (
    OUTPUT_RATES_HZ,
    TAG_MAX_LENGTH,
    DeviceReportType,
    VisitBit,
    encode_device_report,
)
from legcap.ble.gatt import PayloadError, dot_uuid
from legcap.ble.measurement import HeadingStatus, PayloadMode, encode_custom_mode_3
from legcap.emulation.bluez_dot import (
    ATT_MTU,
    GATT_TABLE,
    BluezDot,
    CharSpec,
    DropConnection,
    heading_cancel,
)
from legcap.emulation.bluez_notify import Notifications
from legcap.emulation.dbus_objects import (
    CHARACTERISTIC_INTERFACE,
    DESCRIPTOR_INTERFACE,
    ERROR_INVALID_ARGUMENTS,
    ERROR_NOT_PERMITTED,
    NO_REPLY,
    SERVICE_INTERFACE,
    DBusFailure,
    DBusObject,
    ObjectTree,
    Reply,
    att_error,
    option,
)
from legcap.emulation.dots import Radio

log = logging.getLogger("legcap.bluez_emulator")

CCCD_UUID = "00002902-0000-1000-8000-00805f9b34fb"


class GattServer:
    """The GATT database of every connected DOT and its behaviour.

    `now` gives the emulator's time (s), `spawn` runs a coroutine as one of the emulator's tasks,
    `drop_connection` ends a link (a DOT that powers off drops it).
    """

    def __init__(
        self,
        tree: ObjectTree,
        notifications: Notifications,
        *,
        now: Callable[[], float],
        spawn: Callable[[Awaitable[Any]], asyncio.Task[Any]],
        drop_connection: DropConnection,
    ) -> None:
        self.tree = tree
        self.notifications = notifications
        self.now = now
        self._spawn = spawn
        self._drop_connection = drop_connection
        self.loop = asyncio.get_running_loop()

    def export(self, dot: BluezDot) -> None:
        """Export services, characteristics and CCCDs, numbered like attribute handles."""
        handle = 0x000C  # after the GAP and GATT services, which bluetoothd does not export
        for service_short, chars in GATT_TABLE:
            service_path = f"{dot.path}/service{handle:04x}"
            handle += 1
            service = DBusObject(
                service_path,
                {
                    SERVICE_INTERFACE: {
                        "UUID": Variant("s", dot_uuid(service_short)),
                        "Device": Variant("o", dot.path),
                        "Primary": Variant("b", True),
                        "Includes": Variant("ao", []),
                    }
                },
            )
            self.tree.add(service)
            dot.gatt_paths.append(service_path)
            for spec in chars:
                char_path = f"{service_path}/char{handle:04x}"
                handle += 2  # declaration + value
                self.tree.add(self._characteristic_object(dot, spec, char_path, service_path))
                dot.gatt_paths.append(char_path)
                dot.char_paths[spec.short] = char_path
                if "notify" in spec.flags:
                    desc_path = f"{char_path}/desc{handle:04x}"
                    handle += 1
                    self.tree.add(self._cccd_object(dot, desc_path, char_path))
                    dot.gatt_paths.append(desc_path)

    def _characteristic_object(
        self, dot: BluezDot, spec: CharSpec, path: str, service_path: str
    ) -> DBusObject:
        props: dict[str, Variant] = {
            "UUID": Variant("s", dot_uuid(spec.short)),
            "Service": Variant("o", service_path),
            "Value": Variant("ay", b""),
            "Flags": Variant("as", list(spec.flags)),
            "MTU": Variant("q", ATT_MTU),
        }
        if "notify" in spec.flags:
            props["Notifying"] = Variant("b", False)
            # bluetoothd exports it for every characteristic with the notify flag; bleak tries
            # AcquireNotify only where it is present.
            if dot.acquire_notify != "unexported":
                props["NotifyAcquired"] = Variant("b", False)
        obj = DBusObject(path, {CHARACTERISTIC_INTERFACE: props})
        obj.method(
            CHARACTERISTIC_INTERFACE,
            "ReadValue",
            "a{sv}",
            lambda msg: self._read(dot, spec, path, msg),
        )
        obj.method(
            CHARACTERISTIC_INTERFACE,
            "WriteValue",
            "aya{sv}",
            lambda msg: self._write(dot, spec, msg),
        )
        obj.method(
            CHARACTERISTIC_INTERFACE,
            "StartNotify",
            "",
            lambda msg: self.notifications.start_notify(dot, spec, path, msg),
        )
        obj.method(
            CHARACTERISTIC_INTERFACE,
            "StopNotify",
            "",
            lambda msg: self.notifications.stop_notify(dot, path, msg),
        )
        obj.method(
            CHARACTERISTIC_INTERFACE,
            "AcquireNotify",
            "a{sv}",
            lambda msg: self.notifications.acquire_notify(dot, spec, path, msg),
        )
        return obj

    def _cccd_object(self, dot: BluezDot, path: str, char_path: str) -> DBusObject:
        obj = DBusObject(
            path,
            {
                DESCRIPTOR_INTERFACE: {
                    "UUID": Variant("s", CCCD_UUID),
                    "Characteristic": Variant("o", char_path),
                    "Value": Variant("ay", b""),
                    "Flags": Variant("as", ["read", "write"]),
                }
            },
        )

        def read(_msg: Message) -> Reply:
            enabled = self.notifications.enabled(dot, char_path)
            value = struct.pack("<H", int(enabled))
            self.tree.set(path, DESCRIPTOR_INTERFACE, {"Value": Variant("ay", value)})
            return ("ay", [value])

        def write(_msg: Message) -> Reply:
            # bluetoothd owns the CCCD; clients use StartNotify/StopNotify.
            raise DBusFailure(ERROR_NOT_PERMITTED, "Write not permitted")

        obj.method(DESCRIPTOR_INTERFACE, "ReadValue", "a{sv}", read)
        obj.method(DESCRIPTOR_INTERFACE, "WriteValue", "aya{sv}", write)
        return obj

    def _read(self, dot: BluezDot, spec: CharSpec, path: str, msg: Message) -> Reply:
        if "read" not in spec.flags:
            raise DBusFailure(ERROR_NOT_PERMITTED, "Read not permitted")
        offset = option(msg.body[0], "offset", 0)
        readers: dict[int, Callable[[], bytes]] = {
            0x1001: dot.device_info,
            0x1002: dot.device_control,
            0x2001: dot.measurement_control,
            0x2006: dot.orientation_reset_control,
            0x2007: dot.orientation_reset_status,
            0x3001: dot.battery,
            0x7002: lambda: dot.sync.ack,
        }
        value = readers[spec.short]()
        if offset > len(value):
            raise DBusFailure(ERROR_INVALID_ARGUMENTS, "Invalid offset")
        # bluetoothd stores what it read in the Value property (and signals the change).
        self.tree.set(path, CHARACTERISTIC_INTERFACE, {"Value": Variant("ay", value)})
        return ("ay", [value[offset:]])

    def _write(self, dot: BluezDot, spec: CharSpec, msg: Message) -> Reply:
        if "write" not in spec.flags:
            raise DBusFailure(ERROR_NOT_PERMITTED, "Write not permitted")
        data = bytes(msg.body[0])
        if option(msg.body[1], "offset", 0):
            raise DBusFailure(ERROR_INVALID_ARGUMENTS, "Invalid offset")
        if spec.short == 0x2001:
            self._write_measurement_control(dot, data)
        elif spec.short == 0x1002:
            self._write_device_control(dot, data)
        elif spec.short == 0x2006:
            self._write_heading_reset(dot, data)
        elif spec.short == 0x7001:
            self._write_message(dot, data)
        return NO_REPLY

    def _write_message(self, dot: BluezDot, data: bytes) -> None:
        """The message service's sync commands (reference §3.5)."""
        try:
            dot.sync.command(data, self.now())
        except PayloadError:
            raise att_error(0x0D) from None  # a bad frame or checksum: invalid value

    def _write_measurement_control(self, dot: BluezDot, data: bytes) -> None:
        if len(data) != 3:
            raise att_error(0x0D)  # invalid attribute value length
        kind, action, mode = data
        if kind != 1:
            return  # "others invalid": the DOT ignores them
        if action == 1 and not dot.measuring:
            dot.measuring, dot.payload_mode = True, mode
            if mode == PayloadMode.CUSTOM_MODE_3:
                dot.stream_task = self._spawn(self._stream(dot))
            else:
                log.warning(
                    "%s: payload mode %d is not emulated, sending nothing", dot.address, mode
                )
        elif action == 0 and dot.measuring:
            dot.measuring = False
            if dot.stream_task is not None:
                dot.stream_task.cancel()
                dot.stream_task = None

    def _write_device_control(self, dot: BluezDot, data: bytes) -> None:
        if len(data) != 32:
            raise att_error(0x0D)
        visit = VisitBit(data[0] & 0x3F)
        if VisitBit.IDENTIFY in visit and data[1] == 1:
            log.info("%s: identify (LED blinks)", dot.address)
        if VisitBit.TAG in visit and data[7] <= TAG_MAX_LENGTH:
            dot.tag = data[8 : 8 + data[7]].decode("ascii", "replace")
        if VisitBit.OUTPUT_RATE in visit and not dot.measuring:
            rate = struct.unpack_from("<H", data, 24)[0]
            if rate in OUTPUT_RATES_HZ:
                dot.rate_hz = rate
        if VisitBit.FILTER_PROFILE in visit and not dot.measuring and data[26] in (0, 1):
            dot.filter_profile = data[26]
        if VisitBit.POWER_OFF in visit and data[2] & 0x01:
            # Power off: the DOT reports it, drops the link and stops advertising.
            now_ms = round(self.now() * 1e3)
            self.notifications.notify(
                dot, 0x1004, encode_device_report(DeviceReportType.POWER_OFF, now_ms)
            )
            dot.available = False

            def power_off() -> None:
                if dot.connected:
                    self._drop_connection(dot, "org.bluez.Reason.Remote", "Powered off")

            # after the write's response, as the device answers before it switches off
            self.loop.call_later(0.05, power_off)

    def _write_heading_reset(self, dot: BluezDot, data: bytes) -> None:
        if len(data) != 2:
            raise att_error(0x0D)
        command = struct.unpack("<H", data)[0]
        if command == HeadingStatus.HEADING and dot.measuring:
            dot.heading = heading_cancel(dot.last_quat)
            dot.heading_status, dot.heading_reset_ok = HeadingStatus.HEADING, True
        elif command == HeadingStatus.DEFAULT_ALIGNMENT:
            dot.heading = (1.0, 0.0, 0.0, 0.0)
            dot.heading_status, dot.heading_reset_ok = HeadingStatus.DEFAULT_ALIGNMENT, True
        else:
            dot.heading_reset_ok = False

    async def _stream(self, dot: BluezDot) -> None:
        """Custom mode 3 at the output rate, on a fixed sample grid from the start command.

        Samples are due at t0 + k/rate; after a stall the backlog goes out at once, as a
        sensor's queued notifications would.
        """
        if dot.radio is not None:
            await self._stream_by_events(dot, dot.radio)
            return
        period = 1.0 / dot.rate_hz
        t0 = self.now()
        k = 0
        while dot.measuring:
            t = t0 + k * period
            delay = t - self.now()
            if delay > 0:
                await asyncio.sleep(delay)
            quat, gyr = dot.motion(t)
            quat = tuple(quaternion.multiply(dot.heading, quat))
            dot.last_quat = quat
            payload = encode_custom_mode_3(dot.clock_us(t), quat, gyr)
            k += 1
            if dot.loss and dot.rng.random() < dot.loss:
                dot.dropped += 1
            elif self.notifications.notify(dot, 0x2003, payload):
                dot.sent += 1

    async def _stream_by_events(self, dot: BluezDot, radio: Radio) -> None:
        """Samples on the drifting crystal's grid, released in bursts at connection events,
        nothing for `backlog_s` after the start command (legcap.emulation.dots.Radio)."""
        period = 1.0 / dot.rate_hz / (1 + radio.drift_ppm * 1e-6)
        t0 = self.now()
        to_host = time.monotonic() - t0  # emulator time → this machine's monotonic clock
        clock0 = dot.clock_us(t0)
        base = t0 + radio.backlog_s + dot.rng.uniform(0.0, radio.interval_s)
        event, k = base, 0
        queue: deque[tuple[float, bytes]] = deque()
        while dot.measuring:
            taken = t0 + k * period
            if taken > event:
                await asyncio.sleep(max(0.0, event - self.now()))
                for _ in range(min(radio.burst_max, len(queue))):
                    when, payload = queue.popleft()
                    if self.notifications.notify(dot, 0x2003, payload):
                        dot.sent += 1
                        if dot.truth is not None:
                            line = f"{dot.address} {when + to_host!r} {payload[4:20].hex()}\n"
                            dot.truth.write(line)
                base += radio.interval_s
                event = base + dot.rng.uniform(0.0, radio.jitter_s)
                continue
            await asyncio.sleep(max(0.0, taken - self.now()))
            quat, gyr = dot.motion(taken)
            quat = tuple(quaternion.multiply(dot.heading, quat))
            dot.last_quat = quat
            k += 1
            if dot.loss and dot.rng.random() < dot.loss:
                dot.dropped += 1
            else:
                clock_us = clock0 + round((k - 1) * 1e6 / dot.rate_hz)
                queue.append((taken, encode_custom_mode_3(clock_us, quat, gyr)))

    def end_link(self, dot: BluezDot) -> None:
        """The link is gone: the DOT stops measuring and its notify sessions end."""
        dot.measuring = False
        if dot.stream_task is not None:
            dot.stream_task.cancel()
            dot.stream_task = None
        self.notifications.end(dot)

    def remove_objects(self, dot: BluezDot) -> None:
        """Withdraw the device's GATT objects (InterfacesRemoved, children first)."""
        for path in reversed(dot.gatt_paths):
            self.tree.remove(path)
        dot.gatt_paths.clear()
        dot.char_paths.clear()
