"""Replay timing: how far real-time playback drifts from the recording's clock.

Plays a session (default: the bundled 60 s demo, looped) at 1× through the whole pipeline
(replay → aligner → filter bank → kinematics → statistics → a sink) on the real clock, for
`--minutes` (default 10), and compares each sample's arrival time with its place in the recording:
drift = (arrival − first arrival) − (sample time − first sample time) / speed. Target: the drift
after 10 minutes under 50 ms. Also prints the largest lateness of any sample and the CPU share.

    python bench/bench_replay.py                 # 10 minutes
    python bench/bench_replay.py --minutes 1
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np

from legcap.config import Config
from legcap.formats.dotcsv import SensorRecording
from legcap.formats.session import read_session
from legcap.pipeline import Pipeline
from legcap.processing import read_recordings
from legcap.sources.replay import ReplaySource
from legcap.stream import Discontinuity, Sample

ROOT = Path(__file__).resolve().parent.parent


class TimedReplay(ReplaySource):
    """The replay, noting each sample's arrival against its recorded time."""

    def __init__(
        self, recordings: dict[str, SensorRecording], config: Config, *, speed: float, loop: bool
    ) -> None:
        super().__init__(recordings, config, speed=speed, loop=loop)
        self.arrivals: list[tuple[float, int]] = []

    async def samples(self) -> AsyncIterator[Sample | Discontinuity]:
        async for item in super().samples():
            if isinstance(item, Sample):
                self.arrivals.append((time.monotonic(), item.time_us))
            yield item


async def run(session_path: Path, minutes: float, speed: float) -> dict[str, Any]:
    session = read_session(session_path)
    recordings = read_recordings(session)
    source = TimedReplay(recordings, session.config, speed=speed, loop=True)
    pipeline = Pipeline(source, session.config)
    frames = []
    pipeline.add_sink(lambda f: frames.append(f.tick), maxsize=64)
    cpu0, wall0 = time.process_time(), time.monotonic()
    await pipeline.run(duration_s=minutes * 60)
    cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    a = np.array(source.arrivals, dtype=float)
    host = a[:, 0] - a[0, 0]
    stream = (a[:, 1] - a[0, 1]) / 1e6 / speed
    drift = host - stream
    tail = drift[host >= host[-1] - 1.0]  # the last second of playback
    return {
        "minutes": minutes,
        "speed": speed,
        "samples": int(a.shape[0]),
        "frames": pipeline.frames,
        "drift_end_ms": float(np.median(tail) * 1e3),
        "max_lateness_ms": float(np.max(drift) * 1e3),
        "min_drift_ms": float(np.min(drift) * 1e3),
        "cpu_percent_of_one_core": 100 * cpu / wall,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--session", type=Path, default=ROOT / "recordings" / "sim_pedalling_60s")
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    r = asyncio.run(run(args.session, args.minutes, args.speed))
    if args.json:
        print(json.dumps(r))
        return 0
    print(f"replay of {args.session.name} at {r['speed']:g}× for {r['minutes']:g} min (looped):")
    print(f"  {r['samples']} samples, {r['frames']} frames")
    print(f"  drift at the end: {r['drift_end_ms']:+.2f} ms (target |drift| < 50 ms)")
    print(
        f"  largest sample lateness: {r['max_lateness_ms']:.2f} ms; earliest: {r['min_drift_ms']:+.2f} ms"
    )
    print(f"  CPU: {r['cpu_percent_of_one_core']:.1f} % of one core (replay + filter + kinematics)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
