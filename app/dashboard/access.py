"""Who may see and who may change the dashboard: tokens, roles and the authenticating proxy.

viser has no authentication, binds 0.0.0.0 by default, and any browser can ask it to open a public
share tunnel. So viser always listens on loopback at a free port, and browsers reach it only
through `AccessProxy`, which is always locked (loopback included, as a notebook server is):

- every request's Host must be one of the proxy's own names (`door.allowed_hosts`), else 403:
  a page on another site cannot reach it through DNS rebinding;
- a request carrying `?token=…` with the operator or the viewer token gets an HttpOnly,
  SameSite=Strict cookie named with the port (`legcap_token_<port>`, `Secure` under HTTPS) and a
  303 redirect to the same address without the token, so it leaves the address bar and history;
  later requests and the websocket upgrade are checked against the cookie (an upgrade may also
  carry `?token=`: non-browser clients);
- without a valid token the answer is 401 and no data is sent; a websocket whose Origin is not
  the page's own (scheme://Host) is refused with 403 (cross-site websocket hijacking); more than
  `max_clients` websockets at once: 503;
- every response forbids framing and sniffing (`SECURITY_HEADERS`);
- websocket messages from a browser to viser are bounded (`MAX_MESSAGE_BYTES`) and filtered:
  anything that is not a well-formed viser message is dropped with one log line, share-tunnel
  requests are dropped for everyone, and a viewer may send nothing but its camera;
- every request to viser carries the proxy's per-run secret `Tokens.upstream`, and a websocket
  the browser's role, in headers (`upstream_gate.KEY_HEADER`, `ROLE_HEADER`): viser's own port
  answers nothing else, and the dashboard builds a viewer's controls disabled.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import http
import logging
import secrets
import ssl
import sys
import threading
import weakref
from collections.abc import Callable, Iterable, MutableMapping
from dataclasses import dataclass, field
from http.cookies import CookieError, SimpleCookie
from typing import Any
from urllib.parse import parse_qs, parse_qsl, urlencode, urlsplit, urlunsplit

import websockets
from viser import _messages as viser_messages
from websockets.asyncio.client import ClientConnection, connect
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.frames import CloseCode
from websockets.http11 import Request, Response
from websockets.protocol import State

from legcap.clock import first_of
from legcap.dashboard.door import allowed_hosts, is_loopback
from legcap.dashboard.upstream_gate import KEY_HEADER, upstream_headers
from legcap.escaping import excerpt

log = logging.getLogger("legcap.dashboard")

__all__ = ["OPERATOR", "VIEWER", "AccessProxy", "Tokens", "forwarded", "is_loopback"]

OPERATOR, VIEWER = "operator", "viewer"
#: Messages a browser may send to viser, by role. Anything else from a viewer is dropped.
VIEWER_MESSAGES = frozenset({"ViewerCameraMessage"})
#: Never forwarded from any browser: viser would open a public tunnel to the internet.
REFUSED_MESSAGES = frozenset({"ShareUrlRequest", "ShareUrlDisconnect"})
#: The message types viser decodes (any other makes viser log a KeyError traceback).
VISER_MESSAGES = frozenset(m.__name__ for m in viser_messages.Message.get_subclasses())
#: A browser's largest message to viser is a GUI value (a typed text, a few kB at most) or a
#: camera update (~300 B); a 1 MiB limit leaves room and bounds the proxy's memory per client.
MAX_MESSAGE_BYTES = 1 << 20
#: Simultaneous websocket clients (a clinic's handful of screens, with room to spare).
MAX_CLIENTS = 32
#: On every response the proxy sends, refusals and redirects included.
SECURITY_HEADERS = {
    "Content-Security-Policy": "frame-ancestors 'none'",
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}


def cookie_name(port: int) -> str:
    """Per port, so two dashboards on one machine keep their own cookie."""
    return f"legcap_token_{port}"


@dataclass
class Tokens:
    """The operator and viewer tokens, and the proxy's own per-run secret towards viser."""

    operator: str
    viewer: str
    #: The proxy's own key on its requests to viser (upstream_gate.py), so that a connection made
    #: straight to viser's loopback port (by anyone on this host) cannot pass for the proxy.
    upstream: str = field(default_factory=lambda: secrets.token_urlsafe(18))

    @classmethod
    def generate(cls, token: str | None = None) -> Tokens:
        """`token` (checked by `door.check_token`) or a fresh one for the operator."""
        return cls(operator=token or secrets.token_urlsafe(18), viewer=secrets.token_urlsafe(18))

    def role_of(self, token: str | None) -> str | None:
        if token is None:
            return None
        if hmac.compare_digest(token.encode(), self.operator.encode()):
            return OPERATOR
        if hmac.compare_digest(token.encode(), self.viewer.encode()):
            return VIEWER
        return None


