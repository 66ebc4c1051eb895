"""The full live path on five emulated DOTs at 60 Hz: counts, memory, CPU, event-loop stalls.

emulated DOTs → acquisition (app.ble.acquisition, unmodified) → aligner → filter bank →
kinematics → statistics → a sink, with the recorder writing every sample — on the real clock for
`--minutes` (default 10). Prints samples sent vs received vs recorded (target: identical),
duplicates (target 0), memory growth, the CPU share of one core (target under 10 %) and the
longest event-loop stall seen by a 5 ms probe task (target under 5 ms).

    python bench/bench_live.py                  # in-process emulated DOTs, 10 minutes
    python bench/bench_live.py --minutes 1
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from app.ble.acquisition import DotSource
from app.ble.emulated import EmulatedClient, EmulatedScanner, emulated_set
from app.config import SEGMENTS, load_config
from app.formats.session import read_session
from app.pipeline import Pipeline
from app.recorder import SessionRecorder


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


async def probe(stop: asyncio.Event, stalls: list[float]) -> None:
    """Sleep 5 ms at a time; the overshoot is how long the loop was busy elsewhere."""
    while not stop.is_set():
        t = time.perf_counter()
        await asyncio.sleep(0.005)
        stalls.append(time.perf_counter() - t - 0.005)


async def run(minutes: float, out: Path) -> dict:
    dots = emulated_set(seconds=60, seed=3)
    cfg = load_config()
    cfg = replace(
        cfg, sensors={s: replace(cfg.sensors[s], address=d.address) for s, d in dots.items()}
    )
    source = DotSource(
        cfg, scanner=EmulatedScanner, client_factory=EmulatedClient, scan_timeout_s=0.1
    )
    recorder = SessionRecorder(out, cfg, source="bench_live").open()
    pipeline = Pipeline(source, cfg, recorder=recorder)
    frames = [0]
    pipeline.add_sink(lambda f: frames.__setitem__(0, frames[0] + 1), maxsize=8)
    stop, stalls = asyncio.Event(), []
    probe_task = asyncio.create_task(probe(stop, stalls))
    rss0, cpu0, wall0 = rss_mb(), time.process_time(), time.monotonic()
    rss_after_1min = None

    async def watch_memory() -> None:
        nonlocal rss_after_1min
        await asyncio.sleep(min(60.0, minutes * 30))
        rss_after_1min = rss_mb()

    mem_task = asyncio.create_task(watch_memory())
    await pipeline.run(duration_s=minutes * 60)
    cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    stop.set()
    await probe_task
    mem_task.cancel()
    rss1 = rss_mb()
    back = read_session(out)
    recorded = {seg: back.read_sensor(seg).rows for seg in SEGMENTS}
    counters = dict(zip(SEGMENTS, pipeline.aligner.counters, strict=True))
    stalls.sort()
    return {
        "minutes": minutes,
        "sent": {s: d.delivered for s, d in dots.items()},
        "received": {s: counters[s].received for s in SEGMENTS},
        "recorded": recorded,
        "duplicates": sum(c.duplicates for c in counters.values()),
        "frames": pipeline.frames,
        "rss_start_mb": rss0,
        "rss_growth_after_first_minute_mb": rss1 - (rss_after_1min or rss0),
        "cpu_percent_of_one_core": 100 * cpu / wall,
        "loop_stall_max_ms": 1e3 * stalls[-1],
        "loop_stall_p99_ms": 1e3 * stalls[int(0.99 * (len(stalls) - 1))],
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        r = asyncio.run(run(args.minutes, Path(tmp) / "rec"))
    if args.json:
        print(json.dumps(r))
        return 0
    same = r["sent"] == r["received"] == r["recorded"]
    print(f"live path, five in-process emulated DOTs at 60 Hz, {r['minutes']:g} min:")
    for seg in SEGMENTS:
        print(
            f"  {seg:<12} sent {r['sent'][seg]:>7}  received {r['received'][seg]:>7}  recorded {r['recorded'][seg]:>7}"
        )
    print(
        f"  sent = received = recorded: {'yes' if same else 'NO'}; duplicates {r['duplicates']} (target 0)"
    )
    print(
        f"  memory: {r['rss_start_mb']:.0f} MB at start, {r['rss_growth_after_first_minute_mb']:+.1f} MB after the first minute"
    )
    print(f"  CPU: {r['cpu_percent_of_one_core']:.1f} % of one core (target < 10 %)")
    print(
        f"  event-loop stall: max {r['loop_stall_max_ms']:.2f} ms, p99 {r['loop_stall_p99_ms']:.2f} ms (target max < 5 ms)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
