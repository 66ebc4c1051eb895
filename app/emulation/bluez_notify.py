"""How the emulated BlueZ delivers notifications: StartNotify sessions (`Value` PropertiesChanged
signals) and AcquireNotify sockets, as bluetoothd does (src/gatt-client.c).

AcquireNotify hands the client one end of a non-blocking SOCK_SEQPACKET socket pair; each
notification is one packet written to the other end without blocking: a full socket buffer drops
it (counted per device, `socket_full`), a failed write or the client's hang-up releases the
acquisition. While acquired, StartNotify and a second AcquireNotify fail with NotPermitted, the
`Value` property is not updated and `Notifying` stays false; AcquireNotify during another client's
StartNotify session fails with InProgress; StopNotify releases an acquisition. A device's
`acquire_notify` mode can make it misbehave (legcap.emulation.bluez_dot.ACQUIRE_NOTIFY_MODES).
"""

from __future__ import annotations

import asyncio
import logging
import socket

from dbus_fast import Message, Variant

from legcap.emulation.bluez_dot import ATT_MTU, BluezDot, CharSpec
from legcap.emulation.dbus_objects import (
    CHARACTERISTIC_INTERFACE,
    ERROR_FAILED,
    ERROR_IN_PROGRESS,
    ERROR_NOT_PERMITTED,
    ERROR_NOT_SUPPORTED,
    NO_REPLY,
    DBusFailure,
    FdReply,
    ObjectTree,
    Reply,
)

log = logging.getLogger("legcap.bluez_emulator")


class Notifications:
    """The notify sessions of every connected device: who gets which characteristic's values."""

    def __init__(self, tree: ObjectTree) -> None:
        self.tree = tree
        self.loop = asyncio.get_running_loop()

    def enabled(self, dot: BluezDot, path: str) -> bool:
        """Whether a client enabled notifications on the characteristic at `path` (its CCCD)."""
        return bool(dot.notify_clients.get(path)) or path in dot.acquired

    def end(self, dot: BluezDot) -> None:
        """The link dropped: every session of the device ends. bluetoothd closes acquired sockets
        with the characteristics (the client sees the hang-up); the objects go away next, so no
        NotifyAcquired change is signalled."""
        dot.notify_clients.clear()
        for path in list(dot.acquired):
            self.release(dot, path, announce=False)

    def client_gone(self, dot: BluezDot, sender: str) -> None:
        """A client left the bus: its StartNotify sessions on the device end."""
        for char_path, clients in dot.notify_clients.items():
            if sender in clients:
                clients.discard(sender)
                if not clients:
                    self._set_notifying(char_path, False)

    def start_notify(self, dot: BluezDot, spec: CharSpec, path: str, msg: Message) -> Reply:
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

    def stop_notify(self, dot: BluezDot, path: str, msg: Message) -> Reply:
        if path in dot.acquired:
            # bluetoothd closes an acquired socket on StopNotify, whoever calls it.
            self.release(dot, path)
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

    def acquire_notify(self, dot: BluezDot, spec: CharSpec, path: str, msg: Message) -> FdReply:
        """AcquireNotify: one end of a socket pair for the client, notifications on the other.

        The checks and their order are bluetoothd's. The reply is sent (and our copy of the
        client's end closed) by the emulator (`BlueZEmulator._send_fds`); `NotifyAcquired` turns
        true right away.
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

    def _acquired_readable(self, dot: BluezDot, path: str, sock: socket.socket) -> None:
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
            self.release(dot, path)

    def release(self, dot: BluezDot, path: str, *, announce: bool = True) -> None:
        """Close our end of an acquired socket (the client sees the hang-up) and unlock."""
        sock = dot.acquired.pop(path, None)
        if sock is None:
            return
        self.loop.remove_reader(sock.fileno())
        sock.close()
        if announce:
            self.tree.set(path, CHARACTERISTIC_INTERFACE, {"NotifyAcquired": Variant("b", False)})

    def notify(self, dot: BluezDot, short: int, value: bytes) -> bool:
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
        self, dot: BluezDot, path: str, sock: socket.socket, short: int, value: bytes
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
            self.release(dot, path)
            return False
        return True
