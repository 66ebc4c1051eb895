"""The emulated BlueZ's DOT: its identity, state and faults (`BluezDot`), its GATT table and its
motion (`SyntheticMotion`, or any `Motion`).

Values read from the DOT are built with legcap.ble, the modules the acquisition parses them with.
"""

from __future__ import annotations

import asyncio
import math
import random
import socket
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, TextIO

from legcap import quaternion
from legcap.ble import configuration, measurement
from legcap.ble.measurement import HeadingStatus, PayloadMode
from legcap.emulation.dbus_objects import ADAPTER_PATH
from legcap.emulation.dots import DotSync, Radio

DEFAULT_NAME = "Xsens DOT"  # advertised name of firmware ≤ 2.4.0
ADDRESS_PREFIX = "D4:22:CD:00:00"
# bluetoothd ≥ 5.62 exports the negotiated ATT MTU; the DOT's is not documented, 247 is the
# common BLE 4.2+ value and large enough for the 63-byte long payload.
ATT_MTU = 247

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
        return tuple(quaternion.multiply(self.base, r)), gyr


def heading_cancel(q: Sequence[float]) -> tuple[float, float, float, float]:
    """The rotation about the navigation z-axis that takes the heading (yaw) of `q` to zero."""
    w, x, y, z = q
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return (math.cos(-yaw / 2), 0.0, 0.0, math.sin(-yaw / 2))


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


class BluezDot:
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
        self.payload_mode: int = PayloadMode.CUSTOM_MODE_3
        self.heading: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self.heading_status = HeadingStatus.NONE
        self.heading_reset_ok = False  # the last heading command succeeded (0x2007)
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
        self.radio: Radio | None = None  # connection-event delivery (else each when taken)
        # With connection events: one line per delivered measurement (address, host monotonic
        # time it was taken, s, its quaternion's float32 bytes in hex), to check placement.
        self.truth: TextIO | None = None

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
        """Battery 0x3001 (2 bytes): level %, charging."""
        return configuration.encode_battery(self.battery_level, self.charging)

    def measurement_control(self) -> bytes:
        """Measurement control 0x2001 (3 bytes) as read back; the mode byte as written, also one
        the DOT does not know."""
        return bytes((1, int(self.measuring), self.payload_mode))

    def orientation_reset_control(self) -> bytes:
        """Orientation reset control 0x2006 (2 bytes): the heading state."""
        return measurement.encode_orientation_reset_control(self.heading_status)

    def orientation_reset_status(self) -> bytes:
        """Orientation reset status 0x2007 (1 byte): whether the last heading command worked."""
        return measurement.encode_orientation_reset_status(self.heading_reset_ok)


#: Ends a device's link: (device, BlueZ's reason, message), as bluetoothd signals it.
DropConnection = Callable[[BluezDot, str, str], None]
