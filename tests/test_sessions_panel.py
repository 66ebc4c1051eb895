"""The Sessions tab: its table and progress numbers, opening a data-folder session in the replay
(refused on live sensors, whose stream and recording go on), and the whole tab in a browser."""

import asyncio
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from sessions_data import BROKEN, SESSIONS, SUBJECT, make_data_folder

from conftest import stream_while, wait_until
from legcap.config import load_config
from legcap.dashboard.sessions_panel import (
    progress_scales,
    progress_series,
    progress_text,
    sessions_table,
)
from legcap.datafolder import DataFolder
from legcap.devtools.background import BackgroundReplay
from legcap.errors import UserError
from legcap.formats.session import read_session
from legcap.session_index import SessionEntry, SessionIndex


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return make_data_folder(tmp_path_factory.mktemp("sessions") / "data")


@pytest.fixture(scope="module")
def entries(data) -> list[SessionEntry]:
    return SessionIndex(data).refresh()


def _entry(**changes) -> SessionEntry:
    nan = math.nan
    base = SessionEntry(
        name="s", path=Path("s"), state="ok", problem="", subject="", affected_side="",
        started="2026-12-17T13:05:00Z", duration_s=nan, calibrated=False, cadence_rpm=nan,
        knee_peak_rad={"left": nan, "right": nan}, knee_rom_rad={"left": nan, "right": nan},
        hip_peak_rad={"left": nan, "right": nan}, symmetry_index_pct=nan,
    )  # fmt: skip
    return replace(base, **changes)


def test_the_table_lists_every_session_with_broken_ones_marked_and_their_reason(entries):
    table = sessions_table(entries)
    rows = [line for line in table.splitlines()[2:]]
    assert len(rows) == 4
    broken = next(r for r in rows if BROKEN.replace("-", "\\-") in r)
    assert "**broken**" in broken and "not valid YAML" in broken
    newest = rows[0]
    assert "2026\\-12\\-15 09:00" in newest and SUBJECT.replace("-", "\\-") in newest
    knee = round(math.degrees(entries[0].knee_rom_rad["left"]))
    right = round(math.degrees(entries[0].knee_rom_rad["right"]))
    assert f"| {knee} / {right} |" in newest


def test_every_value_from_a_folder_is_escaped_in_the_table():
    hostile = _entry(
        name="<img src=x onerror=alert(1)>", subject="[click](http://evil)",
        state="broken", problem="| injected | row |\n# heading",
    )  # fmt: skip
    table = sessions_table([hostile])
    assert "<img" not in table and "](http" not in table
    assert table.count("\n") == 2  # the problem's line break started no new row or block
    assert "\\| injected" in table


def test_the_progress_chart_has_one_point_per_session_in_degrees_oldest_first(entries):
    points = sorted((e for e in entries if e.state == "ok"), key=lambda e: e.started)
    x, peak_left, rom_left, peak_right, rom_right = progress_series(points)
    assert list(x) == [1.0, 2.0, 3.0]
    assert peak_left[0] == pytest.approx(math.degrees(points[0].knee_peak_rad["left"]))
    assert rom_right[2] == pytest.approx(math.degrees(points[2].knee_rom_rad["right"]))
    text = progress_text(SUBJECT, points)
    assert text.count("\n| ") == 4  # a head and three sessions
    assert "| 1 | 2026\\-12\\-01 09:00 |" in text


def test_the_progress_chart_scales_are_fixed_around_the_finite_values():
    """uPlot's auto y range was NaN, and the chart empty, when a first session lacked a value."""
    nan = math.nan
    x = np.array([1.0, 2.0, 3.0])
    scales = progress_scales((x, np.array([nan, 92.0, 97.0]), np.array([nan, nan, 61.0])))
    assert scales["x"]["range"] == (0.5, 3.5)
    assert scales["y"]["range"] == (50.0, 110.0)  # 61 − 5 and 97 + 5, on 10° steps
    assert progress_scales((x, np.full(3, nan)))["y"]["range"] == (0.0, 180.0)


