"""The Xsens/Movella DOT BLE protocol as pure functions: bytes in, typed values out, and back.

Nothing here touches a radio, a socket or a file, so the live acquisition and the emulated DOTs
share one implementation of every byte layout, and all of it is tested without hardware.
References in brackets (§2.5, S1 …) point into ``docs/dot_protocol.md``.

Conventions of this module:

* every multi-byte field is little-endian (S1 §1.3);
* timestamps are the sensor's uint32 microsecond clock as sent (wraps at 2³²; unwrapping is the
  aligner's job, see ``legcap.alignment.ClockUnwrapper``);
* quaternions are (w, x, y, z); Euler angles, angular velocity in degrees (per second) as the DOT
  sends them, accelerations in m/s², velocity increments in m/s, magnetic field in the DOT's
  arbitrary units (int16 / 4096, 1 a.u. ≈ 40 µT);
* ``status`` is the **BLE uint16 bitmask** of S1 §3.5.1 (0x0001 = clipped acc x … 0x0200 = new
  magnetometer sample), not the logging-file convention shifted by 8 bits; see ``StatusFlag`` and
  ``status_to_logging_file``;
* malformed data from a device raises ``PayloadError`` (a ``ValueError``) whose ``reason`` is a
  short, stable category suitable as a counter key; a wrong argument from our own code raises a
  plain ``ValueError`` or ``TypeError``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import operator
import re
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from types import MappingProxyType

Buffer = bytes | bytearray | memoryview
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class PayloadError(ValueError):
    """Bytes from (or meant for) a DOT that do not fit the protocol.

    ``reason`` is a short fixed phrase ("too short", "bad checksum", …) so that rejections can be
    counted per reason; ``detail`` says what exactly was wrong, for the log.
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


def _as_bytes(data: object, what: str = "data") -> bytes:
    # bytes(5) would silently make five zero bytes, so check the type before converting.
    if not isinstance(data, bytes | bytearray | memoryview):
        raise TypeError(f"{what} must be bytes, bytearray or memoryview, not {type(data).__name__}")
    return bytes(data)


# -- UUIDs and scanning (§1) -----------------------------------------------------------------


def dot_uuid(short: int) -> str:
    """The full lower-case 128-bit UUID of the DOT service/characteristic ``0xXXXX``.

    All DOT UUIDs are ``1517xxxx-4947-11e9-8646-d663bd873d93`` with only ``xxxx`` varying.
    """
    if not isinstance(short, int) or not 0 <= short <= 0xFFFF:
        raise ValueError(f"short UUID must be an int in 0..0xFFFF, got {short!r}")
    return f"1517{short:04x}-4947-11e9-8646-d663bd873d93"


CONFIGURATION_SERVICE = dot_uuid(0x1000)
DEVICE_INFO = dot_uuid(0x1001)  # 34 B, read
DEVICE_CONTROL = dot_uuid(0x1002)  # 32 B, read/write
DEVICE_REPORT = dot_uuid(0x1004)  # 36 B, notify
MEASUREMENT_SERVICE = dot_uuid(0x2000)
MEASUREMENT_CONTROL = dot_uuid(0x2001)  # 3 B, read/write
LONG_PAYLOAD = dot_uuid(0x2002)  # 63 B, notify
MEDIUM_PAYLOAD = dot_uuid(0x2003)  # 40 B, notify
SHORT_PAYLOAD = dot_uuid(0x2004)  # 20 B, notify
MAGNETIC_FIELD_MAPPER = dot_uuid(0x2005)  # not public
ORIENTATION_RESET_CONTROL = dot_uuid(0x2006)  # 2 B, read/write
ORIENTATION_RESET_STATUS = dot_uuid(0x2007)  # 1 B, read
ORIENTATION_RESET_DATA = dot_uuid(0x2008)  # not public
BATTERY_SERVICE = dot_uuid(0x3000)
BATTERY = dot_uuid(0x3001)  # 2 B, read/notify
DFU_SERVICE = dot_uuid(0x4000)  # not for public use
MESSAGE_SERVICE = dot_uuid(0x7000)
MESSAGE_CONTROL = dot_uuid(0x7001)  # ≤ 160 B, write
MESSAGE_ACK = dot_uuid(0x7002)  # ≤ 160 B, read
MESSAGE_NOTIFICATION = dot_uuid(0x7003)  # ≤ 160 B, notify

#: Byte length of each fixed-size characteristic.
CHARACTERISTIC_SIZES: Mapping[str, int] = MappingProxyType(
    {
        DEVICE_INFO: 34,
        DEVICE_CONTROL: 32,
        DEVICE_REPORT: 36,
        MEASUREMENT_CONTROL: 3,
        LONG_PAYLOAD: 63,
        MEDIUM_PAYLOAD: 40,
        SHORT_PAYLOAD: 20,
        ORIENTATION_RESET_CONTROL: 2,
        ORIENTATION_RESET_STATUS: 1,
        BATTERY: 2,
        MESSAGE_CONTROL: 160,
        MESSAGE_ACK: 160,
        MESSAGE_NOTIFICATION: 160,
    }
)

#: Bluetooth SIG company identifier of Xsens/Movella Technologies B.V. (0x0886).
MANUFACTURER_ID = 2182

_DOT_NAMES = ("xsens dot", "movella dot")


def is_dot_advertisement(name: str | None, manufacturer_ids: Iterable[int]) -> bool:
    """Whether an advertisement comes from a DOT.

    True when the advertised name contains "Xsens DOT" (firmware ≤ 2.4) or "Movella DOT" (newer),
    in any case, or the manufacturer data carries company id 2182. The MAC address is deliberately
    not used: units exist with D4:22:CD and D4:CA:6E prefixes, and macOS hides MACs altogether.
    """
    if name and any(n in name.lower() for n in _DOT_NAMES):
        return True
    return MANUFACTURER_ID in set(manufacturer_ids)


_MAC = re.compile(r"^[0-9A-Fa-f]{2}([:-]?)(?:[0-9A-Fa-f]{2}\1){4}[0-9A-Fa-f]{2}$")


def parse_mac(text: str) -> bytes:
    """``"D4:22:CD:AA:BB:CC"`` (``:``/``-``/no separator) → the 6 bytes in display order."""
    if not isinstance(text, str) or not _MAC.match(text.strip()):
        raise ValueError(
            f"not a MAC address: {text!r} (expected six hex bytes like D4:22:CD:00:4D:93; on macOS "
            "the OS address is a UUID, so read the MAC from Device Info instead)"
        )
    return bytes.fromhex(re.sub(r"[:-]", "", text.strip()))


