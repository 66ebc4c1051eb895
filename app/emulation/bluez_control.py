"""The emulated BlueZ's control interface for tests and fault injection, both ends:
`org.legcap.Emulator1` at `/org/legcap/emulator` (not listed by the ObjectManager), served by
`ControlInterface` inside the emulator and called from Python with `EmulatorControl`.

Methods: ForceDisconnect, SetLoss, SetAvailable, SetBattery, SetAcquireNotify, SentCounts,
DroppedCounts, Devices, Shutdown.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from dbus_fast import Message, MessageType, Variant
from dbus_fast.aio import MessageBus

from legcap.emulation.bluez_dot import ACQUIRE_NOTIFY_MODES, BluezDot, DropConnection
from legcap.emulation.dbus_objects import (
    BLUEZ_SERVICE,
    CONTROL_INTERFACE,
    CONTROL_PATH,
    ERROR_CONTROL,
    NO_REPLY,
    DBusFailure,
    DBusObject,
    Reply,
)


class ControlInterface:
    """The emulator's side of `org.legcap.Emulator1`, on its devices (by address).

    `notify` sends a notification of a device (False when no client enabled it),
    `drop_connection` ends a link (device, BlueZ's reason, message), and setting `stopped` stops
    the emulator.
    """

    def __init__(
        self,
        dots: Mapping[str, BluezDot],
        *,
        notify: Callable[[BluezDot, int, bytes], bool],
        drop_connection: DropConnection,
        stopped: asyncio.Event,
    ) -> None:
        self.dots = dots
        self._notify = notify
        self._drop_connection = drop_connection
        self.stopped = stopped

    def object(self) -> DBusObject:
        """The control object (not listed by the ObjectManager)."""
        obj = DBusObject(CONTROL_PATH, {CONTROL_INTERFACE: {}}, managed=False)
        iface = CONTROL_INTERFACE
        obj.method(iface, "ForceDisconnect", "s", self._force_disconnect)
        obj.method(iface, "SetLoss", "sd", self._set_loss)
        obj.method(iface, "SetAvailable", "sb", self._set_available)
        obj.method(iface, "SetBattery", "syb", self._set_battery)
        obj.method(iface, "SetAcquireNotify", "ss", self._set_acquire_notify)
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
        obj.method(iface, "Devices", "", self._devices)
        obj.method(iface, "Shutdown", "", self._shutdown)
        return obj

    def _dots_for(self, address: str) -> list[BluezDot]:
        """The device with that address, or all for an empty address."""
        if not address:
            return list(self.dots.values())
        dot = self.dots.get(address.upper())
        if dot is None:
            raise DBusFailure(ERROR_CONTROL, f"no emulated device {address}")
        return [dot]

    def _force_disconnect(self, msg: Message) -> Reply:
        for dot in self._dots_for(msg.body[0]):
            if not dot.connected:
                raise DBusFailure(ERROR_CONTROL, f"{dot.address} is not connected")
            # The link supervision timeout ran out (out of range, battery pulled, …).
            self._drop_connection(dot, "org.bluez.Reason.Timeout", "Connection timeout")
        return NO_REPLY

    def _set_loss(self, msg: Message) -> Reply:
        address, fraction = msg.body
        if not 0.0 <= fraction <= 1.0:
            raise DBusFailure(ERROR_CONTROL, f"loss must be within [0, 1], not {fraction}")
        for dot in self._dots_for(address):
            dot.loss = fraction
        return NO_REPLY

    def _set_available(self, msg: Message) -> Reply:
        address, available = msg.body
        for dot in self._dots_for(address):
            dot.available = available
            if not available and dot.connected:
                self._drop_connection(dot, "org.bluez.Reason.Timeout", "Connection timeout")
        return NO_REPLY

    def _set_battery(self, msg: Message) -> Reply:
        address, level, charging = msg.body
        if level > 100:
            raise DBusFailure(ERROR_CONTROL, f"battery level must be ≤ 100, not {level}")
        for dot in self._dots_for(address):
            changed = (level, charging) != (dot.battery_level, dot.charging)
            dot.battery_level, dot.charging = level, charging
            if changed:
                self._notify(dot, 0x3001, dot.battery())
        return NO_REPLY

    def _set_acquire_notify(self, msg: Message) -> Reply:
        address, mode = msg.body
        if mode not in ACQUIRE_NOTIFY_MODES:
            raise DBusFailure(ERROR_CONTROL, f"mode must be one of {ACQUIRE_NOTIFY_MODES}")
        for dot in self._dots_for(address):
            dot.acquire_notify = mode
        return NO_REPLY

    def _devices(self, _msg: Message) -> Reply:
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

    def _shutdown(self, _msg: Message) -> Reply:
        # Reply first, then stop: the caller gets its answer before the name goes away.
        asyncio.get_running_loop().call_soon(self.stopped.set)
        return NO_REPLY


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
                await self.bus.wait_for_disconnect()  # type: ignore[no-untyped-call]  # dbus-fast leaves it unannotated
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
