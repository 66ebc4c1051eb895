"""D-Bus for the emulated BlueZ: the names bluetoothd uses, its errors, and the object tree.

`ObjectTree` serves the emulator's objects from a raw dbus-fast message handler (properties per
interface, methods, writable properties) and emits the ObjectManager and Properties signals the
way bluetoothd does; `DBusObject` is one object in it.
"""

from __future__ import annotations

import inspect
import socket
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from dbus_fast import Message, MessageFlag, Variant
from dbus_fast.aio import MessageBus

BLUEZ_SERVICE = "org.bluez"
OBJECT_MANAGER = "org.freedesktop.DBus.ObjectManager"
PROPERTIES = "org.freedesktop.DBus.Properties"
INTROSPECTABLE = "org.freedesktop.DBus.Introspectable"
ADAPTER_INTERFACE = "org.bluez.Adapter1"
DEVICE_INTERFACE = "org.bluez.Device1"
SERVICE_INTERFACE = "org.bluez.GattService1"
CHARACTERISTIC_INTERFACE = "org.bluez.GattCharacteristic1"
DESCRIPTOR_INTERFACE = "org.bluez.GattDescriptor1"
CONTROL_INTERFACE = "org.legcap.Emulator1"

ADAPTER_PATH = "/org/bluez/hci0"
CONTROL_PATH = "/org/legcap/emulator"
ADAPTER_ADDRESS = "00:1A:7D:DA:71:13"

ERROR_FAILED = "org.bluez.Error.Failed"
ERROR_IN_PROGRESS = "org.bluez.Error.InProgress"
ERROR_INVALID_ARGUMENTS = "org.bluez.Error.InvalidArguments"
ERROR_NOT_CONNECTED = "org.bluez.Error.NotConnected"
ERROR_NOT_PERMITTED = "org.bluez.Error.NotPermitted"
ERROR_NOT_SUPPORTED = "org.bluez.Error.NotSupported"
ERROR_DOES_NOT_EXIST = "org.bluez.Error.DoesNotExist"
ERROR_UNKNOWN_OBJECT = "org.freedesktop.DBus.Error.UnknownObject"
ERROR_UNKNOWN_METHOD = "org.freedesktop.DBus.Error.UnknownMethod"
ERROR_UNKNOWN_PROPERTY = "org.freedesktop.DBus.Error.UnknownProperty"
ERROR_PROPERTY_READ_ONLY = "org.freedesktop.DBus.Error.PropertyReadOnly"
ERROR_DBUS_INVALID_ARGS = "org.freedesktop.DBus.Error.InvalidArgs"
ERROR_CONTROL = "org.legcap.Error.Failed"


class DBusFailure(Exception):
    """A method call fails with this D-Bus error name and text."""

    def __init__(self, name: str, text: str) -> None:
        super().__init__(f"{name}: {text}")
        self.name, self.text = name, text


def att_error(code: int) -> DBusFailure:
    """How bluetoothd reports an ATT error response from the device (bleak parses the code)."""
    return DBusFailure(ERROR_FAILED, f"Operation failed with ATT error: 0x{code:02x}")


Reply = tuple[str, list[Any]]  # out signature and body


@dataclass(frozen=True)
class FdReply:
    """A method return that carries file descriptors (D-Bus type `h`: the body holds each one's
    index into `fds`). The emulator sends it, then closes its copies of `fds`: the receiver
    owns the ones it got."""

    signature: str
    body: list[Any]
    fds: list[socket.socket]


Handler = Callable[[Message], Reply | FdReply | Awaitable[Reply]]
Setter = Callable[[Variant], None]
NO_REPLY: Reply = ("", [])


@dataclass
class DBusObject:
    """One exported object: properties per interface, methods and writable properties."""

    path: str
    properties: dict[str, dict[str, Variant]]
    methods: dict[tuple[str, str], tuple[str, Handler]] = field(default_factory=dict)
    setters: dict[tuple[str, str], Setter] = field(default_factory=dict)
    managed: bool = True  # listed by the ObjectManager (the control object is not)

    def method(self, interface: str, member: str, signature: str, handler: Handler) -> None:
        """Register `handler` for `interface.member` taking arguments of `signature`."""
        self.methods[(interface, member)] = (signature, handler)

    def managed_interfaces(self) -> dict[str, dict[str, Variant]]:
        """The interfaces as GetManagedObjects/InterfacesAdded list them (like bluetoothd,
        with the standard Introspectable and Properties interfaces)."""
        return {INTROSPECTABLE: {}, PROPERTIES: {}, **self.properties}