def format_mac(address: Buffer) -> str:
    """6 bytes in display order → ``"D4:22:CD:AA:BB:CC"`` (upper case)."""
    b = _as_bytes(address, "address")
    if len(b) != 6:
        raise ValueError(f"a MAC address has 6 bytes, got {len(b)}")
    return ":".join(f"{x:02X}" for x in b)


# -- Measurement: payload modes and layouts (§2.2–2.4) ----------------------------------------


class PayloadMode(IntEnum):
    """Payload mode ids as written to byte 2 of Measurement Control (= the PC SDK enum values)."""

    HIGH_FIDELITY_WITH_MAG = 1
    EXTENDED_QUATERNION = 2
    COMPLETE_QUATERNION = 3
    ORIENTATION_EULER = 4
    ORIENTATION_QUATERNION = 5
    FREE_ACCELERATION = 6
    EXTENDED_EULER = 7
    COMPLETE_EULER = 16
    HIGH_FIDELITY = 17
    DELTA_QUANTITIES_WITH_MAG = 18
    DELTA_QUANTITIES = 19
    RATE_QUANTITIES_WITH_MAG = 20
    RATE_QUANTITIES = 21
    CUSTOM_MODE_1 = 22
    CUSTOM_MODE_2 = 23
    CUSTOM_MODE_3 = 24
    CUSTOM_MODE_4 = 25
    CUSTOM_MODE_5 = 26


class StatusFlag(IntFlag):
    """Bits of the BLE ``status`` uint16 (S1 §3.5.1), as exposed by ``MeasurementSample.status``."""

    CLIP_ACC_X = 0x0001
    CLIP_ACC_Y = 0x0002
    CLIP_ACC_Z = 0x0004
    CLIP_GYR_X = 0x0008
    CLIP_GYR_Y = 0x0010
    CLIP_GYR_Z = 0x0020
    CLIP_MAG_X = 0x0040
    CLIP_MAG_Y = 0x0080
    CLIP_MAG_Z = 0x0100
    MAG_IS_NEW = 0x0200  # always set at 60 Hz: the magnetometer is sampled at 60 Hz


def status_to_logging_file(status: int) -> int:
    """BLE status bits → the logging-file convention (User Manual §4.2.6: clip flags << 8).

    The logging files have no "magnetometer is new" flag, so bit 0x0200 is dropped, exactly as
    the official Xsens server does (``(status & 0x1FF) << 8``).
    """
    return (int(status) & 0x1FF) << 8


#: struct code of each sample field (without the leading timestamp "I").
_FIELD_FORMATS: Mapping[str, str] = MappingProxyType(
    {
        "quat": "4f",
        "euler_deg": "3f",
        "free_acc": "3f",
        "acc": "3f",
        "gyr_deg_s": "3f",
        "mag": "3h",  # int16 fixed point 4.12
        "dq": "4f",
        "dv": "3f",
        "status": "H",
        "clip_acc": "B",
        "clip_gyr": "B",
    }
)
_FIELD_COUNTS = {name: int(fmt[:-1] or 1) for name, fmt in _FIELD_FORMATS.items()}
_MAG_SCALE = 4096.0  # 2**12: magnetic field is int16 with 12 fractional bits


@dataclass(frozen=True)
class PayloadLayout:
    """Where a payload mode is notified and what its data bytes hold.

    ``data_size`` counts the meaningful bytes (timestamp included); the notification is the whole
    characteristic (``characteristic_size`` = 20/40/63) with the rest zero.
    """

    mode: PayloadMode
    characteristic: str  # SHORT_PAYLOAD, MEDIUM_PAYLOAD or LONG_PAYLOAD
    data_size: int
    fields: tuple[str, ...]  # after the uint32 timestamp, in byte order

    @property
    def characteristic_size(self) -> int:
        return CHARACTERISTIC_SIZES[self.characteristic]

    @property
    def struct_format(self) -> str:
        """The ``struct`` format of the data bytes, e.g. ``"<I4f3f"`` for custom mode 3."""
        return "<I" + "".join(_FIELD_FORMATS[f] for f in self.fields)


def _layout(mode: PayloadMode, char: str, size: int, *fields: str) -> PayloadLayout:
    return PayloadLayout(mode, char, size, fields)


_M = PayloadMode
_HEALTH = ("status", "clip_acc", "clip_gyr")  # the Extended modes' trailer
#: Every payload mode with a public layout (§2.2): characteristic, data size, fields.
PAYLOAD_LAYOUTS: Mapping[PayloadMode, PayloadLayout] = MappingProxyType(
    {
        layout.mode: layout
        for layout in (
            _layout(_M.EXTENDED_QUATERNION, MEDIUM_PAYLOAD, 36, "quat", "free_acc", *_HEALTH),
            _layout(_M.COMPLETE_QUATERNION, MEDIUM_PAYLOAD, 32, "quat", "free_acc"),
            _layout(_M.ORIENTATION_EULER, SHORT_PAYLOAD, 16, "euler_deg"),
            _layout(_M.ORIENTATION_QUATERNION, SHORT_PAYLOAD, 20, "quat"),
            _layout(_M.FREE_ACCELERATION, SHORT_PAYLOAD, 16, "free_acc"),
            _layout(_M.EXTENDED_EULER, MEDIUM_PAYLOAD, 32, "euler_deg", "free_acc", *_HEALTH),
            _layout(_M.COMPLETE_EULER, MEDIUM_PAYLOAD, 28, "euler_deg", "free_acc"),
            _layout(_M.DELTA_QUANTITIES_WITH_MAG, MEDIUM_PAYLOAD, 38, "dq", "dv", "mag"),
            _layout(_M.DELTA_QUANTITIES, MEDIUM_PAYLOAD, 32, "dq", "dv"),
            _layout(_M.RATE_QUANTITIES_WITH_MAG, MEDIUM_PAYLOAD, 34, "acc", "gyr_deg_s", "mag"),
            _layout(_M.RATE_QUANTITIES, MEDIUM_PAYLOAD, 28, "acc", "gyr_deg_s"),
            _layout(_M.CUSTOM_MODE_1, MEDIUM_PAYLOAD, 40, "euler_deg", "free_acc", "gyr_deg_s"),
            _layout(_M.CUSTOM_MODE_2, MEDIUM_PAYLOAD, 34, "euler_deg", "free_acc", "mag"),
            _layout(_M.CUSTOM_MODE_3, MEDIUM_PAYLOAD, 32, "quat", "gyr_deg_s"),
            _layout(_M.CUSTOM_MODE_5, LONG_PAYLOAD, 44, "quat", "acc", "gyr_deg_s"),
        )
    }
)

