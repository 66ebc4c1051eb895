"""Take the README's screenshot of the dashboard: the demo replay in headless Chromium.

python bench/screenshot.py [--out docs/clinician_view.png] [--seconds 6] [--tab "Live view"]
python bench/screenshot.py --progress [--out docs/progress_chart.png]   (the Sessions tab's
    progress chart, for three simulated sessions of one subject whose knee flexion grows)
python bench/screenshot.py --guided [--out docs/guided_session.png]   (the Guided session tab
    after standing and pedalling on recordings/sim_guided_40s)

The default is the clinician's view (the Live view tab) at 1600×1000.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from legcap.bundled import DEMO_SESSION, recording
from legcap.datafolder import DataFolder
from legcap.devtools.background import BackgroundReplay
from legcap.devtools.browser import headless_browser
from legcap.sources.simulator import SimulationSettings, simulate, write_simulation

SUBJECT = "P-001"


def progress_data(root: Path) -> Path:
    """Three weekly pedalling sessions of SUBJECT, the knee bending further each week."""
    for week, knee_max in enumerate((85.0, 97.0, 110.0), start=1):
        settings = SimulationSettings(seconds=20.0, seed=week, knee_flexion_deg=(30.0, knee_max))
        folder = write_simulation(root / "sessions" / f"week-{week}", simulate(settings))
        doc = yaml.safe_load((folder / "session.yaml").read_text())
        started = f"2026-12-{7 * week:02d}_09:00:00_000 UTC"
        doc["recording"] = {"state": "complete", "started": started, "ended": started,
                            "subject": {"id": SUBJECT, "affected_side": "left"}}  # fmt: skip
        (folder / "session.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    return root / "sessions" / "week-3"


def progress_shot(out: Path) -> None:
    """The Sessions tab with SUBJECT chosen: the progress chart and its table."""
    with tempfile.TemporaryDirectory() as tmp:
        session = progress_data(Path(tmp))
        with (
            BackgroundReplay(session, data=DataFolder(Path(tmp))) as bg,
            headless_browser() as browser,
        ):
            assert bg.served is not None
            page = browser.new_page()
            page.goto(bg.served.url())
            page.get_by_text("Left thigh (hip to knee) L_p (cm)").wait_for(timeout=60_000)
            page.get_by_role("tab", name="Sessions").click()
            page.get_by_text("3 sessions in").wait_for(timeout=120_000)
            panel = next(iter(bg.served.dashboard.panels.values()))
            page.locator(f'[id="{panel.handles["sessions_subject"]._impl.uuid}"]').click()
            page.get_by_role("option", name=SUBJECT).click()
            page.get_by_text(f"Progress of {SUBJECT}").wait_for(timeout=60_000)
            time.sleep(1.0)
            chart = page.locator(".uplot", has_text="Knee flexion by session").first
            chart.scroll_into_view_if_needed()
            out.parent.mkdir(parents=True, exist_ok=True)
            chart.screenshot(path=str(out))


def guided_shot(out: Path) -> None:
    """The Guided session tab once the standing pose and the pedalling bout are calibrated."""
    with (
        tempfile.TemporaryDirectory() as tmp,
        BackgroundReplay(recording("sim_guided_40s"), data=DataFolder(Path(tmp))) as bg,
        headless_browser(1600, 1000) as browser,
    ):
        assert bg.served is not None
        cal = bg.served.dashboard.calibration
        cal.timing = (0.5, 3.0, 10.0)
        bg.call(lambda: bg.source.seek(0.0))
        cal.start("standing")
        _until(lambda: cal.result is not None)
        _until(lambda: bg.source.position_s > 9.0)
        cal.start("functional")
        _until(lambda: cal.phase == "idle" and cal.functional is not None)
        bg.call(bg.source.pause)
        page = browser.new_page()
        page.goto(bg.served.url())
        page.get_by_role("tab", name="Guided session").click()
        page.get_by_text("Motion seen:").first.wait_for(timeout=60_000)
        _close_notice(page)
        time.sleep(2.0)
        out.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(out), timeout=180_000)


def _close_notice(page: Any) -> None:
    """viser's "software WebGL" notice: true here, noise in a picture."""
    notice = page.locator(".mantine-Notification-closeButton")
    if notice.count():
        notice.first.click()


def _until(condition: Callable[[], bool], guard_s: float = 120.0) -> None:
    end = time.monotonic() + guard_s
    while not condition():
        if time.monotonic() > end:
            raise SystemExit("screenshot: the replay did not get there in time")
        time.sleep(0.1)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/clinician_view.png")
    p.add_argument("--seconds", type=float, default=6.0, help="replay time before the shot")
    p.add_argument("--tab", default="Live view", help="panel tab to show")
    p.add_argument("--size", default="1600x1000", help="browser window, WIDTHxHEIGHT")
    p.add_argument("--progress", action="store_true", help="the Sessions tab's progress chart")
    p.add_argument("--guided", action="store_true", help="the Guided session tab, calibrated")
    args = p.parse_args()
    for wanted, default, shot in (
        (args.progress, "docs/progress_chart.png", progress_shot),
        (args.guided, "docs/guided_session.png", guided_shot),
    ):
        if wanted:
            out = Path(default if args.out == p.get_default("out") else args.out)
            shot(out)
            print(f"wrote {out}")
            return 0
    width, height = (int(v) for v in args.size.split("x"))
    with BackgroundReplay(DEMO_SESSION) as bg, headless_browser(width, height) as browser:
        assert bg.served is not None
        page = browser.new_page()
        page.goto(bg.served.url())
        page.get_by_role("tab", name=args.tab).click()
        time.sleep(1.0)
        _close_notice(page)
        time.sleep(args.seconds)
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(out), timeout=180_000)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
