"""The dashboard's door, tried as an attacker and a careless user would (issue 12): a real proxy in
front of a real viser (`BackgroundReplay`), on loopback at ephemeral ports.

Every connection needs a token (loopback included), a page of another site cannot open the
websocket, a rebound host name gets 403, nothing can be framed, and input is bounded: an
oversized message, too many clients, an unknown message type are refused or dropped with one log
line and no traceback, while the others keep being served. The command line checks host, port and
token before any work starts.
"""

import asyncio
import http.client
import logging
import os
import shutil
import socket
import ssl
import subprocess
import sys

import msgspec
import pytest
import websockets

from conftest import ROOT, require
from legcap.bundled import DEMO_SESSION
from legcap.cli import main
from legcap.dashboard import door
from legcap.dashboard.access import MAX_MESSAGE_BYTES, SECURITY_HEADERS, cookie_name
from legcap.devtools.background import BackgroundReplay
from legcap.devtools.probe import ProbeClient, websocket_url


@pytest.fixture(scope="module")
def bg():
    """The demo replay served as `legcap demo` serves it: a generated token, on loopback."""
    with BackgroundReplay(DEMO_SESSION) as running:
        yield running


def _request(
    port: int, path: str = "/", headers: dict | None = None, *, tls: ssl.SSLContext | None = None
) -> http.client.HTTPResponse:
    """One GET with exactly these headers (Host included when given); redirects not followed."""
    if tls is None:
        conn: http.client.HTTPConnection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    else:
        conn = http.client.HTTPSConnection("127.0.0.1", port, timeout=10, context=tls)
    headers = dict(headers or {})
    conn.putrequest("GET", path, skip_host="Host" in headers, skip_accept_encoding=True)
    for name, value in headers.items():
        if value is not None:  # {"Host": None}: a request without Host
            conn.putheader(name, value)
    conn.endheaders()
    response = conn.getresponse()
    response.body = response.read()
    conn.close()
    return response


def _token(bg, role: str = "operator") -> str:
    return bg.served.tokens.operator if role == "operator" else bg.served.tokens.viewer


async def _upgrade_status(url: str, headers: dict | None = None) -> int:
    """The HTTP status of a websocket upgrade (101 when it opened)."""
    try:
        async with ProbeClient(url, headers=headers):
            return 101
    except websockets.exceptions.InvalidStatus as exc:
        return exc.response.status_code


def _assert_security_headers(headers) -> None:
    for name, value in SECURITY_HEADERS.items():
        assert headers[name] == value, name


# -- the token ------------------------------------------------------------------------------------


def test_on_loopback_without_a_token_http_and_websocket_get_401_and_no_data(bg):
    port = bg.served.proxy.port
    for path in ("/", "/index.html", "/?token=", "/?token=not-the-token-at-all"):
        response = _request(port, path)
        assert response.status == 401, path
        assert b"access link" in response.body and b"<html" not in response.body.lower()
    assert asyncio.run(_upgrade_status(f"ws://127.0.0.1:{port}/")) == 401
    assert asyncio.run(_upgrade_status(f"ws://127.0.0.1:{port}/?token=guess")) == 401
    viewer_cookie = {"Cookie": f"legcap_token={_token(bg, 'viewer')}"}  # the old, portless name
    assert asyncio.run(_upgrade_status(f"ws://127.0.0.1:{port}/", viewer_cookie)) == 401


@pytest.mark.parametrize("role", ["operator", "viewer"])
def test_the_link_sets_a_cookie_named_with_the_port_and_redirects_to_the_address_without_it(
    bg, role
):
    port, token = bg.served.proxy.port, _token(bg, role)
    assert bg.served.url(role) == f"http://127.0.0.1:{port}/?token={token}"
    response = _request(port, f"/?tab=Statistics&token={token}&x=1")
    assert response.status in (302, 303)
    assert response.getheader("Location") == "/?tab=Statistics&x=1"  # the others kept
    cookie = response.getheader("Set-Cookie")
    attributes = [a.strip() for a in cookie.split(";")]
    assert attributes[0] == f"{cookie_name(port)}={token}" and cookie_name(port).endswith(str(port))
    assert {"HttpOnly", "SameSite=Strict", "Path=/"} <= set(attributes)
    assert "Secure" not in attributes  # plain HTTP: a Secure cookie would never come back
    assert response.body == b""  # the page comes only from the address without the token
    page = _request(port, "/?tab=Statistics&x=1", {"Cookie": attributes[0]})
    assert page.status == 200 and b"<html" in page.body.lower()


