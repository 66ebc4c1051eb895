"""Clocks for the asyncio pipeline: the real one, and a virtual one that lets tests run fast.

Everything that waits for time in the pipeline (replay pacing, status intervals, durations) asks a
`Clock`, never `time` or `asyncio.sleep` directly.
"""

from __future__ import annotations

import asyncio
import heapq
import time
from collections.abc import Awaitable
from typing import Any, Protocol


async def first_of(*aws: Awaitable[Any]) -> None:
    """Wait until the first of several awaitables finishes; cancel (and await) the rest."""
    tasks = [asyncio.ensure_future(a) for a in aws]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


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
    """Simulated time for tests: no real waiting, and many tasks may sleep at once.

    A sleeper waits for its deadline; when the event loop has run out of other work (a few
    scheduling rounds without anything new), time jumps to the earliest deadline and wakes the
    tasks due then. Everything the tasks do between sleeps takes no simulated time.
    """

    #: scheduling rounds without a new sleeper before time moves on
    idle_rounds = 3

    def __init__(self, start: float = 0.0) -> None:
        self._t = start
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._seq = 0
        self._pending = False

    def now(self) -> float:
        return self._t

    async def sleep(self, seconds: float) -> None:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        self._seq += 1
        heapq.heappush(self._sleepers, (self._t + max(0.0, seconds), self._seq, fut))
        if not self._pending:
            self._pending = True
            loop.call_soon(self._idle, self._seq, 0)
        await fut

    def _idle(self, seq: int, rounds: int) -> None:
        loop = asyncio.get_running_loop()
        if seq != self._seq:  # someone went to sleep meanwhile: the loop is still busy
            loop.call_soon(self._idle, self._seq, 0)
            return
        if rounds < self.idle_rounds:
            loop.call_soon(self._idle, seq, rounds + 1)
            return
        self._pending = False
        while self._sleepers and self._sleepers[0][2].cancelled():
            heapq.heappop(self._sleepers)
        if not self._sleepers:
            return
        deadline = self._sleepers[0][0]
        self._t = max(self._t, deadline)
        while self._sleepers and self._sleepers[0][0] <= deadline:
            _, _, fut = heapq.heappop(self._sleepers)
            if not fut.done():
                fut.set_result(None)
        if self._sleepers:
            self._pending = True
            loop.call_soon(self._idle, self._seq, 0)
