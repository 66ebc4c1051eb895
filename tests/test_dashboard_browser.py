"""The dashboard in a real headless Chromium (Debian chromium + Playwright's Python package)."""

import io
import math
import re
import time

import numpy as np
import pytest

from conftest import wait_until
from legcap.bundled import DEMO_SESSION
from legcap.devtools.background import BackgroundReplay
from legcap.formats.session import read_session

pytestmark = pytest.mark.browser


def _row(page, joint: str) -> list[float]:
    """The numbers of the "Now" table's row whose first cell is exactly `joint` ("left knee")."""
    cell = page.get_by_role("cell", name=joint, exact=True)
    text = page.locator("tr").filter(has=cell).first.inner_text()
    return [float(v) for v in re.findall(r"-?\d+\.\d+", text)]


def _mean_after(page) -> float:
    text = page.get_by_text("mean after filtering").first.inner_text()
    return float(re.search(r"mean after filtering\s+([\d.]+)", text).group(1))


@pytest.mark.slow
def test_demo_page_renders_with_labelled_sliders_and_live_parameters(browser, tmp_path):
    from PIL import Image

    with BackgroundReplay(DEMO_SESSION, record=tmp_path / "rec") as bg:
        page = browser.new_page()
        page.goto(bg.served.url())
        assert "token" not in page.url  # the redirect took it out of the address bar
        canvas = page.locator("canvas").first
        canvas.wait_for(timeout=60_000)
        page.get_by_text("Left thigh (hip to knee) L_p (cm)").wait_for(timeout=60_000)
        for label in ("Left thigh (hip to knee) L_p (cm)", "Right shank (knee to ankle) L_d (cm)"):
            assert page.get_by_text(label, exact=True).count() == 1, label
        time.sleep(1.5)
        pixels = np.asarray(Image.open(io.BytesIO(canvas.screenshot())).convert("L"), float)
        assert pixels.std() > 5  # the grid and the legs, not a blank canvas

        # Pause, then lengthen the left thigh: the displayed left knee moves.
        page.get_by_role("button", name="Play / pause").click()
        wait_until(lambda: bg.source.paused, 15.0)
        page.get_by_role("tab", name="Filter & signals").click()
        for label in ("log10 G (process noise)", "log10 R (measurement noise)"):
            assert page.get_by_text(label, exact=True).count() == 1, label
        time.sleep(0.8)  # the text panels refresh at 2 Hz
        knee = _row(page, "left knee")
        page.get_by_role("tab", name="Live view").click()
        thigh = page.get_by_role("slider").nth(0)
        thigh.focus()
        page.keyboard.press("ArrowRight")  # +0.5 cm
        page.keyboard.press("End")  # to the slider's maximum, 70 cm
        wait_until(
            lambda: abs(bg.served.dashboard.parameters.body.thigh_length_m["left"] - 0.70) < 1e-9,
            15.0,
        )
        page.get_by_role("tab", name="Filter & signals").click()
        time.sleep(0.8)
        moved = np.array(_row(page, "left knee")) - np.array(knee)
        assert np.linalg.norm(moved[:3]) == pytest.approx(25.0, abs=0.2)  # 45 → 70 cm

        # Moving R changes the whole-session after-filtering RMSE shown (same tab).
        before = _mean_after(page)
        r = page.get_by_role("slider").nth(1)  # G, R, then the traces' window
        r.focus()
        page.keyboard.press("End")  # log10 R = −1
        wait_until(lambda: abs(math.log10(bg.served.dashboard.parameters.r) + 1.0) < 1e-9, 15.0)
        wait_until(lambda: _mean_after(page) != before, 15.0)
        assert _mean_after(page) != pytest.approx(before, rel=1e-3)

        for _ in range(3):  # reloading never disturbs the stream or the recording
            page.reload()
            page.locator("canvas").first.wait_for(timeout=60_000)
        page.close()
    back = read_session(tmp_path / "rec")  # the recording went on undisturbed throughout
    assert back.recording["state"] == "complete"
    for j, seg in enumerate(back.config.sensors):
        assert back.read_sensor(seg).rows == bg.pipeline.aligner.counters[j].received


@pytest.mark.slow
def test_a_browser_without_the_token_is_rejected_and_a_viewer_cannot_move_a_slider(browser):
    with BackgroundReplay(DEMO_SESSION, token="browser-test-operator-token") as bg:
        served = bg.served
        page = browser.new_page()
        sockets = []
        page.on("websocket", lambda ws: sockets.append(ws))
        response = page.goto(f"http://127.0.0.1:{served.proxy.port}/")
        assert response.status == 401
        assert "access link" in page.content()
        time.sleep(1.0)
        assert sockets == [] and page.locator("canvas").count() == 0

        page.goto(served.url("viewer"))
        page.get_by_text("View only").first.wait_for(timeout=60_000)
        page.get_by_text("Left thigh (hip to knee) L_p (cm)").wait_for()
        assert page.get_by_role("slider").count() == 0  # disabled sliders have no thumb
        box = page.locator("input.mantine-NumberInput-input").first
        before = served.dashboard.parameters.body.thigh_length_m["left"]
        box.click(force=True)
        page.keyboard.type("60")
        page.keyboard.press("Enter")
        time.sleep(1.0)
        assert served.dashboard.parameters.body.thigh_length_m["left"] == before
        assert served.proxy.counters.dropped.get("GuiUpdateMessage", 0) >= 1  # it tried
        page.close()