def header(request: Request, name: str) -> str | None:
    """The request's one `name` header ("" when absent); None when it came more than once (a
    second Host or Origin is a request to refuse, not to guess about)."""
    values = request.headers.get_all(name)
    return None if len(values) > 1 else (values[0] if values else "")


def request_token(request: Request, cookie: str) -> tuple[str | None, bool]:
    """(token, came in the query string) of a request: the query wins over the cookie."""
    query = parse_qs(urlsplit(request.path).query)
    if "token" in query:
        return query["token"][0], True
    jar: SimpleCookie = SimpleCookie()
    try:
        jar.load("; ".join(request.headers.get_all("Cookie")))
    except CookieError:  # a malformed cookie header is the same as none
        return None, False
    return (jar[cookie].value if cookie in jar else None), False


def without_token(path: str) -> str:
    """`path` with its `token` query parameter removed (the others kept, in order)."""
    parts = urlsplit(path)
    query = [(k, v) for k, v in parse_qsl(parts.query, keep_blank_values=True) if k != "token"]
    return urlunsplit(("", "", parts.path or "/", urlencode(query), ""))


def message_type(payload: bytes | str) -> str | None:
    """The `type` of a well-formed viser client message, or None if it is not one (a text frame,
    not msgpack, an unknown type, fields viser cannot build the message from)."""
    if isinstance(payload, str):
        return None
    try:
        return type(viser_messages.Message.deserialize(payload)).__name__
    except Exception:  # viser's own decoder: whatever it refuses, viser would log a traceback for
        return None


def forwarded(role: str, kind: str | None) -> bool:
    """Whether a browser message of `kind` from `role` reaches viser."""
    if kind is None or kind in REFUSED_MESSAGES or kind not in VISER_MESSAGES:
        return False
    return role == OPERATOR or kind in VIEWER_MESSAGES


@dataclass
class ProxyCounters:
    http_requests: int = 0
    rejected: int = 0
    websockets_open: int = 0
    websockets_total: int = 0
    dropped: dict[str, int] = field(default_factory=dict)


class OneLineLogger(logging.LoggerAdapter):  # type: ignore[type-arg]  # generic only in typeshed
    """websockets' logger for the proxy: a failure is one line (its kind and text), never a
    traceback, whatever a client sent (an oversized header, a malformed handshake)."""

    def log(self, level: int, msg: object, *args: object, **kwargs: Any) -> None:
        exc_info = kwargs.pop("exc_info", None)
        if exc_info:
            exc = exc_info if isinstance(exc_info, BaseException) else None
            if exc is None:
                exc = sys.exc_info()[1]
            if exc is not None:
                msg = f"{msg}: {type(exc).__name__}: {excerpt(str(exc))}"
            if isinstance(exc, websockets.exceptions.InvalidMessage) and isinstance(
                exc.__cause__, EOFError
            ):  # a browser's spare connection, closed unused: not worth a line on the terminal
                level = logging.DEBUG
        kwargs.pop("stack_info", None)
        super().log(level, msg, *args, **kwargs)

    def process(self, msg: object, kwargs: MutableMapping[str, Any]) -> tuple[object, Any]:
        return f"dashboard proxy: {msg}", kwargs


