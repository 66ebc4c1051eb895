"""The live time base under real radio timing: 10-minute runs (virtual clock, so each takes about
a minute) of five in-process emulated DOTs with connection-event delivery, per condition:
bursts (connection intervals 7.5–50 ms), a 2 s backlog after subscribing, crystals +100 and
−100 ppm off, 5 ms jitter, all at once, a reboot halfway (legcap.emulation.timing).

Per sensor it prints what issue 15 asks to hold: samples sent after the first 3 s, how many
reached the live filter, late and duplicate ones among them, ticks missing, clock slips against
their bound (|drift| × duration + 1), the largest distance from the tick of the true sample time,
and whether everything holds. The peer, run on the same conditions in the same run (`--peer`),
is the previous placement: each sample at the nearest tick of its receive-time mapping (sensor
clock + the smallest receive delay of the last 10 s, `HostClockMapping`).

    python bench/bench_timebase.py                   # every condition, 10 minutes each
    python bench/bench_timebase.py --minutes 2 --peer
    python bench/bench_timebase.py --condition all --condition reboot
    python bench/bench_timebase.py --condition none --bluez 10   # emulated BlueZ only

`--bluez MINUTES` adds a run through the emulated BlueZ (another process, real bleak, a private
D-Bus; `--radio typical`: every sensor with its own interval, backlog, drift and jitter) on the
real clock, so it takes that long; its late samples include the event loop's own delays on a
loaded machine.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import time
from collections.abc import Iterator
from typing import Any

from legcap.ble import acquisition
from legcap.emulation.timing import CONDITIONS, SensorTiming, run_bluez, run_condition


@contextlib.contextmanager
def receive_time_placement() -> Iterator[None]:
    """The peer: DotLinks that map each sample by its receive time, as before issue 15."""
    original = acquisition.DotLink

    class ReceiveTimeLink(original):  # type: ignore[misc, valid-type]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self._map = acquisition.HostClockMapping()

    acquisition.DotLink = ReceiveTimeLink  # type: ignore[misc]
    try:
        yield
    finally:
        acquisition.DotLink = original  # type: ignore[misc]


def report(condition: str, placement: str, seconds: float, seed: int) -> bool:
    start = time.perf_counter()
    if condition == "bluez":
        timings, pipeline, _ = run_bluez(seconds, "typical", seed=seed)
    else:
        timings, pipeline, _ = run_condition(condition, seconds, seed=seed)
    wall = time.perf_counter() - start
    clock = "real" if condition == "bluez" else "virtual"
    print(f"\n{condition} — {placement}: {seconds:g} s {clock} in {wall:.1f} s wall", flush=True)
    return table(timings, [c.duplicates for c in pipeline.aligner.counters])


def table(timings: list[SensorTiming], duplicates: list[int]) -> bool:
    print(
        f"  {'sensor':<12} {'interval':>8} {'drift':>6} {'sent≥3s':>8} {'reached':>8} "
        f"{'late≥3s':>7} {'dup':>4} {'dropped':>7} {'missing':>7} {'slips':>5} {'bound':>5} "
        f"{'|err|':>5} {'>1':>5} {'late all':>8}  holds"
    )
    for t, dup in zip(timings, duplicates, strict=True):
        print(
            f"  {t.segment:<12} {t.radio.interval_s * 1e3:>6.2f}ms {t.radio.drift_ppm:>+6.0f} "
            f"{t.sent_after:>8} {t.reached:>8} {t.late_after:>7} {dup:>4} {t.dropped_after:>7} "
            f"{t.missing_ticks:>7} {t.slips:>5} {t.slip_bound:>5} {t.worst_error:>5} "
            f"{t.off_by_more:>5} {t.late:>8}  {'yes' if t.holds else 'NO'}",
            flush=True,
        )
    return all(t.holds for t in timings)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="virtual minutes per run")
    parser.add_argument(
        "--condition", action="append", choices=(*CONDITIONS, "none"), help="(repeatable)"
    )
    parser.add_argument("--bluez", type=float, default=0.0, help="real minutes through BlueZ")
    parser.add_argument("--peer", action="store_true", help="also the receive-time placement")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    seconds = args.minutes * 60
    print(f"load average at start: {os.getloadavg()[0]:.2f} (2 cores, shared)")
    held = {}
    for condition in [c for c in args.condition or CONDITIONS if c != "none"]:
        held[condition] = report(condition, "sensor clock", seconds, args.seed)
        if args.peer:
            with receive_time_placement():
                held[condition + " (peer)"] = report(
                    condition, "peer: receive-time mapping", seconds, args.seed
                )
    if args.bluez:
        held["bluez (typical)"] = report("bluez", "sensor clock", args.bluez * 60, args.seed)
    print(f"\nload average at end: {os.getloadavg()[0]:.2f}")
    for name, ok in held.items():
        print(f"  {name:<24} {'all hold' if ok else 'FAILS'}")


if __name__ == "__main__":
    main()
