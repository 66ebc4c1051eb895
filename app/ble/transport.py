"""What legcap.ble.acquisition needs from a BLE stack: a scanner, a client factory, a client.

bleak's `BleakScanner` (the class) and `BleakClient` satisfy these protocols as they are, and so
do the in-process emulation's `EmulatedScanner` and `EmulatedClient` (legcap.emulation.dots): the
acquisition runs unmodified on either. Only the members the acquisition uses are listed; arguments it passes by position are
positional-only here, since bleak and the emulation name them differently.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Literal, Protocol, TypedDict


class BlueZNotifyArgs(TypedDict, total=False):
    """bleak's BlueZ-specific `start_notify` argument (the same keys as bleak's own TypedDict)."""

    use_start_notify: bool  # False: AcquireNotify (a socket), True: StartNotify (D-Bus signals)


#: Called per notification with the characteristic (bleak's object, None in the emulation; not
#: used) and the characteristic's value.
NotifyCallback = Callable[[object, bytearray], None]


class Device(Protocol):
    """A device seen by a scan (bleak's `BLEDevice`)."""

    @property
    def address(self) -> str: ...

    @property
    def name(self) -> str | None: ...


class Advertisement(Protocol):
    """What a device advertised (bleak's `AdvertisementData`)."""

    @property
    def local_name(self) -> str | None: ...

    @property
    def rssi(self) -> int: ...

    @property
    def manufacturer_data(self) -> Mapping[int, bytes]: ...


class Scanner(Protocol):
    """`BleakScanner`, the class: one scan of `timeout` seconds."""

    async def discover(
        self, timeout: float = 5.0, *, return_adv: Literal[True]
    ) -> Mapping[str, tuple[Device, Advertisement]]: ...


class Client(Protocol):
    """`BleakClient`: one connection to one device, characteristics named by UUID."""

    @property
    def is_connected(self) -> bool: ...

    async def connect(self) -> None: ...

    async def disconnect(self) -> None: ...

    async def read_gatt_char(self, uuid: str, /) -> bytearray: ...

    async def write_gatt_char(
        self, uuid: str, data: bytes, /, response: bool | None = None
    ) -> None: ...

    async def start_notify(
        self, uuid: str, callback: NotifyCallback, /, *, bluez: BlueZNotifyArgs
    ) -> None: ...

    async def stop_notify(self, uuid: str, /) -> None: ...


class ClientFactory(Protocol):
    """`BleakClient`, the class: a client for a scanned device, not yet connected.

    `device` is what the scanner returned for it, handed back unopened (Any: bleak's client takes
    only its own `BLEDevice` or an address, the emulation its stand-in). `disconnected_callback`
    is called with the client when the link drops.
    """

    def __call__(
        self, device: Any, /, disconnected_callback: Callable[[object], None] | None = None
    ) -> Client: ...