def test_opening_a_data_folder_session_on_live_sensors_is_refused_and_the_stream_goes_on(
    data, tmp_path
):
    import shutil

    from legcap.ble.acquisition import DotSource
    from legcap.dashboard import DashboardContext, serve_dashboard
    from legcap.emulation.dots import EmulatedClient, EmulatedScanner, emulated_set
    from legcap.pipeline import Pipeline

    dots = emulated_set(seconds=30, seed=3)
    cfg = load_config()
    cfg = replace(
        cfg, sensors={s: replace(cfg.sensors[s], address=d.address) for s, d in dots.items()}
    )
    source = DotSource(
        cfg, scanner=EmulatedScanner, client_factory=EmulatedClient, scan_timeout_s=0.1
    )
    frames: list = []
    out: dict = {}
    own = DataFolder(tmp_path / "data")  # the recording below goes here, not into `data`
    there = Path(shutil.copytree(data / "sessions" / SESSIONS[0][0], own.sessions / "earlier"))

    async def run() -> None:
        pipeline = Pipeline(source, cfg)
        pipeline.add_sink(frames.append, maxsize=10**6)
        context = DashboardContext("live test", live=source, data=own)
        served = serve_dashboard(pipeline, context, asyncio.get_running_loop(), port=0)
        d = served.dashboard

        def operate() -> None:
            while len(frames) < 30:
                time.sleep(0.05)
            out["recording"] = Path(d.sources.start_recording("live-rec", {"id": "P-099"}))
            time.sleep(0.5)
            with pytest.raises(UserError, match="live sensors; it keeps streaming") as refused:
                d.sources.open_recording(there)
            out["refused"] = str(refused.value)
            out["request"] = d.open_request
            before = len(frames)
            time.sleep(1.0)
            out["more"] = len(frames) - before
            d.sources.stop_recording()
            pipeline.stop()

        await stream_while(pipeline, served, operate)

    asyncio.run(run())
    assert out["request"] is None and out["more"] > 30  # the stream went on at 60 Hz
    recorded = read_session(out["recording"])
    assert recorded.recording["state"] == "complete"
    assert recorded.read_sensor("pelvis").rows > 60


def test_a_replay_opens_only_sessions_directly_in_the_data_folder(data):
    with BackgroundReplay(data / "sessions" / SESSIONS[0][0], data=DataFolder(data)) as bg:
        sources = bg.served.dashboard.sources
        for outside in (data, data / "sessions" / SESSIONS[0][0] / "..", data / "elsewhere"):
            with pytest.raises(UserError, match="expected a session in"):
                sources.open_recording(outside)
        with pytest.raises(UserError, match="expected a session in"):
            sources.open_recording(data / "sessions" / BROKEN / "..")
        assert sources.open_request is None
        said = sources.open_recording(data / "sessions" / SESSIONS[2][0])
        assert sources.open_request == data / "sessions" / SESSIONS[2][0]
        assert SESSIONS[2][0] in said


@pytest.mark.browser
@pytest.mark.slow
def test_the_operators_sessions_tab_lists_filters_charts_and_opens_a_report(browser, data):
    with BackgroundReplay(data / "sessions" / SESSIONS[0][0], data=DataFolder(data)) as bg:
        served = bg.served
        page = browser.new_page()
        page.goto(served.url("operator"))
        page.get_by_text("Left thigh (hip to knee) L_p (cm)").wait_for(timeout=30_000)
        page.get_by_role("tab", name="Sessions").click()
        page.get_by_text("4 sessions in").wait_for(timeout=60_000)
        table = page.locator("table", has_text="Calibrated")
        rows = table.locator("tbody tr")
        assert rows.count() == 4
        broken = table.locator("tr", has_text=BROKEN)
        assert "broken" in broken.inner_text() and "not valid YAML" in broken.inner_text()

        panel = next(iter(served.dashboard.panels.values()))
        subject = panel.handles["sessions_subject"]
        page.locator(f'[id="{subject._impl.uuid}"]').click()
        page.get_by_role("option", name=SUBJECT).click()
        page.get_by_text(f"Progress of {SUBJECT}").wait_for(timeout=30_000)
        progress = page.locator("table", has_text="Knee symmetry index")
        assert progress.locator("tbody tr").count() == 3
        chart = panel.handles["progress_chart"]
        assert chart.visible and list(chart.data[0]) == [1.0, 2.0, 3.0]
        assert np.isfinite(np.asarray(chart.data[1:])).all()
        y_range = (
            "uuid => { const c = window.__viserTestpoints?.uplots?.[uuid]?.chart;"
            " return c ? [c.scales.y.min, c.scales.y.max] : null; }"
        )
        wait_until(lambda: page.evaluate(y_range, chart._impl.uuid) is not None, 30.0)
        low, high = page.evaluate(y_range, chart._impl.uuid)
        assert math.isfinite(low) and math.isfinite(high) and low < high  # drawn, not NaN

        with page.context.expect_page() as opened:
            page.get_by_role("link", name=f"Open the report of {SESSIONS[2][0]}").click()
        report = opened.value
        report.wait_for_load_state()
        assert SESSIONS[2][0] in report.content() and "Written by legcap" in report.content()
        assert report.url.endswith(f"/reports/{SESSIONS[2][0].replace(' ', '%20')}")
        report.close()
        page.close()

        viewer = browser.new_page()
        viewer.goto(served.url("viewer"))
        viewer.get_by_text("View only").first.wait_for(timeout=20_000)
        viewer.get_by_role("tab", name="Live view").wait_for()
        assert viewer.get_by_role("tab", name="Sessions").count() == 0
        viewer.close()
