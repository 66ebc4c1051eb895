"""Take the README's screenshot of the dashboard: the demo replay in headless Chromium.

python bench/screenshot.py [--out bench/dashboard.png] [--seconds 6]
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
    p.add_argument("--out", default="bench/dashboard.png")
    p.add_argument("--seconds", type=float, default=6.0, help="replay time before the shot")
    p.add_argument("--tab", default="Statistics", help="panel tab to show")
    args = p.parse_args()
    with BackgroundReplay(DEMO_SESSION) as bg, headless_browser() as browser:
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
        page.screenshot(path=str(out))
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
