"""No side door: viser's own port answers only the access proxy, and a viewer's update changes
nothing, through the proxy or sent straight to viser (issue 12, "No side door")."""

import asyncio
import contextlib
import time
import urllib.error
import urllib.request
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest
import viser
import websockets

from legcap.bundled import DEMO_SESSION
from legcap.dashboard.access import OPERATOR, VIEWER, cookie_name
from legcap.dashboard.upstream_gate import KEY_HEADER, ROLE_HEADER, upstream_headers
from legcap.devtools.background import BackgroundReplay
from legcap.devtools.probe import ProbeClient, gui_update

TOKEN = "operator-token-for-the-side-door"


@pytest.fixture(scope="module")
def bg(tmp_path_factory):
    """The demo replay behind a token, on loopback (a recording a test starts by mistake goes
    into a temporary folder)."""
    with BackgroundReplay(DEMO_SESSION, token=TOKEN) as replay:
        replay.served.dashboard.ctx.record_root = tmp_path_factory.mktemp("records")
        yield replay


def _get(url: str, headers: dict[str, str] | None = None) -> tuple[int, bytes]:
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def _viser_clients(bg) -> int:
    return len(bg.served.viser._websock_server._client_state_from_id)


# -- the gate -------------------------------------------------------------------------------------


def test_a_websocket_straight_to_viser_without_the_key_is_refused_before_any_message(bg):
    served = bg.served
    direct = f"ws://127.0.0.1:{served.viser.get_port()}/"
    attempts: list[tuple[str, dict[str, str]]] = [
        (direct, {}),
        (direct, {"Origin": "https://evil.example"}),
        (
            direct,
            {"Cookie": f"{cookie_name(served.proxy.port)}={served.tokens.viewer}"},
        ),  # a stolen viewer cookie
        (direct, {"Cookie": f"{cookie_name(served.proxy.port)}={served.tokens.operator}"}),
        (f"{direct}?token={served.tokens.operator}", {}),
        (f"{direct}?role=operator&key={served.tokens.upstream}", {}),  # the key, not as a header
        (direct, {KEY_HEADER: served.tokens.upstream[:-1], ROLE_HEADER: OPERATOR}),
        (direct, {KEY_HEADER: "", ROLE_HEADER: OPERATOR}),
    ]
    clients = _viser_clients(bg)
    received: list[int] = []

    async def attempt(url: str, headers: dict[str, str]) -> None:
        async with ProbeClient(url, headers) as c:
            await c.receive_for(0.5)
            received.append(c.messages)

    for url, headers in attempts:
        with pytest.raises(websockets.exceptions.InvalidStatus) as info:
            asyncio.run(attempt(url, headers))
        assert info.value.response.status_code == 403, (url, headers)
    assert received == []  # not one connection opened, so not one message arrived
    assert _viser_clients(bg) == clients


def test_http_to_viser_without_the_key_gets_403_and_no_page(bg):
    base = f"http://127.0.0.1:{bg.served.viser.get_port()}/"
    for headers in (
        {},
        {"Cookie": f"{cookie_name(bg.served.proxy.port)}={bg.served.tokens.operator}"},
        {KEY_HEADER: "x"},
    ):
        status, body = _get(base, headers)
        assert status == 403 and b"<html" not in body.lower()
    status, body = _get(base, upstream_headers(bg.served.tokens.upstream))
    assert status == 200 and b"<html" in body.lower()  # the proxy's own fetch still works


# -- a viewer's update, for every kind of control ---------------------------------------------


def _input(panel, label: str) -> Any:
    for handle in panel.client.gui._gui_input_handle_from_uuid.values():  # viser 1.1
        if handle.label == label:
            return handle
    raise AssertionError(f"no control {label!r} in the panel")


def _newest_panel(bg, role: str, known: set[int]):
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        for client_id, panel in sorted(bg.served.dashboard.panels.items(), reverse=True):
            if client_id not in known and panel.role == role and "health" in panel.handles:
                return panel
        time.sleep(0.05)
    raise AssertionError(f"no new {role} panel appeared")


@contextlib.asynccontextmanager
async def _browser(bg, role: str, path: str) -> AsyncIterator[tuple[ProbeClient, Any]]:
    """A client of `role`, through the proxy (with its token) or straight to viser with the
    proxy's key (a message that got past the gate): the client and its panel."""
    served = bg.served
    known = set(served.dashboard.panels)
    if path == "proxy":
        token = served.tokens.operator if role == OPERATOR else served.tokens.viewer
        url, headers = f"ws://127.0.0.1:{served.proxy.port}/?token={token}", None
    else:
        url = f"ws://127.0.0.1:{served.viser.get_port()}/"
        headers = upstream_headers(served.tokens.upstream, role)
    async with ProbeClient(url, headers) as client:
        panel = await asyncio.to_thread(_newest_panel, bg, role, known)
        await client.receive_for(0.3)
        yield client, panel