#: Modes whose bytes only the Movella SDK can decode: (characteristic, data size).
SDK_ONLY_PAYLOADS: Mapping[PayloadMode, tuple[str, int]] = MappingProxyType(
    {
        _M.HIGH_FIDELITY_WITH_MAG: (MEDIUM_PAYLOAD, 35),
        _M.HIGH_FIDELITY: (MEDIUM_PAYLOAD, 29),
        _M.CUSTOM_MODE_4: (LONG_PAYLOAD, 51),
    }
)

_STRUCTS = {mode: struct.Struct(L.struct_format) for mode, L in PAYLOAD_LAYOUTS.items()}


def payload_characteristic(mode: int) -> str:
    """The notify characteristic (UUID) on which ``mode`` is streamed, for every mode."""
    mode = PayloadMode(mode)
    if mode in PAYLOAD_LAYOUTS:
        return PAYLOAD_LAYOUTS[mode].characteristic
    return SDK_ONLY_PAYLOADS[mode][0]


def _public_layout(mode: int) -> PayloadLayout:
    mode = PayloadMode(mode)  # ValueError for an id the DOT does not know
    if mode not in PAYLOAD_LAYOUTS:
        raise ValueError(f"payload mode {mode.name} ({mode.value}) has no public layout (SDK only)")
    return PAYLOAD_LAYOUTS[mode]


@dataclass(frozen=True)
class MeasurementSample:
    """One decoded measurement notification; fields the payload mode lacks are ``None``.

    Units: ``timestamp_us`` µs (sensor clock, uint32, wraps at 2³²); ``quat``/``dq`` (w, x, y, z);
    ``euler_deg`` (roll, pitch, yaw) degrees, ZYX; ``free_acc`` m/s² in the earth frame without
    gravity; ``acc`` m/s² sensor frame; ``gyr_deg_s`` deg/s sensor frame; ``mag`` a.u.; ``dv`` m/s;
    ``status`` BLE uint16 bits (``StatusFlag``); ``clip_acc``/``clip_gyr`` clipped-sample counts.
    """

    timestamp_us: int
    quat: Quat | None = None
    euler_deg: Vec3 | None = None
    free_acc: Vec3 | None = None
    acc: Vec3 | None = None
    gyr_deg_s: Vec3 | None = None
    mag: Vec3 | None = None
    dq: Quat | None = None
    dv: Vec3 | None = None
    status: int | None = None
    clip_acc: int | None = None
    clip_gyr: int | None = None

    @property
    def gyr_rad_s(self) -> Vec3 | None:
        """Angular velocity in rad/s (the unit used inside the code), or None."""
        if self.gyr_deg_s is None:
            return None
        x, y, z = (math.radians(v) for v in self.gyr_deg_s)
        return (x, y, z)


def _check_notification(data: bytes, layout: PayloadLayout) -> None:
    name = layout.mode.name
    if len(data) < layout.data_size:
        raise PayloadError("too short", f"{len(data)} < {layout.data_size} bytes for {name}")
    if len(data) > layout.characteristic_size:
        raise PayloadError(
            "too long", f"{len(data)} > {layout.characteristic_size} bytes for {name}"
        )
    # The DOT zeroes unused bytes (S1 §3.2–3.4); anything else there means another mode's data
    # (e.g. custom mode 1 arriving while we expect custom mode 3) or corruption.
    if any(data[layout.data_size :]):
        raise PayloadError(
            "non-zero padding", f"bytes {layout.data_size}..{len(data) - 1} of {name}"
        )


def parse_measurement(mode: int, data: Buffer) -> MeasurementSample:
    """Decode one notification of ``mode`` (any mode with a public layout).

    ``data`` may be the data bytes alone or the zero-padded characteristic (20/40/63 bytes).
    Raises ``PayloadError`` for a notification that is too short, longer than its characteristic,
    or has non-zero padding; ``ValueError`` for an SDK-only or unknown mode; ``TypeError`` when
    ``data`` is not a bytes-like object.
    """
    layout = _public_layout(mode)
    raw = _as_bytes(data)
    _check_notification(raw, layout)
    values = _STRUCTS[layout.mode].unpack_from(raw)
    out: dict[str, object] = {"timestamp_us": values[0]}
    i = 1
    for name in layout.fields:
        n = _FIELD_COUNTS[name]
        chunk = values[i : i + n]
        i += n
        if name == "mag":
            out[name] = tuple(v / _MAG_SCALE for v in chunk)
        elif n == 1:
            out[name] = chunk[0]
        else:
            out[name] = chunk
    return MeasurementSample(**out)  # type: ignore[arg-type]


def _vector(value: object, n: int, name: str) -> tuple[float, ...]:
    try:
        items = tuple(float(v) for v in value)  # type: ignore[attr-defined]
    except TypeError:
        raise ValueError(f"{name} must be a sequence of {n} numbers, got {value!r}") from None
    if len(items) != n:
        raise ValueError(f"{name} must have {n} components, got {len(items)}")
    return items


def encode_measurement(mode: int, sample: MeasurementSample) -> bytes:
    """The zero-padded notification a DOT would send for ``sample`` in ``mode``.

    Every field of the mode must be present in ``sample``; fields the mode lacks are ignored.
    The timestamp is taken modulo 2³² (the sensor clock wraps); the magnetic field is rounded to
    the nearest 1/4096 a.u. Values are stored as float32, so they round-trip to float32 precision.
    """
    layout = _public_layout(mode)
    values: list[float | int] = [int(sample.timestamp_us) % 2**32]
    for name in layout.fields:
        value = getattr(sample, name)
        if value is None:
            raise ValueError(f"{layout.mode.name} needs {name}, which the sample lacks")
        n = _FIELD_COUNTS[name]
        if name == "mag":
            try:
                scaled = [round(v * _MAG_SCALE) for v in _vector(value, n, name)]
            except (OverflowError, ValueError):  # inf or NaN has no fixed-point form
                scaled = [2**15]
            if not all(-32768 <= s <= 32767 for s in scaled):
                raise ValueError(f"mag {value!r} outside the int16/4096 range (±8 a.u.)")
            values += scaled
        elif n == 1:
            values.append(int(value))
        else:
            values += _vector(value, n, name)
    try:
        data = _STRUCTS[layout.mode].pack(*values)
    except (struct.error, OverflowError) as e:  # status outside uint16, a float over float32
        raise ValueError(f"cannot encode {layout.mode.name}: {e}") from None
    return data.ljust(layout.characteristic_size, b"\x00")


