"""Run a source through the pipeline into the dashboard or the terminal, until the duration or a
signal.

The one place where the stream's parts are put together:

    source (a replay, or the DOTs) → Pipeline (→ SessionRecorder) → sinks (terminal, dashboard)

`replay` and `live` wire a pipeline and say what the dashboard shows of it (`DashboardContext`);
`run` plays it, in the terminal (`run_until_signal`) or with the dashboard (`run_with_dashboard`),
and Ctrl-C or SIGTERM ends it cleanly (the recording is finalised). The command line (`legcap
demo`, `replay`, `live`) and the tests' thread wrapper `legcap.devtools.background` use these.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import ssl
import sys
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

from legcap.alignment import DEFAULT_LATENESS_S
from legcap.ble.acquisition import DotSource
from legcap.bundled import DEMO_SESSION
from legcap.config import SEGMENTS, Config
from legcap.dashboard import DashboardContext, ServedDashboard, serve_dashboard
from legcap.dashboard.door import is_loopback
from legcap.datafolder import DataFolder
from legcap.escaping import terminal
from legcap.formats.dotcsv import SensorRecording
from legcap.formats.session import Session
from legcap.pipeline import Consumer, Pipeline
from legcap.recorder import SessionRecorder
from legcap.sources.replay import ReplaySource

#: The next pipeline and what the dashboard shows of it, for a recording opened from the dashboard.
Reopen = Callable[[Path], tuple[Pipeline, DashboardContext]]


class RunOptions(Protocol):
    """How to run: the command line's --no-dashboard, --host, --port, --token, --duration (s;
    None: until the source ends or a signal), --open, --allow-host, and the TLS context of
    --cert/--key (`tls`, None for plain HTTP)."""

    @property
    def no_dashboard(self) -> bool: ...
    @property
    def host(self) -> str: ...
    @property
    def port(self) -> int: ...
    @property
    def token(self) -> str | None: ...
    @property
    def duration(self) -> float | None: ...
    @property
    def open(self) -> bool: ...
    @property
    def allow_host(self) -> list[str] | None: ...
    @property
    def tls(self) -> ssl.SSLContext | None: ...


@dataclass(frozen=True)
class Replay:
    """A session's replay wired into a pipeline, and what the dashboard shows of it."""

    source: ReplaySource
    pipeline: Pipeline
    context: DashboardContext


def _pipeline(
    source: ReplaySource | DotSource,
    *,
    record: Path | None,
    recorded_by: str,
    sinks: Sequence[Consumer],
    sink_queue: int,
    time_base: str | None = None,
    lateness_s: float = DEFAULT_LATENESS_S,
    subject: dict[str, str] | None = None,
) -> Pipeline:
    """The pipeline of `source`, recording into the new folder `record` when given (its
    session.yaml names the recorder `recorded_by` and the samples' `time_base`); a recording
    that fails is told on stderr at once."""
    recorder = None
    if record is not None:
        recorder = SessionRecorder(
            record, source.config, source=recorded_by, time_base=time_base, subject=subject
        ).open()
    pipeline = Pipeline(
        source, source.config, recorder=recorder, lateness_s=lateness_s, notice=_tell
    )
    for sink in sinks:
        pipeline.add_sink(sink, sink_queue)
    return pipeline


def replay(
    session: Session,
    recordings: dict[str, SensorRecording],
    *,
    title: str,
    recorded_by: str,
    speed: float = 1.0,
    loop: bool = False,
    record: Path | None = None,
    sinks: Sequence[Consumer] = (),
    sink_queue: int = 32,
    browse: bool = False,
    data: DataFolder | None = None,
    subject: dict[str, str] | None = None,
) -> Replay:
    """`recordings` of `session` played at `speed`× (looping) through a pipeline into `sinks`
    (each behind a hand-over of `sink_queue` frames), recorded into `record` labelled
    `recorded_by` (of `subject`: id, affected_side). With `browse` the dashboard may open the
    bundled recordings instead. The dashboard records and saves into `data` (default:
    `DataFolder.choose()`)."""
    source = ReplaySource(recordings, session.config, speed=speed, loop=loop)
    pipeline = _pipeline(
        source, record=record, recorded_by=recorded_by, sinks=sinks, sink_queue=sink_queue,
        lateness_s=source.lateness_s, subject=subject,
    )  # fmt: skip
    context = DashboardContext(
        title=title, replay=source, recordings=recordings, reference=session.read_reference(),
        session_path=session.path if browse else None,
        recordings_dir=DEMO_SESSION.parent if browse else None, data=data or DataFolder.choose(),
    )  # fmt: skip
    return Replay(source, pipeline, context)


