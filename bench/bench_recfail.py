"""Benchmark: how soon a recording whose disk fills says so.

Replays the bundled demo session in real time (speed `--speed`) through the pipeline, recording
onto a real 256 kB tmpfs that fills (as root), or — where mounting is not permitted — into a
temporary folder whose files' writes raise EIO after `--fail-after` writes. It measures, from the
first failed write (in the recorder's writer thread):

1. until `SessionRecorder.failure` says why (what the dashboard's Session panel and the status
   read, from any thread);
2. until the pipeline has stopped the recording and told the terminal (`Pipeline.notice`).

The peer figure is the recorder's flush interval (0.5 s): the writer thread runs at most once per
interval, so a failure cannot be seen sooner than the write that meets it; the target is both
delays far below one second (the issue's "noticed within a second of the failed write").

Run from the project root (as root for the tmpfs):

    python bench/bench_recfail.py               # 5 runs at 1×
    python bench/bench_recfail.py --runs 3 --injected
"""

from __future__ import annotations

import argparse
import asyncio
import errno
import inspect
import os
import statistics
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

from legcap.bundled import DEMO_SESSION
from legcap.config import load_config
from legcap.formats.session import read_session
from legcap.pipeline import Pipeline
from legcap.processing import read_recordings
from legcap.recorder import SessionRecorder
from legcap.sources.replay import ReplaySource


def _watch(recorder: SessionRecorder, fail_after: int | None, failed_at: list[float]) -> None:
    """Note the time of the first failed write (and inject EIO after `fail_after` writes)."""
    writes = [0]

    def wrap(call: Callable[..., object], counted: bool) -> Callable[..., object]:
        def watched(*args: object) -> object:
            writes[0] += counted
            try:
                if counted and fail_after is not None and writes[0] > fail_after:
                    raise OSError(errno.EIO, os.strerror(errno.EIO))
                return call(*args)
            except OSError:
                if not failed_at:
                    failed_at.append(time.perf_counter())
                raise

        return watched

    for fh in recorder._files:  # the open CSV files
        fh.write = wrap(fh.write, True)
        fh.flush = wrap(fh.flush, False)


def one_run(folder: Path, speed: float, fail_after: int | None) -> tuple[float, float, str]:
    """(s to `failure` visible, s to the terminal's line, the reason) after the failed write."""
    session = read_session(DEMO_SESSION, load_config())
    source = ReplaySource(read_recordings(session), session.config, speed=speed, loop=True)
    recorder = SessionRecorder(folder / "rec", session.config, source="bench").open()
    failed_at: list[float] = []
    seen_at: list[float] = []
    told_at: list[float] = []
    _watch(recorder, fail_after, failed_at)

    def poll() -> None:  # the dashboard's refresh, as fine-grained as can be measured
        while not told_at and not seen_at:
            if recorder.failure is not None:
                seen_at.append(time.perf_counter())
            time.sleep(0.0005)

    def told(_message: str) -> None:
        told_at.append(time.perf_counter())
        pipeline.stop()

    pipeline = Pipeline(source, session.config, recorder=recorder, notice=told)
    watcher = threading.Thread(target=poll, daemon=True)
    watcher.start()
    asyncio.run(pipeline.run(120.0))
    watcher.join(5.0)
    assert failed_at and told_at, "the recording did not fail (is the tmpfs too large?)"
    seen = (seen_at or told_at)[0]
    return seen - failed_at[0], told_at[0] - failed_at[0], recorder.failure or ""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--injected", action="store_true", help="EIO injection even as root")
    ap.add_argument("--fail-after", type=int, default=20, help="writes before EIO (injected)")
    args = ap.parse_args()
    seen, told = [], []
    how = "injected EIO"
    for _ in range(args.runs):
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp)
            mounted = not args.injected and subprocess.run(
                ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", tmp], capture_output=True
            ).returncode == 0  # fmt: skip
            try:
                s, t, reason = one_run(folder, args.speed, None if mounted else args.fail_after)
            finally:
                if mounted:
                    subprocess.run(["umount", "-l", tmp], check=True)
            how = "a 256 kB tmpfs that fills" if mounted else how
            seen.append(s)
            told.append(t)
    flush_s = inspect.signature(SessionRecorder).parameters["flush_interval_s"].default
    print(f"recording onto {how}, replay at {args.speed:g}×, {args.runs} runs ({reason})")
    print(
        f"  failed write → failure visible (dashboard/status): median {statistics.median(seen) * 1e3:.2f} ms, max {max(seen) * 1e3:.2f} ms"
    )
    print(
        f"  failed write → recording stopped, terminal told:   median {statistics.median(told) * 1e3:.2f} ms, max {max(told) * 1e3:.2f} ms"
    )
    print(f"  peer: the flush interval {flush_s * 1e3:.0f} ms (target: both far below 1 s)")


if __name__ == "__main__":
    main()