def encode_custom_mode_3(
    timestamp_us: int, quat: Sequence[float], gyr_deg_s: Sequence[float]
) -> bytes:
    """The 40-byte medium-payload notification of custom mode 3 (quaternion + gyroscope).

    ``timestamp_us`` µs (taken modulo 2³²), ``quat`` (w, x, y, z), ``gyr_deg_s`` deg/s, sensor
    frame; bytes 32–39 are zero.
    """
    q = _vector(quat, 4, "quat")
    g = _vector(gyr_deg_s, 3, "gyr_deg_s")
    sample = MeasurementSample(timestamp_us, quat=q, gyr_deg_s=g)  # type: ignore[arg-type]
    return encode_measurement(PayloadMode.CUSTOM_MODE_3, sample)


# -- Measurement control 0x2001 and orientation reset 0x2006/0x2007 (§2.1, §2.6) --------------

_MEASUREMENT_TYPE = 1  # byte 0: the only valid type


def start_measurement(mode: int) -> bytes:
    """Write to MEASUREMENT_CONTROL to start streaming ``mode``: ``01 01 <mode>``.

    Enable notifications on ``payload_characteristic(mode)`` before writing this (spec order).
    """
    return bytes((_MEASUREMENT_TYPE, 1, PayloadMode(mode)))


def stop_measurement(mode: int = PayloadMode.CUSTOM_MODE_3) -> bytes:
    """Write to MEASUREMENT_CONTROL to stop: ``01 00 <mode>`` (the device ignores the mode byte)."""
    return bytes((_MEASUREMENT_TYPE, 0, PayloadMode(mode)))


@dataclass(frozen=True)
class MeasurementControl:
    """MEASUREMENT_CONTROL as read (or as written by a client, for an emulated DOT)."""

    measuring: bool
    mode: int  # a PayloadMode value; kept as int so a newer firmware's mode still parses


def parse_measurement_control(data: Buffer) -> MeasurementControl:
    """Decode the 3 bytes of MEASUREMENT_CONTROL (type 1, action 0 stop / 1 start, mode)."""
    raw = _as_bytes(data)
    if len(raw) != 3:
        raise PayloadError("bad length", f"measurement control has 3 bytes, got {len(raw)}")
    if raw[0] != _MEASUREMENT_TYPE:
        raise PayloadError("bad type", f"measurement control type {raw[0]} (only 1 is valid)")
    if raw[1] not in (0, 1):
        raise PayloadError("bad action", f"measurement control action {raw[1]} (0 stop, 1 start)")
    return MeasurementControl(measuring=raw[1] == 1, mode=raw[2])


def encode_measurement_control(measuring: bool, mode: int) -> bytes:
    """The 3-byte value of MEASUREMENT_CONTROL (what an emulated DOT returns on read)."""
    return start_measurement(mode) if measuring else stop_measurement(mode)


class HeadingStatus(IntEnum):
    """Values of ORIENTATION_RESET_CONTROL (uint16): written as commands, read back as state."""

    HEADING = 1  # write: reset heading now; read: a heading reset is applied
    DEFAULT_ALIGNMENT = 7  # write: revert to the default heading; read: default alignment
    NONE = 8  # read only: no reset since boot


def heading_reset() -> bytes:
    """Write to ORIENTATION_RESET_CONTROL, while measuring, to zero the heading: ``01 00``.

    A reset must be reverted (``heading_revert``) before the next reset is accepted.
    """
    return struct.pack("<H", HeadingStatus.HEADING)


def heading_revert() -> bytes:
    """Write to ORIENTATION_RESET_CONTROL to revert the heading to its default: ``07 00``."""
    return struct.pack("<H", HeadingStatus.DEFAULT_ALIGNMENT)


def parse_orientation_reset_control(data: Buffer) -> HeadingStatus:
    """Decode ORIENTATION_RESET_CONTROL (2 bytes, uint16): the heading state or a written command."""
    raw = _as_bytes(data)
    if len(raw) != 2:
        raise PayloadError("bad length", f"orientation reset control has 2 bytes, got {len(raw)}")
    (value,) = struct.unpack("<H", raw)
    try:
        return HeadingStatus(value)
    except ValueError:
        raise PayloadError("bad value", f"heading status {value} (1, 7 or 8)") from None


def encode_orientation_reset_control(status: HeadingStatus) -> bytes:
    """The 2-byte value of ORIENTATION_RESET_CONTROL (for an emulated DOT)."""
    return struct.pack("<H", HeadingStatus(status))


def parse_orientation_reset_status(data: Buffer) -> bool:
    """Decode ORIENTATION_RESET_STATUS (1 byte): whether the last reset succeeded."""
    raw = _as_bytes(data)
    if len(raw) != 1 or raw[0] not in (0, 1):
        raise PayloadError("bad value", f"orientation reset status {raw.hex()} (00 or 01)")
    return raw[0] == 1


def encode_orientation_reset_status(success: bool) -> bytes:
    """The 1-byte value of ORIENTATION_RESET_STATUS (for an emulated DOT)."""
    return b"\x01" if success else b"\x00"


# -- Device Info 0x1001 (§3.1) ----------------------------------------------------------------

_DEVICE_INFO = struct.Struct("<6s3BH5BIQ6s")  # 34 bytes
_PRODUCT_CODES = {"XS-T01": 1, "XS-T02": 2}