@contextlib.contextmanager
def live_source(
    config: Config, *, emulate: str | None, sync: bool, start_notify: bool
) -> Iterator[tuple[DotSource, str | None]]:
    """The configured DOTs, or with `emulate` five emulated ones: "inprocess" (in this process)
    or "bluez" (behind an emulated BlueZ on a private D-Bus, reached through real bleak, for the
    duration of the block). Yields the source and what is emulated (None for real DOTs)."""
    scanner = client = None
    emulated = None
    with contextlib.ExitStack() as stack:
        if emulate == "inprocess":
            from legcap.emulation.dots import EmulatedClient, EmulatedScanner, emulated_set

            dots = emulated_set(rate_hz=int(config.rate_hz))
            addresses = [dots[seg].address for seg in SEGMENTS]
            scanner, client = EmulatedScanner, EmulatedClient
            emulated = "five emulated DOTs (in process) streaming simulated pedalling"
        elif emulate == "bluez":
            from legcap.emulation.bluez import EmulatorProcess
            from legcap.emulation.private_bus import private_bus, use_as_system_bus

            bus = stack.enter_context(private_bus())
            addresses = stack.enter_context(EmulatorProcess(bus, len(SEGMENTS))).addresses
            stack.enter_context(use_as_system_bus(bus))
            emulated = f"five emulated DOTs behind an emulated BlueZ on a private D-Bus ({bus})"
        if emulated is not None:
            sensors = {
                seg: replace(config.sensors[seg], address=addresses[j])
                for j, seg in enumerate(SEGMENTS)
            }
            config = replace(config, sensors=sensors)
        source = DotSource(
            config, scanner=scanner, client_factory=client, sync=sync, start_notify=start_notify
        )
        yield source, emulated


def live(
    source: DotSource,
    *,
    emulate: str | None,
    record: Path | None,
    sinks: Sequence[Consumer] = (),
    data: DataFolder | None = None,
    subject: dict[str, str] | None = None,
) -> tuple[Pipeline, DashboardContext]:
    """The DOTs' pipeline into `sinks`, recorded into `record` (of `subject`); and the dashboard's
    context (its title says which emulation `live_source` used, if any; it records into `data`)."""
    pipeline = _pipeline(
        source, record=record, recorded_by="legcap live", sinks=sinks, sink_queue=32,
        time_base=source.time_base, subject=subject,
    )  # fmt: skip
    title = "live: five DOTs" + (f" (emulated, {emulate})" if emulate else "")
    return pipeline, DashboardContext(title=title, live=source, data=data or DataFolder.choose())


def run(
    pipeline: Pipeline,
    context: DashboardContext,
    options: RunOptions,
    *,
    keep_open: bool = False,
    reopen: Reopen | None = None,
) -> Pipeline:
    """Run until the source ends, --duration passes or a signal; returns the last pipeline (a
    recording opened from the dashboard replaces the first one)."""
    if options.no_dashboard:
        asyncio.run(run_until_signal(pipeline, options.duration))
        return pipeline
    return asyncio.run(
        run_with_dashboard(pipeline, context, options, keep_open=keep_open, reopen=reopen)
    )


async def run_until_signal(pipeline: Pipeline, duration_s: float | None) -> None:
    """Run a pipeline; SIGINT/SIGTERM end it cleanly (the recording is finalised)."""
    with _stopped_by_signals(pipeline.stop):
        await pipeline.prepare(notice=_say)
        await pipeline.run(duration_s)


def _say(message: str) -> None:
    print(f"legcap: {message}", flush=True)


