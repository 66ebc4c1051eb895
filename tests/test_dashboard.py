"""The dashboard without a browser: controls, whole-session scores, the access proxy, the share
tunnel, and clients that come and go during a recording (viser's own websocket protocol)."""

import asyncio
import logging
import math
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import viser
import websockets

from conftest import stream_while, wait_until
from legcap.bundled import DEMO_SESSION
from legcap.config import JOINTS, SEGMENTS, load_config
from legcap.dashboard import controls
from legcap.dashboard.access import OPERATOR, VIEWER, Tokens, forwarded, is_loopback
from legcap.dashboard.upstream_gate import KEY_HEADER, ROLE_HEADER, upstream_headers
from legcap.devtools.background import BackgroundReplay
from legcap.devtools.probe import ProbeClient, encode, gui_update, websocket_url
from legcap.evaluation import JOINT_SENSORS, evaluate, reference_ticks
from legcap.formats.session import REFERENCE_JOINTS, read_session
from legcap.processing import process_session, read_recordings
from legcap.session_scores import error_cdf, score_session

# -- controls -------------------------------------------------------------------------------------


def test_browser_values_outside_the_range_are_clamped_and_non_numbers_refused():
    assert controls.THIGH.clamp(0.5) == (0.5, None)
    value, message = controls.THIGH.clamp(3.0)
    assert value == controls.THIGH.high and "outside" in message
    for bad in ("0.5", None, float("nan"), float("inf"), True, [0.5]):
        value, message = controls.THIGH.clamp(bad)
        assert value is None and "expected" in message


def test_steady_gain_is_the_fixed_point_of_the_covariance_recursion():
    for g, r in ((1e-6, 4e-4), (1e-4, 1e-4), (1e-8, 1e-2)):
        p = r  # P(0) = R, then iterate the scalar Riccati recursion to convergence
        for _ in range(200_000):
            k = (p + g) / (p + g + r)
            p = (1 - k) * (p + g)
        assert controls.steady_gain(g, r) == pytest.approx(k, rel=1e-6)
    assert controls.steady_gain(1e-6, 4e-4) == pytest.approx(math.sqrt(1e-6 / 4e-4), rel=0.05)
    # 63 % of a step after one time constant: (1 - k)^(tau * rate) = 1/e
    k, tau = controls.steady_gain(1e-6, 4e-4), controls.time_constant_s(1e-6, 4e-4, 60.0)
    assert (1 - k) ** (tau * 60.0) == pytest.approx(math.exp(-1))


def test_body_height_fills_winters_proportions_and_keeps_the_hip_offsets():
    body = load_config().body
    b = controls.body_from_height(1.80, body)
    assert b.thigh_length_m == {"left": 0.441, "right": 0.441}
    assert b.shank_length_m == {"left": 0.443, "right": 0.443}
    assert b.hip_position_m["left"][1] == pytest.approx(0.25 * 0.191 * 1.8)
    assert b.hip_position_m["right"][1] == pytest.approx(-0.25 * 0.191 * 1.8)
    assert b.hip_position_m["left"][0] == body.hip_position_m["left"][0]


# -- whole-session scores -------------------------------------------------------------------------


def test_whole_session_scores_equal_legcap_evaluate():
    session = read_session(DEMO_SESSION, load_config())
    recordings = read_recordings(session)
    scores = score_session(process_session(recordings, session.config), session.read_reference())
    expected = evaluate(session, recordings=recordings).rmse_cm
    got = scores.rmse_cm(0, scores.n_ticks)
    for joint, stages in expected.items():
        for stage, values in stages.items():
            np.testing.assert_allclose(got[joint][stage], values, rtol=1e-9)


@pytest.fixture(scope="module")
def demo_scored():
    """The demo session through the data path, its reference, and its whole-session scores."""
    session = read_session(DEMO_SESSION, load_config())
    reference = session.read_reference()
    run = process_session(read_recordings(session), session.config)
    return run, reference, score_session(run, reference)


def _knee_left_errors(run, reference, first, last):
    """Estimate − truth of the left knee (m) at the reference rows on ticks first..last−1 where
    its sensors (pelvis, left thigh) have a sample: straight from the run and the rows."""
    ticks = reference_ticks(reference, run.aligned, run.clock_origin_us)
    rows = np.flatnonzero((ticks >= first) & (ticks < last))
    needed = [SEGMENTS.index("pelvis"), SEGMENTS.index("thigh_left")]
    rows = rows[run.accepted[ticks[rows]][:, needed].all(axis=1)]
    estimate = run.positions_filtered[ticks[rows], JOINTS.index("knee_left")]
    return estimate - reference.positions["knee_left"][rows]