# -- Origin and Host ------------------------------------------------------------------------------


def test_a_websocket_from_another_sites_page_is_refused_even_with_the_token(bg, caplog):
    port = bg.served.proxy.port
    url = websocket_url(bg.served)
    with caplog.at_level(logging.WARNING, logger="legcap.dashboard"):
        for origin in ("https://evil.example", "null", f"http://127.0.0.1:{port}.evil.example"):
            assert asyncio.run(_upgrade_status(url, {"Origin": origin})) == 403, origin
    refusals = [r.getMessage() for r in caplog.records if "evil.example" in r.getMessage()]
    assert len(refusals) == 2 and all("Origin" in m for m in refusals)
    # The dashboard's own page (its scheme://host:port) and a client without Origin are let in.
    assert asyncio.run(_upgrade_status(url, {"Origin": f"http://127.0.0.1:{port}"})) == 101
    assert asyncio.run(_upgrade_status(url)) == 101


def test_a_request_for_another_host_name_gets_403_even_with_the_token(bg, caplog):
    port, token = bg.served.proxy.port, _token(bg)
    cookie = f"{cookie_name(port)}={token}"
    rebind = {"Host": f"rebind.attacker.example:{port}", "Cookie": cookie}
    with caplog.at_level(logging.WARNING, logger="legcap.dashboard"):
        assert _request(port, "/", rebind).status == 403
        assert _request(port, f"/?token={token}", {"Host": "rebind.attacker.example"}).status == 403
        assert (
            _request(port, "/", {"Host": f"127.0.0.1:{port + 1}", "Cookie": cookie}).status == 403
        )
        assert _request(port, "/", {"Host": None, "Cookie": cookie}).status == 403
    assert any("rebind.attacker.example" in r.getMessage() for r in caplog.records)
    upgrade = {
        "Upgrade": "websocket", "Connection": "Upgrade", "Sec-WebSocket-Version": "13",
        "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==", "Cookie": cookie,
    }  # fmt: skip
    for host in (f"rebind.attacker.example:{port}", f"127.0.0.1:{port}"):
        assert _request(port, "/", {"Host": host, **upgrade}).status == (
            403 if "rebind" in host else 101
        )
    for name in ("localhost", "127.0.0.1"):
        assert _request(port, "/", {"Host": f"{name}:{port}", "Cookie": cookie}).status == 200


def test_a_second_host_or_origin_header_is_refused_not_an_internal_error(bg, caplog):
    """Regression: two Host headers made the proxy answer 500 and log the handshake failure."""
    port, url = bg.served.proxy.port, websocket_url(bg.served)
    with caplog.at_level(logging.INFO):
        # websockets' client sends its own Host first: this one is a second
        assert asyncio.run(_upgrade_status(url, {"Host": f"127.0.0.1:{port}"})) == 403
        origin = f"http://127.0.0.1:{port}"
        assert asyncio.run(_upgrade_status(url, {"Origin": origin, "origin": origin})) == 403
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR or r.exc_info]


def test_allowed_names_are_loopback_the_bound_address_the_machines_own_and_the_given_ones():
    allowed = door.allowed_hosts("127.0.0.1", 8080, ["clinic-pc.example"])
    assert {"localhost:8080", "127.0.0.1:8080", "[::1]:8080", "clinic-pc.example:8080"} <= allowed
    assert "rebind.attacker.example:8080" not in allowed and "127.0.0.1:8081" not in allowed
    everywhere = door.allowed_hosts("0.0.0.0", 8080)
    names = door.machine_names("0.0.0.0")
    assert "0.0.0.0" not in names and names  # the links name a reachable address
    assert all(f"{door.url_host(n.lower())}:8080" in everywhere for n in names)
    assert "0.0.0.0:8080" not in everywhere