def _tell(message: str) -> None:
    """A problem the user must see now (a recording that stopped), on stderr."""
    print(f"legcap: {terminal(message)}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def _stopped_by_signals(stop: Callable[[], None]) -> Iterator[None]:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop)
    try:
        yield
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


@contextlib.asynccontextmanager
async def serving(
    pipeline: Pipeline,
    context: DashboardContext,
    *,
    host: str,
    port: int,
    token: str | None,
    tls: ssl.SSLContext | None = None,
    allow_hosts: Sequence[str] = (),
) -> AsyncIterator[ServedDashboard]:
    """The dashboard of `pipeline`, served from the running loop for the duration of the block."""
    served = serve_dashboard(
        pipeline, context, asyncio.get_running_loop(), host=host, port=port, token=token,
        tls=tls, allow_hosts=allow_hosts,
    )  # fmt: skip
    try:
        yield served
    finally:
        await asyncio.to_thread(served.close)


def announce(served: ServedDashboard, *, open_browser: bool) -> None:
    """Print the access links (and the other names they work with), warn about a plain-HTTP bind
    beyond loopback, and with `open_browser` open the operator link in the local browser."""
    print(f"legcap dashboard: {served.url('operator')}", flush=True)
    print(f"legcap dashboard, view only: {served.url('viewer')}", flush=True)
    if len(names := served.names()) > 1:
        print(f"legcap dashboard: also reachable as {', '.join(names[1:])}", flush=True)
    if served.proxy.tls is None and not is_loopback(served.host):
        _warn(
            f"the dashboard on {served.host} is plain HTTP: patient data and the token travel "
            "unencrypted on the network (give --cert FILE --key FILE for HTTPS)"
        )
    if open_browser:
        # Its own thread: webbrowser waits for a console browser (w3m, lynx) until it quits.
        url = served.url("operator")
        threading.Thread(target=_open_browser, args=(url,), daemon=True).start()


def _open_browser(url: str) -> None:
    import webbrowser

    try:
        opened, why = webbrowser.open(url), ""
    except Exception as exc:  # a broken BROWSER setting, no display: the links are printed
        opened, why = False, f" ({type(exc).__name__})"
    if not opened:
        _warn(f"--open: could not open a browser{why}; open the link above by hand")


def _warn(message: str) -> None:
    print(f"legcap: warning: {message}", file=sys.stderr, flush=True)


async def run_with_dashboard(
    pipeline: Pipeline,
    context: DashboardContext,
    options: RunOptions,
    *,
    keep_open: bool,
    reopen: Reopen | None = None,
) -> Pipeline:
    """Serve the dashboard while the pipeline runs; with `keep_open` (a replay that ends) it
    stays up until Ctrl-C or --duration. A recording opened from the dashboard replaces the
    pipeline (`reopen(path)` builds the next one). Returns the last pipeline."""
    async with serving(
        pipeline, context, host=options.host, port=options.port, token=options.token,
        tls=options.tls, allow_hosts=options.allow_host or (),
    ) as served:  # fmt: skip
        announce(served, open_browser=options.open)
        # The page answers while the kernels load (or, after an install, compile).
        await pipeline.prepare(notice=_say)
        t0 = time.monotonic()
        stopped = asyncio.Event()
        current = pipeline

        def left() -> float | None:
            if options.duration is None:
                return None
            return max(0.0, options.duration - (time.monotonic() - t0))

        def stop() -> None:
            stopped.set()
            current.stop()

        with _stopped_by_signals(stop):
            while True:
                await current.run(left())
                dashboard = served.dashboard
                if keep_open and dashboard.open_request is None and not stopped.is_set():
                    print(
                        "legcap: the replay ended; the dashboard stays open (Ctrl-C quits)",
                        flush=True,
                    )
                    while not stopped.is_set() and dashboard.open_request is None and left() != 0:
                        with contextlib.suppress(TimeoutError):
                            await asyncio.wait_for(stopped.wait(), min(0.2, left() or 0.2))
                request = dashboard.open_request
                if request is None or reopen is None or stopped.is_set() or left() == 0.0:
                    return current
                current, context = reopen(request)
                dashboard.attach(current, context)