def test_windowed_scores_cover_only_their_ticks(demo_scored):
    run, reference, scores = demo_scored
    e = _knee_left_errors(run, reference, 600, 1200)
    assert 500 < len(e) <= 600
    np.testing.assert_allclose(
        scores.rmse_cm(600, 1200)["knee_left"]["after"], 100 * np.sqrt(np.mean(e**2, axis=0))
    )
    assert all(math.isnan(v) for v in scores.rmse_cm(5, 5)["knee_left"]["after"])


def test_scores_and_evaluation_made_in_small_blocks_equal_the_whole_session_ones(
    demo_scored, monkeypatch
):
    # Long sessions go BLOCK_TICKS at a time; the demo fits in one block, so make them small.
    run, reference, scores = demo_scored
    session = read_session(DEMO_SESSION, load_config())
    whole = evaluate(session, run=run, reference=reference)
    for module in ("legcap.session_scores", "legcap.processing", "legcap.evaluation"):
        monkeypatch.setattr(f"{module}.BLOCK_TICKS", 700)
    blocked = score_session(run, reference)
    for first, last in ((0, scores.n_ticks), (650, 1450), (1399, 1401)):
        e = _knee_left_errors(run, reference, first, last)
        np.testing.assert_allclose(
            blocked.rmse_cm(first, last)["knee_left"]["after"],
            100 * np.sqrt(np.mean(e**2, axis=0)),
            rtol=1e-9,
        )
    np.testing.assert_allclose(blocked.cdf[1]["after"], scores.cdf[1]["after"], rtol=1e-12)
    for tick in (0, 699, 700, 1401, scores.n_ticks - 1):
        np.testing.assert_array_equal(blocked.reference_at(tick), scores.reference_at(tick))
    assert evaluate(session, run=run, reference=reference) == whole


def test_the_error_cdf_pools_every_scored_joints_3d_error(demo_scored):
    run, reference, scores = demo_scored
    ticks = reference_ticks(reference, run.aligned, run.clock_origin_us)
    pooled = []
    for joint in REFERENCE_JOINTS:
        needed = [SEGMENTS.index(s) for s in JOINT_SENSORS[joint]]
        rows = np.flatnonzero(ticks >= 0)
        rows = rows[run.accepted[ticks[rows]][:, needed].all(axis=1)]
        e = (
            run.positions_filtered[ticks[rows], JOINTS.index(joint)]
            - reference.positions[joint][rows]
        )
        pooled.append(np.linalg.norm(e, axis=1))
    p, cdf = scores.cdf
    assert p[90] == pytest.approx(0.9)
    assert cdf["after"][90] == pytest.approx(100 * np.quantile(np.concatenate(pooled), 0.9))
    assert np.all(np.diff(cdf["before"]) >= 0) and cdf["before"][50] > cdf["after"][50]
    _p, alone = error_cdf(run, reference)  # the report's, without the dashboard's sums
    for stage in ("before", "after"):
        np.testing.assert_array_equal(alone[stage], cdf[stage])


# -- access ---------------------------------------------------------------------------------------


def test_every_connection_needs_a_token_loopback_included():
    assert is_loopback("127.0.0.1") and is_loopback("127.3.4.5") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.20")
    t = Tokens.generate()
    assert t.role_of(t.operator) == OPERATOR and t.role_of(t.viewer) == VIEWER
    assert t.role_of(None) is None and t.role_of("guess") is None
    given = Tokens.generate("a-given-token-1234")
    assert given.operator == "a-given-token-1234" and given.viewer != given.operator


def test_a_viewer_may_send_only_its_camera_and_nobody_a_share_request():
    assert forwarded(VIEWER, "ViewerCameraMessage")
    assert not forwarded(VIEWER, "GuiUpdateMessage")
    assert forwarded(OPERATOR, "GuiUpdateMessage")
    for role in (OPERATOR, VIEWER):
        assert not forwarded(role, "ShareUrlRequest")
        assert not forwarded(role, None)


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    def redirect_request(self, *args, **kwargs):  # the test looks at the redirect itself
        return None


def _get(url: str, headers: dict | None = None) -> tuple[int, dict, bytes]:
    """One GET, redirects not followed: (status, headers, body)."""
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.build_opener(_NoRedirect).open(req, timeout=10) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


