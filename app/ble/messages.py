"""The DOT's message service (0x7000): message frames and the synchronisation messages.
Pure: bytes in, typed values out (see legcap.ble.gatt).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from legcap.ble.gatt import Buffer, PayloadError, as_bytes, format_mac, parse_mac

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
    return -sum(as_bytes(frame_without_checksum)) & 0xFF


def build_message(mid: int, rid: int, payload: Buffer = b"") -> bytes:
    """``MID LEN RID PAYLOAD CHECKSUM`` with LEN = 1 + len(payload) (RID counts as data)."""
    body = as_bytes(payload, "payload")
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
    raw = as_bytes(data)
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
