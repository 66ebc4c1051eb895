"""viser's own port answers only the access proxy (legcap.dashboard.access.AccessProxy).

viser listens on 127.0.0.1 at a free port, where anything running on this host can reach it. So
every request to that port, HTTP or websocket, must carry the run's secret (`Tokens.upstream`)
in the `X-Legcap-Key` header; without it the answer is 403 before viser sees the request, so no
message is ever sent. The proxy also says the browser's role in `X-Legcap-Role`, and a
connection that is not an operator's has every message but the allowed ones (its camera)
dropped before viser decodes it: a viewer's GUI update never reaches a GUI handle.

The hook is websockets' `process_request` on the server viser 1.1 starts in its own thread
(viser/infra/_infra.py, `WebsockServer._background_worker`); viser's own `process_request`,
which serves the client's static files, runs after the check.
"""

from __future__ import annotations

import asyncio
import hmac
import http
import logging
from collections.abc import Awaitable, Callable, Mapping
from typing import Any

import viser
from websockets.asyncio.server import Server, ServerConnection
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

log = logging.getLogger("legcap.dashboard")

#: The header in which the proxy presents the run's secret to viser (HTTP and websocket).
KEY_HEADER = "X-Legcap-Key"
#: The header in which the proxy says whose websocket this is ("operator" or "viewer").
ROLE_HEADER = "X-Legcap-Role"

#: (role, raw message) → whether viser may handle a message a browser sent.
Admits = Callable[[str, bytes | str], bool]


def upstream_headers(key: str, role: str | None = None) -> dict[str, str]:
    """The headers the proxy sends to viser: the key, and for a websocket the role."""
    return {KEY_HEADER: key} | ({ROLE_HEADER: role} if role is not None else {})


def carries_key(headers: Headers, key: str) -> bool:
    """Whether a request presents `key` (compared in constant time)."""
    given = headers.get(KEY_HEADER, "")
    return hmac.compare_digest(given.encode(), key.encode())


def install_gate(server: viser.ViserServer, key: str, admits: Admits) -> None:
    """Make viser's port refuse every request without `key`; `admits(role, message)` decides
    which messages of an admitted websocket viser handles. Raises RuntimeError when viser's
    websocket server cannot be found (another viser version): no dashboard without its gate."""
    loop = server._websock_server._background_event_loop  # viser 1.1 internals
    if loop is None:
        raise RuntimeError("viser's server thread is not running; the dashboard needs its gate")
    future = asyncio.run_coroutine_threadsafe(_install(key, admits), loop)
    future.result(10.0)


async def _install(key: str, admits: Admits) -> None:
    ws_server = _viser_websocket_server()
    serve_files = ws_server.process_request

    async def gate(connection: ServerConnection, request: Request) -> Response | None:
        if not carries_key(request.headers, key):
            log.warning(
                "dashboard: refused a request to viser's own port without the proxy's key (%s)",
                connection.remote_address[0] if connection.remote_address else "?",
            )
            return connection.respond(http.HTTPStatus.FORBIDDEN, "legcap: not this door\n")
        if request.headers.get("Upgrade", "").lower() == "websocket":
            _filter_received(connection, request.headers.get(ROLE_HEADER, ""), admits)
        if serve_files is None:
            return None
        response = serve_files(connection, request)  # viser's serves its client's files
        return await response if isinstance(response, Awaitable) else response

    ws_server.process_request = gate
    # A connection that arrived between viser's start and this line never saw the gate.
    for connection in list(ws_server.handlers):
        connection.transport.abort()


def _viser_websocket_server() -> Server:
    """The websockets server viser's `start_server` task holds (its `async with serve(...)`)."""
    for task in asyncio.all_tasks():
        frame = getattr(task.get_coro(), "cr_frame", None)
        locals_: Mapping[str, Any] = frame.f_locals if frame is not None else {}
        for value in locals_.values():
            if isinstance(value, Server):
                return value
    raise RuntimeError("viser's websocket server not found (viser 1.1 expected)")


def _filter_received(connection: ServerConnection, role: str, admits: Admits) -> None:
    """viser reads a connection with `recv()` (viser/infra/_infra.py, `_message_consumer`):
    what `admits` refuses is dropped there, before viser decodes or applies it."""
    receive = connection.recv
    dropped = 0

    async def recv(*args: Any, **kwargs: Any) -> Any:
        nonlocal dropped
        while True:
            message = await receive(*args, **kwargs)
            if admits(role, message):
                return message
            dropped += 1
            if dropped == 1:  # one line per connection, however many it sends
                log.warning("dashboard: viser's port dropped a message not allowed to %r", role)

    connection.recv = recv  # type: ignore[method-assign]  # per connection: the one place viser reads


def claimed_role(server: viser.ViserServer, client_id: int, key: str) -> str | None:
    """The role the proxy said for viser's client `client_id`, or None when its connection did
    not carry `key` (or is gone)."""
    connection = server._websock_server._live_connections.get(client_id)  # viser 1.1
    request = getattr(connection, "request", None)
    if request is None or not carries_key(request.headers, key):
        return None
    role = request.headers.get(ROLE_HEADER)
    return role if isinstance(role, str) else None
