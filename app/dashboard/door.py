"""The dashboard door's settings, checked before any work starts, and the names the machine
answers to (standard library only, so the command line checks them before it reads a session).

- `check_host`, `check_port`, `check_token`, `tls_context`: one `UserError` line each;
- `machine_names(host)`: the names and addresses a browser may use to reach a proxy bound to
  `host` (for 0.0.0.0 or :: the machine's own, found with the standard library); the printed
  links use the first of them, the Host check accepts all of them (`allowed_hosts`).
"""

from __future__ import annotations

import contextlib
import ipaddress
import socket
import ssl
from collections.abc import Iterable
from pathlib import Path

from legcap.errors import UserError

#: Shortest accepted --token: 16 characters (a generated token has 24).
MIN_TOKEN_LENGTH = 16
#: Where the dashboard listens unless --host/--port say otherwise.
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8080
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
WILDCARDS = ("0.0.0.0", "::")
#: A documentation address (RFC 5737): connecting a UDP socket to it sends nothing but makes the
#: kernel pick the address this machine would use to reach the network.
_PROBE_ADDRESS = "192.0.2.1"


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 and "localhost" (docs/conventions.md)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_host(host: str) -> str:
    """`host` if it is an IP address or a name that resolves; else one line."""
    with contextlib.suppress(ValueError):
        ipaddress.ip_address(host)
        return host
    if not host or len(host) > 253:
        raise UserError(f"--host: expected an IP address or a host name, got {host!r:.80}")
    try:
        socket.getaddrinfo(host, None)
    except (OSError, UnicodeError):
        raise UserError(
            f"--host {host:.80}: not an IP address, and the name does not resolve"
        ) from None
    return host


def check_port(port: int) -> int:
    if not 0 <= port <= 65535:
        raise UserError(f"--port: expected 0–65535, got {port}")
    return port


def check_token(token: str, source: str = "--token") -> str:
    """A token given by the user: at least `MIN_TOKEN_LENGTH` printable characters, no spaces
    (it travels in a URL query and a cookie)."""
    if len(token) < MIN_TOKEN_LENGTH:
        raise UserError(
            f"{source}: expected at least {MIN_TOKEN_LENGTH} characters, got {len(token)}"
        )
    if not all(c.isascii() and c.isprintable() and c not in " ;,\"'\\" for c in token):
        raise UserError(
            f"{source}: expected printable ASCII without spaces, quotes, ';' or ',' (it goes "
            "into a URL and a cookie)"
        )
    return token


def read_token_file(path: str) -> str:
    """The first line of `path`, stripped (--token-file)."""
    try:
        with Path(path).open(encoding="utf-8") as f:
            line = f.readline(4096)
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
        raise UserError(f"--token-file {path}: cannot read it ({reason})") from None
    return check_token(line.strip(), f"--token-file {path}")


def tls_context(cert: str | None, key: str | None) -> ssl.SSLContext | None:
    """The server's TLS context for --cert/--key (both or neither)."""
    if cert is None and key is None:
        return None
    if cert is None or key is None:
        raise UserError("--cert and --key: give both (the certificate and its private key)")
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        context.load_cert_chain(cert, key)
    except (OSError, ssl.SSLError) as exc:
        reason = getattr(exc, "strerror", None) or getattr(exc, "reason", None) or exc
        raise UserError(
            f"--cert {cert} --key {key}: not a usable certificate and key ({reason})"
        ) from None
    return context


def _own_addresses() -> list[str]:
    """This machine's non-loopback addresses the standard library can see: its host name's, and
    the one it would use towards the network."""
    found: list[str] = []
    with contextlib.suppress(OSError, UnicodeError):
        for *_, sockaddr in socket.getaddrinfo(socket.gethostname(), None):
            found.append(str(sockaddr[0]))
    for family, probe in ((socket.AF_INET, _PROBE_ADDRESS), (socket.AF_INET6, "2001:db8::1")):
        with contextlib.suppress(OSError), socket.socket(family, socket.SOCK_DGRAM) as s:
            s.connect((probe, 9))
            found.append(str(s.getsockname()[0]))
    return [a for a in dict.fromkeys(found) if not is_loopback(a)]


def machine_names(host: str) -> list[str]:
    """The host names a browser may use for a proxy bound to `host`, the one for links first:
    `host` itself, or for a wildcard bind the machine's addresses (loopback if it has none) and
    then its names."""
    if host not in WILDCARDS:
        return [host]
    addresses = _own_addresses()
    names = [n for n in (socket.gethostname(), socket.getfqdn()) if n and not is_loopback(n)]
    if not addresses:
        return ["127.0.0.1", *names]
    return list(dict.fromkeys([*addresses, *names]))


def url_host(name: str) -> str:
    """`name` as it goes into a URL or a Host header ([…] around an IPv6 address)."""
    return f"[{name}]" if ":" in name else name


def allowed_hosts(host: str, port: int, extra: Iterable[str] = ()) -> frozenset[str]:
    """The Host header values (lower case, with the port) the proxy answers: the loopback names,
    the bound address, the machine's names for a wildcard bind, and --allow-host's."""
    names = [url_host(n.lower()) for n in (*LOOPBACK_NAMES, *machine_names(host), *extra)]
    bare = names if port in (80, 443) else []  # a browser leaves out a default port
    return frozenset([*(f"{n}:{port}" for n in names), *bare])
