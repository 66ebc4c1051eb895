"""Clocks for the asyncio pipeline: the real one, and a virtual one that lets tests run fast.

Everything that waits for time in the pipeline (replay pacing, status intervals, durations) asks a
`Clock`, never `time` or `asyncio.sleep` directly.
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on a monotonic scale."""
        ...

    async def sleep(self, seconds: float) -> None: ...


class MonotonicClock:
    """Real time: `time.monotonic` and `asyncio.sleep`."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds))


class VirtualClock:
    """Time that jumps: `sleep` advances `now` at once (and yields to other tasks)."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = start

    def now(self) -> float:
        return self._t

    async def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self._t += seconds
        await asyncio.sleep(0)
