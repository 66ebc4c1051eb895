"""Every chart draws their curves in a real headless Chromium (software rendering), at a
large and a small window, with the machine idle and with every core kept busy.

Issue 14: at 1600×1000 on a loaded machine the charts showed empty axes about 1 s wide beside
their data, for good (the cause: legcap.dashboard.charts's docstring).
"""

import base64
import contextlib
import io
import os
import subprocess
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest

from conftest import wait_until
from legcap.bundled import DEMO_SESSION, recording
from legcap.devtools.background import BackgroundReplay

pytestmark = [pytest.mark.browser, pytest.mark.slow]

#: Every uPlot in the page: its title, its canvas (PNG) and its plot area's box on it (canvas
#: pixels), and per series whether it has finite
#: data, its line width and its stroke colour (as uPlot resolved it).
CHARTS_JS = """() => [...document.querySelectorAll('.uplot')].map(root => {
    const tp = Object.values(window.__viserTestpoints?.uplots ?? {}).find(v => v.chart.root === root);
    if (!tp) return null;
    const c = tp.chart;
    return {
        title: root.querySelector('.u-title')?.textContent ?? '',
        visible: root.getClientRects().length > 0,
        n: c.data[0].length,
        png: c.ctx.canvas.toDataURL('image/png'),
        area: [c.bbox.left, c.bbox.top, c.bbox.width, c.bbox.height],
        scales: Object.fromEntries(Object.entries(c.scales).map(([k, s]) => [k, [s.min, s.max]])),
        size: [c.width, c.height],
        series: c.series.slice(1).map((s, i) => ({
            label: s.label, width: s.width,
            stroke: typeof s.stroke === 'function' ? s.stroke(c, i + 1) : s.stroke,
            finite: Array.from(c.data[i + 1]).some(Number.isFinite),
            range: (d => d.length ? [Math.min(...d), Math.max(...d)] : null)(
                Array.from(c.data[i + 1]).filter(Number.isFinite)),
        })),
    };
})"""


@pytest.fixture(scope="module")
def replay() -> Iterator[BackgroundReplay]:
    with BackgroundReplay(DEMO_SESSION) as bg:
        yield bg


@pytest.fixture(scope="module")
def replay_without_reference() -> Iterator[BackgroundReplay]:
    """Real DOT recordings, as every live session: no reference positions."""
    with BackgroundReplay(recording("qmt_legs")) as bg:
        yield bg


@contextlib.contextmanager
def cores_busy() -> Iterator[None]:
    """One busy loop per core, as on a clinic PC doing other work."""
    burners = [
        # at the lowest priority: they load both cores for this page (throttled 4× besides) but
        # must not starve the browser tests of the other worker
        subprocess.Popen(["nice", "-n", "19", sys.executable, "-c", "while True: pass"])
        for _ in range(os.cpu_count() or 2)
    ]
    try:
        yield
    finally:
        for b in burners:
            b.kill()
        for b in burners:
            b.wait()


def _rgb(colour: str) -> np.ndarray:
    assert colour.startswith("#") and len(colour) == 7, colour
    return np.array([int(colour[i : i + 2], 16) for i in (1, 3, 5)], float)


#: Where the charts are: the Live view's joint angles; the engineering tab's quaternion, joint
#: position and whole-session error CDF (which needs a reference).
TABS = {"Live view": 1, "Filter & signals": 3}
TABS_WITHOUT_REFERENCE = {"Live view": 1, "Filter & signals": 2}


def _stroke_pixels(
    page, url: str, width: int, height: int, tabs: dict[str, int] = TABS
) -> tuple[dict, dict]:
    """Chart title → {series label: pixels of its stroke colour inside the plot area} for every
    solid, finite series drawn at least 2 px wide (the thin raw curves may lie under them), on
    every tab that has charts; and chart title → its uPlot state (scales, size, data ranges), for
    the failure message."""
    from PIL import Image

    page.set_viewport_size({"width": width, "height": height})
    page.goto(url)
    counts: dict[str, dict[str, int]] = {}
    states: dict[str, dict] = {}
    for name, n_charts in tabs.items():
        tab = page.get_by_role("tab", name=name)
        tab.wait_for(timeout=60_000)
        tab.click(no_wait_after=True)  # the token redirect may still be pending on a busy machine
        page.locator(".uplot:visible").first.wait_for(timeout=60_000)

        def filled(n_charts: int = n_charts) -> bool:
            info = [c for c in page.evaluate(CHARTS_JS) if c is not None and c["visible"]]
            return len(info) == n_charts and all(c["n"] >= 50 for c in info)

        wait_until(filled, 60.0)
        time.sleep(1.5)  # several 5 Hz updates after the window has filled
        for chart in page.evaluate(CHARTS_JS):
            if chart is None or not chart["visible"]:
                continue
            png = base64.b64decode(chart["png"].split(",", 1)[1])
            left, top, w, h = (round(v) for v in chart["area"])
            canvas = Image.open(io.BytesIO(png)).convert("RGB")
            rgb = np.asarray(canvas.crop((left, top, left + w, top + h)), float)
            counts[chart["title"]] = {
                s["label"]: int((np.abs(rgb - _rgb(s["stroke"])).max(axis=2) <= 40).sum())
                for s in chart["series"]
                if s["finite"] and s["width"] >= 2
            }
            if os.environ.get("LEGCAP_CHART_PNG"):  # for a person debugging a failure
                canvas.save(
                    os.path.join(os.environ["LEGCAP_CHART_PNG"], f"{chart['title'][:20]}.png")
                )
            states[chart["title"]] = {k: chart[k] for k in ("n", "area", "size", "scales")} | {
                "ranges": {s["label"]: s["range"] for s in chart["series"]}
            }
    return counts, states


@pytest.mark.parametrize("busy", [False, True], ids=["idle", "busy"])
@pytest.mark.parametrize("size", [(1600, 1000), (900, 700)], ids=["1600x1000", "900x700"])
def test_every_trace_chart_draws_its_curves(browser, replay, size, busy):
    page = browser.new_page()
    if busy:  # and a slow PC: Chromium's own CPU throttling (DevTools protocol), 4× slower
        cdp = browser.new_cdp_session(page)
        cdp.send("Emulation.setCPUThrottlingRate", {"rate": 4})
    try:
        with cores_busy() if busy else contextlib.nullcontext():
            counts, states = _stroke_pixels(page, replay.served.url(), *size)
    finally:
        page.close()
    _assert_every_curve_drawn(counts, states)


def test_the_charts_draw_without_a_reference(browser, replay_without_reference):
    """The reference curves are NaN throughout; uPlot's y range was NaN, the position chart empty."""
    page = browser.new_page()
    try:
        url = replay_without_reference.served.url()
        counts, states = _stroke_pixels(page, url, 1600, 1000, TABS_WITHOUT_REFERENCE)
    finally:
        page.close()
    _assert_every_curve_drawn(counts, states, TABS_WITHOUT_REFERENCE)


def _assert_every_curve_drawn(counts: dict, states: dict, tabs: dict[str, int] = TABS) -> None:
    assert len(counts) == sum(tabs.values()), counts
    for title, per_series in counts.items():
        assert len(per_series) >= 2, (title, per_series)
        blank = {label: n for label, n in per_series.items() if n < 20}
        assert not blank, (
            f"{title}: no curve drawn for {blank} (all: {per_series}); {states[title]}"
        )