def test_every_response_forbids_framing_and_sniffing(bg):
    port, token = bg.served.proxy.port, _token(bg)
    cookie = {"Cookie": f"{cookie_name(port)}={token}"}
    responses = {
        401: _request(port, "/"),
        403: _request(port, "/", {"Host": "rebind.attacker.example", **cookie}),
        303: _request(port, f"/?token={token}"),
        200: _request(port, "/", cookie),
    }
    for status, response in responses.items():
        assert response.status == status
        _assert_security_headers(response.headers)

    async def upgrade_headers():
        async with ProbeClient(websocket_url(bg.served)) as c:
            return c.ws.response.headers

    _assert_security_headers(asyncio.run(upgrade_headers()))


# -- bounded input --------------------------------------------------------------------------------


def _proxy_lines(caplog) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.name.startswith(("legcap.dashboard", "websockets"))]


def test_a_2_mb_message_closes_that_connection_with_one_log_line_and_others_are_served(bg, caplog):
    url = websocket_url(bg.served)

    async def attack_and_watch() -> tuple[int | None, int]:
        async with ProbeClient(url) as bystander, ProbeClient(url) as attacker:
            await attacker.send(b"\x00" * (2 * MAX_MESSAGE_BYTES))
            with pytest.raises(websockets.exceptions.ConnectionClosed) as closed:
                while True:
                    await asyncio.wait_for(attacker.ws.recv(), 10)
            before = bystander.messages
            await bystander.receive_for(1.0)
            return (
                closed.value.rcvd.code if closed.value.rcvd else None,
                bystander.messages - before,
            )

    with caplog.at_level(logging.INFO):
        code, later = asyncio.run(attack_and_watch())
    assert code == 1009 and later > 0  # "message too big"; the bystander's stream went on
    lines = [r.getMessage() for r in _proxy_lines(caplog) if r.levelno >= logging.WARNING]
    assert len([m for m in lines if "over" in m and "bytes" in m]) == 1
    assert all(r.exc_info is None for r in caplog.records)
    assert asyncio.run(_upgrade_status(url)) == 101  # and the server takes new clients


def test_more_clients_than_the_limit_are_refused_and_the_others_unaffected(bg, caplog):
    proxy, url = bg.served.proxy, websocket_url(bg.served)
    limit, proxy.max_clients = proxy.max_clients, 3

    async def crowd() -> tuple[int, list[int]]:
        clients = [ProbeClient(url) for _ in range(3)]
        for c in clients:
            await c.__aenter__()
        try:
            refused = await _upgrade_status(url)
            before = [c.messages for c in clients]
            await asyncio.gather(*(c.receive_for(1.0) for c in clients))
            return refused, [c.messages - b for c, b in zip(clients, before, strict=True)]
        finally:
            for c in clients:
                await c.__aexit__()

    try:
        with caplog.at_level(logging.WARNING, logger="legcap.dashboard"):
            refused, later = asyncio.run(crowd())
        assert refused == 503 and all(n > 0 for n in later)
        assert sum("limit of 3 clients" in r.getMessage() for r in caplog.records) == 1
        assert asyncio.run(_upgrade_status(url)) == 101  # a place is free again
    finally:
        proxy.max_clients = limit


def _state(bg) -> tuple:
    p = bg.served.dashboard.parameters
    return (p.g, p.r, repr(p.body), bg.source.speed)