@pytest.fixture(scope="module")
def protected():
    """The demo replay behind a given token, on loopback."""
    with BackgroundReplay(DEMO_SESSION, token="operator-token-for-tests") as bg:
        yield bg


def test_without_the_token_the_server_answers_401_and_sends_no_data(protected):
    base = f"http://127.0.0.1:{protected.served.proxy.port}/"
    status, _, body = _get(base)
    assert status == 401 and b"access link" in body and b"<html" not in body.lower()
    status, _, _ = _get(base + "?token=wrong")
    assert status == 401

    async def upgrade() -> None:
        async with ProbeClient(base.replace("http", "ws")):
            pass

    with pytest.raises(websockets.exceptions.InvalidStatus) as info:
        asyncio.run(upgrade())
    assert info.value.response.status_code == 401


def test_the_token_link_sets_an_httponly_cookie_that_opens_the_page_and_the_websocket(protected):
    status, headers, _ = _get(protected.served.url("operator"))
    assert status == 303 and headers["Location"] == "/"
    cookie = headers["Set-Cookie"]
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
    page = f"http://127.0.0.1:{protected.served.proxy.port}/"
    status, _, body = _get(page, headers={"Cookie": cookie.split(";")[0]})
    assert status == 200 and b"<html" in body.lower()  # viser's client page, through the proxy
    ws_url = f"ws://127.0.0.1:{protected.served.proxy.port}/"

    async def talk() -> int:
        async with ProbeClient(ws_url, headers={"Cookie": cookie.split(";")[0]}) as c:
            await c.receive_for(1.0)
            return c.messages

    assert asyncio.run(talk()) > 0


def _slider_uuid(bg, role: str, label: str) -> tuple[object, str]:
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        panels = bg.served.dashboard.panels
        for _, panel in sorted(panels.items(), reverse=True):  # the newest client first
            if panel.role == role and "thigh_left" in panel.handles:
                return panel, panel.handles[label]._impl.uuid
        time.sleep(0.05)
    raise AssertionError(f"no {role} panel appeared")


def test_a_viewer_cannot_change_a_value_an_operator_can(protected):
    d = protected.served.dashboard
    port = protected.served.proxy.port
    before = d.parameters.body.thigh_length_m["left"]

    async def send_as(role: str, value_cm: float) -> None:
        token = (
            protected.served.tokens.operator if role == OPERATOR else protected.served.tokens.viewer
        )
        async with ProbeClient(f"ws://127.0.0.1:{port}/?token={token}") as c:
            await c.receive_for(0.5)
            panel, uuid = await asyncio.to_thread(_slider_uuid, protected, role, "thigh_left")
            assert panel.handles["thigh_left"].disabled == (role == VIEWER)
            await c.send(gui_update(uuid, value_cm))
            await c.receive_for(1.0)

    asyncio.run(send_as(VIEWER, 60.0))
    assert d.parameters.body.thigh_length_m["left"] == before
    asyncio.run(send_as(OPERATOR, 60.0))
    assert d.parameters.body.thigh_length_m["left"] == pytest.approx(0.60)
    asyncio.run(send_as(OPERATOR, 500.0))  # out of range: clamped, said so
    assert d.parameters.body.thigh_length_m["left"] == pytest.approx(controls.THIGH.high)
    assert any("outside" in m for m in d.messages)


def test_a_connection_straight_to_viser_cannot_claim_the_operator_role(protected):
    direct = f"ws://127.0.0.1:{protected.served.viser.get_port()}/?role=operator&key=guess"
    guessed = {KEY_HEADER: "guess", ROLE_HEADER: OPERATOR}

    async def connect() -> None:
        async with ProbeClient(direct, headers=guessed):
            pass

    with pytest.raises(websockets.exceptions.InvalidStatus) as info:
        asyncio.run(connect())
    assert info.value.response.status_code == 403  # tests/test_hostile_sidedoor.py: the rest


def test_tune_from_this_session_sets_the_maximum_likelihood_noise(protected):
    d = protected.served.dashboard
    params = d.parameters
    before = (params.g, params.r)
    message = params.tune_noise()
    assert (params.g, params.r) != before and "filter runs" in message
    panel = next(iter(d.panels.values()), None)
    if panel is not None:  # the sliders show the tuned values
        assert panel.handles["R"].value == pytest.approx(math.log10(params.r), abs=0.01)
    params.set_noise("G", math.log10(before[0]))  # leave the shared fixture as it was
    params.set_noise("R", math.log10(before[1]))