def why_dropped(payload: bytes | str) -> str:
    """What a dropped message was, for the log line (the type named, at most ~80 characters)."""
    if isinstance(payload, str):
        return "a text frame"
    try:
        decoded = viser_messages.Message.deserialize(payload)
    except KeyError:
        return "an unknown message type"
    except Exception:  # viser's own decoder refused it: say what it looked like
        return "a malformed message (not one viser can decode)"
    return excerpt(type(decoded).__name__)


#: Drop lines logged per connection; after that, one line says the rest are only counted.
LOGGED_DROPS = 5


class AccessProxy:
    """HTTP + websocket proxy in front of a loopback viser at `upstream_port`, in its own thread.

    `tls` serves HTTPS/WSS; `allow_hosts` are extra names for the Host check (--allow-host)."""

    def __init__(
        self,
        host: str,
        port: int,
        upstream_port: int,
        tokens: Tokens,
        *,
        tls: ssl.SSLContext | None = None,
        allow_hosts: Iterable[str] = (),
    ) -> None:
        self.host, self.requested_port, self.upstream_port = host, port, upstream_port
        self.tokens, self.tls, self.extra_hosts = tokens, tls, tuple(allow_hosts)
        self.scheme = "https" if tls is not None else "http"
        self.max_clients = MAX_CLIENTS
        self.counters = ProxyCounters()
        self.port = 0
        self.cookie = cookie_name(0)
        self.allowed: frozenset[str] = frozenset()
        #: The admitted websockets and their roles (gone with their connection).
        self._roles: weakref.WeakKeyDictionary[ServerConnection, str] = weakref.WeakKeyDictionary()
        #: `pages(path, role) -> (status, html)` answers `GET /reports/…` (in a worker thread:
        #: a report may take seconds to build); None: viser answers every path.
        self.pages: Callable[[str, str], tuple[int, str]] | None = None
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
            process_response=_with_security_headers,
            select_subprotocol=lambda _c, offered: next(
                (p for p in offered if p.startswith("viser-v")), None
            ),
            compression=None,
            max_size=MAX_MESSAGE_BYTES,
            ssl=self.tls,
            logger=OneLineLogger(logging.getLogger("legcap.dashboard.proxy")),
        ) as server:
            self.port = next(iter(server.sockets)).getsockname()[1]
            self.cookie = cookie_name(self.port)
            self.allowed = allowed_hosts(self.host, self.port, self.extra_hosts)
            self._ready.set()
            await self._stop.wait()

    # -- HTTP -----------------------------------------------------------------------------------
    def _refuse(
        self, connection: ServerConnection, status: http.HTTPStatus, text: str, why: str = ""
    ) -> Response:
        self.counters.rejected += 1
        if why:
            log.warning("dashboard: refused a request (%d): %s", status.value, why)
        return connection.respond(status, f"legcap: {text}\n")

    async def _admit(self, connection: ServerConnection, request: Request) -> Response | None:
        host = (header(request, "Host") or "").lower()
        if host not in self.allowed:
            return self._refuse(
                connection, http.HTTPStatus.FORBIDDEN,
                "this address is not one of the dashboard's names (see --allow-host)",
                f"Host {excerpt(host)} is not one of the dashboard's names",
            )  # fmt: skip
        token, in_query = request_token(request, self.cookie)
        role = self.tokens.role_of(token)
        if any("websocket" in v.lower() for v in request.headers.get_all("Upgrade")):
            return self._admit_websocket(connection, request, host, role)
        if role is None:
            return self._unauthorized(connection)
        self.counters.http_requests += 1
        if in_query and token is not None:
            secure = "; Secure" if self.tls is not None else ""
            headers = Headers()
            headers["Location"] = without_token(request.path)
            headers["Set-Cookie"] = (
                f"{self.cookie}={token}; HttpOnly; SameSite=Strict; Path=/{secure}"
            )
            headers["Cache-Control"] = "no-store"
            headers["Content-Length"] = "0"
            return Response(303, "See Other", headers, b"")
        if self.pages is not None and urlsplit(request.path).path.startswith("/reports/"):
            return await self._page(self.pages, request.path, role)
        return await self._fetch(request)

    async def _page(
        self, pages: Callable[[str, str], tuple[int, str]], path: str, role: str
    ) -> Response:
        status, page = await asyncio.to_thread(pages, path, role)
        body = page.encode("utf-8")
        headers = Headers()
        headers["Content-Type"] = "text/html; charset=utf-8"
        headers["Content-Length"] = str(len(body))
        headers["Cache-Control"] = "no-store"
        return Response(status, http.HTTPStatus(status).phrase, headers, body)

    def _unauthorized(self, connection: ServerConnection) -> Response:
        return self._refuse(
            connection, http.HTTPStatus.UNAUTHORIZED,
            "this dashboard needs its access link (the URL with ?token=... that legcap printed)",
        )  # fmt: skip

    def _admit_websocket(
        self, connection: ServerConnection, request: Request, host: str, role: str | None
    ) -> Response | None:
        origin = header(request, "Origin")
        if origin != "" and (origin or "").lower() != f"{self.scheme}://{host}":
            return self._refuse(
                connection, http.HTTPStatus.FORBIDDEN, "a page of another site may not connect",
                f"a websocket from Origin {excerpt(origin) if origin else '(twice)'}, not the "
                "dashboard's own",
            )  # fmt: skip
        if role is None:
            return self._unauthorized(connection)
        if sum(c.state is not State.CLOSED for c in self._roles) >= self.max_clients:
            return self._refuse(
                connection, http.HTTPStatus.SERVICE_UNAVAILABLE,
                f"the dashboard already has {self.max_clients} clients; close one and reload",
                f"a websocket over the limit of {self.max_clients} clients",
            )  # fmt: skip
        self._roles[connection] = role
        return None

    async def _fetch(self, request: Request) -> Response:
        """The same GET from viser (its static client files); one connection per request."""
        path = urlsplit(request.path).path or "/"
        reader, writer = await asyncio.open_connection("127.0.0.1", self.upstream_port)
        try:
            accept = header(request, "Accept-Encoding") or "identity"
            writer.write(
                f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept-Encoding: {accept}\r\n"
                f"{KEY_HEADER}: {self.tokens.upstream}\r\nConnection: close\r\n\r\n".encode()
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
        role = self._roles.get(browser, VIEWER)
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
            sent = browser.protocol.close_sent
            if sent is not None and sent.code == CloseCode.MESSAGE_TOO_BIG:
                log.warning(
                    "dashboard: closed a browser's connection: it sent a message over %d bytes",
                    MAX_MESSAGE_BYTES,
                )


def _with_security_headers(
    _connection: ServerConnection, _request: Request, response: Response
) -> Response:
    for name, value in SECURITY_HEADERS.items():
        response.headers[name] = value
    return response


async def _pump_both(
    browser: ServerConnection, viser_ws: ClientConnection, role: str, counters: ProxyCounters
) -> None:
    logged = 0

    async def upward() -> None:
        nonlocal logged
        async for message in browser:
            kind = message_type(message)
            if forwarded(role, kind):
                await viser_ws.send(message)
                continue
            name = kind or "undecodable"
            counters.dropped[name] = counters.dropped.get(name, 0) + 1
            if kind in REFUSED_MESSAGES:
                log.warning("dashboard: refused a browser's request to open a public share link")
            elif kind is None and logged <= LOGGED_DROPS:
                logged += 1
                if logged > LOGGED_DROPS:
                    log.warning("dashboard: further dropped messages of this client not logged")
                else:
                    log.warning("dashboard: dropped a browser's message: %s", why_dropped(message))

    async def downward() -> None:
        async for message in viser_ws:
            await browser.send(message)

    await first_of(upward(), downward())