def test_unknown_types_and_malformed_messages_are_dropped_without_a_traceback(bg, caplog, capfd):
    """Regression: an operator's unknown message type made viser log a KeyError traceback."""
    hostile = [
        msgspec.msgpack.encode({"type": "NoSuchMessage", "value": 1}),
        msgspec.msgpack.encode({"type": "GuiUpdateMessage"}),  # known type, fields missing
        msgspec.msgpack.encode({"type": ["not", "a", "name"]}),
        msgspec.msgpack.encode([1, 2, 3]),
        b"\xc1\xff\x00 not msgpack",
    ]
    before = _state(bg)
    capfd.readouterr()  # what earlier clients of the shared fixture printed

    async def send_all() -> int:
        async with ProbeClient(websocket_url(bg.served)) as c:
            await c.receive_for(0.3)
            for payload in hostile:
                await c.send(payload)
            await c.ws.send("a text frame")
            await c.receive_for(1.0)
            return c.messages

    with caplog.at_level(logging.INFO):
        assert asyncio.run(send_all()) > 0  # the connection kept being served
    dropped = [r.getMessage() for r in caplog.records if "dropped" in r.getMessage()]
    assert 1 <= len(dropped) <= 6 and any("unknown message type" in m for m in dropped)
    assert all(r.exc_info is None for r in caplog.records)
    err = capfd.readouterr().err  # viser prints its message handlers' tracebacks there
    assert "KeyError" not in err and "NoSuchMessage" not in err and "deserialize" not in err
    assert _state(bg) == before


def test_an_oversized_header_is_refused_without_a_traceback(bg, caplog):
    port = bg.served.proxy.port
    with caplog.at_level(logging.INFO), socket.create_connection(("127.0.0.1", port), 10) as s:
        s.sendall(
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nX-Big: {'a' * 20_000}\r\n\r\n".encode()
        )
        answer = b""
        while chunk := s.recv(65536):
            answer += chunk
    assert answer == b"" or answer.startswith(b"HTTP/1.1 4")
    assert all(r.exc_info is None for r in caplog.records)
    assert asyncio.run(_upgrade_status(websocket_url(bg.served))) == 101


# -- HTTPS ----------------------------------------------------------------------------------------


def _self_signed(folder) -> tuple[str, str]:
    """A certificate for 127.0.0.1/localhost and its key, made here by the openssl command."""
    require(shutil.which("openssl") is not None, "the openssl command is not installed")
    cert, key = folder / "cert.pem", folder / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
         "-nodes", "-keyout", str(key), "-out", str(cert), "-days", "1", "-subj", "/CN=localhost",
         "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost"],
        check=True, capture_output=True, timeout=60,
    )  # fmt: skip
    return str(cert), str(key)


def test_with_cert_and_key_the_door_is_https_and_the_cookie_secure(tmp_path):
    cert, key = _self_signed(tmp_path)
    client = ssl.create_default_context(cafile=cert)
    with BackgroundReplay(DEMO_SESSION, tls=door.tls_context(cert, key)) as served_bg:
        served = served_bg.served
        port, token = served.proxy.port, served.tokens.operator
        assert served.url() == f"https://127.0.0.1:{port}/?token={token}"
        response = _request(port, f"/?token={token}", tls=client)
        assert response.status == 303 and "; Secure" in response.getheader("Set-Cookie")
        _assert_security_headers(response.headers)
        assert _request(port, "/", tls=client).status == 401
        with pytest.raises(ssl.SSLError):  # nothing in the clear on that port
            _request(port, "/", tls=ssl.create_default_context())  # a CA that does not know it
        url = websocket_url(served)
        assert url.startswith("wss://")

        async def talk(origin: str) -> int:
            async with ProbeClient(url, {"Origin": origin}, tls=client) as c:
                await c.receive_for(0.5)
                return c.messages

        assert asyncio.run(talk(f"https://127.0.0.1:{port}")) > 0
        with pytest.raises(websockets.exceptions.InvalidStatus):  # http:// is another origin
            asyncio.run(talk(f"http://127.0.0.1:{port}"))


# -- the command line checks the door before any work ---------------------------------------------


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("legcap: error: "), err
    assert "Traceback" not in err and "replaying" not in err and "read pelvis" not in err
    return err


