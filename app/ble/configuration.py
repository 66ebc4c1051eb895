"""The DOT's configuration service (0x1000: device info, device control, device report) and its
battery service (0x3000). Pure: bytes in, typed values out (see legcap.ble.gatt).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import operator
import struct
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag

from legcap.ble.gatt import Buffer, PayloadError, as_bytes, format_mac, parse_mac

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
    raw = as_bytes(data)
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
OUTPUT_RATES_HZ: tuple[int, ...] = (1, 4, 10, 12, 15, 20, 30, 60, 120)  # ascending
STREAMING_RATES_HZ: tuple[int, ...] = tuple(r for r in OUTPUT_RATES_HZ if r != 120)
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
    raw = as_bytes(data)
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
            f"output rate {rate!r} Hz is not one of the DOT's rates {list(OUTPUT_RATES_HZ)}"
        )
    if rate == 120 and not recording:
        raise ValueError(
            "output rate 120 Hz is only for on-sensor recording; real-time streaming supports "
            f"{list(STREAMING_RATES_HZ)} Hz"
        )
    return int(rate)


def check_power_saving(value: tuple[int, int], name: str) -> tuple[int, int]:
    """A power-saving timeout (minutes 0–30, seconds 0–60) as ints; ValueError outside."""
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
    adv = check_power_saving(control.power_saving_advertising, "power_saving_advertising")
    con = check_power_saving(control.power_saving_connected, "power_saving_connected")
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
    raw = as_bytes(current, "current")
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
            buf[3:5] = bytes(
                check_power_saving(power_saving_advertising, "power_saving_advertising")
            )
        if power_saving_connected is not None:
            buf[5:7] = bytes(check_power_saving(power_saving_connected, "power_saving_connected"))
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
    raw = as_bytes(data)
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
    raw = as_bytes(data)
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
