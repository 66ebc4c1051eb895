"""The guided session through a real headless Chromium: a replay of the bundled session with
crooked straps (recordings/sim_guided_40s), driven by clicks: stand still, move, apply, record,
stop, finish; then the new session in the Sessions tab, its report, and the subject's progress
over the three earlier sessions in the data folder and this one."""

import math
import re
import time

import numpy as np
import pytest
import yaml

from conftest import wait_until
from legcap import quaternion as quat
from legcap.bundled import recording
from legcap.datafolder import DataFolder
from legcap.devtools.background import BackgroundReplay
from tests.sessions_data import SESSIONS, SUBJECT, make_data_folder

pytestmark = [pytest.mark.browser, pytest.mark.slow]
GUIDED = recording("sim_guided_40s")


def _field(page, label: str):
    """The text input after its label (viser's labels are not tied to their inputs)."""
    return page.get_by_text(label, exact=True).first.locator("xpath=following::input[1]")


def test_a_guided_session_on_a_replay_calibrates_records_and_finishes(browser, tmp_path):
    truth = yaml.safe_load((GUIDED / "session.yaml").read_text())["recording"]["true_mounting"]
    true_deg = np.degrees(quat.angle_between(np.array(truth), [1.0, 0.0, 0.0, 0.0]))
    data = make_data_folder(tmp_path / "data")  # three earlier sessions of SUBJECT
    with BackgroundReplay(GUIDED, data=DataFolder(data)) as bg:
        d = bg.served.dashboard
        d.calibration.timing = (1.0, 3.0, 10.0)  # a 1 s countdown: the pose starts 1 s in
        bg.call(bg.source.pause)
        bg.call(lambda: bg.source.seek(0.0))
        page = browser.new_page()
        page.goto(bg.served.url())
        page.get_by_role("tab", name="Guided session").click()
        stand = page.get_by_role("button", name="Stand still (3 s)")
        stand.wait_for(timeout=20_000)
        assert page.get_by_text("▶ 2. Stand still, then move (now)").count() == 1

        # Standing: the replay's first 6 s are the standing pose.
        stand.click()
        # play at once (the step's 3 s run on the host's clock, and a slow browser would switch
        # tabs for Play / pause after them); Play / pause itself is clicked in the other tests
        wait_until(lambda: d.calibration.phase != "idle")  # the click reached the server
        bg.call(bg.source.resume)
        wait_until(lambda: d.calibration.result is not None or "✗" in d.calibration.status)
        assert d.calibration.result is not None, (d.calibration.status, bg.source.position_s)
        page.get_by_text("left thigh strap").first.wait_for(timeout=20_000)
        page.get_by_text(re.compile("press Move and pedal")).first.wait_for(timeout=5_000)

        # Moving: pedalling from 8 s on.
        wait_until(lambda: bg.source.position_s > 9.0)
        page.get_by_role("button", name=re.compile("^Move: pedal")).click()
        page.get_by_text("Motion seen: pedalling").first.wait_for(timeout=30_000)
        straps = page.get_by_text("Straps:").first.inner_text()
        found = {
            m.group(1): float(m.group(2))
            for m in re.finditer(
                r"(left thigh|right thigh|left shank|right shank) strap (\d+)°", straps
            )
        }
        order = ("left thigh", "right thigh", "left shank", "right shank")  # SEGMENTS[1:]
        assert set(found) == set(order), straps
        for j, name in enumerate(order, start=1):
            assert abs(found[name] - true_deg[j]) <= 3.0, (name, straps)
        page.get_by_role("button", name="Apply calibration").click()
        wait_until(lambda: d.calibration.applied)
        page.get_by_text("▶ 3. Record (now)").wait_for(timeout=10_000)

        # Record 10 s of pedalling with a pseudonym (from 12 s on: the replay loops at 40 s back
        # to the standing pose, which a slow machine would otherwise reach while recording).
        _field(page, "Subject ID (pseudonym)").fill(SUBJECT)
        page.keyboard.press("Tab")
        # A name that is not a bare name is refused, on the step itself (issue 15 trial: a
        # notification alone went unseen on a slow PC, and nothing seemed to happen).
        _field(page, "Session name").fill("guided/one")
        page.keyboard.press("Tab")
        time.sleep(0.5)  # the field reaches the server
        page.get_by_role("button", name="Start recording").click()
        page.get_by_text("✗ Not started: session name: expected a bare name").first.wait_for()
        assert not (tmp_path / "data" / "sessions" / "guided").exists()
        _field(page, "Session name").fill("guided_one")
        page.keyboard.press("Tab")
        time.sleep(0.5)  # the fields reach the server
        bg.call(lambda: bg.source.seek(12.0))
        page.get_by_role("button", name="Start recording").click()
        sessions = tmp_path / "data" / "sessions"
        wait_until(lambda: (sessions / "guided_one" / "session.yaml").is_file())
        started = bg.source.position_s
        wait_until(lambda: bg.source.position_s - started >= 10.0)
        page.get_by_role("button", name="Stop recording").click()
        page.get_by_text("▶ 4. Finish (now)").wait_for(timeout=30_000)
        summary = page.get_by_text("guided_one:").first.inner_text()
        seconds = float(re.search(r"guided_one: (\d+) s", summary).group(1))
        assert 9 <= seconds < 28, summary  # 10 s of replay from 12 s on, before its end at 40 s
        assert "pedalling at" in summary and "knee flexion ROM" in summary, summary
        link = page.get_by_role("link", name="Open the report of this session")
        assert link.get_attribute("href") == "reports/guided_one"
        saved = yaml.safe_load((sessions / "guided_one" / "session.yaml").read_text())
        assert saved["recording"]["subject"]["id"] == SUBJECT
        assert saved["calibrations"], "the applied calibration goes into the recording"
        assert math.isfinite(seconds)
        page.get_by_text(f"Progress of {SUBJECT}: 4 session(s)").first.wait_for(timeout=30_000)

        # The Sessions tab lists it; its report opens; the progress chart has four points.
        page.get_by_role("tab", name="Sessions").click()
        page.get_by_text(f"{len(SESSIONS) + 2} sessions in").wait_for(timeout=60_000)
        table = page.locator("table", has_text="Calibrated")
        row = table.locator("tr", has_text="guided_one")
        assert row.count() == 1 and SUBJECT in row.inner_text() and "yes" in row.inner_text()
        panel = next(iter(d.panels.values()))
        page.locator(f'[id="{panel.handles["sessions_subject"]._impl.uuid}"]').click()
        page.get_by_role("option", name=SUBJECT).click()
        page.locator(f"text=Progress of {SUBJECT} >> visible=true").first.wait_for(timeout=30_000)
        wait_until(lambda: page.evaluate(CHART_POINTS) == 4)
        page.locator(f'[id="{panel.handles["sessions_pick"]._impl.uuid}"]').click()
        page.get_by_role("option", name="guided_one").click()
        with page.context.expect_page() as opened:
            page.get_by_role("link", name="Open the report of guided_one").click()
        report = opened.value
        report.wait_for_load_state()
        html = report.content()
        assert "guided_one" in html and "Progress" in html, html[:2000]
        report.close()


#: The number of points the browser's progress chart draws (uPlot's own data, by its title).
CHART_POINTS = """() => {
    const tp = Object.values(window.__viserTestpoints?.uplots ?? {}).find(
        v => (v.chart.root.querySelector('.u-title')?.textContent ?? '').startsWith('Knee flexion by session'));
    return tp ? tp.chart.data[0].length : -1;
}"""