@pytest.mark.parametrize(
    ("options", "says"),
    [
        (["--port", "99999"], "--port"),
        (["--port", "-1"], "--port"),
        (["--host", "999.1.1.1"], "--host 999.1.1.1"),
        (["--host", "no-such-host.invalid"], "does not resolve"),
        (["--token", ""], "at least 16 characters"),
        (["--token", "fifteen-chars15"], "got 15"),  # one short of the minimum
        (["--token", "sixteen chars ok"], "without spaces"),
        (["--token", "a-token-of-enough-length", "--token-file", "x"], "one of them"),
        (["--cert", "cert.pem"], "give both"),
        (["--allow-host", "evil.example/path"], "--allow-host"),
    ],
)
def test_a_bad_host_port_or_token_is_one_line_before_the_replay_starts(
    simulated_session, capsys, options, says
):
    assert main(["replay", str(simulated_session), "--duration", "1", *options]) == 2
    assert says in _one_error_line(capsys)


def test_an_unreadable_token_file_or_certificate_is_one_line(simulated_session, tmp_path, capsys):
    (tmp_path / "short").write_text("too-short\nsecond line\n")
    (tmp_path / "junk.pem").write_text("-----BEGIN CERTIFICATE-----\nnot base64\n")
    for options, says in (
        (["--token-file", str(tmp_path / "missing")], "cannot read it"),
        (["--token-file", str(tmp_path / "short")], "at least 16"),
        (["--token-file", str(tmp_path)], "cannot read it"),
        (["--cert", str(tmp_path / "junk.pem"), "--key", str(tmp_path / "junk.pem")], "usable"),
        (["--cert", str(tmp_path / "none.pem"), "--key", str(tmp_path / "none.pem")], "usable"),
    ):
        assert main(["replay", str(simulated_session), *options]) == 2, options
        assert says in _one_error_line(capsys)


def test_a_short_token_in_the_environment_is_one_line(simulated_session, capsys, monkeypatch):
    monkeypatch.setenv("LEGCAP_TOKEN", "short")
    assert main(["replay", str(simulated_session)]) == 2
    assert "LEGCAP_TOKEN" in _one_error_line(capsys)


@pytest.mark.parametrize("way", ["LEGCAP_TOKEN", "--token-file"])
def test_the_token_may_come_from_the_environment_or_a_file(way, tmp_path, capsys, monkeypatch):
    token = f"clinic-token-from-{way.strip('-').lower()}"
    options = []
    if way == "LEGCAP_TOKEN":
        monkeypatch.setenv("LEGCAP_TOKEN", token)
    else:
        (tmp_path / "token").write_text(f"  {token}  \nignored second line\n")
        options = ["--token-file", str(tmp_path / "token")]
    assert main(["demo", "--port", "0", "--duration", "1", "--quiet", *options]) == 0
    out = capsys.readouterr().out
    assert "legcap dashboard: http://127.0.0.1:" in out and f"/?token={token}\n" in out


def test_open_hands_the_operator_link_to_the_browser_once_the_server_listens(tmp_path):
    """`--open` through the standard `webbrowser` module; the "browser" (BROWSER, as a user may
    set it) fetches the link it is given and writes down what the dashboard answered."""
    seen = tmp_path / "seen"
    browser = tmp_path / "browser.py"
    browser.write_text(
        "import sys, urllib.request, urllib.error, pathlib\n"
        "class Stay(urllib.request.HTTPRedirectHandler):\n"
        "    def redirect_request(self, *a, **k): return None\n"
        "try:\n"
        "    status = urllib.request.build_opener(Stay).open(sys.argv[1], timeout=10).status\n"
        "except urllib.error.HTTPError as e:\n"
        "    status = e.code\n"
        f"pathlib.Path({str(seen)!r}).write_text(f'{{sys.argv[1]}} {{status}}')\n"
    )
    env = dict(os.environ, BROWSER=f"{sys.executable} {browser} %s")
    out = subprocess.run(
        [sys.executable, "-m", "legcap", "demo", "--port", "0", "--duration", "3", "--quiet",
         "--open"],
        capture_output=True, text=True, cwd=ROOT, env=env, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    operator = next(ln for ln in out.stdout.splitlines() if ln.startswith("legcap dashboard: "))
    url, status = seen.read_text().split()
    assert operator == f"legcap dashboard: {url}" and status == "303"  # the redirect to the page