@dataclass(frozen=True)
class DeviceInfo:
    """DEVICE_INFO: identity and firmware of a DOT.

    ``build`` is (year, month, day, hour, minute, second) as stored, whether or not it is a valid
    date; ``build_datetime`` is the same as a naive ``datetime``, or None when it is not valid.
    """

    mac: str  # "D4:22:CD:00:4D:93" (display order)
    firmware: str  # "major.minor.revision", e.g. "2.4.0"
    build: tuple[int, int, int, int, int, int]
    softdevice_version: int
    serial_number: int
    product_code: str  # "XS-T01" = DOT v1, "XS-T02" = DOT v2

    @property
    def firmware_tuple(self) -> tuple[int, int, int]:
        """(major, minor, revision), for comparisons such as ``>= (1, 4, 0)`` (sync needs 1.4)."""
        major, minor, revision = (int(v) for v in self.firmware.split("."))
        return major, minor, revision

    @property
    def build_datetime(self) -> _dt.datetime | None:
        try:
            return _dt.datetime(*self.build)
        except ValueError:
            return None

    @property
    def hardware_version(self) -> int | None:
        """1 or 2 from the product code, None for a code this module does not know."""
        return _PRODUCT_CODES.get(self.product_code)


def parse_device_info(data: Buffer) -> DeviceInfo:
    """Decode the 34 bytes of DEVICE_INFO (the MAC is stored little-endian, i.e. reversed)."""
    raw = _as_bytes(data)
    if len(raw) != _DEVICE_INFO.size:
        raise PayloadError(
            "bad length", f"device info has {_DEVICE_INFO.size} bytes, got {len(raw)}"
        )
    mac, fw0, fw1, fw2, year, mo, d, h, mi, s, sd, serial, code = _DEVICE_INFO.unpack(raw)
    return DeviceInfo(
        mac=format_mac(mac[::-1]),
        firmware=f"{fw0}.{fw1}.{fw2}",
        build=(year, mo, d, h, mi, s),
        softdevice_version=sd,
        serial_number=serial,
        product_code=code.rstrip(b"\x00").decode("ascii", errors="replace"),
    )


def encode_device_info(
    address: str,
    *,
    firmware: str | tuple[int, int, int] = "2.4.0",
    build: _dt.datetime | tuple[int, int, int, int, int, int] = (2021, 10, 28, 12, 0, 0),
    softdevice_version: int = 0,
    serial_number: int = 0,
    product_code: str = "XS-T02",
) -> bytes:
    """The 34-byte DEVICE_INFO value of an (emulated) DOT with MAC ``address`` (display order)."""
    if isinstance(firmware, str):
        parts = firmware.split(".")
        if len(parts) != 3 or not all(p.isdigit() for p in parts):
            raise ValueError(f"firmware must look like '2.4.0', got {firmware!r}")
        firmware = (int(parts[0]), int(parts[1]), int(parts[2]))
    if isinstance(build, _dt.datetime):
        build = (build.year, build.month, build.day, build.hour, build.minute, build.second)
    code = product_code.encode("ascii")
    if len(code) > 6:
        raise ValueError(f"product code has at most 6 ASCII characters, got {product_code!r}")
    try:
        return _DEVICE_INFO.pack(
            parse_mac(address)[::-1], *firmware, *build, softdevice_version, serial_number, code
        )
    except struct.error as e:
        raise ValueError(f"cannot encode device info: {e}") from None


# -- Device Control 0x1002 (§3.2) -------------------------------------------------------------


class VisitBit(IntFlag):
    """Byte 0 of DEVICE_CONTROL: which fields of a write the DOT applies."""

    IDENTIFY = 0x01
    POWER_OFF = 0x02
    POWER_SAVING = 0x04
    TAG = 0x08
    OUTPUT_RATE = 0x10
    FILTER_PROFILE = 0x20


class FilterProfile(IntEnum):
    GENERAL = 0  # default
    DYNAMIC = 1


#: Output rates the DOT accepts (Hz); 120 Hz only for on-sensor recording, not for streaming.
OUTPUT_RATES_HZ = frozenset({1, 4, 10, 12, 15, 20, 30, 60, 120})
STREAMING_RATES_HZ = OUTPUT_RATES_HZ - {120}
TAG_MAX_LENGTH = 16
_TAG_FORBIDDEN = set("/\\:,")  # they break the file names and CSV headers the tag ends up in
_DEVICE_CONTROL = struct.Struct("<8B16sHB5s")  # 32 bytes


@dataclass(frozen=True)
class DeviceControl:
    """DEVICE_CONTROL, decoded. The defaults are a DOT's factory settings.

    ``power_saving_advertising``/``power_saving_connected`` are (minutes 0–30, seconds 0–60) of
    idle time before the DOT powers down while advertising (default 10 min) or connected (30 min).
    ``identify`` and ``power_off`` are actions carried by a write, normally False on read.
    """

    visit_index: int = 0
    identify: bool = False
    power_off: bool = False
    power_on_by_usb: bool = False  # DOT v2 only
    power_saving_advertising: tuple[int, int] = (10, 0)
    power_saving_connected: tuple[int, int] = (30, 0)
    tag: str = "Movella DOT"
    output_rate_hz: int = 60
    filter_profile: int = FilterProfile.GENERAL
    reserved: bytes = field(default=bytes(5), repr=False)


def parse_device_control(data: Buffer) -> DeviceControl:
    """Decode the 32 bytes of DEVICE_CONTROL.

    The tag is bytes 8–23 up to the first NUL (as the Xsens reader and node-movella-dot read it);
    the tag-length byte 7 only matters for writes.
    """
    raw = _as_bytes(data)
    if len(raw) != _DEVICE_CONTROL.size:
        raise PayloadError(
            "bad length", f"device control has {_DEVICE_CONTROL.size} bytes, got {len(raw)}"
        )
    visit, ident, power, adv_m, adv_s, con_m, con_s, _tag_len, tag, rate, profile, reserved = (
        _DEVICE_CONTROL.unpack(raw)
    )
    return DeviceControl(
        visit_index=visit,
        identify=bool(ident & 0x01),
        power_off=bool(power & 0x01),
        power_on_by_usb=bool(power & 0x02),
        power_saving_advertising=(adv_m, adv_s),
        power_saving_connected=(con_m, con_s),
        tag=tag.split(b"\x00", 1)[0].decode("utf-8", errors="replace"),
        output_rate_hz=rate,
        filter_profile=profile,
        reserved=reserved,
    )


