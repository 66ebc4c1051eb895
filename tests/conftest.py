"""Shared test helpers: where ../shared is, the skip-or-fail rule for optional parts, one
simulated session for the modules that only read it, and the order the two workers take the
modules in.

A test that needs an optional part (a browser, dbus-daemon, opensim, the ../shared data) skips
with the reason where it is absent — and fails instead when LEGCAP_REQUIRE_ALL=1 (CI sets it).
"""

from __future__ import annotations

import asyncio
import hashlib
import importlib.util
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from legcap.sources.simulator import SimulationSettings, simulate, write_simulation

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
REQUIRE_ALL = os.environ.get("LEGCAP_REQUIRE_ALL") == "1"


def pytest_configure(config: pytest.Config) -> None:
    """Compile numba's kernels once, before the xdist workers start. On a fresh checkout (no
    cache yet) each worker and each `legcap` subprocess started meanwhile would otherwise compile
    them itself (~17 s each), all at once on two cores; afterwards every process loads the cache.
    The two filter kernels (isotropic and 4×4 noise) compile at the same time in a process each,
    the live kinematics here meanwhile: numba compiles on one core.
    """
    if hasattr(config, "workerinput"):  # an xdist worker: the controller compiled already
        return
    from legcap.config import Config
    from legcap.kinematics import frame_kinematics

    code = (
        "from legcap.qkf import FilterSettings; from legcap.smoother import warm_up; "
        "warm_up(FilterSettings(G={!r}))"
    )
    kernels = [
        subprocess.Popen([sys.executable, "-c", code.format(G)])
        for G in (1e-6, (1e-6, 1e-6, 2e-6, 2e-6))
    ]
    cfg = Config()
    frame_kinematics(np.tile([1.0, 0, 0, 0], (2, 5, 1)), cfg.mountings(), cfg.body, cfg.headings())
    for process in kernels:
        if process.wait() != 0:
            raise pytest.UsageError("compiling the filter kernels failed (see above)")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Modules with a test marked `slow` first: `--dist loadfile` hands the modules out in this
    order, and a long module started last would leave one worker running it alone."""
    slow = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow)  # stable: otherwise as collected


@pytest.fixture(autouse=True)
def private_home(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Every test (and every `legcap` it starts) has a fresh $HOME: nothing ever writes into the
    real data folder ~/legcap."""
    home = tmp_path_factory.mktemp("home")
    monkeypatch.setenv("HOME", str(home))
    return home


def wait_until(predicate: Callable[[], object], timeout: float = 30.0) -> None:
    """Poll `predicate` (10 Hz) until it holds; an AssertionError after `timeout` seconds (a
    guard against hanging, generous for a loaded machine, never a timing assertion)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.1)
    raise AssertionError("condition not reached in time")


async def stream_while(pipeline: Any, served: Any, operate: Callable[[], None]) -> None:
    """Run `pipeline` (at most 20 s; `operate` stops it) while `operate` acts on the dashboard
    `served` from a thread of its own, then close the dashboard."""
    worker = threading.Thread(target=operate)
    worker.start()
    await pipeline.run(20.0)
    await asyncio.to_thread(worker.join)
    await asyncio.to_thread(served.close)


class FakeClock:
    """A monotonic clock (s) that moves only when a test sets `now`."""

    def __init__(self, now: float = 100.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def require(condition: bool, reason: str) -> None:
    """Skip (or, with LEGCAP_REQUIRE_ALL=1, fail) unless `condition` holds."""
    if condition:
        return
    if REQUIRE_ALL:
        pytest.fail(f"required part missing (LEGCAP_REQUIRE_ALL=1): {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """A headless Chromium page context at 1400×900 (legcap.devtools.browser), one per module."""
    from legcap.devtools.browser import chromium_path, headless_browser

    require(chromium_path() is not None, "chromium not found (Debian package chromium)")
    require(
        importlib.util.find_spec("playwright") is not None,
        "playwright not installed (pip install -e '.[test]')",
    )
    with headless_browser(1400, 900) as ctx:
        # A guard, not a timing: software WebGL on two busy cores (CI runs two browser modules
        # at once) can hold a click for longer than Playwright's 30 s default.
        ctx.set_default_timeout(90_000)
        yield ctx


def shared_file(relative: str) -> Path:
    """A file from ../shared, or skip/fail with a clear reason when it is absent."""
    path = SHARED / relative
    require(path.exists(), f"{path} is absent (the ../shared folder beside the project)")
    return path


def require_executable(name: str, package: str) -> str:
    """An executable on PATH, or skip/fail naming the Debian package that provides it."""
    found = shutil.which(name)
    require(found is not None, f"{name} not found (install the Debian package {package})")
    return found  # type: ignore[return-value]


# The shared simulated session: 4 s standing still, then pedalling, 3 % of the samples lost,
# with reference truth: 20 s at 60 Hz, 1200 ticks. A module that needs other simulator
# settings for the behaviour it tests (white noise, crooked straps, a loss rate or cadence it
# asserts on) simulates its own.
SIMULATED = SimulationSettings(seconds=20.0, seed=2, loss=0.03, standing_s=4.0)


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(folder.rglob("*")):
        h.update(str(f.relative_to(folder)).encode())
        if f.is_file():
            h.update(f.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="session")
def simulated_session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The folder of the shared simulated session (SIMULATED), written once per test process.

    Read only: a test that writes into its session (calibrate, export, …) takes
    `simulated_session_copy`; a change is reported when the session ends."""
    path = write_simulation(tmp_path_factory.mktemp("shared") / "simulated", simulate(SIMULATED))
    before = _digest(path)
    yield path
    assert _digest(path) == before, f"a test wrote into the shared session {path}"


@pytest.fixture
def simulated_session_copy(simulated_session: Path, tmp_path: Path) -> Path:
    """A private copy of the shared simulated session, for a test that writes into it."""
    return Path(shutil.copytree(simulated_session, tmp_path / "simulated"))
