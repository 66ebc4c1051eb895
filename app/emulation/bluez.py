"""An emulated BlueZ with Xsens DOT sensors, served on a D-Bus bus for bleak's BlueZ backend.

Run it in its own process on a private bus (legcap.emulation.private_bus)::

    python -m legcap.emulation.bluez --bus ADDRESS --devices 5 [--rate 60] [--loss 0.02] ...

It owns `org.bluez` on that bus and exports what bleak 3.1 reads from a real bluetoothd: the
ObjectManager at `/`, one adapter `/org/bluez/hci0` (org.bluez.Adapter1, powered, role
"central"), and per DOT a device `/org/bluez/hci0/dev_D4_22_CD_00_00_0K` (org.bluez.Device1).
Devices appear when a client starts discovery and advertise (RSSI property changes) while it
lasts. `Connect` sets `Connected`, exports the GATT tree (`.../serviceNNNN/charNNNN/descNNNN`:
bleak takes handles from the last four hex digits and the device path by cutting the
characteristic path), then sets `ServicesResolved`. Writing `01 01 18` to the measurement
control characteristic 0x2001 starts Custom mode 3 notifications on 0x2003 (40 bytes: uint32
µs timestamp, quaternion w,x,y,z, gyroscope deg/s, 8 zero bytes), delivered the two ways
BlueZ delivers them: as `Value` PropertiesChanged signals to clients that called `StartNotify`
(bleak's default), or, after `AcquireNotify`, as one SOCK_SEQPACKET packet per notification on a
socket handed over by D-Bus unix-fd passing (bleak with `bluez={"use_start_notify": False}`;
no D-Bus message per notification, which is what makes it cheaper for the client).

AcquireNotify follows bluetoothd (src/gatt-client.c): characteristics with the notify flag
export `NotifyAcquired` (False until acquired, PropertiesChanged when it changes); the reply is
(h fd, q mtu) with one end of a non-blocking socketpair, the emulator keeping the other and
writing each notification to it without blocking — a full socket buffer drops the notification
(counted per device, `SocketFull`), a write that fails because the client closed its end, or
the hang-up seen when it does, releases the acquisition. While acquired, StartNotify and a second
AcquireNotify fail with NotPermitted ("Notify acquired"), the `Value` property is not updated and
`Notifying` stays false (as in BlueZ); AcquireNotify while another client has a StartNotify
session fails with InProgress; StopNotify releases an acquisition; a disconnect closes the socket,
so the client sees the hang-up. Per device the emulator can also misbehave (`--acquire-notify`,
SetAcquireNotify): "refuse" (NotSupported), "unexported" (no `NotifyAcquired` property from the
next connection on, so bleak silently uses StartNotify; calls are refused) or "silent" (the
socket is handed over but nothing is ever written to it; those notifications count as
`Silenced`, not as sent).

What real BlueZ does and this emulator copies because client code can trip over it: a
disconnect (requested, forced, or by the device) sets `ServicesResolved` false, removes the GATT
objects (InterfacesRemoved), emits `Device1.Disconnected` and then `Connected` false; the DOT
stops measuring when the link drops, so a reconnecting client must start it again; notify and
discovery sessions belong to the D-Bus connection that opened them and end when it closes; a
read updates the characteristic's `Value` property (so, with StartNotify, a read of a notifying
characteristic is also seen as a notification, as bleak warns); LE connection attempts are
serialised per adapter; discovery filters are accepted but not applied.

A control interface for tests and fault injection lives beside it, `org.legcap.Emulator1` at
`/org/legcap/emulator` (not listed by the ObjectManager): ForceDisconnect, SetLoss,
SetAvailable, SetBattery, SetAcquireNotify, SentCounts, DroppedCounts, Devices, Shutdown;
`EmulatorControl` calls it from Python and `EmulatorProcess` runs the emulator as a child
process.

The motion is a smooth synthetic rotation per device (`SyntheticMotion`); any callable
`t -> (quaternion, gyroscope deg/s)` can replace it (`Motion`). Payloads are built with
legcap.ble.measurement and .configuration, the modules the acquisition parses them with.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import inspect
import logging
import math
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from dbus_fast import Message, MessageFlag, MessageType, Variant
from dbus_fast.aio import MessageBus
from dbus_fast.constants import NameFlag, RequestNameReply

from legcap.ble import configuration
from legcap.ble.gatt import PayloadError, dot_uuid
from legcap.ble.measurement import encode_custom_mode_3
from legcap.emulation.dots import DotSync
from legcap.emulation.private_bus import stop_process

__all__ = [
    "ADAPTER_PATH",
    "CONTROL_INTERFACE",
    "CONTROL_PATH",
    "BlueZEmulator",
    "EmulatedDot",
    "EmulatorControl",
    "EmulatorProcess",
    "Motion",
    "SyntheticMotion",
    "device_address",
    "device_path",
    "dot_uuid",
    "encode_custom_mode_3",
    "main",
]

log = logging.getLogger("legcap.bluez_emulator")

# --- names -------------------------------------------------------------------------------------

BLUEZ_SERVICE = "org.bluez"
OBJECT_MANAGER = "org.freedesktop.DBus.ObjectManager"
PROPERTIES = "org.freedesktop.DBus.Properties"
INTROSPECTABLE = "org.freedesktop.DBus.Introspectable"
ADAPTER_INTERFACE = "org.bluez.Adapter1"
DEVICE_INTERFACE = "org.bluez.Device1"
SERVICE_INTERFACE = "org.bluez.GattService1"
CHARACTERISTIC_INTERFACE = "org.bluez.GattCharacteristic1"
DESCRIPTOR_INTERFACE = "org.bluez.GattDescriptor1"
CONTROL_INTERFACE = "org.legcap.Emulator1"

ADAPTER_PATH = "/org/bluez/hci0"
CONTROL_PATH = "/org/legcap/emulator"
ADAPTER_ADDRESS = "00:1A:7D:DA:71:13"
ADDRESS_PREFIX = "D4:22:CD:00:00"

ERROR_FAILED = "org.bluez.Error.Failed"
ERROR_IN_PROGRESS = "org.bluez.Error.InProgress"
ERROR_INVALID_ARGUMENTS = "org.bluez.Error.InvalidArguments"
ERROR_NOT_CONNECTED = "org.bluez.Error.NotConnected"
ERROR_NOT_PERMITTED = "org.bluez.Error.NotPermitted"
ERROR_NOT_SUPPORTED = "org.bluez.Error.NotSupported"
ERROR_DOES_NOT_EXIST = "org.bluez.Error.DoesNotExist"
ERROR_UNKNOWN_OBJECT = "org.freedesktop.DBus.Error.UnknownObject"
ERROR_UNKNOWN_METHOD = "org.freedesktop.DBus.Error.UnknownMethod"
ERROR_UNKNOWN_PROPERTY = "org.freedesktop.DBus.Error.UnknownProperty"
ERROR_PROPERTY_READ_ONLY = "org.freedesktop.DBus.Error.PropertyReadOnly"
ERROR_DBUS_INVALID_ARGS = "org.freedesktop.DBus.Error.InvalidArgs"
ERROR_CONTROL = "org.legcap.Error.Failed"
DISCOVERY_FILTER_KEYS = (
    "UUIDs",
    "RSSI",
    "Pathloss",
    "Transport",
    "DuplicateData",
    "Discoverable",
    "Pattern",
)

# --- the DOT -----------------------------------------------------------------------------------

XSENS_COMPANY_ID = 2182  # Bluetooth SIG company identifier of Xsens/Movella (0x0886)
DEFAULT_NAME = "Xsens DOT"  # advertised name of firmware ≤ 2.4.0
CUSTOM_MODE_3 = 0x18
OUTPUT_RATES_HZ = (1, 4, 10, 12, 15, 20, 30, 60, 120)
CCCD_UUID = "00002902-0000-1000-8000-00805f9b34fb"
# bluetoothd ≥ 5.62 exports the negotiated ATT MTU; the DOT's is not documented, 247 is the
# common BLE 4.2+ value and large enough for the 63-byte long payload.
ATT_MTU = 247
# No response from an absent device: BlueZ gives up on an LE connection after a while.
UNREACHABLE_CONNECT_S = 2.0

CUSTOM_MODE_3_PAYLOAD = struct.Struct("<I4f3f8x")  # 40 bytes, the medium payload 0x2003
TIMESTAMP_MODULUS = 1 << 32

#: How the emulated BlueZ answers AcquireNotify, per device: "accept" as bluetoothd does;
#: "refuse" with NotSupported; "unexported": no NotifyAcquired property (from the next connection
#: on; bleak then silently uses StartNotify) and refused; "silent": the socket is handed over but
#: nothing is ever written to it (a device or BlueZ that misbehaves without an error).
ACQUIRE_NOTIFY_MODES = ("accept", "refuse", "unexported", "silent")


def device_address(index: int) -> str:
    """The Bluetooth address of emulated DOT number `index` (1-based)."""
    return f"{ADDRESS_PREFIX}:{index:02X}"


def device_path(address: str) -> str:
    """BlueZ's object path for a device address on hci0."""
    return f"{ADAPTER_PATH}/dev_{address.upper().replace(':', '_')}"