def _tag_bytes(tag: str) -> bytes:
    if not isinstance(tag, str):
        raise TypeError(f"tag must be a str, not {type(tag).__name__}")
    try:
        raw = tag.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError(f"tag must be ASCII, got {tag!r}") from None
    if len(raw) > TAG_MAX_LENGTH:
        raise ValueError(f"tag has at most {TAG_MAX_LENGTH} characters, got {len(raw)}: {tag!r}")
    if bad := sorted(_TAG_FORBIDDEN & set(tag)):
        raise ValueError(f"tag must not contain {' '.join(bad)}: {tag!r}")
    if "\x00" in tag:
        raise ValueError(f"tag must not contain NUL: {tag!r}")
    return raw


def _check_output_rate(rate: int, recording: bool) -> int:
    try:
        # operator.index accepts ints (numpy's too) but not 59.9 or "60"; bool is no rate either
        valid = not isinstance(rate, bool) and operator.index(rate) in OUTPUT_RATES_HZ
    except TypeError:
        valid = False
    if not valid:
        raise ValueError(
            f"output rate {rate!r} Hz is not one of the DOT's rates {sorted(OUTPUT_RATES_HZ)}"
        )
    if rate == 120 and not recording:
        raise ValueError(
            "output rate 120 Hz is only for on-sensor recording; real-time streaming supports "
            f"{sorted(STREAMING_RATES_HZ)} Hz"
        )
    return int(rate)


def _check_timeout(value: tuple[int, int], name: str) -> tuple[int, int]:
    minutes, seconds = value
    if not (0 <= minutes <= 30 and 0 <= seconds <= 60):
        raise ValueError(f"{name} must be (minutes 0–30, seconds 0–60), got {value!r}")
    return int(minutes), int(seconds)


def encode_device_control(control: DeviceControl | None = None, **changes: object) -> bytes:
    """The 32-byte DEVICE_CONTROL value of ``control`` (default: factory settings) with the
    ``DeviceControl`` fields in ``changes`` replaced, e.g. ``encode_device_control(tag="pelvis")``.

    This is what an emulated DOT returns on read; the tag length byte 7 is set from the tag.
    """
    control = dataclasses.replace(control or DeviceControl(), **changes)  # type: ignore[arg-type]
    tag = _tag_bytes(control.tag)
    adv = _check_timeout(control.power_saving_advertising, "power_saving_advertising")
    con = _check_timeout(control.power_saving_connected, "power_saving_connected")
    rate = _check_output_rate(control.output_rate_hz, recording=True)
    power = (0x01 if control.power_off else 0) | (0x02 if control.power_on_by_usb else 0)
    try:
        return _DEVICE_CONTROL.pack(
            control.visit_index,
            0x01 if control.identify else 0,
            power,
            *adv,
            *con,
            len(tag),
            tag,
            rate,
            control.filter_profile,
            bytes(control.reserved).ljust(5, b"\x00")[:5],
        )
    except struct.error as e:
        raise ValueError(f"cannot encode device control: {e}") from None


def device_control_write(
    current: Buffer,
    *,
    output_rate_hz: int | None = None,
    identify: bool = False,
    power_off: bool = False,
    tag: str | None = None,
    filter_profile: int | None = None,
    power_saving_advertising: tuple[int, int] | None = None,
    power_saving_connected: tuple[int, int] | None = None,
    recording: bool = False,
) -> bytes:
    """The 32 bytes to write to DEVICE_CONTROL, read-modify-write from its ``current`` value.

    Only the requested fields change, and byte 0 flags exactly those (0x10 output rate, 0x08 tag,
    0x01 identify, 0x02 power off, 0x04 power-saving timeouts, 0x20 filter profile) so the DOT
    leaves the rest alone. ``output_rate_hz`` must be one of 1, 4, 10, 12, 15, 20, 30, 60 Hz, or
    120 Hz with ``recording=True`` (real-time streaming cannot run at 120 Hz). Output rate and
    filter profile cannot change while measuring or synced: write them before.
    """
    raw = _as_bytes(current, "current")
    if len(raw) != _DEVICE_CONTROL.size:
        raise PayloadError(
            "bad length", f"device control has {_DEVICE_CONTROL.size} bytes, got {len(raw)}"
        )
    buf = bytearray(raw)
    visit = VisitBit(0)
    if identify:
        visit |= VisitBit.IDENTIFY
        buf[1] = 0x01
    if power_off:
        visit |= VisitBit.POWER_OFF
        buf[2] |= 0x01
    if power_saving_advertising is not None or power_saving_connected is not None:
        visit |= VisitBit.POWER_SAVING
        if power_saving_advertising is not None:
            buf[3:5] = bytes(_check_timeout(power_saving_advertising, "power_saving_advertising"))
        if power_saving_connected is not None:
            buf[5:7] = bytes(_check_timeout(power_saving_connected, "power_saving_connected"))
    if tag is not None:
        visit |= VisitBit.TAG
        t = _tag_bytes(tag)
        buf[7] = len(t)
        buf[8:24] = t.ljust(TAG_MAX_LENGTH, b"\x00")
    if output_rate_hz is not None:
        visit |= VisitBit.OUTPUT_RATE
        buf[24:26] = struct.pack("<H", _check_output_rate(output_rate_hz, recording))
    if filter_profile is not None:
        visit |= VisitBit.FILTER_PROFILE
        if filter_profile not in set(FilterProfile) or isinstance(filter_profile, bool):
            raise ValueError(
                f"filter profile must be 0 (General) or 1 (Dynamic), got {filter_profile!r}"
            )
        buf[26] = int(filter_profile)
    if not visit:
        raise ValueError("device_control_write: nothing to change")
    buf[0] = visit
    return bytes(buf)


