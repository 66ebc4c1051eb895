"""A replay + dashboard running on its own thread and event loop, for the tests, the benchmarks
and the screenshot script (the command line runs the same `legcap.runner` on the main thread)."""

from __future__ import annotations

import asyncio
import ssl
import threading
from collections.abc import Callable
from pathlib import Path

from legcap import runner
from legcap.config import load_config
from legcap.dashboard import ServedDashboard
from legcap.datafolder import DataFolder
from legcap.formats.session import read_session
from legcap.pipeline import Consumer, Pipeline
from legcap.processing import read_recordings
from legcap.sources.replay import ReplaySource


class BackgroundReplay:
    """`with BackgroundReplay(session_dir) as bg:` — `bg.served.url()` (the operator's access
    link), `bg.pipeline`, …"""

    def __init__(
        self,
        session_dir: Path,
        *,
        loop: bool = True,
        record: Path | None = None,
        host: str = "127.0.0.1",
        token: str | None = None,
        tls: ssl.SSLContext | None = None,
        duration_s: float | None = None,
        extra_sinks: list[Consumer] | None = None,
        data: DataFolder | None = None,
    ) -> None:
        self.session = read_session(session_dir, load_config())
        self.recordings = read_recordings(self.session)
        self.looping, self.record, self.host, self.token = loop, record, host, token
        self.tls = tls
        self.duration_s = duration_s
        self.extra_sinks = extra_sinks or []
        self.data = data  # the dashboard's data folder (default: DataFolder.choose())
        self.served: ServedDashboard | None = None
        self.pipeline: Pipeline | None = None
        self.source: ReplaySource | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self.finished = threading.Event()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="legcap-background-replay")

    def __enter__(self) -> BackgroundReplay:
        self._thread.start()
        self._ready.wait(60)
        if self._error is not None:
            raise self._error
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        if self.loop is not None and self.pipeline is not None and not self.finished.is_set():
            self.loop.call_soon_threadsafe(self.pipeline.stop)
        self._thread.join(30)

    def call(self, fn: Callable[[], object]) -> None:
        """Run `fn()` on the pipeline's loop (the replay controls live there)."""
        assert self.loop is not None
        self.loop.call_soon_threadsafe(fn)

    def _main(self) -> None:
        try:
            asyncio.run(self._run())
        except BaseException as exc:
            self._error = exc
            self._ready.set()

    async def _run(self) -> None:
        self.loop = asyncio.get_running_loop()
        wired = runner.replay(
            self.session, self.recordings, title=f"replay of {self.session.path.name}",
            recorded_by="background", loop=self.looping, record=self.record,
            sinks=self.extra_sinks, sink_queue=100_000, data=self.data,
        )  # fmt: skip
        self.source, self.pipeline = wired.source, wired.pipeline
        async with runner.serving(
            self.pipeline, wired.context, host=self.host, port=0, token=self.token, tls=self.tls
        ) as self.served:
            self._ready.set()
            try:
                await self.pipeline.run(self.duration_s)
            finally:
                self.finished.set()
