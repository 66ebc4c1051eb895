"""The commands that stream: demo and replay (a recorded session), live (the DOTs), scan.

They check their options, let `legcap.runner` wire the source into the pipeline and run it with
the dashboard or in the terminal, then print the stream's summary.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from legcap.bundled import DEMO_SESSION
from legcap.cli.common import (
    base_config,
    describe_noise,
    progress,
    session_folder,
    subject_of,
    warn,
)
from legcap.config import load_config
from legcap.datafolder import DataFolder
from legcap.errors import UserError

if TYPE_CHECKING:
    from legcap.dashboard import DashboardContext
    from legcap.formats.session import Session
    from legcap.pipeline import Pipeline


def check_door(args: argparse.Namespace) -> None:
    """The dashboard's --host, --port, token and --cert/--key, checked before any work starts;
    sets `args.token` (from --token, --token-file or LEGCAP_TOKEN) and `args.tls`."""
    from legcap.dashboard import door

    # Left unset by the parser, so that it can tell an option given with --no-dashboard.
    args.host = door.DEFAULT_HOST if args.host is None else args.host
    args.port = door.DEFAULT_PORT if args.port is None else args.port
    if args.no_dashboard:  # the parser refused the door's options; LEGCAP_TOKEN is not needed
        args.tls = None
        return
    door.check_host(args.host)
    door.check_port(args.port)
    for name in args.allow_host or ():
        if not name or any(c in name for c in "/@ \t") or len(name) > 253:
            raise UserError(f"--allow-host: expected a host name or address, got {name!r:.80}")
    if args.token is not None and args.token_file is not None:
        raise UserError("--token and --token-file: give one of them")
    if args.token_file is not None:
        args.token = door.read_token_file(args.token_file)
    elif args.token is not None:
        door.check_token(args.token)
    elif (env := os.environ.get("LEGCAP_TOKEN")) is not None:
        args.token = door.check_token(env.strip(), "LEGCAP_TOKEN")
    args.tls = door.tls_context(args.cert, args.key)


def cmd_demo(args: argparse.Namespace) -> int:
    from legcap.evaluation import evaluate
    from legcap.formats.session import read_session

    check_door(args)
    session = read_session(DEMO_SESSION, load_config())
    if args.no_dashboard:
        # The paper's Table 1 is the causal filter's: the comparison stays reproducible.
        causal = replace(session.config, filter=replace(session.config.filter, smoother=False))
        result = evaluate(session, causal, progress=progress(args.quiet), warn=warn)
        print(
            f"legcap demo: the bundled simulated pedalling session ({DEMO_SESSION.name}, "
            f"{result.samples} ticks at {session.config.rate_hz:g} Hz)\n"
            f"filter: {describe_noise(session.config)}; {result.estimate}\n"
        )
        print(result.table(with_paper=True))
        print(
            "\nThe paper's numbers come from a real subject on a rehabilitation bicycle; ours from the"
            f"\nsimulator ({DEMO_SESSION / 'README.md'}). Next: `legcap evaluate SESSION --G g --R r`."
        )
        return 0
    return _replay(
        args, session, loop=True, title=f"demo: {DEMO_SESSION.name} (simulated pedalling, looping)"
    )


def cmd_replay(args: argparse.Namespace) -> int:
    from legcap.formats.session import read_session

    check_door(args)
    session = read_session(session_folder(args.session), base_config(args))
    return _replay(args, session, loop=args.loop, title=f"replay of {session.path.name}")


def _replay(args: argparse.Namespace, session: Session, *, loop: bool, title: str) -> int:
    from legcap import runner
    from legcap.formats.session import read_session
    from legcap.processing import read_recordings
    from legcap.status import TerminalStatus

    say = progress(args.quiet)
    status = TerminalStatus(quiet=args.quiet or not args.no_dashboard)
    data, record = _data_folder(args, say)

    def wire(session: Session, record: Path | None, title: str) -> runner.Replay:
        replay = runner.replay(
            session, read_recordings(session, say, warn), title=title,
            recorded_by=f"legcap replay {session.path}", speed=args.speed, loop=loop,
            record=record, sinks=[status], browse=True, data=data,
            subject=subject_of(args) if record is not None else None,
        )  # fmt: skip
        say(
            f"replaying {session.path} ({replay.source.duration_s:.1f} s) at {args.speed:g}×"
            + (", looping" if loop else "")
            + (f", recording to {record}" if record else "")
            + " — Ctrl-C stops"
        )
        return replay

    def reopen(path: Path) -> tuple[Pipeline, DashboardContext]:
        other = read_session(path, base_config(args))
        replay = wire(other, None, f"replay of {other.path.name}")
        return replay.pipeline, replay.context

    first = wire(session, record, title)
    last = runner.run(first.pipeline, first.context, args, keep_open=not loop, reopen=reopen)
    print(status.summary(last))
    _check_recording(first.pipeline, record)
    return 0


def _data_folder(
    args: argparse.Namespace, say: Callable[[str], None]
) -> tuple[DataFolder, Path | None]:
    """The data folder and where --record goes (a bare name: into it). The folder is said at
    the start whenever something may be written there (the dashboard's buttons, --record)."""
    data = DataFolder.choose(args.data_dir, base_config(args).data_dir)
    if not args.no_dashboard or args.record:
        say(f"data folder: {data.root}")
        if loose := data.looseness():
            warn(loose)
    return data, data.record_target(args.record) if args.record else None


def _check_recording(pipeline: Pipeline, record: Path | None) -> None:
    """A --record recording that a failed write stopped ends the command with exit 2 (what was
    written before is kept and readable): a script must not take it for a whole recording."""
    for recorder in pipeline.failed_recordings:
        if recorder.failure_message is not None and recorder.path == record:
            raise UserError(recorder.failure_message)


def cmd_live(args: argparse.Namespace) -> int:
    from legcap import runner
    from legcap.status import TerminalStatus, health_table

    check_door(args)
    say = progress(args.quiet)
    status = TerminalStatus(quiet=args.quiet or not args.no_dashboard)
    data, record = _data_folder(args, say)
    dots = runner.live_source(
        base_config(args), emulate=args.emulate, sync=args.sync, start_notify=args.start_notify
    )
    with dots as (source, emulated):
        if emulated:
            say(emulated)
        pipeline, context = runner.live(
            source,
            emulate=args.emulate,
            record=record,
            sinks=[status],
            data=data,
            subject=subject_of(args),
        )
        runner.run(pipeline, context, args)
    print(status.summary(pipeline))
    print(health_table(source.health))
    _check_recording(pipeline, record)
    return 0


def cmd_scan(args: argparse.Namespace) -> int:
    import asyncio

    from legcap.ble.acquisition import read_tag, scan

    async def run() -> list[tuple[str, str, int | None, str]]:
        found = await scan(args.timeout)
        rows = []
        for d in found:
            tag = ""
            if args.details:  # one connection at a time
                try:
                    tag = await read_tag(d.device)
                except Exception as exc:
                    tag = f"(no answer: {type(exc).__name__})"
            rows.append((d.address, d.name or "", d.rssi, tag))
        return rows

    rows = asyncio.run(run())  # acquisition.scan turns a missing Bluetooth into a UserError
    if not rows:
        print("no Xsens/Movella DOT found")
    for address, name, rssi, tag in rows:
        print(f"{address}  {name:<12} {rssi if rssi is not None else '':>4} dBm  {tag}")
    return 0