def test_no_message_can_make_viser_open_its_share_tunnel(protected, monkeypatch, caplog):
    calls = []
    monkeypatch.setattr(viser.ViserServer, "request_share_url", lambda *a, **k: calls.append(a))
    served = protected.served
    request = encode(viser._messages.ShareUrlRequest())
    direct = f"ws://127.0.0.1:{served.viser.get_port()}/"  # bypassing the proxy, with its key
    key = upstream_headers(served.tokens.upstream, OPERATOR)
    proxied = f"ws://127.0.0.1:{served.proxy.port}/?token={served.tokens.operator}"

    async def ask(url: str, headers: dict[str, str] | None = None) -> None:
        async with ProbeClient(url, headers) as c:
            await c.receive_for(0.3)
            await c.send(request)
            await c.receive_for(0.7)

    with caplog.at_level(logging.WARNING, logger="legcap.dashboard"):
        asyncio.run(ask(proxied))
        asyncio.run(ask(direct, key))
    assert calls == []  # viser's handler never ran (it would call request_share_url)
    assert served.proxy.counters.dropped.get("ShareUrlRequest", 0) >= 1
    assert any("share link" in r.getMessage() for r in caplog.records)
    assert any("dropped a message" in r.getMessage() for r in caplog.records)  # at viser's port


# -- clients coming and going ---------------------------------------------------------------------


# The test aborts half of its connections mid-stream (a laptop lid closing); a server thread that
# is shutting down may then leave the socket of such a connection to the garbage collector. That
# warning is expected here, so it is collected (gc) and ignored in this test only.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_ten_clients_connecting_and_leaving_never_disturb_the_stream_or_the_recording(tmp_path):
    frames = []
    out = tmp_path / "rec"
    with BackgroundReplay(
        DEMO_SESSION, loop=False, record=out, duration_s=8.0, extra_sinks=[frames.append]
    ) as bg:
        url = websocket_url(bg.served)

        async def churn() -> int:
            opened = 0
            while not bg.finished.is_set():
                clients = [ProbeClient(url) for _ in range(10)]
                try:
                    for c in clients:
                        await c.__aenter__()
                        opened += 1
                    await asyncio.gather(*(c.receive_for(0.3) for c in clients))
                except (OSError, websockets.exceptions.WebSocketException):
                    assert bg.finished.is_set()  # only the end of the replay may refuse us
                for c in clients[:5]:
                    if c.ws is not None:
                        await c.__aexit__()  # closed cleanly
                for c in clients[5:]:
                    if c.ws is not None:
                        c.ws.transport.abort()  # vanished (a closed laptop lid)
                        await c.ws.wait_closed()
            return opened

        opened = asyncio.run(churn())
    assert opened >= 20
    assert bg.served.proxy.counters.websockets_total >= opened
    # The pipeline's own consumers lose nothing (a display may skip frames under load: it shows
    # the latest state, which is what a slow browser should get).
    assert bg.pipeline.handovers[0].dropped == 0
    session = read_session(out)
    assert session.recording["state"] == "complete"
    counters = bg.pipeline.aligner.counters
    for j, seg in enumerate(session.config.sensors):
        assert session.read_sensor(seg).rows == counters[j].received
    ticks = [f.tick for f in frames]
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks)))  # every tick, in order
    import gc

    gc.collect()  # the aborted connections' sockets, if any, go now (see the mark above)


def test_opening_another_recording_from_the_dashboard_replaces_the_replay():
    import argparse
    import threading

    from legcap.dashboard import DashboardContext
    from legcap.dashboard.view import Dashboard
    from legcap.pipeline import Pipeline
    from legcap.runner import run_with_dashboard
    from legcap.sources.replay import ReplaySource

    def build(path):
        session = read_session(path, load_config())
        recordings = read_recordings(session)
        source = ReplaySource(recordings, session.config, loop=True)
        context = DashboardContext(
            f"replay of {path.name}", replay=source, recordings=recordings,
            reference=session.read_reference(), session_path=path,
            recordings_dir=DEMO_SESSION.parent,
        )  # fmt: skip
        return Pipeline(source, session.config, lateness_s=source.lateness_s), context

    first, context = build(DEMO_SESSION)
    args = argparse.Namespace(
        host="127.0.0.1", port=0, token=None, duration=6.0, open=False, allow_host=None, tls=None
    )

    def open_qmt() -> None:
        while not first.handovers:
            time.sleep(0.05)
        dashboard = next(h.consumer.__self__ for h in first.handovers)
        assert isinstance(dashboard, Dashboard)
        time.sleep(1.0)
        assert "qmt_legs" in [p.name for p in dashboard.sources.recordings_available()]
        with pytest.raises(Exception, match="expected one of"):
            dashboard.sources.open_recording("../../etc")
        dashboard.sources.open_recording("qmt_legs")

    opener = threading.Thread(target=open_qmt)
    opener.start()
    last = asyncio.run(run_with_dashboard(first, context, args, keep_open=False, reopen=build))
    opener.join()
    assert last is not first and last.frames > 0
    assert last.source.duration_s != first.source.duration_s  # the qmt recording is playing