def apply_device_control_write(state: DeviceControl, data: Buffer) -> DeviceControl:
    """What a DOT does with a write to DEVICE_CONTROL (for an emulated DOT).

    Fields are taken from the write only where byte 0 flags them; a tag whose length byte is over
    16 is ignored, as the spec says. The returned state has ``identify``/``power_off`` set when
    this write requested them (the caller acts on them). An output rate or filter profile the DOT
    does not know raises ``PayloadError`` (an emulator answers it with a GATT error).
    """
    raw = _as_bytes(data)
    if len(raw) != _DEVICE_CONTROL.size:
        raise PayloadError(
            "bad length", f"device control has {_DEVICE_CONTROL.size} bytes, got {len(raw)}"
        )
    visit = VisitBit(raw[0] & 0x3F)
    changes: dict[str, object] = {"visit_index": 0, "identify": False, "power_off": False}
    if VisitBit.IDENTIFY in visit:
        changes["identify"] = bool(raw[1] & 0x01)
    if VisitBit.POWER_OFF in visit:
        changes["power_off"] = bool(raw[2] & 0x01)
        changes["power_on_by_usb"] = bool(raw[2] & 0x02)
    if VisitBit.POWER_SAVING in visit:
        try:
            changes["power_saving_advertising"] = _check_timeout((raw[3], raw[4]), "advertising")
            changes["power_saving_connected"] = _check_timeout((raw[5], raw[6]), "connected")
        except ValueError as e:
            raise PayloadError("bad timeout", str(e)) from None
    if VisitBit.TAG in visit and raw[7] <= TAG_MAX_LENGTH:
        changes["tag"] = raw[8 : 8 + raw[7]].decode("ascii", errors="replace")
    if VisitBit.OUTPUT_RATE in visit:
        (rate,) = struct.unpack_from("<H", raw, 24)
        if rate not in OUTPUT_RATES_HZ:
            raise PayloadError("bad output rate", f"{rate} Hz")
        changes["output_rate_hz"] = rate
    if VisitBit.FILTER_PROFILE in visit:
        if raw[26] not in set(FilterProfile):
            raise PayloadError("bad filter profile", f"{raw[26]}")
        changes["filter_profile"] = raw[26]
    return _replace(state, changes)


def _replace(state: DeviceControl, changes: Mapping[str, object]) -> DeviceControl:
    return dataclasses.replace(state, **changes)  # type: ignore[arg-type]


# -- Device Report 0x1004 (§3.3) --------------------------------------------------------------


class DeviceReportType(IntEnum):
    POWER_OFF = 1  # button > 3 s, power-off command, or battery < 2 %
    POWER_SAVING = 4
    BUTTON_SINGLE = 5
    BUTTON_DOUBLE = 6
    BUTTON_TRIPLE = 7


@dataclass(frozen=True)
class DeviceReport:
    """A DEVICE_REPORT notification: its type and, for button events, the local clock in ms."""

    kind: int  # a DeviceReportType value (kept int: other values exist in older firmware)
    timestamp_ms: int | None = None  # local clock, not the sync clock


DEVICE_REPORT_SIZE = 36


def parse_device_report(data: Buffer) -> DeviceReport:
    """Decode DEVICE_REPORT: byte 0 type; byte 1 timestamp length (4 or 8), then the uint ms.

    A report without a valid timestamp-length byte (power off, power saving) has no timestamp.
    """
    raw = _as_bytes(data)
    if not 1 <= len(raw) <= DEVICE_REPORT_SIZE:
        raise PayloadError("bad length", f"device report has 1..36 bytes, got {len(raw)}")
    stamp = None
    if len(raw) >= 2 and raw[1] in (4, 8) and len(raw) >= 2 + raw[1]:
        stamp = int.from_bytes(raw[2 : 2 + raw[1]], "little")
    return DeviceReport(kind=raw[0], timestamp_ms=stamp)


def encode_device_report(kind: int, timestamp_ms: int | None = None) -> bytes:
    """The 36-byte DEVICE_REPORT notification (uint32 ms timestamp, taken modulo 2³²)."""
    body = bytes((int(kind),))
    if timestamp_ms is not None:
        body += b"\x04" + struct.pack("<I", int(timestamp_ms) % 2**32)
    return body.ljust(DEVICE_REPORT_SIZE, b"\x00")


# -- Battery 0x3001 (§3.4) --------------------------------------------------------------------


@dataclass(frozen=True)
class Battery:
    level_percent: int  # 0..100
    charging: bool


def parse_battery(data: Buffer) -> Battery:
    """Decode BATTERY: byte 0 level in %, byte 1 charging (0/1)."""
    raw = _as_bytes(data)
    if len(raw) != 2:
        raise PayloadError("bad length", f"battery has 2 bytes, got {len(raw)}")
    if raw[0] > 100:
        raise PayloadError("bad value", f"battery level {raw[0]} %")
    if raw[1] not in (0, 1):
        raise PayloadError("bad value", f"charging flag {raw[1]}")
    return Battery(level_percent=raw[0], charging=raw[1] == 1)


def encode_battery(level: int, charging: bool) -> bytes:
    """The 2-byte BATTERY value."""
    if not 0 <= level <= 100:
        raise ValueError(f"battery level must be 0..100 %, got {level!r}")
    return bytes((int(level), 1 if charging else 0))


# -- Message service 0x7001/0x7002/0x7003 (§3.5) ----------------------------------------------

MID_RECORDING = 0x01
MID_SYNC = 0x02
MID_CONFIGURATION = 0x03
MESSAGE_MAX_SIZE = 160  # the characteristic: MID + LEN + 157 data bytes + checksum
_MESSAGE_MAX_LEN = 157


@dataclass(frozen=True)
class Message:
    """A message-service frame: message id, the first data byte (the message's own id: ReID,
    SyID …) and the rest of the data."""

    mid: int
    rid: int
    payload: bytes = b""


def message_checksum(frame_without_checksum: Buffer) -> int:
    """The byte that makes the sum of all bytes of the frame 0 modulo 256."""
    return -sum(_as_bytes(frame_without_checksum)) & 0xFF


def build_message(mid: int, rid: int, payload: Buffer = b"") -> bytes:
    """``MID LEN RID PAYLOAD CHECKSUM`` with LEN = 1 + len(payload) (RID counts as data)."""
    body = _as_bytes(payload, "payload")
    if not (0 <= mid <= 0xFF and 0 <= rid <= 0xFF):
        raise ValueError(f"mid and rid are bytes, got {mid!r}, {rid!r}")
    if 1 + len(body) > _MESSAGE_MAX_LEN:
        raise ValueError(f"message data has at most {_MESSAGE_MAX_LEN} bytes, got {1 + len(body)}")
    frame = bytes((mid, 1 + len(body), rid)) + body
    return frame + bytes((message_checksum(frame),))


