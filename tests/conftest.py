"""Shared test helpers: where ../shared is, and the skip-or-fail rule for optional parts.

A test that needs an optional part (a browser, dbus-daemon, opensim, the ../shared data) skips
with the reason where it is absent — and fails instead when LEGCAP_REQUIRE_ALL=1 (CI sets it).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
REQUIRE_ALL = os.environ.get("LEGCAP_REQUIRE_ALL") == "1"


def require(condition: bool, reason: str) -> None:
    """Skip (or, with LEGCAP_REQUIRE_ALL=1, fail) unless `condition` holds."""
    if condition:
        return
    if REQUIRE_ALL:
        pytest.fail(f"required part missing (LEGCAP_REQUIRE_ALL=1): {reason}")
    pytest.skip(reason)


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
