"""Headless Chromium for the browser tests, the benchmarks and the README screenshot.

Debian's `chromium` driven by Playwright's Python package (no browser download); flags measured
in docs/dashboard.md (WebGL2 through SwiftShader, no network side traffic).
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from collections.abc import Iterator
from typing import Any

CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip


def chromium_path() -> str | None:
    for name in ("chromium", "chromium-browser"):
        if found := shutil.which(name):
            return found
    return None


@contextlib.contextmanager
def headless_browser(width: int = 1400, height: int = 900) -> Iterator[Any]:
    """A fresh persistent Chromium context (own empty profile): yields the Playwright context."""
    from playwright.sync_api import sync_playwright

    path = chromium_path()
    if path is None:
        raise RuntimeError("chromium not found (Debian: apt-get install chromium)")
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            profile, executable_path=path, headless=True, args=CHROMIUM_ARGS,
            viewport={"width": width, "height": height},
        )  # fmt: skip
        try:
            yield ctx
        finally:
            ctx.close()
