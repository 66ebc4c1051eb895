"""Who may see and who may change the dashboard: tokens, roles and the authenticating proxy.

viser has no authentication, binds 0.0.0.0 by default, and any browser can ask it to open a public
share tunnel. So viser always listens on loopback at a free port, and browsers reach it only
through `AccessProxy`:

- a request carrying `?token=…` with the operator or the viewer token gets an HttpOnly cookie
  with that token; later requests and the websocket upgrade are checked against the cookie;
- without a valid token (when tokens are required) the answer is 401 and no data is sent;
- websocket messages from a browser to viser are filtered: share-tunnel requests are dropped for
  everyone, and a viewer may send nothing but its camera (it sees everything, changes nothing);
- the upstream websocket URL says the role with the proxy's key (`/?role=viewer&key=…`), which
  the dashboard reads to build a viewer's controls disabled; without the key a connection is a
  viewer.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import http
import ipaddress
import logging
import secrets
import threading
from dataclasses import dataclass, field
from http.cookies import SimpleCookie
from urllib.parse import parse_qs, urlsplit

import msgspec
import websockets
from websockets.asyncio.client import connect
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from legcap.clock import first_of
from legcap.dashboard.upstream_gate import KEY_HEADER, upstream_headers

log = logging.getLogger("legcap.dashboard")

OPERATOR, VIEWER = "operator", "viewer"
COOKIE = "legcap_token"
#: Messages a browser may send to viser, by role. Anything else from a viewer is dropped.
VIEWER_MESSAGES = frozenset({"ViewerCameraMessage"})
#: Never forwarded from any browser: viser would open a public tunnel to the internet.
REFUSED_MESSAGES = frozenset({"ShareUrlRequest", "ShareUrlDisconnect"})


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 and "localhost" (docs/conventions.md)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class Tokens:
    """The operator and viewer tokens; `required=False` (loopback, no --token) lets a browser in
    without one, as the operator."""

    operator: str
    viewer: str
    required: bool
    #: The proxy's own key on its upstream websocket URL, so that a connection made straight to
    #: viser's loopback port (by anyone on this host) cannot claim the operator role.
    upstream: str = field(default_factory=lambda: secrets.token_urlsafe(18))

    @classmethod
    def for_host(cls, host: str, token: str | None = None) -> Tokens:
        required = token is not None or not is_loopback(host)
        return cls(
            operator=token or secrets.token_urlsafe(18),
            viewer=secrets.token_urlsafe(18),
            required=required,
        )

    def role_of(self, token: str | None) -> str | None:
        if token is not None:
            if hmac.compare_digest(token.encode(), self.operator.encode()):
                return OPERATOR
            if hmac.compare_digest(token.encode(), self.viewer.encode()):
                return VIEWER
            return None
        return None if self.required else OPERATOR


def upstream_role(path: str, tokens: Tokens) -> str:
    """The role on the proxy's upstream websocket URL; a viewer unless the proxy's key is there."""
    query = parse_qs(urlsplit(path).query)
    key = query.get("key", [""])[0]
    if query.get("role") == [OPERATOR] and hmac.compare_digest(
        key.encode(), tokens.upstream.encode()
    ):
        return OPERATOR
    return VIEWER


def request_token(request: Request) -> tuple[str | None, bool]:
    """(token, came in the query string) of a request: the query wins over the cookie."""
    query = parse_qs(urlsplit(request.path).query)
    if "token" in query:
        return query["token"][0], True
    cookie = SimpleCookie()
    try:
        cookie.load(request.headers.get("Cookie", ""))
    except Exception:  # a malformed cookie header is the same as none
        return None, False
    return (cookie[COOKIE].value if COOKIE in cookie else None), False


def message_type(payload: bytes | str) -> str | None:
    """The `type` of a viser client message (msgpack map), or None if it is not one."""
    if isinstance(payload, str):
        return None
    try:
        decoded = msgspec.msgpack.decode(payload)
    except msgspec.DecodeError:
        return None
    return decoded.get("type") if isinstance(decoded, dict) else None


def forwarded(role: str, kind: str | None) -> bool:
    """Whether a browser message of `kind` from `role` reaches viser."""
    if kind is None or kind in REFUSED_MESSAGES:
        return False
    return role == OPERATOR or kind in VIEWER_MESSAGES


@dataclass
class ProxyCounters:
    http_requests: int = 0
    rejected: int = 0
    websockets_open: int = 0
    websockets_total: int = 0
    dropped: dict[str, int] = field(default_factory=dict)


class AccessProxy:
    """HTTP + websocket proxy in front of a loopback viser at `upstream_port`, in its own thread."""

    def __init__(self, host: str, port: int, upstream_port: int, tokens: Tokens) -> None:
        self.host, self.requested_port, self.upstream_port = host, port, upstream_port
        self.tokens = tokens
        self.counters = ProxyCounters()
        self.port = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> AccessProxy:
        self._thread = threading.Thread(target=self._main, name="legcap-access-proxy", daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._error is not None:
            raise self._error
        return self

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(5.0)

    def _main(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as exc:  # reported to start()
            self._error = exc
            self._ready.set()

    async def _serve(self) -> None:
        self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
        async with serve(
            self._relay,
            self.host,
            self.requested_port,
            process_request=self._admit,
            select_subprotocol=lambda _c, offered: next(
                (p for p in offered if p.startswith("viser-v")), None
            ),
            compression=None,
            max_size=None,
        ) as server:
            self.port = next(iter(server.sockets)).getsockname()[1]
            self._ready.set()
            await self._stop.wait()

    # -- HTTP -----------------------------------------------------------------------------------
    async def _admit(self, connection: ServerConnection, request: Request) -> Response | None:
        token, in_query = request_token(request)
        role = self.tokens.role_of(token)
        if role is None:
            self.counters.rejected += 1
            return connection.respond(
                http.HTTPStatus.UNAUTHORIZED,
                "legcap: this dashboard needs its access link (the URL with ?token=... that "
                "legcap printed)\n",
            )
        if request.headers.get("Upgrade", "").lower() == "websocket":
            connection.legcap_role = role  # type: ignore[attr-defined]
            return None
        self.counters.http_requests += 1
        response = await self._fetch(request)
        if in_query and token is not None:
            cookie = f"{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/"
            response.headers["Set-Cookie"] = cookie
        return response

    async def _fetch(self, request: Request) -> Response:
        """The same GET from viser (its static client files); one connection per request."""
        path = urlsplit(request.path).path or "/"
        reader, writer = await asyncio.open_connection("127.0.0.1", self.upstream_port)
        try:
            accept = request.headers.get("Accept-Encoding", "identity")
            writer.write(
                f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept-Encoding: {accept}\r\n"
                f"{KEY_HEADER}: {self.tokens.upstream}\r\n"
                "Connection: close\r\n\r\n".encode()
            )
            await writer.drain()
            raw = await reader.read()
        finally:
            writer.close()
            with contextlib.suppress(OSError):
                await writer.wait_closed()
        head, _, body = raw.partition(b"\r\n\r\n")
        status_line, *header_lines = head.decode("latin-1").split("\r\n")
        status = int(status_line.split()[1])
        headers = Headers()
        for line in header_lines:
            name, _, value = line.partition(":")
            if name.lower() in ("content-type", "content-encoding"):
                headers[name] = value.strip()
        headers["Content-Length"] = str(len(body))
        headers["Cache-Control"] = "no-store"
        return Response(status, http.HTTPStatus(status).phrase, headers, body)

    # -- websocket ------------------------------------------------------------------------------
    async def _relay(self, browser: ServerConnection) -> None:
        role = getattr(browser, "legcap_role", VIEWER)
        self.counters.websockets_open += 1
        self.counters.websockets_total += 1
        try:
            async with connect(
                f"ws://127.0.0.1:{self.upstream_port}/",
                additional_headers=upstream_headers(self.tokens.upstream, role),
                subprotocols=[browser.subprotocol] if browser.subprotocol else None,
                compression=None,
                max_size=None,
                open_timeout=5.0,
            ) as viser_ws:
                await _pump_both(browser, viser_ws, role, self.counters)
        except (OSError, websockets.exceptions.WebSocketException):
            pass  # either side went away: the browser reconnects by itself
        finally:
            self.counters.websockets_open -= 1


async def _pump_both(browser, viser_ws, role: str, counters: ProxyCounters) -> None:  # type: ignore[no-untyped-def]
    async def upward() -> None:
        async for message in browser:
            kind = message_type(message)
            if forwarded(role, kind):
                await viser_ws.send(message)
                continue
            name = kind or "undecodable"
            counters.dropped[name] = counters.dropped.get(name, 0) + 1
            if kind in REFUSED_MESSAGES:
                log.warning("dashboard: refused a browser's request to open a public share link")

    async def downward() -> None:
        async for message in viser_ws:
            await browser.send(message)

    await first_of(upward(), downward())