def _value_of(label: str) -> Callable[[Any, Any], object]:
    """A per-browser value: the sender's handle on the server and every other panel's."""

    def read(bg, panel) -> object:
        return tuple(_input(p, label).value for _, p in sorted(bg.served.dashboard.panels.items()))

    return read


#: kind → (label, value sent, what it changes on the server)
CONTROLS: dict[str, tuple[str, object, Callable[[Any, Any], object]]] = {
    "button": ("Play / pause", True, lambda bg, panel: bg.source.paused),
    "slider": ("Speed (×)", 4.0, lambda bg, panel: bg.source.speed),
    "number": ("Body height (m)", 2.05, _value_of("Body height (m)")),
    "text": ("Session name", "side-door", _value_of("Session name")),
    "dropdown": (
        "Sensor",
        "right shank",  # the dropdown shows anatomical names; the panel keeps the code name
        lambda bg, panel: (panel.sensor, _input(panel, "Sensor").value),
    ),
    "checkbox": ("Loop", False, lambda bg, panel: bg.source.loop),
}


def _wait_until(predicate: Callable[[], bool], seconds: float = 10.0) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


@pytest.mark.parametrize("path", ["proxy", "direct"])
@pytest.mark.parametrize("kind", sorted(CONTROLS))
def test_a_viewers_update_changes_nothing_and_the_operators_does(bg, kind, path):
    label, value, state = CONTROLS[kind]

    async def viewer_then_operator() -> tuple[object, object, object]:
        async with _browser(bg, VIEWER, path) as (viewer, panel):
            before = state(bg, panel)
            await viewer.send(gui_update(_input(panel, label)._impl.uuid, value))
            await viewer.receive_for(1.0)
            after_viewer = state(bg, panel)
            assert _input(panel, label).value != value or kind == "button"
        async with _browser(bg, OPERATOR, path) as (operator, panel):
            before_operator = state(bg, panel)
            await operator.send(gui_update(_input(panel, label)._impl.uuid, value))
            changed = await asyncio.to_thread(
                _wait_until, lambda: state(bg, panel) != before_operator
            )
            await operator.send(gui_update(_input(panel, label)._impl.uuid, _restore(kind, label)))
            await operator.receive_for(0.5)
        return before, after_viewer, changed

    before, after_viewer, operator_changed_it = asyncio.run(viewer_then_operator())
    assert after_viewer == before
    assert operator_changed_it
    assert bg.source.speed == 1.0 and bg.source.loop and not bg.source.paused


def _restore(kind: str, label: str) -> object:
    """The value that puts the shared replay back as the fixture started it."""
    return {"button": True, "slider": 1.0, "checkbox": True, "number": 1.75, "text": "",
            "dropdown": "left thigh"}[kind]  # fmt: skip


def _server_state(bg, panel) -> tuple[object, ...]:
    d, src = bg.served.dashboard, bg.source
    params = d.parameters
    return (
        src.paused, src.speed, src.loop, d.sources.recorder, d.sources.open_request,
        dict(params.body.thigh_length_m), dict(params.body.shank_length_m), params.g, params.r,
        params.same_both_legs, d.shown("axes"), d.shown("raw"), d.calibration.phase,
        panel.sensor, panel.joint, panel.window_s, tuple(d.messages),
    )  # fmt: skip


def _other_value(handle) -> object:
    """A value viser would have applied for a viewer's update, unlike the handle's own."""
    v = handle.value
    if isinstance(v, bool):
        return not v
    if isinstance(v, int | float):
        return getattr(handle, "max", None) or v + 1
    options = getattr(handle, "options", None)
    if options:
        return next((o for o in reversed(options) if o != v), v)
    return f"{v}-changed"


def test_every_control_a_viewer_has_is_refused_in_its_callback_too(bg):
    """The second check: even when a viewer's value reached a handle (as if viser's port let
    its message through), every callback of every control in its panel refuses to act."""

    async def fire_all() -> tuple[tuple, tuple, int]:
        async with _browser(bg, VIEWER, "proxy") as (viewer, panel):
            before = _server_state(bg, panel)
            fired = 0
            for handle in list(panel.client.gui._gui_input_handle_from_uuid.values()):
                handle._impl.value = _other_value(handle)
                for callback in handle._impl.update_cb:
                    callback(viser.GuiEvent(panel.client, panel.client.client_id, handle))
                    fired += 1
            await viewer.receive_for(1.0)  # actions that go through the pipeline's loop
            return before, _server_state(bg, panel), fired

    before, after, fired = asyncio.run(fire_all())
    assert fired >= 25  # every control of the replay's panels has its callback
    assert after == before