def test_live_sensors_can_be_identified_swapped_and_saved_from_the_dashboard(tmp_path):
    from dataclasses import replace

    import yaml

    from legcap.ble.acquisition import DotSource
    from legcap.dashboard import DashboardContext, serve_dashboard
    from legcap.dashboard.panels import health_text
    from legcap.emulation.dots import EmulatedClient, EmulatedScanner, emulated_set
    from legcap.pipeline import Pipeline

    dots = emulated_set(seconds=30, seed=2)
    cfg = load_config()
    cfg = replace(
        cfg, sensors={s: replace(cfg.sensors[s], address=d.address) for s, d in dots.items()}
    )
    source = DotSource(
        cfg, scanner=EmulatedScanner, client_factory=EmulatedClient, scan_timeout_s=0.1
    )
    frames = []
    out = {}

    async def run() -> None:
        pipeline = Pipeline(source, cfg)
        pipeline.add_sink(frames.append, maxsize=10**6)
        context = DashboardContext("live test", live=source)
        served = serve_dashboard(pipeline, context, asyncio.get_running_loop(), port=0)
        d = served.dashboard

        def operate() -> None:
            while len(frames) < 60:
                time.sleep(0.05)
            out["health"] = health_text(d)
            out["identify"] = d.sources.identify("thigh_left")
            out["reset"] = d.sources.heading_reset()
            out["scan"] = d.sources.scan()
            out["swap"] = d.sources.reassign("thigh_left", dots["thigh_right"].address)
            with pytest.raises(Exception, match="not one of"):
                d.sources.reassign("thigh_left", "00:11:22:33:44:55")
            time.sleep(0.5)
            out["saved"] = d.parameters.save_config("mapping")  # into the (test's) data folder
            pipeline.stop()

        await stream_while(pipeline, served, operate)

    asyncio.run(run())
    assert "| Battery % | Clock | Notify |" in out["health"] and "| acquire |" in out["health"]
    assert dots["thigh_left"].identified == 1 and "blinks" in out["identify"]
    assert all(dot.heading_resets == 1 for dot in dots.values()) and "heading reset" in out["reset"]
    assert dots["pelvis"].address in out["scan"] and "dBm" in out["scan"]
    saved = yaml.safe_load(Path(out["saved"]).read_text())
    assert saved["sensors"]["thigh_left"]["address"] == dots["thigh_right"].address
    assert saved["sensors"]["thigh_right"]["address"] == dots["thigh_left"].address
    health = {h.segment: h.address for h in source.health}
    assert health["thigh_left"] == dots["thigh_right"].address


def test_the_pedalling_line_reports_cadence_from_the_trace_window_and_says_when_not_cycling():
    from types import SimpleNamespace

    from legcap.dashboard.panels import pedalling_text
    from legcap.dashboard.traces import TraceWindow

    traces = TraceWindow(3600)
    d = SimpleNamespace(traces=traces, rate_hz=60.0)
    assert "not cycling" in pedalling_text(d, 10.0)
    t = np.arange(900) / 60.0
    phase = 2 * np.pi * (50.0 / 60.0) * t  # 50 rpm
    traces.angles[:900, :4] = np.radians(
        np.stack(
            [
                70 - 40 * np.cos(phase),
                70 + 40 * np.cos(phase),
                40 - 20 * np.cos(phase),
                40 + 20 * np.cos(phase),
            ],
            axis=1,
        )
    )
    traces.n = traces.head = 900
    text = pedalling_text(d, 10.0)
    assert "cadence **50.0 rpm**" in text and "knee L 80° R 80°" in text