class Motion(Protocol):
    """What a DOT measures at sensor time `t` (s): quaternion (w, x, y, z; sensor → navigation
    frame, Hamilton) and body-frame angular rate (deg/s)."""

    def __call__(self, t: float) -> tuple[Sequence[float], Sequence[float]]: ...


@dataclass(frozen=True)
class SyntheticMotion:
    """A smooth rotation `q(t) = base ⊗ rot(axis, A·sin(2πft + φ))`.

    The axis is fixed in the body frame, so the gyroscope is exactly `axis · dθ/dt`: the
    quaternions and rates a device sends are consistent (q̇ = ½ q ⊗ [0, ω]).
    """

    axis: tuple[float, float, float]
    amplitude_rad: float
    frequency_hz: float
    phase_rad: float
    base: tuple[float, float, float, float]

    @classmethod
    def for_device(cls, index: int) -> SyntheticMotion:
        """A distinct, deterministic motion per device (pedalling-like: about 1 Hz, ±40°)."""
        a = 0.9 * index
        x, y, z = math.cos(a), math.sin(a), 0.5
        norm = math.sqrt(x * x + y * y + z * z)
        yaw = 0.6 * index
        return cls(
            axis=(x / norm, y / norm, z / norm),
            amplitude_rad=math.radians(40.0),
            frequency_hz=0.9 + 0.05 * index,
            phase_rad=1.3 * index,
            base=(math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)),
        )

    def __call__(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        omega = 2 * math.pi * self.frequency_hz
        theta = self.amplitude_rad * math.sin(omega * t + self.phase_rad)
        rate = self.amplitude_rad * omega * math.cos(omega * t + self.phase_rad)
        s = math.sin(theta / 2)
        r = (math.cos(theta / 2), self.axis[0] * s, self.axis[1] * s, self.axis[2] * s)
        gyr = tuple(math.degrees(a * rate) for a in self.axis)
        return _quat_mul(self.base, r), gyr


def _quat_mul(p: Sequence[float], q: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product p ⊗ q (scalar first)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def _heading_cancel(q: Sequence[float]) -> tuple[float, float, float, float]:
    """The rotation about the navigation z-axis that takes the heading (yaw) of `q` to zero."""
    w, x, y, z = q
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return (math.cos(-yaw / 2), 0.0, 0.0, math.sin(-yaw / 2))


# --- D-Bus plumbing ----------------------------------------------------------------------------


class DBusFailure(Exception):
    """A method call fails with this D-Bus error name and text."""

    def __init__(self, name: str, text: str) -> None:
        super().__init__(f"{name}: {text}")
        self.name, self.text = name, text


def att_error(code: int) -> DBusFailure:
    """How bluetoothd reports an ATT error response from the device (bleak parses the code)."""
    return DBusFailure(ERROR_FAILED, f"Operation failed with ATT error: 0x{code:02x}")


Reply = tuple[str, list[Any]]  # out signature and body


@dataclass(frozen=True)
class FdReply:
    """A method return that carries file descriptors (D-Bus type `h`: the body holds each one's
    index into `fds`). The emulator sends it, then closes its copies of `fds`: the receiver
    owns the ones it got."""

    signature: str
    body: list[Any]
    fds: list[socket.socket]


Handler = Callable[[Message], Reply | FdReply | Awaitable[Reply]]
Setter = Callable[[Variant], None]
NO_REPLY: Reply = ("", [])


@dataclass
class DBusObject:
    """One exported object: properties per interface, methods and writable properties."""

    path: str
    properties: dict[str, dict[str, Variant]]
    methods: dict[tuple[str, str], tuple[str, Handler]] = field(default_factory=dict)
    setters: dict[tuple[str, str], Setter] = field(default_factory=dict)
    managed: bool = True  # listed by the ObjectManager (the control object is not)

    def method(self, interface: str, member: str, signature: str, handler: Handler) -> None:
        """Register `handler` for `interface.member` taking arguments of `signature`."""
        self.methods[(interface, member)] = (signature, handler)

    def managed_interfaces(self) -> dict[str, dict[str, Variant]]:
        """The interfaces as GetManagedObjects/InterfacesAdded list them (like bluetoothd,
        with the standard Introspectable and Properties interfaces)."""
        return {INTROSPECTABLE: {}, PROPERTIES: {}, **self.properties}


class ObjectTree:
    """The objects the emulator serves, with the ObjectManager and Properties signals.

    Objects are dispatched from a raw dbus-fast message handler rather than exported as
    `ServiceInterface`s: that way InterfacesAdded/InterfacesRemoved come from `/` with every
    interface of an object in one signal, as bluetoothd sends them.
    """

    def __init__(self, bus: MessageBus) -> None:
        self.bus = bus
        self.objects: dict[str, DBusObject] = {}

    def add(self, obj: DBusObject) -> None:
        """Export `obj` and announce it (InterfacesAdded) when it is managed."""
        self.objects[obj.path] = obj
        if obj.managed:
            self._signal(
                "/",
                OBJECT_MANAGER,
                "InterfacesAdded",
                "oa{sa{sv}}",
                [obj.path, obj.managed_interfaces()],
            )

    def remove(self, path: str) -> None:
        """Withdraw an object (InterfacesRemoved)."""
        obj = self.objects.pop(path, None)
        if obj is not None and obj.managed:
            interfaces = list(obj.managed_interfaces())
            self._signal("/", OBJECT_MANAGER, "InterfacesRemoved", "oas", [path, interfaces])

    def set(
        self,
        path: str,
        interface: str,
        changes: dict[str, Variant],
        *,
        invalidated: Iterable[str] = (),
        always: bool = False,
    ) -> None:
        """Update properties and emit PropertiesChanged for the ones that changed.

        `always` emits even an unchanged value: a notification is a PropertiesChanged signal
        every time, also when two notifications carry the same bytes.
        """
        obj = self.objects.get(path)
        if obj is None:
            return
        props = obj.properties[interface]
        changed = {
            name: value
            for name, value in changes.items()
            if always or name not in props or props[name].value != value.value
        }
        props.update(changed)
        gone = [name for name in invalidated if props.pop(name, None) is not None]
        if changed or gone:
            self._signal(
                path, PROPERTIES, "PropertiesChanged", "sa{sv}as", [interface, changed, gone]
            )

    def signal(
        self, path: str, interface: str, member: str, signature: str, body: list[Any]
    ) -> None:
        """Emit a signal from `path`."""
        self._signal(path, interface, member, signature, body)

    def _signal(
        self, path: str, interface: str, member: str, signature: str, body: list[Any]
    ) -> None:
        if self.bus.connected:
            self.bus.send(Message.new_signal(path, interface, member, signature, body))

    # - dispatch --------------------------------------------------------------------------------

    def handle_call(self, msg: Message) -> Message | bool | FdReply | Awaitable[Reply] | None:
        """Answer a method call on one of our objects (None: not ours, let dbus-fast answer;
        an awaitable: the method's reply comes later; an FdReply: the emulator sends it)."""
        path = msg.path or ""
        if path == "/" and msg.interface == OBJECT_MANAGER and msg.member == "GetManagedObjects":
            managed = {p: o.managed_interfaces() for p, o in self.objects.items() if o.managed}
            return Message.new_method_return(msg, "a{oa{sa{sv}}}", [managed])
        obj = self.objects.get(path)
        if obj is None:
            if path.startswith("/org/bluez/"):
                # A removed GATT object or a device that never appeared, as libdbus says it.
                return Message.new_error(
                    msg,
                    ERROR_UNKNOWN_OBJECT,
                    f'Method "{msg.member}" with signature "{msg.signature}" on interface '
                    f'"{msg.interface}" doesn\'t exist',
                )
            return None
        if msg.interface == PROPERTIES:
            return self._properties_call(obj, msg)
        if msg.interface == INTROSPECTABLE and msg.member == "Introspect":
            return Message.new_method_return(msg, "s", [self._introspect(obj)])
        entry = obj.methods.get((msg.interface or "", msg.member or ""))
        if entry is None and msg.interface is None:
            entry = next((e for (_, m), e in obj.methods.items() if m == msg.member), None)
        if entry is None:
            return Message.new_error(
                msg, ERROR_UNKNOWN_METHOD, f"{msg.interface}.{msg.member} not on {path}"
            )
        signature, handler = entry
        if msg.signature != signature:
            return Message.new_error(
                msg, ERROR_INVALID_ARGUMENTS, f"expected signature {signature!r}"
            )
        try:
            result = handler(msg)
        except DBusFailure as failure:
            return Message.new_error(msg, failure.name, failure.text)
        if inspect.isawaitable(result) or isinstance(result, FdReply):
            return result  # the emulator finishes it in a task
        return self._reply(msg, result)

    def _reply(self, msg: Message, result: Reply) -> Message | bool:
        if msg.flags & MessageFlag.NO_REPLY_EXPECTED:
            return True
        signature, body = result
        return Message.new_method_return(msg, signature, body)

    def _properties_call(self, obj: DBusObject, msg: Message) -> Message:
        body = msg.body
        if msg.member == "GetAll" and msg.signature == "s":
            return Message.new_method_return(msg, "a{sv}", [obj.properties.get(body[0], {})])
        if msg.member == "Get" and msg.signature == "ss":
            value = obj.properties.get(body[0], {}).get(body[1])
            if value is None:
                return Message.new_error(msg, ERROR_UNKNOWN_PROPERTY, f"no property {body[1]}")
            return Message.new_method_return(msg, "v", [value])
        if msg.member == "Set" and msg.signature == "ssv":
            interface, name, value = body
            if name not in obj.properties.get(interface, {}):
                return Message.new_error(msg, ERROR_UNKNOWN_PROPERTY, f"no property {name}")
            setter = obj.setters.get((interface, name))
            if setter is None:
                return Message.new_error(msg, ERROR_PROPERTY_READ_ONLY, f"{name} is read-only")
            if value.signature != obj.properties[interface][name].signature:
                return Message.new_error(msg, ERROR_DBUS_INVALID_ARGS, f"wrong type for {name}")
            try:
                setter(value)
            except DBusFailure as failure:
                return Message.new_error(msg, failure.name, failure.text)
            return Message.new_method_return(msg)
        return Message.new_error(msg, ERROR_UNKNOWN_METHOD, f"{PROPERTIES}.{msg.member}")

    def _introspect(self, obj: DBusObject) -> str:
        """Interface names and child nodes (enough for `busctl tree`; members are omitted)."""
        prefix = obj.path.rstrip("/") + "/"
        children = sorted(
            {p[len(prefix) :].split("/", 1)[0] for p in self.objects if p.startswith(prefix)}
        )
        lines = ["<node>"]
        lines += [f'  <interface name="{name}"/>' for name in obj.managed_interfaces()]
        lines += [f'  <node name="{child}"/>' for child in children]
        lines.append("</node>")
        return "\n".join(lines)


# --- the emulated sensors ----------------------------------------------------------------------


@dataclass(frozen=True)
class CharSpec:
    """A characteristic of the DOT's GATT table."""

    short: int
    flags: tuple[str, ...]


# The services and characteristics exported on connect (reference §1). Of the message service
# 0x7000 only sync is emulated (recording messages are acknowledged with nothing).
GATT_TABLE: tuple[tuple[int, tuple[CharSpec, ...]], ...] = (
    (
        0x1000,
        (
            CharSpec(0x1001, ("read",)),  # Device Info, 34 B
            CharSpec(0x1002, ("read", "write")),  # Device Control, 32 B
            CharSpec(0x1004, ("notify",)),  # Device Report, 36 B
        ),
    ),
    (
        0x2000,
        (
            CharSpec(0x2001, ("read", "write")),  # Control, 3 B
            CharSpec(0x2002, ("notify",)),  # long payload (modes not emulated)
            CharSpec(0x2003, ("notify",)),  # medium payload: Custom mode 3
            CharSpec(0x2004, ("notify",)),  # short payload (modes not emulated)
            CharSpec(0x2006, ("read", "write")),  # orientation reset control, 2 B
            CharSpec(0x2007, ("read",)),  # orientation reset status, 1 B
        ),
    ),
    (0x3000, (CharSpec(0x3001, ("read", "notify")),)),  # battery: level %, charging
    (
        0x7000,
        (
            CharSpec(0x7001, ("write",)),  # message control (sync, recording)
            CharSpec(0x7002, ("read", "notify")),  # message acknowledge
            CharSpec(0x7003, ("notify",)),  # message notification
        ),
    ),
)


class EmulatedDot:
    """The state of one emulated DOT: identity, settings, connection, measurement, faults."""

    def __init__(
        self,
        index: int,
        *,
        motion: Motion | None = None,
        rate_hz: int = 60,
        tag: str = DEFAULT_NAME,
        name: str = DEFAULT_NAME,
        clock_start_us: int | None = None,
        loss: float = 0.0,
        seed: int = 0,
        acquire_notify: str = "accept",
    ) -> None:
        if acquire_notify not in ACQUIRE_NOTIFY_MODES:
            raise ValueError(f"acquire_notify must be one of {ACQUIRE_NOTIFY_MODES}")
        self.index = index
        self.address = device_address(index)
        self.path = device_path(self.address)
        self.name = name
        self.tag = tag
        self.motion: Motion = motion or SyntheticMotion.for_device(index)
        self.rate_hz = rate_hz
        self.filter_profile = 0
        self.rng = random.Random(seed * 1009 + index)
        # The sensor clock runs from power-on, independent of connections and measurements;
        # start it somewhere in the first half of the 32-bit range unless told otherwise.
        self.clock_start_us = (
            clock_start_us if clock_start_us is not None else self.rng.randrange(1 << 31)
        )
        self.loss = loss
        self.battery_level = 95 - (3 * (index - 1)) % 40
        self.charging = False
        self.available = True  # advertising and connectable
        self.in_tree = False  # BlueZ has seen it (a device object exists)
        self.rssi = -55 - 2 * index
        self.connected = False
        self.connecting = False
        self.cancel_connect = False
        self.measuring = False
        self.payload_mode = CUSTOM_MODE_3
        self.heading: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self.heading_status = 8  # none
        self.heading_result = 0
        self.last_quat: Sequence[float] = (1.0, 0.0, 0.0, 0.0)
        self.sent = 0
        self.dropped = 0
        self.char_paths: dict[int, str] = {}  # short UUID → object path (while connected)
        self.gatt_paths: list[str] = []  # every exported GATT object, parents first
        self.notify_clients: dict[str, set[str]] = {}  # characteristic path → D-Bus senders
        # characteristic path → our end of the socket pair handed over by AcquireNotify
        self.acquired: dict[str, socket.socket] = {}
        self.acquire_notify = acquire_notify  # one of ACQUIRE_NOTIFY_MODES
        self.acquisitions = 0  # AcquireNotify calls granted (a socket handed over)
        self.start_notifies = 0  # StartNotify sessions opened on the measurement characteristic
        self.socket_full = 0  # measurement notifications dropped: the client's socket was full
        self.silenced = 0  # measurement notifications swallowed by a "silent" acquisition
        self.stream_task: asyncio.Task[None] | None = None
        self.sync = DotSync()  # the message service's sync (reference §3.5)

    def clock_us(self, t: float) -> int:
        """The sensor clock at emulator time `t` (µs, not yet wrapped at 2³²)."""
        return self.clock_start_us + round(t * 1e6)

    def device_info(self) -> bytes:
        """Device Info 0x1001 (34 bytes), made-up but well-formed values."""
        return configuration.encode_device_info(
            self.address, firmware="2.4.0", serial_number=self.index
        )

    def device_control(self) -> bytes:
        """Device Control 0x1002 (32 bytes) as read back."""
        return configuration.encode_device_control(
            tag=self.tag, output_rate_hz=self.rate_hz, filter_profile=self.filter_profile
        )

    def battery(self) -> bytes:
        return bytes((self.battery_level, int(self.charging)))

    def measurement_control(self) -> bytes:
        return bytes((1, int(self.measuring), self.payload_mode))


class BlueZEmulator:
    """The emulated bluetoothd: adapter, devices, GATT, notifications, control interface."""

    def __init__(
        self,
        bus: MessageBus,
        dots: Sequence[EmulatedDot],
        *,
        connect_delay_s: float = 0.1,
        advertising_interval_s: float = 0.1,
    ) -> None:
        self.bus = bus
        self.tree = ObjectTree(bus)
        self.dots = {dot.address: dot for dot in dots}
        self.by_path = {dot.path: dot for dot in dots}
        self.connect_delay_s = connect_delay_s
        self.advertising_interval_s = advertising_interval_s
        self.loop = asyncio.get_running_loop()
        self.t0 = self.loop.time()
        self.discovery_sessions: set[str] = set()
        self.discovery_filters: dict[str, dict[str, Variant]] = {}
        self.advertiser: asyncio.Task[None] | None = None
        # LE connection attempts are serialised by the controller/kernel; so are ours.
        self.connect_lock = asyncio.Lock()
        self.tasks: set[asyncio.Task[Any]] = set()
        self.stopped = asyncio.Event()

    def now(self) -> float:
        """Seconds since the emulator started."""
        return self.loop.time() - self.t0

    # - life cycle ------------------------------------------------------------------------------

    async def start(self) -> None:
        """Build the adapter, listen for calls and client departures, own `org.bluez`."""
        self.bus.add_message_handler(self._on_message)
        # Notify and discovery sessions end when their client leaves the bus, as in BlueZ.
        reply = await self.bus.call(
            Message(
                destination="org.freedesktop.DBus",
                path="/org/freedesktop/DBus",
                interface="org.freedesktop.DBus",
                member="AddMatch",
                signature="s",
                body=[
                    "type='signal',sender='org.freedesktop.DBus',"
                    "interface='org.freedesktop.DBus',member='NameOwnerChanged'"
                ],
            )
        )
        if reply.message_type is MessageType.ERROR:
            raise RuntimeError(f"AddMatch failed: {reply.error_name} {reply.body}")
        self.tree.add(self._adapter_object())
        self.tree.add(self._control_object())
        granted = await self.bus.request_name(BLUEZ_SERVICE, NameFlag.DO_NOT_QUEUE)
        if granted is not RequestNameReply.PRIMARY_OWNER:
            raise RuntimeError(f"could not own {BLUEZ_SERVICE} on the bus ({granted.name})")

    async def close(self) -> None:
        """Shut down like bluetoothd: drop every connection, withdraw every object."""
        if self.advertiser is not None:
            self.advertiser.cancel()
        for dot in self.dots.values():
            if dot.connected:
                self._drop_connection(dot, "org.bluez.Reason.Local", "Adapter shut down")
        for dot in self.dots.values():
            if dot.in_tree:
                self.tree.remove(dot.path)
                dot.in_tree = False
        self.tree.remove(ADAPTER_PATH)
        for task in list(self.tasks):
            task.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)
        if self.advertiser is not None:
            await asyncio.gather(self.advertiser, return_exceptions=True)

    def _spawn(self, coro: Awaitable[Any]) -> asyncio.Task[Any]:
        task = asyncio.ensure_future(coro)
        self.tasks.add(task)
        task.add_done_callback(self.tasks.discard)
        return task

    # - message handling ------------------------------------------------------------------------

    def _on_message(self, msg: Message) -> Message | bool | None:
        if msg.message_type is MessageType.SIGNAL:
            if msg.member == "NameOwnerChanged" and msg.sender == "org.freedesktop.DBus":
                name, _old, new = msg.body
                if name.startswith(":") and not new:
                    self._client_gone(name)
            return None
        if msg.message_type is not MessageType.METHOD_CALL:
            return None
        result = self.tree.handle_call(msg)
        if isinstance(result, FdReply):
            self._spawn(self._send_fds(msg, result))
            return True
        if inspect.isawaitable(result):
            self._spawn(self._finish_call(msg, result))
            return True
        return result

    async def _send_fds(self, msg: Message, reply: FdReply) -> None:
        """Send a reply that passes file descriptors, then close our copies.

        The kernel duplicates a descriptor into the message when dbus-fast writes it
        (SCM_RIGHTS), which may be after `send` returns: close only once the write is done.
        """
        try:
            if self.bus.connected and not msg.flags & MessageFlag.NO_REPLY_EXPECTED:
                fds = [s.fileno() for s in reply.fds]
                await self.bus.send(
                    Message.new_method_return(msg, reply.signature, reply.body, unix_fds=fds)
                )
        except Exception as error:  # the bus went away: the client never gets the socket
            log.info("%s.%s: reply not sent: %s", msg.interface, msg.member, error)
        finally:
            for s in reply.fds:
                s.close()

    async def _finish_call(self, msg: Message, result: Awaitable[Reply]) -> None:
        """Send the reply (or error) of an asynchronous method once it is done."""
        try:
            signature, body = await result
        except DBusFailure as failure:
            reply = Message.new_error(msg, failure.name, failure.text)
        except asyncio.CancelledError:
            return
        except Exception as error:  # a bug in the emulator: tell the caller, log it
            log.exception("%s.%s failed", msg.interface, msg.member)
            reply = Message.new_error(msg, ERROR_FAILED, f"emulator error: {error!r}")
        else:
            reply = Message.new_method_return(msg, signature, body)
        if self.bus.connected and not msg.flags & MessageFlag.NO_REPLY_EXPECTED:
            self.bus.send(reply)

    def _client_gone(self, sender: str) -> None:
        """A client left the bus: end its discovery and notification sessions."""
        if sender in self.discovery_sessions:
            self.discovery_sessions.discard(sender)
            self._discovery_changed()
        self.discovery_filters.pop(sender, None)
        for dot in self.dots.values():
            for char_path, clients in dot.notify_clients.items():
                if sender in clients:
                    clients.discard(sender)
                    if not clients:
                        self._set_notifying(char_path, False)

    # - adapter ---------------------------------------------------------------------------------

    def _adapter_object(self) -> DBusObject:
        props = {
            "Address": Variant("s", ADAPTER_ADDRESS),
            "AddressType": Variant("s", "public"),
            "Name": Variant("s", "legcap-emulator"),
            "Alias": Variant("s", "legcap-emulator"),
            "Class": Variant("u", 0),
            "Powered": Variant("b", True),
            "PowerState": Variant("s", "on"),
            "Discoverable": Variant("b", False),
            "DiscoverableTimeout": Variant("u", 180),
            "Pairable": Variant("b", False),
            "PairableTimeout": Variant("u", 0),
            "Discovering": Variant("b", False),
            "UUIDs": Variant("as", []),
            "Modalias": Variant("s", "usb:v1D6Bp0246d0548"),
            "Roles": Variant("as", ["central", "peripheral"]),
            "ExperimentalFeatures": Variant("as", []),
        }
        obj = DBusObject(ADAPTER_PATH, {ADAPTER_INTERFACE: props})
        obj.method(ADAPTER_INTERFACE, "StartDiscovery", "", self._start_discovery)
        obj.method(ADAPTER_INTERFACE, "StopDiscovery", "", self._stop_discovery)
        obj.method(ADAPTER_INTERFACE, "SetDiscoveryFilter", "a{sv}", self._set_discovery_filter)
        obj.method(
            ADAPTER_INTERFACE,
            "GetDiscoveryFilters",
            "",
            lambda _msg: ("as", [list(DISCOVERY_FILTER_KEYS)]),
        )
        obj.method(ADAPTER_INTERFACE, "RemoveDevice", "o", self._remove_device)
        for name in ("Alias", "Discoverable", "Pairable", "DiscoverableTimeout", "PairableTimeout"):
            obj.setters[(ADAPTER_INTERFACE, name)] = self._plain_setter(
                ADAPTER_PATH, ADAPTER_INTERFACE, name
            )
        obj.setters[(ADAPTER_INTERFACE, "Powered")] = self._set_powered
        return obj

    def _plain_setter(self, path: str, interface: str, name: str) -> Setter:
        return lambda value: self.tree.set(path, interface, {name: value})

    def _set_powered(self, value: Variant) -> None:
        if not value.value:
            for dot in self.dots.values():
                if dot.connected:
                    self._drop_connection(dot, "org.bluez.Reason.Local", "Adapter powered off")
            self.discovery_sessions.clear()
            self._discovery_changed()
        self.tree.set(
            ADAPTER_PATH,
            ADAPTER_INTERFACE,
            {"Powered": value, "PowerState": Variant("s", "on" if value.value else "off")},
        )

    def _powered(self) -> bool:
        return bool(self.tree.objects[ADAPTER_PATH].properties[ADAPTER_INTERFACE]["Powered"].value)

    def _start_discovery(self, msg: Message) -> Reply:
        if not self._powered():
            raise DBusFailure("org.bluez.Error.NotReady", "Resource Not Ready")
        sender = msg.sender or ""
        if sender in self.discovery_sessions:
            raise DBusFailure(ERROR_IN_PROGRESS, "Operation already in progress")
        self.discovery_sessions.add(sender)
        self._discovery_changed()
        return NO_REPLY

    def _stop_discovery(self, msg: Message) -> Reply:
        sender = msg.sender or ""
        if sender not in self.discovery_sessions:
            raise DBusFailure(ERROR_FAILED, "No discovery started")
        self.discovery_sessions.discard(sender)
        self._discovery_changed()
        return NO_REPLY

    def _set_discovery_filter(self, msg: Message) -> Reply:
        filters: dict[str, Variant] = msg.body[0]
        unknown = set(filters) - set(DISCOVERY_FILTER_KEYS)
        if unknown:
            raise DBusFailure(ERROR_INVALID_ARGUMENTS, f"Invalid arguments: {sorted(unknown)}")
        # Stored (as bluetoothd does, per client) but not applied: what the DOT advertises
        # beyond its name and manufacturer data is not documented.
        if filters:
            self.discovery_filters[msg.sender or ""] = filters
        else:
            self.discovery_filters.pop(msg.sender or "", None)
        return NO_REPLY

    def _remove_device(self, msg: Message) -> Reply:
        dot = self.by_path.get(msg.body[0])
        if dot is None or not dot.in_tree:
            raise DBusFailure(ERROR_DOES_NOT_EXIST, "Does Not Exist")
        if dot.connected:
            self._drop_connection(dot, "org.bluez.Reason.Local", "Device removed")
        self.tree.remove(dot.path)
        dot.in_tree = False
        return NO_REPLY

    def _discovery_changed(self) -> None:
        """Start or stop advertising reports when the first session opens or the last closes."""
        discovering = bool(self.discovery_sessions)
        self.tree.set(ADAPTER_PATH, ADAPTER_INTERFACE, {"Discovering": Variant("b", discovering)})
        if discovering and self.advertiser is None:
            self.advertiser = self.loop.create_task(self._advertise())
        elif not discovering and self.advertiser is not None:
            self.advertiser.cancel()
            self.advertiser = None
            # bluetoothd drops the RSSI of every device when discovery ends.
            for dot in self.dots.values():
                if dot.in_tree:
                    self.tree.set(dot.path, DEVICE_INTERFACE, {}, invalidated=["RSSI"])

    async def _advertise(self) -> None:
        """While discovering: devices appear (after a short random delay), then report RSSI."""
        due = {
            address: self.loop.time() + dot.rng.uniform(0.02, 0.3)
            for address, dot in self.dots.items()
        }
        while True:
            now = self.loop.time()
            for address, dot in self.dots.items():
                if now < due[address]:
                    continue
                due[address] = now + self.advertising_interval_s * dot.rng.uniform(0.8, 1.2)
                if dot.connected or not dot.available:
                    continue  # a connected DOT does not advertise
                dot.rssi = max(-95, min(-35, dot.rssi + dot.rng.choice((-3, -2, -1, 1, 2, 3))))
                if not dot.in_tree:
                    self.tree.add(self._device_object(dot))
                    dot.in_tree = True
                else:
                    self.tree.set(
                        dot.path,
                        DEVICE_INTERFACE,
                        {
                            "RSSI": Variant("n", dot.rssi),
                            "ManufacturerData": self._manufacturer_data(dot),
                        },
                    )
            await asyncio.sleep(max(0.005, min(due.values()) - self.loop.time()))

    # - devices ---------------------------------------------------------------------------------

    @staticmethod
    def _manufacturer_data(dot: EmulatedDot) -> Variant:
        # The payload after the company id is not documented; the address is a stand-in.
        payload = bytes(int(part, 16) for part in reversed(dot.address.split(":")))
        return Variant("a{qv}", {XSENS_COMPANY_ID: Variant("ay", payload)})

    def _device_object(self, dot: EmulatedDot) -> DBusObject:
        props = {
            "Address": Variant("s", dot.address),
            "AddressType": Variant("s", "public"),
            "Name": Variant("s", dot.name),
            "Alias": Variant("s", dot.name),
            "Paired": Variant("b", False),
            "Bonded": Variant("b", False),
            "Trusted": Variant("b", False),
            "Blocked": Variant("b", False),
            "LegacyPairing": Variant("b", False),
            "RSSI": Variant("n", dot.rssi),
            "Connected": Variant("b", dot.connected),
            "UUIDs": Variant("as", []),
            "Adapter": Variant("o", ADAPTER_PATH),
            "ManufacturerData": self._manufacturer_data(dot),
            "ServicesResolved": Variant("b", False),
        }
        obj = DBusObject(dot.path, {DEVICE_INTERFACE: props})
        obj.method(DEVICE_INTERFACE, "Connect", "", lambda _msg: self._connect(dot))
        obj.method(DEVICE_INTERFACE, "Disconnect", "", lambda _msg: self._disconnect(dot))
        obj.method(DEVICE_INTERFACE, "Pair", "", lambda _msg: self._pair(dot))
        obj.method(DEVICE_INTERFACE, "CancelPairing", "", lambda _msg: NO_REPLY)
        for name in ("Trusted", "Blocked", "WakeAllowed"):
            obj.setters[(DEVICE_INTERFACE, name)] = self._plain_setter(
                dot.path, DEVICE_INTERFACE, name
            )

        def set_alias(value: Variant) -> None:
            # An empty alias resets it to the name, as in BlueZ.
            alias = value.value or dot.name
            self.tree.set(dot.path, DEVICE_INTERFACE, {"Alias": Variant("s", alias)})

        obj.setters[(DEVICE_INTERFACE, "Alias")] = set_alias
        return obj

    async def _connect(self, dot: EmulatedDot) -> Reply:
        if dot.connected:
            return NO_REPLY
        if dot.connecting:
            raise DBusFailure(ERROR_IN_PROGRESS, "In Progress")
        dot.connecting, dot.cancel_connect = True, False
        try:
            async with self.connect_lock:
                if not dot.available:
                    await asyncio.sleep(UNREACHABLE_CONNECT_S)
                    raise DBusFailure(ERROR_FAILED, "Software caused connection abort")
                await asyncio.sleep(self.connect_delay_s)
                if dot.cancel_connect or not dot.available or dot.path not in self.tree.objects:
                    raise DBusFailure(ERROR_FAILED, "Operation was cancelled")
                dot.connected = True
                self._finish_sync(dot)
                self.tree.set(dot.path, DEVICE_INTERFACE, {"Connected": Variant("b", True)})
                self._export_gatt(dot)
                # service discovery (from bluetoothd's cache after the first time: quick)
                await asyncio.sleep(self.connect_delay_s / 2)
                if not dot.connected:
                    raise DBusFailure(ERROR_FAILED, "Operation was cancelled")
                self.tree.set(
                    dot.path,
                    DEVICE_INTERFACE,
                    {
                        "ServicesResolved": Variant("b", True),
                        "UUIDs": Variant("as", [dot_uuid(s) for s, _ in GATT_TABLE]),
                    },
                )
        finally:
            dot.connecting = False
        log.info("%s connected", dot.address)
        return NO_REPLY

    async def _disconnect(self, dot: EmulatedDot) -> Reply:
        if dot.connecting and not dot.connected:
            dot.cancel_connect = True
            return NO_REPLY
        if not dot.connected:
            raise DBusFailure(ERROR_NOT_CONNECTED, "Not Connected")
        await asyncio.sleep(0.01)  # the link layer's terminate handshake
        if dot.connected:
            self._drop_connection(
                dot, "org.bluez.Reason.Local", "Connection terminated by local host"
            )
        return NO_REPLY

    def _pair(self, dot: EmulatedDot) -> Reply:
        # The DOT needs no pairing; accept it like a Just Works pairing.
        self.tree.set(
            dot.path, DEVICE_INTERFACE, {"Paired": Variant("b", True), "Bonded": Variant("b", True)}
        )
        return NO_REPLY

    def _drop_connection(self, dot: EmulatedDot, reason: str, message: str) -> None:
        """The link is gone: what bluetoothd signals, in its order; the DOT stops measuring."""
        dot.connected = False
        dot.measuring = False
        if dot.stream_task is not None:
            dot.stream_task.cancel()
            dot.stream_task = None
        dot.notify_clients.clear()
        # bluetoothd closes acquired sockets with the characteristics (the client sees the
        # hang-up); the objects go away next, so no NotifyAcquired change is signalled.
        for path in list(dot.acquired):
            self._release_acquired(dot, path, announce=False)
        self.tree.set(dot.path, DEVICE_INTERFACE, {"ServicesResolved": Variant("b", False)})
        for path in reversed(dot.gatt_paths):
            self.tree.remove(path)
        dot.gatt_paths.clear()
        dot.char_paths.clear()
        self.tree.signal(dot.path, DEVICE_INTERFACE, "Disconnected", "ss", [reason, message])
        self.tree.set(dot.path, DEVICE_INTERFACE, {"Connected": Variant("b", False)})
        log.info("%s disconnected (%s)", dot.address, message)

    # - GATT ------------------------------------------------------------------------------------

    def _export_gatt(self, dot: EmulatedDot) -> None:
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
        self, dot: EmulatedDot, spec: CharSpec, path: str, service_path: str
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
            lambda msg: self._start_notify(dot, spec, path, msg),
        )
        obj.method(
            CHARACTERISTIC_INTERFACE,
            "StopNotify",
            "",
            lambda msg: self._stop_notify(dot, path, msg),
        )
        obj.method(
            CHARACTERISTIC_INTERFACE,
            "AcquireNotify",
            "a{sv}",
            lambda msg: self._acquire_notify(dot, spec, path, msg),
        )
        return obj

    def _cccd_object(self, dot: EmulatedDot, path: str, char_path: str) -> DBusObject:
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
            enabled = bool(dot.notify_clients.get(char_path)) or char_path in dot.acquired
            value = struct.pack("<H", int(enabled))
            self.tree.set(path, DESCRIPTOR_INTERFACE, {"Value": Variant("ay", value)})
            return ("ay", [value])

        def write(_msg: Message) -> Reply:
            # bluetoothd owns the CCCD; clients use StartNotify/StopNotify.
            raise DBusFailure(ERROR_NOT_PERMITTED, "Write not permitted")

        obj.method(DESCRIPTOR_INTERFACE, "ReadValue", "a{sv}", read)
        obj.method(DESCRIPTOR_INTERFACE, "WriteValue", "aya{sv}", write)
        return obj

    def _read(self, dot: EmulatedDot, spec: CharSpec, path: str, msg: Message) -> Reply:
        if "read" not in spec.flags:
            raise DBusFailure(ERROR_NOT_PERMITTED, "Read not permitted")
        offset = _option(msg.body[0], "offset", 0)
        value = {
            0x1001: dot.device_info,
            0x1002: dot.device_control,
            0x2001: dot.measurement_control,
            0x2006: lambda: struct.pack("<H", dot.heading_status),
            0x2007: lambda: bytes((dot.heading_result,)),
            0x3001: dot.battery,
            0x7002: lambda: dot.sync.ack,
        }[spec.short]()
        if offset > len(value):
            raise DBusFailure(ERROR_INVALID_ARGUMENTS, "Invalid offset")
        # bluetoothd stores what it read in the Value property (and signals the change).
        self.tree.set(path, CHARACTERISTIC_INTERFACE, {"Value": Variant("ay", value)})
        return ("ay", [value[offset:]])

    def _write(self, dot: EmulatedDot, spec: CharSpec, msg: Message) -> Reply:
        if "write" not in spec.flags:
            raise DBusFailure(ERROR_NOT_PERMITTED, "Write not permitted")
        data = bytes(msg.body[0])
        if _option(msg.body[1], "offset", 0):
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

    def _write_message(self, dot: EmulatedDot, data: bytes) -> None:
        """The message service's sync commands (reference §3.5)."""
        try:
            dot.sync.command(data, self.now())
        except PayloadError:
            raise att_error(0x0D) from None  # a bad frame or checksum: invalid value

    def _finish_sync(self, dot: EmulatedDot) -> None:
        """On the connect after a StartSync: the root's clock, if the sensors agreed on it."""
        root = self.dots.get(dot.sync.root or "")
        if dot.sync.on_connect(self.now(), None if root is None else root.clock_start_us):
            dot.clock_start_us = root.clock_start_us  # type: ignore[union-attr]

    def _write_measurement_control(self, dot: EmulatedDot, data: bytes) -> None:
        if len(data) != 3:
            raise att_error(0x0D)  # invalid attribute value length
        kind, action, mode = data
        if kind != 1:
            return  # "others invalid": the DOT ignores them
        if action == 1 and not dot.measuring:
            dot.measuring, dot.payload_mode = True, mode
            if mode == CUSTOM_MODE_3:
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

    def _write_device_control(self, dot: EmulatedDot, data: bytes) -> None:
        if len(data) != 32:
            raise att_error(0x0D)
        visit = data[0]
        if visit & 0x01 and data[1] == 1:
            log.info("%s: identify (LED blinks)", dot.address)
        if visit & 0x08 and data[7] <= 16:
            dot.tag = data[8 : 8 + data[7]].decode("ascii", "replace")
        if visit & 0x10 and not dot.measuring:
            rate = struct.unpack_from("<H", data, 24)[0]
            if rate in OUTPUT_RATES_HZ:
                dot.rate_hz = rate
        if visit & 0x20 and not dot.measuring and data[26] in (0, 1):
            dot.filter_profile = data[26]
        if visit & 0x02 and data[2] & 0x01:
            # Power off: the DOT reports it, drops the link and stops advertising.
            report = bytes((1, 4)) + struct.pack("<I", round(self.now() * 1e3) % TIMESTAMP_MODULUS)
            self._notify(dot, 0x1004, report.ljust(36, b"\0"))
            dot.available = False

            def power_off() -> None:
                if dot.connected:
                    self._drop_connection(dot, "org.bluez.Reason.Remote", "Powered off")

            # after the write's response, as the device answers before it switches off
            self.loop.call_later(0.05, power_off)

    def _write_heading_reset(self, dot: EmulatedDot, data: bytes) -> None:
        if len(data) != 2:
            raise att_error(0x0D)
        command = struct.unpack("<H", data)[0]
        if command == 1 and dot.measuring:
            dot.heading = _heading_cancel(dot.last_quat)
            dot.heading_status, dot.heading_result = 1, 1
        elif command == 7:
            dot.heading = (1.0, 0.0, 0.0, 0.0)
            dot.heading_status, dot.heading_result = 7, 1
        else:
            dot.heading_result = 0

    def _start_notify(self, dot: EmulatedDot, spec: CharSpec, path: str, msg: Message) -> Reply:
        if path in dot.acquired:
            raise DBusFailure(ERROR_NOT_PERMITTED, "Notify acquired")
        if "notify" not in spec.flags and "indicate" not in spec.flags:
            raise DBusFailure(ERROR_NOT_SUPPORTED, "Operation is not supported")
        clients = dot.notify_clients.setdefault(path, set())
        first = not clients
        if (msg.sender or "") not in clients and spec.short == 0x2003:
            dot.start_notifies += 1
        clients.add(msg.sender or "")  # a second StartNotify of the same client is a no-op
        if first:
            self._set_notifying(path, True)
        return NO_REPLY

    def _stop_notify(self, dot: EmulatedDot, path: str, msg: Message) -> Reply:
        if path in dot.acquired:
            # bluetoothd closes an acquired socket on StopNotify, whoever calls it.
            self._release_acquired(dot, path)
            return NO_REPLY
        clients = dot.notify_clients.get(path, set())
        if (msg.sender or "") not in clients:
            raise DBusFailure(ERROR_FAILED, "No notify session started")
        clients.discard(msg.sender or "")
        if not clients:
            self._set_notifying(path, False)
        return NO_REPLY

    def _set_notifying(self, path: str, notifying: bool) -> None:
        self.tree.set(path, CHARACTERISTIC_INTERFACE, {"Notifying": Variant("b", notifying)})

    def _acquire_notify(self, dot: EmulatedDot, spec: CharSpec, path: str, msg: Message) -> FdReply:
        """AcquireNotify: one end of a socket pair for the client, notifications on the other.

        The checks and their order are bluetoothd's. The reply is sent (and our copy of the
        client's end closed) by `_send_fds`; `NotifyAcquired` turns true right away.
        """
        if not dot.connected:
            raise DBusFailure(ERROR_FAILED, "Not connected")
        if path in dot.acquired:
            raise DBusFailure(ERROR_NOT_PERMITTED, "Notify acquired")
        if dot.notify_clients.get(path):  # one notify session per characteristic
            raise DBusFailure(ERROR_IN_PROGRESS, "In Progress")
        if "notify" not in spec.flags or dot.acquire_notify in ("refuse", "unexported"):
            raise DBusFailure(ERROR_NOT_SUPPORTED, "Operation is not supported")
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        # Both ends non-blocking, as bluetoothd creates them: a slow client never stalls us.
        ours.setblocking(False)
        theirs.setblocking(False)
        dot.acquired[path] = ours
        if spec.short == 0x2003:
            dot.acquisitions += 1
        # The client closing its end shows as end-of-file on ours (bluetoothd's HUP watch).
        self.loop.add_reader(ours.fileno(), self._acquired_readable, dot, path, ours)
        self.tree.set(path, CHARACTERISTIC_INTERFACE, {"NotifyAcquired": Variant("b", True)})
        log.info("%s: notifications on %s acquired by %s", dot.address, path, msg.sender)
        return FdReply("hq", [0, ATT_MTU], [theirs])

    def _acquired_readable(self, dot: EmulatedDot, path: str, sock: socket.socket) -> None:
        """Our end of an acquired socket is readable: the client hung up (or wrote to it)."""
        try:
            data = sock.recv(512)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if data:
            # bluetoothd would write it to the characteristic without response; the DOT's
            # notify characteristics take no writes: drop it.
            return
        if dot.acquired.get(path) is sock:
            log.info("%s: the client closed its notify socket on %s", dot.address, path)
            self._release_acquired(dot, path)

    def _release_acquired(self, dot: EmulatedDot, path: str, *, announce: bool = True) -> None:
        """Close our end of an acquired socket (the client sees the hang-up) and unlock."""
        sock = dot.acquired.pop(path, None)
        if sock is None:
            return
        self.loop.remove_reader(sock.fileno())
        sock.close()
        if announce:
            self.tree.set(path, CHARACTERISTIC_INTERFACE, {"NotifyAcquired": Variant("b", False)})

    def _notify(self, dot: EmulatedDot, short: int, value: bytes) -> bool:
        """Deliver a notification if a client enabled it (bluetoothd wrote the CCCD): to the
        acquired socket if there is one, else as a `Value` change to StartNotify clients."""
        path = dot.char_paths.get(short)
        if path is None:
            return False
        sock = dot.acquired.get(path)
        if sock is not None:
            return self._write_acquired(dot, path, sock, short, value)
        if not dot.notify_clients.get(path):
            return False
        self.tree.set(path, CHARACTERISTIC_INTERFACE, {"Value": Variant("ay", value)}, always=True)
        return True

    def _write_acquired(
        self, dot: EmulatedDot, path: str, sock: socket.socket, short: int, value: bytes
    ) -> bool:
        """One notification, one packet, never blocking; False when it did not go out."""
        if dot.acquire_notify == "silent":
            if short == 0x2003:
                dot.silenced += 1
            return False
        try:
            sock.send(value, socket.MSG_NOSIGNAL)
        except BlockingIOError:
            # The client is not reading: bluetoothd drops the notification (and logs it).
            if short == 0x2003:
                dot.socket_full += 1
            return False
        except OSError as error:  # EPIPE, ECONNRESET: the client closed its end
            log.info("%s: notify socket on %s: %s", dot.address, path, error)
            self._release_acquired(dot, path)
            return False
        return True

    async def _stream(self, dot: EmulatedDot) -> None:
        """Custom mode 3 at the output rate, on a fixed sample grid from the start command.

        Samples are due at t0 + k/rate; after a stall the backlog goes out at once, as a
        sensor's queued notifications would.
        """
        period = 1.0 / dot.rate_hz
        t0 = self.now()
        k = 0
        while dot.measuring:
            t = t0 + k * period
            delay = t - self.now()
            if delay > 0:
                await asyncio.sleep(delay)
            quat, gyr = dot.motion(t)
            quat = _quat_mul(dot.heading, quat)
            dot.last_quat = quat
            payload = encode_custom_mode_3(dot.clock_us(t), quat, gyr)
            k += 1
            if dot.loss and dot.rng.random() < dot.loss:
                dot.dropped += 1
            elif self._notify(dot, 0x2003, payload):
                dot.sent += 1

    # - control interface -----------------------------------------------------------------------

    def _control_object(self) -> DBusObject:
        obj = DBusObject(CONTROL_PATH, {CONTROL_INTERFACE: {}}, managed=False)
        iface = CONTROL_INTERFACE
        obj.method(iface, "ForceDisconnect", "s", self._control_force_disconnect)
        obj.method(iface, "SetLoss", "sd", self._control_set_loss)
        obj.method(iface, "SetAvailable", "sb", self._control_set_available)
        obj.method(iface, "SetBattery", "syb", self._control_set_battery)
        obj.method(iface, "SetAcquireNotify", "ss", self._control_set_acquire_notify)
        obj.method(
            iface,
            "SentCounts",
            "",
            lambda _m: ("a{si}", [{a: d.sent for a, d in self.dots.items()}]),
        )
        obj.method(
            iface,
            "DroppedCounts",
            "",
            lambda _m: ("a{si}", [{a: d.dropped for a, d in self.dots.items()}]),
        )
        obj.method(iface, "Devices", "", self._control_devices)
        obj.method(iface, "Shutdown", "", self._control_shutdown)
        return obj

    def _dots_for(self, address: str) -> list[EmulatedDot]:
        """The device with that address, or all for an empty address."""
        if not address:
            return list(self.dots.values())
        dot = self.dots.get(address.upper())
        if dot is None:
            raise DBusFailure(ERROR_CONTROL, f"no emulated device {address}")
        return [dot]

    def _control_force_disconnect(self, msg: Message) -> Reply:
        for dot in self._dots_for(msg.body[0]):
            if not dot.connected:
                raise DBusFailure(ERROR_CONTROL, f"{dot.address} is not connected")
            # The link supervision timeout ran out (out of range, battery pulled, …).
            self._drop_connection(dot, "org.bluez.Reason.Timeout", "Connection timeout")
        return NO_REPLY

    def _control_set_loss(self, msg: Message) -> Reply:
        address, fraction = msg.body
        if not 0.0 <= fraction <= 1.0:
            raise DBusFailure(ERROR_CONTROL, f"loss must be within [0, 1], not {fraction}")
        for dot in self._dots_for(address):
            dot.loss = fraction
        return NO_REPLY

    def _control_set_available(self, msg: Message) -> Reply:
        address, available = msg.body
        for dot in self._dots_for(address):
            dot.available = available
            if not available and dot.connected:
                self._drop_connection(dot, "org.bluez.Reason.Timeout", "Connection timeout")
        return NO_REPLY

    def _control_set_battery(self, msg: Message) -> Reply:
        address, level, charging = msg.body
        if level > 100:
            raise DBusFailure(ERROR_CONTROL, f"battery level must be ≤ 100, not {level}")
        for dot in self._dots_for(address):
            changed = (level, charging) != (dot.battery_level, dot.charging)
            dot.battery_level, dot.charging = level, charging
            if changed:
                self._notify(dot, 0x3001, dot.battery())
        return NO_REPLY

    def _control_set_acquire_notify(self, msg: Message) -> Reply:
        address, mode = msg.body
        if mode not in ACQUIRE_NOTIFY_MODES:
            raise DBusFailure(ERROR_CONTROL, f"mode must be one of {ACQUIRE_NOTIFY_MODES}")
        for dot in self._dots_for(address):
            dot.acquire_notify = mode
        return NO_REPLY

    def _control_devices(self, _msg: Message) -> Reply:
        return (
            "a{sa{sv}}",
            [
                {
                    address: {
                        "Connected": Variant("b", dot.connected),
                        "Measuring": Variant("b", dot.measuring),
                        "Notifying": Variant(
                            "b", bool(dot.notify_clients.get(dot.char_paths.get(0x2003, "")))
                        ),
                        "NotifyAcquired": Variant(
                            "b", dot.char_paths.get(0x2003, "") in dot.acquired
                        ),
                        "AcquireNotify": Variant("s", dot.acquire_notify),
                        "Acquisitions": Variant("i", dot.acquisitions),
                        "StartNotifies": Variant("i", dot.start_notifies),
                        "SocketFull": Variant("i", dot.socket_full),
                        "Silenced": Variant("i", dot.silenced),
                        "Synced": Variant("b", dot.sync.synced),
                        "Available": Variant("b", dot.available),
                        "Sent": Variant("i", dot.sent),
                        "Dropped": Variant("i", dot.dropped),
                        "RateHz": Variant("q", dot.rate_hz),
                        "Loss": Variant("d", dot.loss),
                        "Tag": Variant("s", dot.tag),
                    }
                    for address, dot in self.dots.items()
                }
            ],
        )

    def _control_shutdown(self, _msg: Message) -> Reply:
        # Reply first, then stop: the caller gets its answer before the name goes away.
        self.loop.call_soon(self.stopped.set)
        return NO_REPLY


