"""Serve the dashboard for a running pipeline: viser on loopback behind the access proxy.

    viser (127.0.0.1, a free port)  ←  AccessProxy (--host/--port, tokens, TLS)  ←  browsers

viser's share-tunnel handlers are removed, so no message, from the proxy or from anything else on
this host, can make the server open a public tunnel; and viser's port answers only the proxy
(legcap.dashboard.upstream_gate: the run's secret in a header, a viewer's messages dropped).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import io
import logging
import ssl
from collections.abc import Sequence
from dataclasses import dataclass

import viser
from viser import _messages as viser_messages

from legcap.dashboard.access import AccessProxy, Tokens, forwarded, message_type
from legcap.dashboard.context import DashboardContext
from legcap.dashboard.door import (
    DEFAULT_HOST,
    DEFAULT_PORT,
    check_port,
    check_token,
    machine_names,
    url_host,
)
from legcap.dashboard.upstream_gate import install_gate
from legcap.dashboard.view import Dashboard
from legcap.errors import UserError
from legcap.pipeline import Pipeline

log = logging.getLogger("legcap.dashboard")


@dataclass
class ServedDashboard:
    """A running dashboard: its URLs and parts (stop with `close`)."""

    viser: viser.ViserServer
    proxy: AccessProxy
    dashboard: Dashboard
    tokens: Tokens
    host: str

    def url(self, role: str = "operator", name: str | None = None) -> str:
        """The access link of `role` at `name` (default: the first of `names()`)."""
        token = self.tokens.operator if role == "operator" else self.tokens.viewer
        name = name or self.names()[0]
        return f"{self.proxy.scheme}://{url_host(name)}:{self.proxy.port}/?token={token}"

    def names(self) -> list[str]:
        """The names a browser may use for this dashboard, the one for links first (the machine's
        own for --host 0.0.0.0 or ::, never the wildcard)."""
        return machine_names(self.host)

    def close(self) -> None:
        self.dashboard.close()
        self.proxy.stop()
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints "Server stopped"
            self.viser.stop()


def refuse_share_tunnel(server: viser.ViserServer) -> None:
    """Remove viser's handlers for a browser's share-link requests and make the method refuse.
    (viser registers them unconditionally; `show_share_button=False` only hides the button.)"""
    ws = server._websock_server  # viser 1.1 internals, pinned in pyproject.toml
    for kind in (viser_messages.ShareUrlRequest, viser_messages.ShareUrlDisconnect):
        if kind in ws._incoming_handlers:
            ws.unregister_handler(kind)
        ws.register_handler(kind, _log_refusal)

    def no_tunnel(*_a: object, **_k: object) -> None:
        raise PermissionError("legcap never opens viser's public share tunnel (patient data)")

    server.request_share_url = no_tunnel  # type: ignore[method-assign]


def _log_refusal(_client_id: object, _message: object) -> None:
    log.warning("dashboard: refused a request to open a public share link")


def _proxy_admits(role: str, message: bytes | str) -> bool:
    """What viser handles of a browser's messages: what the proxy forwards for that role (a
    second check, for a message that reached viser some other way)."""
    return forwarded(role, message_type(message))


def serve_dashboard(
    pipeline: Pipeline,
    context: DashboardContext,
    loop: asyncio.AbstractEventLoop,
    *,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    token: str | None = None,
    tls: ssl.SSLContext | None = None,
    allow_hosts: Sequence[str] = (),
) -> ServedDashboard:
    """Start viser, the proxy and the dashboard sink (call from the pipeline's loop thread).
    The proxy serves HTTPS with `tls`; `allow_hosts` are extra names for its Host check."""
    check_port(port)
    tokens = Tokens.generate(check_token(token) if token is not None else None)
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own (internal) URL
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    refuse_share_tunnel(server)
    try:
        install_gate(server, tokens.upstream, _proxy_admits)
    except RuntimeError:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
        raise
    proxy = AccessProxy(host, port, server.get_port(), tokens, tls=tls, allow_hosts=allow_hosts)
    try:
        proxy.start()
    except OSError as exc:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
        if exc.errno == errno.EADDRINUSE:
            raise UserError(f"--port {port}: already in use on {host}; choose another") from None
        raise UserError(
            f"--host {host} --port {port}: cannot listen ({exc.strerror or exc})"
        ) from None
    dashboard = Dashboard(server, pipeline, loop, context)
    dashboard.tokens = tokens
    proxy.pages = dashboard.reports.answer
    return ServedDashboard(server, proxy, dashboard, tokens, host)
