"""The DOT's measurement service (0x2000): payload modes and their notifications, measurement
control, orientation (heading) reset. Pure: bytes in, typed values out (see legcap.ble.gatt).

Conventions of this module:

* timestamps are the sensor's uint32 microsecond clock as sent (wraps at 2³²; unwrapping is the
  aligner's job, see ``legcap.stream.ClockUnwrapper``);
* quaternions are (w, x, y, z); Euler angles, angular velocity in degrees (per second) as the DOT
  sends them, accelerations in m/s², velocity increments in m/s, magnetic field in the DOT's
  arbitrary units (int16 / 4096, 1 a.u. ≈ 40 µT);
* ``status`` is the **BLE uint16 bitmask** of S1 §3.5.1 (0x0001 = clipped acc x … 0x0200 = new
  magnetometer sample), not the logging-file convention shifted by 8 bits; see ``StatusFlag`` and
  ``status_to_logging_file``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from types import MappingProxyType

from legcap.ble.gatt import (
    CHARACTERISTIC_SIZES,
    LONG_PAYLOAD,
    MEDIUM_PAYLOAD,
    SHORT_PAYLOAD,
    Buffer,
    PayloadError,
    as_bytes,
)

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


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
    raw = as_bytes(data)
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
    raw = as_bytes(data)
    if len(raw) != 3:
        raise PayloadError("bad length", f"measurement control has 3 bytes, got {len(raw)}")
    if raw[0] != _MEASUREMENT_TYPE:
        raise PayloadError("bad type", f"measurement control type {raw[0]} (only 1 is valid)")
    if raw[1] not in (0, 1):
        raise PayloadError("bad action", f"measurement control action {raw[1]} (0 stop, 1 start)")
    return MeasurementControl(measuring=raw[1] == 1, mode=raw[2])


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
    raw = as_bytes(data)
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
    raw = as_bytes(data)
    if len(raw) != 1 or raw[0] not in (0, 1):
        raise PayloadError("bad value", f"orientation reset status {raw.hex()} (00 or 01)")
    return raw[0] == 1


def encode_orientation_reset_status(success: bool) -> bytes:
    """The 1-byte value of ORIENTATION_RESET_STATUS (for an emulated DOT)."""
    return b"\x01" if success else b"\x00"