@pytest.mark.slow
def test_the_guided_calibration_counts_down_records_passes_and_applies(tmp_path):
    """Crooked straps on DOTs that never had a common heading reset."""
    from legcap import quaternion as quat
    from legcap.config import SEGMENTS
    from legcap.sources.simulator import SimulationSettings, simulate, write_simulation

    sim = simulate(
        SimulationSettings(
            seconds=30, seed=12, standing_s=6.0, mounting_error_deg=20.0, heading_offset_deg=40.0
        )
    )
    path = write_simulation(tmp_path / "crooked", sim)
    with BackgroundReplay(path, loop=False, record=tmp_path / "rec") as bg:
        d = bg.served.dashboard
        d.calibration.timing = (0.5, 2.0, 6.0)
        with pytest.raises(Exception, match="standing pose first"):
            d.calibration.start("pedalling")
        assert "starting in" in d.calibration.start("standing")
        deadline = time.monotonic() + 10
        while "Passed" not in d.calibration.status and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "Passed" in d.calibration.status, d.calibration.status
        d.calibration.start("pedalling")
        deadline = time.monotonic() + 15
        while "knees' flexion axis" not in d.calibration.status and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "Passed" in d.calibration.status, d.calibration.status
        assert "headings differed" in d.calibration.status
        assert "recording's calibrations" in d.apply_calibration()
        time.sleep(0.5)
        applied = np.array([bg.pipeline.config.sensors[s].mounting for s in SEGMENTS])
        legs = slice(1, 5)  # the pelvis's heading comes from its x-axis: its strap's yaw stays
        assert np.degrees(quat.angle_between(applied[legs], sim.mounting[legs])).max() < 2.0
        turns = np.array([bg.pipeline.config.sensors[s].heading_rad for s in SEGMENTS])
        want = sim.heading_offset[1] - sim.heading_offset  # relative to the left thigh's
        got = turns - turns[1]
        assert np.degrees(np.abs(np.angle(np.exp(1j * (got - want)))))[legs].max() < 2.0
        bg.stop()
    back = read_session(tmp_path / "rec")
    assert len(back.calibrations) == 1 and back.calibrations[0]["functional_s"] is not None
    np.testing.assert_allclose(
        [back.config.sensors[s].heading_rad for s in SEGMENTS], turns, atol=1e-5
    )


def test_a_calibration_while_the_subject_moves_fails_with_the_reason():
    with BackgroundReplay(DEMO_SESSION) as bg:  # the demo pedals from the start
        d = bg.served.dashboard
        d.calibration.timing = (0.2, 1.0, 1.0)
        d.calibration.start("standing")
        deadline = time.monotonic() + 8
        while "Failed" not in d.calibration.status and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "moved during the standing pose" in d.calibration.status
        with pytest.raises(Exception, match="nothing to apply"):
            d.apply_calibration()


def test_segment_axes_are_drawn_in_the_display_frame_whatever_the_subjects_heading():
    """Regression: the axes overlay applied the pelvis orientation twice (display rotation ⊗
    q_segment), so with the subject facing 40° off the navigation x-axis the drawn axes were 40°
    off the skeleton. A subject standing straight is drawn facing +x, thighs and shanks down."""
    from legcap import quaternion as quat
    from legcap.calibration import standing_targets
    from legcap.dashboard.scene import segments_in_display

    facing = [math.cos(math.radians(40.0)), math.sin(math.radians(40.0)), 0.0]
    drawn = segments_in_display(standing_targets(np.array(facing)))
    np.testing.assert_allclose(quat.rotate(drawn[0], [1.0, 0, 0]), [1.0, 0, 0], atol=1e-12)
    for leg in drawn[1:]:
        np.testing.assert_allclose(quat.rotate(leg, [1.0, 0, 0]), [0, 0, -1.0], atol=1e-12)
        np.testing.assert_allclose(quat.rotate(leg, [0, 1.0, 0]), [0, 1.0, 0], atol=1e-12)


def test_the_seek_slider_follows_the_playhead_so_typing_0_goes_back_to_the_start(protected):
    """Regression (issue 14 trial): the slider always showed 0, so typing 0 sent nothing."""
    from legcap.dashboard.panels import refresh_text

    d = protected.served.dashboard
    port = protected.served.proxy.port

    async def look() -> tuple[float, float]:
        token = protected.served.tokens.operator
        async with ProbeClient(f"ws://127.0.0.1:{port}/?token={token}") as c:
            await c.receive_for(0.5)
            panel = next(p for p in d.panels.values() if "seek" in p.handles)
            await asyncio.to_thread(wait_until, lambda: protected.source.position_s > 3.0)
            await asyncio.to_thread(refresh_text, d, panel)
            return float(panel.handles["seek"].value), protected.source.position_s

    shown, position = asyncio.run(look())
    assert shown >= 2.5 and abs(shown - position) <= 1.5, (shown, position)