def _option(options: dict[str, Variant], name: str, default: int) -> int:
    """An integer option of a ReadValue/WriteValue options dictionary."""
    value = options.get(name)
    return default if value is None else int(value.value)


# --- running it --------------------------------------------------------------------------------


async def serve(args: argparse.Namespace) -> int:
    """Run the emulator until SIGTERM/SIGINT or Shutdown(); 0 on a clean stop."""
    tags = [t.strip() for t in args.tags.split(",")] if args.tags else []
    if tags and len(tags) != args.devices:
        print(
            f"bluez_emulator: --tags names {len(tags)} devices, not {args.devices}", file=sys.stderr
        )
        return 2
    dots = [
        EmulatedDot(
            index,
            rate_hz=args.rate,
            tag=tags[index - 1] if tags else DEFAULT_NAME,
            name=args.name,
            clock_start_us=args.clock_start,
            loss=args.loss,
            seed=args.seed,
            acquire_notify=args.acquire_notify,
        )
        for index in range(1, args.devices + 1)
    ]
    # Unix fds negotiated: AcquireNotify replies carry a socket.
    bus = MessageBus(bus_address=args.bus, negotiate_unix_fd=True)
    await bus.connect()
    try:
        emulator = BlueZEmulator(
            bus,
            dots,
            connect_delay_s=args.connect_delay,
            advertising_interval_s=args.advertising_interval,
        )
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(signum, emulator.stopped.set)
        try:
            await emulator.start()
        except RuntimeError as error:
            print(f"bluez_emulator: {error}", file=sys.stderr)
            return 1
        print("ready", flush=True)
        await emulator.stopped.wait()
        await emulator.close()
        with contextlib.suppress(Exception):
            await bus.release_name(BLUEZ_SERVICE)
        return 0
    finally:
        bus.disconnect()
        with contextlib.suppress(Exception):
            await bus.wait_for_disconnect()


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m legcap.emulation.bluez",
        description="An emulated BlueZ with Xsens DOT sensors on a (private) D-Bus bus.",
    )
    parser.add_argument("--bus", required=True, help="D-Bus address to serve on (unix:path=…)")
    parser.add_argument("--devices", type=int, default=5, help="number of DOTs (default 5)")
    parser.add_argument(
        "--rate", type=int, default=60, choices=OUTPUT_RATES_HZ, help="output rate, Hz"
    )
    parser.add_argument("--loss", type=float, default=0.0, help="fraction of notifications lost")
    parser.add_argument("--seed", type=int, default=0, help="seed of loss, RSSI and clock starts")
    parser.add_argument("--tags", help="comma-separated device tags (default: 'Xsens DOT')")
    parser.add_argument(
        "--name", default=DEFAULT_NAME, help="advertised name (default 'Xsens DOT')"
    )
    parser.add_argument(
        "--clock-start",
        type=int,
        help="sensor clock at emulator start, µs (default: random per device)",
    )
    parser.add_argument(
        "--acquire-notify",
        default="accept",
        choices=ACQUIRE_NOTIFY_MODES,
        help="how AcquireNotify is answered (default accept, as BlueZ does)",
    )
    parser.add_argument("--connect-delay", type=float, default=0.1, help="seconds per connection")
    parser.add_argument("--advertising-interval", type=float, default=0.1, help="seconds")
    parser.add_argument("-v", "--verbose", action="store_true", help="log to stderr")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    args = _parser().parse_args(argv)
    if not 1 <= args.devices <= 255:
        print("bluez_emulator: --devices must be within 1..255", file=sys.stderr)
        return 2
    if not 0.0 <= args.loss <= 1.0:
        print("bluez_emulator: --loss must be within [0, 1]", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        stream=sys.stderr,
        format="bluez_emulator %(levelname)s %(message)s",
    )
    return asyncio.run(serve(args))


