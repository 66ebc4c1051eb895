"""The clinician's Live view in headless Chromium: the 3-D view frames the legs."""

import io
import time

import numpy as np
import pytest

from legcap.bundled import DEMO_SESSION
from legcap.devtools.background import BackgroundReplay

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def test_the_legs_fill_at_least_half_the_height_of_the_view(browser):
    from PIL import Image

    with BackgroundReplay(DEMO_SESSION) as bg:
        page = browser.new_page()
        page.set_viewport_size({"width": 1600, "height": 1000})
        page.goto(bg.served.url())
        page.get_by_text("Cadence").first.wait_for(timeout=90_000)
        page.get_by_text("floor arrow points the way the subject faces").wait_for()
        time.sleep(2.0)
        shot = page.screenshot(timeout=180_000)
        page.close()
    img = np.asarray(Image.open(io.BytesIO(shot)).convert("RGB"), int)
    h, w, _ = img.shape
    # The filtered skeleton is blue (scene.FILTERED_RGB, lit); the panel is on the right and
    # viser's axes widget in the bottom-left corner: both left out.
    scene = img[:, 100 : w - 420]
    r, g, b = scene[..., 0], scene[..., 1], scene[..., 2]
    blue = (b > r + 60) & (b > g + 30)
    rows = np.flatnonzero(blue.sum(axis=1) >= 2)
    assert rows.size, "no skeleton drawn"
    assert (rows.max() - rows.min()) / h >= 0.5
