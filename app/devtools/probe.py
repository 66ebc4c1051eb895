"""A minimal viser websocket client (no browser): for the tests and the benchmarks.

It speaks what viser's browser client speaks first (the `viser-v<version>` subprotocol, then a
camera message, without which viser does not count the client as connected), can send a GUI
value as a browser would, and counts what arrives.
"""

from __future__ import annotations

import asyncio
import ssl
import time

import msgspec
import viser
from viser import _messages as vm
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed
from websockets.typing import Subprotocol

from legcap.dashboard import ServedDashboard

SUBPROTOCOL = Subprotocol(f"viser-v{viser.__version__}")


def encode(message: vm.Message) -> bytes:
    return msgspec.msgpack.encode(message.as_serializable_dict())


def camera_message() -> bytes:
    return encode(
        vm.ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0),
            position=(1.5, -1.1, 1.0),
            fov=1.0,
            near=0.01,
            far=100.0,
            image_height=720,
            image_width=1280,
            look_at=(0.0, 0.0, 0.5),
            up_direction=(0.0, 0.0, 1.0),
        )
    )


def gui_update(uuid: str, value: object) -> bytes:
    return msgspec.msgpack.encode(
        {"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}}
    )


def websocket_url(served: ServedDashboard, role: str = "operator") -> str:
    """The dashboard's websocket on loopback with `role`'s token in the query (as a non-browser
    client sends it; a browser's cookie does the same)."""
    token = served.tokens.operator if role == "operator" else served.tokens.viewer
    scheme = "wss" if served.proxy.tls is not None else "ws"
    return f"{scheme}://127.0.0.1:{served.proxy.port}/?token={token}"


class ProbeClient:
    """`async with ProbeClient(url) as c:` — connected, camera sent; `c.received_bytes`."""

    def __init__(
        self, url: str, headers: dict[str, str] | None = None, tls: ssl.SSLContext | None = None
    ) -> None:
        """`tls`: the client's context for a wss:// URL (one that trusts the server's cert)."""
        self.url, self.headers, self.tls = url, headers, tls
        self.ws: ClientConnection | None = None
        self.received_bytes = 0
        self.messages = 0
        self.first_at: float | None = None

    async def __aenter__(self) -> ProbeClient:
        self.ws = await connect(
            self.url,
            subprotocols=[SUBPROTOCOL],
            additional_headers=self.headers,
            ssl=self.tls,
            compression=None,
            max_size=None,
            open_timeout=10.0,
        )
        await self.ws.send(camera_message())
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self.ws is not None:
            await self.ws.close()

    async def send(self, payload: bytes) -> None:
        assert self.ws is not None
        await self.ws.send(payload)

    async def receive_for(self, seconds: float) -> None:
        """Read (and count) whatever arrives for `seconds`."""
        assert self.ws is not None
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                msg = await asyncio.wait_for(self.ws.recv(), left)
            except (TimeoutError, ConnectionClosed):
                return
            self.messages += 1
            self.received_bytes += len(msg)
            self.first_at = self.first_at or time.monotonic()