# --- using it from Python ----------------------------------------------------------------------


class EmulatorProcess:
    """The emulator as a child process; a context manager that waits for its "ready" line.

    Its stderr is inherited (pytest shows it with a failing test); its stdout carries only the
    ready line.
    """

    def __init__(
        self,
        bus_address: str,
        devices: int = 5,
        *,
        args: Sequence[str] = (),
        ready_timeout_s: float = 20.0,
    ) -> None:
        self.bus_address = bus_address
        self.devices = devices
        self.addresses = [device_address(k) for k in range(1, devices + 1)]
        self.command = [
            sys.executable,
            "-m",
            "legcap.emulation.bluez",
            "--bus",
            bus_address,
            "--devices",
            str(devices),
            *args,
        ]
        self.ready_timeout_s = ready_timeout_s
        self.process: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> EmulatorProcess:
        self.process = subprocess.Popen(
            self.command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE
        )
        try:
            self._wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def _wait_ready(self) -> None:
        assert self.process is not None and self.process.stdout is not None
        os.set_blocking(self.process.stdout.fileno(), False)
        deadline = time.monotonic() + self.ready_timeout_s
        buffer = b""
        while b"\n" not in buffer:
            if self.process.poll() is not None:
                raise RuntimeError(
                    f"the BlueZ emulator exited with status {self.process.returncode}"
                )
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"the BlueZ emulator was not ready within {self.ready_timeout_s} s"
                )
            chunk = self.process.stdout.read()
            if chunk:
                buffer += chunk
            else:
                time.sleep(0.01)
        if not buffer.startswith(b"ready"):
            raise RuntimeError(f"unexpected output of the BlueZ emulator: {buffer!r}")

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM (then SIGKILL after `timeout_s`), reap; the exit status (0: clean)."""
        if self.process is None:
            return 0
        return stop_process(self.process, timeout_s)


class EmulatorControl:
    """Calls the emulator's control interface (`org.legcap.Emulator1`) over its own bus
    connection; an async context manager."""

    def __init__(self, bus_address: str) -> None:
        self.bus_address = bus_address
        self.bus: MessageBus | None = None

    async def __aenter__(self) -> EmulatorControl:
        self.bus = MessageBus(bus_address=self.bus_address)
        try:
            await self.bus.connect()
        except BaseException:
            self.bus.disconnect()
            raise
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        if self.bus is not None:
            self.bus.disconnect()
            with contextlib.suppress(Exception):
                await self.bus.wait_for_disconnect()
            self.bus = None

    async def call(self, member: str, signature: str = "", body: Sequence[Any] = ()) -> list[Any]:
        """Call a control method; raises RuntimeError with the D-Bus error on failure."""
        assert self.bus is not None, "use EmulatorControl as an async context manager"
        reply = await self.bus.call(
            Message(
                destination=BLUEZ_SERVICE,
                path=CONTROL_PATH,
                interface=CONTROL_INTERFACE,
                member=member,
                signature=signature,
                body=list(body),
            )
        )
        if reply.message_type is MessageType.ERROR:
            raise RuntimeError(f"{member}: {reply.error_name}: {' '.join(map(str, reply.body))}")
        return list(reply.body)

    async def force_disconnect(self, address: str = "") -> None:
        """Drop the link of one connected device (all for "") as a supervision timeout would."""
        await self.call("ForceDisconnect", "s", [address])

    async def set_loss(self, address: str, fraction: float) -> None:
        """Lose this fraction of the measurement notifications of a device ("" for all)."""
        await self.call("SetLoss", "sd", [address, float(fraction)])

    async def set_available(self, address: str, available: bool) -> None:
        """Take a device out of range (drops its link, stops advertising) or back."""
        await self.call("SetAvailable", "sb", [address, available])

    async def set_battery(self, address: str, level: int, charging: bool = False) -> None:
        """Set the battery state (notified on 0x3001 when it changes)."""
        await self.call("SetBattery", "syb", [address, level, charging])

    async def set_acquire_notify(self, address: str, mode: str) -> None:
        """How AcquireNotify is answered for a device ("" for all): one of
        ACQUIRE_NOTIFY_MODES ("unexported" hides NotifyAcquired from the next connection on)."""
        await self.call("SetAcquireNotify", "ss", [address, mode])

    async def sent_counts(self) -> dict[str, int]:
        """Measurement notifications sent per device address."""
        return dict((await self.call("SentCounts"))[0])

    async def dropped_counts(self) -> dict[str, int]:
        """Measurement notifications lost on purpose (SetLoss) per device address."""
        return dict((await self.call("DroppedCounts"))[0])

    async def devices(self) -> dict[str, dict[str, Any]]:
        """Per device: Connected, Measuring, Notifying, NotifyAcquired (the measurement
        characteristic's), AcquireNotify (mode), Acquisitions, StartNotifies (measurement
        sessions opened), SocketFull, Silenced, Available, Sent, Dropped, RateHz, Loss, Tag."""
        raw = (await self.call("Devices"))[0]
        return {a: {k: v.value for k, v in props.items()} for a, props in raw.items()}

    async def shutdown(self) -> None:
        """Stop the emulator (it disconnects everything and exits with status 0)."""
        await self.call("Shutdown")


if __name__ == "__main__":
    sys.exit(main())