class ObjectTree:
    """The objects the emulator serves, with the ObjectManager and Properties signals.

    Objects are dispatched from a raw dbus-fast message handler rather than exported as
    `ServiceInterface`s: that way InterfacesAdded/InterfacesRemoved come from `/` with every
    interface of an object in one signal, as bluetoothd sends them.
    """

    def __init__(self, bus: MessageBus) -> None:
        self.bus = bus
        self.objects: dict[str, DBusObject] = {}

    def add(self, obj: DBusObject) -> None:
        """Export `obj` and announce it (InterfacesAdded) when it is managed."""
        self.objects[obj.path] = obj
        if obj.managed:
            self._signal(
                "/",
                OBJECT_MANAGER,
                "InterfacesAdded",
                "oa{sa{sv}}",
                [obj.path, obj.managed_interfaces()],
            )

    def remove(self, path: str) -> None:
        """Withdraw an object (InterfacesRemoved)."""
        obj = self.objects.pop(path, None)
        if obj is not None and obj.managed:
            interfaces = list(obj.managed_interfaces())
            self._signal("/", OBJECT_MANAGER, "InterfacesRemoved", "oas", [path, interfaces])

    def set(
        self,
        path: str,
        interface: str,
        changes: dict[str, Variant],
        *,
        invalidated: Iterable[str] = (),
        always: bool = False,
    ) -> None:
        """Update properties and emit PropertiesChanged for the ones that changed.

        `always` emits even an unchanged value: a notification is a PropertiesChanged signal
        every time, also when two notifications carry the same bytes.
        """
        obj = self.objects.get(path)
        if obj is None:
            return
        props = obj.properties[interface]
        changed = {
            name: value
            for name, value in changes.items()
            if always or name not in props or props[name].value != value.value
        }
        props.update(changed)
        gone = [name for name in invalidated if props.pop(name, None) is not None]
        if changed or gone:
            self._signal(
                path, PROPERTIES, "PropertiesChanged", "sa{sv}as", [interface, changed, gone]
            )

    def signal(
        self, path: str, interface: str, member: str, signature: str, body: list[Any]
    ) -> None:
        """Emit a signal from `path`."""
        self._signal(path, interface, member, signature, body)

    def _signal(
        self, path: str, interface: str, member: str, signature: str, body: list[Any]
    ) -> None:
        if self.bus.connected:
            self.bus.send(Message.new_signal(path, interface, member, signature, body))

    # - dispatch --------------------------------------------------------------------------------

    def handle_call(self, msg: Message) -> Message | bool | FdReply | Awaitable[Reply] | None:
        """Answer a method call on one of our objects (None: not ours, let dbus-fast answer;
        an awaitable: the method's reply comes later; an FdReply: the emulator sends it)."""
        path = msg.path or ""
        if path == "/" and msg.interface == OBJECT_MANAGER and msg.member == "GetManagedObjects":
            managed = {p: o.managed_interfaces() for p, o in self.objects.items() if o.managed}
            return Message.new_method_return(msg, "a{oa{sa{sv}}}", [managed])
        obj = self.objects.get(path)
        if obj is None:
            if path.startswith("/org/bluez/"):
                # A removed GATT object or a device that never appeared, as libdbus says it.
                return Message.new_error(
                    msg,
                    ERROR_UNKNOWN_OBJECT,
                    f'Method "{msg.member}" with signature "{msg.signature}" on interface '
                    f'"{msg.interface}" doesn\'t exist',
                )
            return None
        if msg.interface == PROPERTIES:
            return self._properties_call(obj, msg)
        if msg.interface == INTROSPECTABLE and msg.member == "Introspect":
            return Message.new_method_return(msg, "s", [self._introspect(obj)])
        entry = obj.methods.get((msg.interface or "", msg.member or ""))
        if entry is None and msg.interface is None:
            entry = next((e for (_, m), e in obj.methods.items() if m == msg.member), None)
        if entry is None:
            return Message.new_error(
                msg, ERROR_UNKNOWN_METHOD, f"{msg.interface}.{msg.member} not on {path}"
            )
        signature, handler = entry
        if msg.signature != signature:
            return Message.new_error(
                msg, ERROR_INVALID_ARGUMENTS, f"expected signature {signature!r}"
            )
        try:
            result = handler(msg)
        except DBusFailure as failure:
            return Message.new_error(msg, failure.name, failure.text)
        if inspect.isawaitable(result) or isinstance(result, FdReply):
            return result  # the emulator finishes it in a task
        return self._reply(msg, result)

    def _reply(self, msg: Message, result: Reply) -> Message | bool:
        if msg.flags & MessageFlag.NO_REPLY_EXPECTED:
            return True
        signature, body = result
        return Message.new_method_return(msg, signature, body)

    def _properties_call(self, obj: DBusObject, msg: Message) -> Message:
        body = msg.body
        if msg.member == "GetAll" and msg.signature == "s":
            return Message.new_method_return(msg, "a{sv}", [obj.properties.get(body[0], {})])
        if msg.member == "Get" and msg.signature == "ss":
            value = obj.properties.get(body[0], {}).get(body[1])
            if value is None:
                return Message.new_error(msg, ERROR_UNKNOWN_PROPERTY, f"no property {body[1]}")
            return Message.new_method_return(msg, "v", [value])
        if msg.member == "Set" and msg.signature == "ssv":
            interface, name, value = body
            if name not in obj.properties.get(interface, {}):
                return Message.new_error(msg, ERROR_UNKNOWN_PROPERTY, f"no property {name}")
            setter = obj.setters.get((interface, name))
            if setter is None:
                return Message.new_error(msg, ERROR_PROPERTY_READ_ONLY, f"{name} is read-only")
            if value.signature != obj.properties[interface][name].signature:
                return Message.new_error(msg, ERROR_DBUS_INVALID_ARGS, f"wrong type for {name}")
            try:
                setter(value)
            except DBusFailure as failure:
                return Message.new_error(msg, failure.name, failure.text)
            return Message.new_method_return(msg)
        return Message.new_error(msg, ERROR_UNKNOWN_METHOD, f"{PROPERTIES}.{msg.member}")

    def _introspect(self, obj: DBusObject) -> str:
        """Interface names and child nodes (enough for `busctl tree`; members are omitted)."""
        prefix = obj.path.rstrip("/") + "/"
        children = sorted(
            {p[len(prefix) :].split("/", 1)[0] for p in self.objects if p.startswith(prefix)}
        )
        lines = ["<node>"]
        lines += [f'  <interface name="{name}"/>' for name in obj.managed_interfaces()]
        lines += [f'  <node name="{child}"/>' for child in children]
        lines.append("</node>")
        return "\n".join(lines)


def option(options: dict[str, Variant], name: str, default: int) -> int:
    """An integer option of a ReadValue/WriteValue options dictionary."""
    value = options.get(name)
    return default if value is None else int(value.value)
