"""The DOT's GATT table, advertisement and addresses, and what every codec of legcap.ble shares.

The Xsens/Movella DOT BLE protocol is written as pure functions, bytes in, typed values out (and
back), one module per part of it: this one (UUIDs, scanning, MAC addresses, ``PayloadError``),
``legcap.ble.measurement`` (the measurement service), ``legcap.ble.configuration`` (device info,
control and report, battery) and ``legcap.ble.messages`` (the message service's sync). Nothing
there touches a radio, a socket or a file, so the live acquisition and the emulated DOTs share one
implementation of every byte layout, and all of it is tested without hardware. References in
brackets (§2.5, S1 …) point into ``docs/dot_protocol.md``.

Conventions of these modules:

* every multi-byte field is little-endian (S1 §1.3);
* malformed data from a device raises ``PayloadError`` (a ``ValueError``) whose ``reason`` is a
  short, stable category suitable as a counter key; a wrong argument from our own code raises a
  plain ``ValueError`` or ``TypeError``.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from types import MappingProxyType

Buffer = bytes | bytearray | memoryview


class PayloadError(ValueError):
    """Bytes from (or meant for) a DOT that do not fit the protocol.

    ``reason`` is a short fixed phrase ("too short", "bad checksum", …) so that rejections can be
    counted per reason; ``detail`` says what exactly was wrong, for the log.
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


def as_bytes(data: object, what: str = "data") -> bytes:
    """``data`` (bytes, bytearray or memoryview) as bytes; TypeError for anything else."""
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
    b = as_bytes(address, "address")
    if len(b) != 6:
        raise ValueError(f"a MAC address has 6 bytes, got {len(b)}")
    return ":".join(f"{x:02X}" for x in b)
