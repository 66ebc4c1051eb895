"""The emulated bluetoothd: the adapter, discovery, the devices and their connections.

`BlueZEmulator` owns `org.bluez` on a bus and exports what bleak reads from a real bluetoothd:
the ObjectManager at `/`, one adapter `/org/bluez/hci0` (org.bluez.Adapter1, powered, role
"central"), and per DOT a device `/org/bluez/hci0/dev_D4_22_CD_00_00_0K` (org.bluez.Device1).
Devices appear when a client starts discovery and advertise (RSSI property changes) while it
lasts. `Connect` sets `Connected`, exports the GATT tree (legcap.emulation.bluez_gatt), then sets
`ServicesResolved`.

What real BlueZ does and this emulator copies because client code can trip over it: a
disconnect (requested, forced, or by the device) sets `ServicesResolved` false, removes the GATT
objects (InterfacesRemoved), emits `Device1.Disconnected` and then `Connected` false; the DOT
stops measuring when the link drops, so a reconnecting client must start it again; notify and
discovery sessions belong to the D-Bus connection that opened them and end when it closes; LE
connection attempts are serialised per adapter; discovery filters are accepted but not applied.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
from collections.abc import Awaitable, Sequence
from typing import Any

from dbus_fast import Message, MessageFlag, MessageType, Variant
from dbus_fast.aio import MessageBus
from dbus_fast.constants import NameFlag, RequestNameReply

from legcap.ble.gatt import MANUFACTURER_ID, dot_uuid
from legcap.emulation.bluez_control import ControlInterface
from legcap.emulation.bluez_dot import GATT_TABLE, BluezDot
from legcap.emulation.bluez_gatt import GattServer
from legcap.emulation.bluez_notify import Notifications
from legcap.emulation.dbus_objects import (
    ADAPTER_ADDRESS,
    ADAPTER_INTERFACE,
    ADAPTER_PATH,
    BLUEZ_SERVICE,
    DEVICE_INTERFACE,
    ERROR_DOES_NOT_EXIST,
    ERROR_FAILED,
    ERROR_IN_PROGRESS,
    ERROR_INVALID_ARGUMENTS,
    ERROR_NOT_CONNECTED,
    NO_REPLY,
    DBusFailure,
    DBusObject,
    FdReply,
    ObjectTree,
    Reply,
    Setter,
)

log = logging.getLogger("legcap.bluez_emulator")

DISCOVERY_FILTER_KEYS = (
    "UUIDs",
    "RSSI",
    "Pathloss",
    "Transport",
    "DuplicateData",
    "Discoverable",
    "Pattern",
)

# No response from an absent device: BlueZ gives up on an LE connection after a while.
UNREACHABLE_CONNECT_S = 2.0


class BlueZEmulator:
    """The emulated bluetoothd: adapter, devices, GATT, notifications, control interface."""

    def __init__(
        self,
        bus: MessageBus,
        dots: Sequence[BluezDot],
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
        self.notifications = Notifications(self.tree)
        self.gatt = GattServer(
            self.tree,
            self.notifications,
            now=self.now,
            spawn=self._spawn,
            drop_connection=self._drop_connection,
        )
        self.control = ControlInterface(
            self.dots,
            notify=self.notifications.notify,
            drop_connection=self._drop_connection,
            stopped=self.stopped,
        )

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
        self.tree.add(self.control.object())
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
            self.notifications.client_gone(dot, sender)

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
    def _manufacturer_data(dot: BluezDot) -> Variant:
        # The payload after the company id is not documented; the address is a stand-in.
        payload = bytes(int(part, 16) for part in reversed(dot.address.split(":")))
        return Variant("a{qv}", {MANUFACTURER_ID: Variant("ay", payload)})

    def _device_object(self, dot: BluezDot) -> DBusObject:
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

    async def _connect(self, dot: BluezDot) -> Reply:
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
                self.gatt.export(dot)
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

    async def _disconnect(self, dot: BluezDot) -> Reply:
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

    def _pair(self, dot: BluezDot) -> Reply:
        # The DOT needs no pairing; accept it like a Just Works pairing.
        self.tree.set(
            dot.path, DEVICE_INTERFACE, {"Paired": Variant("b", True), "Bonded": Variant("b", True)}
        )
        return NO_REPLY

    def _drop_connection(self, dot: BluezDot, reason: str, message: str) -> None:
        """The link is gone: what bluetoothd signals, in its order; the DOT stops measuring."""
        dot.connected = False
        self.gatt.end_link(dot)
        self.tree.set(dot.path, DEVICE_INTERFACE, {"ServicesResolved": Variant("b", False)})
        self.gatt.remove_objects(dot)
        self.tree.signal(dot.path, DEVICE_INTERFACE, "Disconnected", "ss", [reason, message])
        self.tree.set(dot.path, DEVICE_INTERFACE, {"Connected": Variant("b", False)})
        log.info("%s disconnected (%s)", dot.address, message)

    def _finish_sync(self, dot: BluezDot) -> None:
        """On the connect after a StartSync: the root's clock, if the sensors agreed on it."""
        root = self.dots.get(dot.sync.root or "")
        if dot.sync.on_connect(self.now(), None if root is None else root.clock_start_us):
            dot.clock_start_us = root.clock_start_us  # type: ignore[union-attr]
