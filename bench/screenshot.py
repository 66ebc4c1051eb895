"""Take the README's screenshot of the dashboard: the demo replay in headless Chromium.

python bench/screenshot.py [--out docs/clinician_view.png] [--seconds 6] [--tab "Live view"]

The default is the clinician's view (the Live view tab) at 1600×1000.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from legcap.bundled import DEMO_SESSION
from legcap.devtools.background import BackgroundReplay
from legcap.devtools.browser import headless_browser


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/clinician_view.png")
    p.add_argument("--seconds", type=float, default=6.0, help="replay time before the shot")
    p.add_argument("--tab", default="Live view", help="panel tab to show")
    p.add_argument("--size", default="1600x1000", help="browser window, WIDTHxHEIGHT")
    args = p.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    with BackgroundReplay(DEMO_SESSION) as bg, headless_browser(width, height) as browser:
        assert bg.served is not None
        page = browser.new_page()
        page.goto(bg.served.url())
        page.get_by_role("tab", name=args.tab).click()
        time.sleep(1.0)
        notice = page.locator(".mantine-Notification-closeButton")
        if notice.count():  # viser's "software WebGL" notice: true here, noise in a picture
            notice.first.click()
        time.sleep(args.seconds)
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(out), timeout=180_000)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