def parse_message(data: Buffer) -> Message:
    """Decode a frame; trailing zero bytes (the 160-byte acknowledge characteristic) are allowed.

    Raises ``PayloadError`` for a frame too short for its LEN, a LEN of 0 or over 157, non-zero
    bytes after the checksum, or a wrong checksum.
    """
    raw = _as_bytes(data)
    if len(raw) > MESSAGE_MAX_SIZE:
        raise PayloadError("too long", f"{len(raw)} > {MESSAGE_MAX_SIZE} bytes")
    if len(raw) < 4:
        raise PayloadError("too short", f"a message has at least 4 bytes, got {len(raw)}")
    n = raw[1]
    if not 1 <= n <= _MESSAGE_MAX_LEN:
        raise PayloadError("bad length", f"LEN byte {n} (1..{_MESSAGE_MAX_LEN})")
    end = 2 + n + 1
    if len(raw) < end:
        raise PayloadError("too short", f"LEN {n} needs {end} bytes, got {len(raw)}")
    if any(raw[end:]):
        raise PayloadError("non-zero padding", f"bytes after the checksum at {end - 1}")
    if sum(raw[:end]) & 0xFF:
        raise PayloadError(
            "bad checksum",
            f"got {raw[end - 1]:02X}, expected {message_checksum(raw[: end - 1]):02X}",
        )
    return Message(mid=raw[0], rid=raw[2], payload=raw[3 : end - 1])


class SyncId(IntEnum):
    """The SyID (first data byte) of synchronisation messages (MID 0x02)."""

    START_SYNC = 0x01
    STOP_SYNC = 0x02
    ACK = 0x03  # reply to StartSync (Rev E of the spec said 0x01; corrected in Rev F)
    GET_SYNC_STATUS = 0x08
    STOP_SYNC_RESULT = 0x50
    SYNC_STATUS = 0x51


class SyncResult(IntEnum):
    """Result byte of the StartSync acknowledgement."""

    SUCCESS = 0x00
    NOT_ENOUGH_SAMPLES = 0x05
    SKEW_TOO_LARGE = 0x07
    START_TIMING_ERROR = 0x08
    UNSTARTED = 0x09


SYNC_STATE_SYNCED = 0x04
SYNC_STATE_UNSYNCED = 0x09


def start_sync(root_mac: str) -> bytes:
    """StartSync with ``root_mac`` (display order, e.g. "D4:22:CD:AA:BB:CC"), written to
    MESSAGE_CONTROL of every sensor including the root. The MAC goes little-endian: reversed."""
    return build_message(MID_SYNC, SyncId.START_SYNC, parse_mac(root_mac)[::-1])


def stop_sync() -> bytes:
    """StopSync: ``02 01 02 FB``."""
    return build_message(MID_SYNC, SyncId.STOP_SYNC)


def get_sync_status() -> bytes:
    """GetSyncStatus: ``02 01 08 F5``."""
    return build_message(MID_SYNC, SyncId.GET_SYNC_STATUS)


def parse_start_sync(data: Buffer) -> str:
    """The root MAC (display order) of a StartSync frame (what an emulated DOT receives)."""
    m = parse_message(data)
    if m.mid != MID_SYNC or m.rid != SyncId.START_SYNC or len(m.payload) != 6:
        raise PayloadError("not start sync", f"mid {m.mid:02X} rid {m.rid:02X} {m.payload.hex()}")
    return format_mac(m.payload[::-1])


@dataclass(frozen=True)
class SyncReply:
    """A synchronisation reply: the StartSync ACK, the StopSync result, or the sync status."""

    rid: SyncId
    code: int

    @property
    def succeeded(self) -> bool:
        """ACK: sync succeeded; StopSyncResult: stop succeeded; SyncStatus: the sensor is synced."""
        if self.rid == SyncId.SYNC_STATUS:
            return self.code == SYNC_STATE_SYNCED
        return self.code == 0

    @property
    def synced(self) -> bool | None:
        """For a SyncStatus reply whether the sensor is synced; None for other replies."""
        return self.code == SYNC_STATE_SYNCED if self.rid == SyncId.SYNC_STATUS else None

    @property
    def result(self) -> SyncResult | int | None:
        """For the StartSync ACK the result (a ``SyncResult`` where known); None otherwise."""
        if self.rid != SyncId.ACK:
            return None
        try:
            return SyncResult(self.code)
        except ValueError:
            return self.code


_SYNC_REPLIES = (SyncId.ACK, SyncId.STOP_SYNC_RESULT, SyncId.SYNC_STATUS)


def parse_sync_reply(data: Buffer) -> SyncReply:
    """Decode a sync reply frame read from MESSAGE_ACK (or notified on MESSAGE_NOTIFICATION).

    ``02 02 03 00 F9`` → ACK success; ``02 02 51 04 A7`` → synced; ``02 02 50 00 AC`` → stopped.
    """
    m = parse_message(data)
    if m.mid != MID_SYNC or m.rid not in _SYNC_REPLIES or len(m.payload) != 1:
        raise PayloadError(
            "not a sync reply", f"mid {m.mid:02X} rid {m.rid:02X} data {m.payload.hex()}"
        )
    return SyncReply(rid=SyncId(m.rid), code=m.payload[0])


def parse_sync_status(data: Buffer) -> bool:
    """Whether a SyncStatus reply (``02 02 51 xx``) says synced (0x04) or un-synced (0x09)."""
    reply = parse_sync_reply(data)
    if reply.rid != SyncId.SYNC_STATUS:
        raise PayloadError("not a sync status", f"rid {reply.rid:02X}")
    if reply.code not in (SYNC_STATE_SYNCED, SYNC_STATE_UNSYNCED):
        raise PayloadError("bad value", f"sync state {reply.code:02X} (04 or 09)")
    return reply.code == SYNC_STATE_SYNCED


def encode_sync_ack(result: int = SyncResult.SUCCESS) -> bytes:
    """StartSync acknowledgement: ``02 02 03 <result> <checksum>`` (for an emulated DOT)."""
    return build_message(MID_SYNC, SyncId.ACK, bytes((int(result),)))


def encode_sync_status(synced: bool) -> bytes:
    """SyncStatus reply: ``02 02 51 04 A7`` (synced) / ``02 02 51 09 A2`` (un-synced)."""
    code = SYNC_STATE_SYNCED if synced else SYNC_STATE_UNSYNCED
    return build_message(MID_SYNC, SyncId.SYNC_STATUS, bytes((code,)))


def encode_stop_sync_result(success: bool = True) -> bytes:
    """StopSyncResult: ``02 02 50 00 AC`` (success) / ``02 02 50 01 AB``."""
    return build_message(MID_SYNC, SyncId.STOP_SYNC_RESULT, b"\x00" if success else b"\x01")
