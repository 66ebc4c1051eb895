"""The device side of DOT protocol pieces that only the tests need (the emulators do not use them):
how a DOT applies a Device Control write, what it answers on a Measurement Control read, and the
byte layout of a Custom mode 3 notification spelled out as one struct."""

from __future__ import annotations

import dataclasses
import struct

from legcap.ble.configuration import (
    OUTPUT_RATES_HZ,
    TAG_MAX_LENGTH,
    DeviceControl,
    FilterProfile,
    VisitBit,
    check_power_saving,
)
from legcap.ble.gatt import CHARACTERISTIC_SIZES, DEVICE_CONTROL, Buffer, PayloadError, as_bytes
from legcap.ble.measurement import start_measurement, stop_measurement

#: Custom mode 3 on the medium payload: uint32 µs, float32 w,x,y,z, float32 gyr x,y,z, 8 zeros.
CUSTOM_MODE_3_PAYLOAD = struct.Struct("<I4f3f8x")


def encode_measurement_control(measuring: bool, mode: int) -> bytes:
    """The 3-byte value of MEASUREMENT_CONTROL (what a DOT returns on read)."""
    return start_measurement(mode) if measuring else stop_measurement(mode)


def apply_device_control_write(state: DeviceControl, data: Buffer) -> DeviceControl:
    """What a DOT does with a write to DEVICE_CONTROL.

    Fields are taken from the write only where byte 0 flags them; a tag whose length byte is over
    16 is ignored, as the spec says. The returned state has ``identify``/``power_off`` set when
    this write requested them (the caller acts on them). An output rate or filter profile the DOT
    does not know raises ``PayloadError`` (an emulator answers it with a GATT error).
    """
    raw = as_bytes(data)
    size = CHARACTERISTIC_SIZES[DEVICE_CONTROL]
    if len(raw) != size:
        raise PayloadError("bad length", f"device control has {size} bytes, got {len(raw)}")
    visit = VisitBit(raw[0] & 0x3F)
    changes: dict[str, object] = {"visit_index": 0, "identify": False, "power_off": False}
    if VisitBit.IDENTIFY in visit:
        changes["identify"] = bool(raw[1] & 0x01)
    if VisitBit.POWER_OFF in visit:
        changes["power_off"] = bool(raw[2] & 0x01)
        changes["power_on_by_usb"] = bool(raw[2] & 0x02)
    if VisitBit.POWER_SAVING in visit:
        try:
            changes["power_saving_advertising"] = check_power_saving(
                (raw[3], raw[4]), "advertising"
            )
            changes["power_saving_connected"] = check_power_saving((raw[5], raw[6]), "connected")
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
    return dataclasses.replace(state, **changes)  # type: ignore[arg-type]  # keys are fields
