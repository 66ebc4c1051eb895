"""The full live path on five emulated DOTs at 60 Hz: counts, memory, CPU, event-loop stalls.

emulated DOTs → acquisition (legcap.ble.acquisition, unmodified) → aligner → filter bank →
kinematics → statistics → a sink, with the recorder writing every sample — on the real clock for
`--minutes` (default 10). Prints samples sent vs received vs recorded (target: identical),
duplicates (target 0), memory growth (minute by minute), the CPU share of one core (target
under 10 %) and the longest event-loop stall seen by a 5 ms probe task (target under 5 ms).

The peer, run at the same time in its own process, is an idle event loop with the same probe and
callback timer: its CPU is what the measuring costs (subtracted for "the live path's own" share),
its stalls are what this virtual machine's scheduling does to any event loop.

With `--emulate inprocess` the emulated DOTs run inside this process (their CPU is counted too);
with `--emulate bluez` they run in the emulated BlueZ, another process, reached through real bleak
and a private D-Bus (the CPU is then this process's alone: acquisition with bleak, filter,
kinematics, recorder). There `--notify` chooses how the measurements arrive: `acquire` (the
default, as `legcap live`: BlueZ's AcquireNotify, one socket read per notification) or `start`
(StartNotify, one D-Bus PropertiesChanged signal per notification, parsed by dbus-fast and bleak;
`legcap live --start-notify`).

    python bench/bench_live.py                  # in-process emulated DOTs, 10 minutes
    python bench/bench_live.py --emulate bluez  # emulated BlueZ + real bleak, AcquireNotify
    python bench/bench_live.py --emulate bluez --notify start
    python bench/bench_live.py --minutes 1
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import multiprocessing
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from legcap.ble.acquisition import DotSource
from legcap.config import SEGMENTS, load_config
from legcap.emulation.dots import EmulatedClient, EmulatedScanner, emulated_set
from legcap.formats.session import read_session
from legcap.pipeline import Pipeline
from legcap.recorder import SessionRecorder

#: The issue's target for the longest event-loop stall (s).
STALL_TARGET_S = 0.005


def steal_s() -> float:
    """CPU time the hypervisor took from this virtual machine since boot, all CPUs (s)."""
    with open("/proc/stat") as fh:
        fields = fh.readline().split()
    return int(fields[8]) / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else float("nan")


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class Stalls:
    """The probe's overshoots (s), in memory taken before the run: a growing list of floats
    (~32 bytes per probe, 200 probes/s) would itself show as ~4 MB of "growth" in 10 minutes."""

    def __init__(self, seconds: float) -> None:
        self._values = np.full(int(seconds / 0.005) + 1000, np.nan)  # written now: resident
        self.n = 0

    def add(self, overshoot_s: float) -> None:
        if self.n < self._values.size:
            self._values[self.n] = overshoot_s
            self.n += 1

    def summary(self) -> tuple[float, float, int, int]:
        """(max, p99, how many over STALL_TARGET_S, probes)."""
        v = self._values[: self.n]
        return float(v.max()), float(np.percentile(v, 99)), int((v > STALL_TARGET_S).sum()), v.size


async def probe(start: asyncio.Event, stop: asyncio.Event, stalls: Stalls) -> None:
    """Sleep 5 ms at a time; the overshoot is how long the loop was busy elsewhere. Starts with
    the first frame: connecting (bleak's service discovery) is not the streaming path."""
    await start.wait()
    while not stop.is_set():
        t = time.perf_counter()
        await asyncio.sleep(0.005)
        stalls.add(time.perf_counter() - t - 0.005)


def _idle_peer(seconds: float, result: multiprocessing.Queue) -> None:
    """The peer: the same probe and callback timer on an idle event loop in its own process, run
    at the same time. Its stalls are the machine's scheduling (other processes, a virtual CPU's
    steal time), not legcap's work; its CPU is what the measuring itself costs."""

    async def main() -> tuple[Stalls, float]:
        start, stop, stalls = asyncio.Event(), asyncio.Event(), Stalls(seconds)
        start.set()
        cpu0, wall0 = time.process_time(), time.monotonic()
        with CallbackTimer(start):
            task = asyncio.create_task(probe(start, stop, stalls))
            await asyncio.sleep(seconds)
            stop.set()
            await task
        return stalls, (time.process_time() - cpu0) / (time.monotonic() - wall0)

    stalls, cpu_share = asyncio.run(main())
    result.put((*stalls.summary(), cpu_share))


class GcPauses:
    """The longest garbage-collector pause per generation while streaming, from gc.callbacks (s)."""

    def __init__(self, streaming: asyncio.Event) -> None:
        self.longest = [0.0, 0.0, 0.0]
        self._t = 0.0
        self._streaming = streaming

    def __call__(self, phase: str, info: dict) -> None:
        if not self._streaming.is_set():
            return
        if phase == "start":
            self._t = time.perf_counter()
        else:
            g = info["generation"]
            self.longest[g] = max(self.longest[g], time.perf_counter() - self._t)


def _callback_name(handle: asyncio.events.Handle) -> str:
    owner = getattr(handle._callback, "__self__", None)
    if isinstance(owner, asyncio.Task):
        coro = owner.get_coro()
        return f"task {getattr(coro, '__qualname__', coro)} ({owner.get_name()})"
    return getattr(handle._callback, "__qualname__", repr(handle._callback))


class CallbackTimer:
    """The longest single event-loop callback while streaming, in CPU time of the loop's thread
    (s), with its name: how long the loop was held by one piece of work. Wall-clock overshoot
    (the probe) also contains the time the OS did not run this process at all — on a virtual
    machine often tens of ms — which the idle peer measures."""

    def __init__(self, streaming: asyncio.Event) -> None:
        self.longest, self.name, self._streaming = 0.0, "", streaming
        self.top: list[tuple[float, str]] = []  # the five longest (CPU s, name)
        self._original = asyncio.events.Handle._run

    def __enter__(self) -> CallbackTimer:
        original, timer = self._original, self

        def timed_run(handle: asyncio.events.Handle) -> None:
            t = time.thread_time()
            original(handle)
            d = time.thread_time() - t
            if d > 0.002 and timer._streaming.is_set():
                timer.top = sorted([*timer.top, (d, _callback_name(handle))], reverse=True)[:5]
                timer.longest, timer.name = timer.top[0]

        asyncio.events.Handle._run = timed_run  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        asyncio.events.Handle._run = self._original  # type: ignore[method-assign]


async def _release_bleak_manager() -> None:
    """Close bleak's per-loop D-Bus connection (it never does; bleak 3.1 internals)."""
    from bleak.backends.bluezdbus import manager as bluez_manager

    manager = bluez_manager._global_instances.pop(asyncio.get_running_loop(), None)
    if manager is not None and manager._bus is not None:
        manager._bus.disconnect()


async def run(
    minutes: float,
    out: Path,
    bus: str | None = None,
    addresses: list[str] | None = None,
    start_notify: bool = False,
) -> dict:
    """One run; with `bus` the DOTs are the emulated BlueZ's and bleak is real (`start_notify`:
    StartNotify instead of AcquireNotify for the measurements)."""
    if bus is None:
        dots = emulated_set(seconds=60, seed=3)
        addresses = [dots[s].address for s in SEGMENTS]
    assert addresses is not None
    cfg = load_config()
    sensors = {
        s: replace(cfg.sensors[s], address=a) for s, a in zip(SEGMENTS, addresses, strict=True)
    }
    cfg = replace(cfg, sensors=sensors)
    if bus is None:
        source = DotSource(
            cfg, scanner=EmulatedScanner, client_factory=EmulatedClient, scan_timeout_s=0.1
        )
    else:
        source = DotSource(cfg, scan_timeout_s=1.0, start_notify=start_notify)
    recorder = SessionRecorder(out, cfg, source="bench_live").open()
    pipeline = Pipeline(source, cfg, recorder=recorder)
    streaming, stop, stalls = asyncio.Event(), asyncio.Event(), Stalls(minutes * 60 + 30)
    pipeline.add_sink(lambda _frame: streaming.set(), maxsize=8)
    probe_task = asyncio.create_task(probe(streaming, stop, stalls))
    rss0, wall0, steal0 = rss_mb(), time.monotonic(), steal_s()
    times0 = os.times()
    rss_settled = None

    rss_series: list[float] = []  # each minute: does the growth level off?

    async def watch_memory() -> None:
        nonlocal rss_settled
        await asyncio.sleep(min(60.0, minutes * 30))
        rss_settled = rss_mb()
        while True:
            rss_series.append(rss_mb() - rss_settled)
            await asyncio.sleep(60.0)

    mem_task = asyncio.create_task(watch_memory())
    spawn = multiprocessing.get_context("spawn")
    peer_result: multiprocessing.Queue = spawn.Queue()
    peer = spawn.Process(target=_idle_peer, args=(minutes * 60, peer_result), daemon=True)
    peer.start()
    gc_pauses = GcPauses(streaming)
    gc.callbacks.append(gc_pauses)
    with CallbackTimer(streaming) as callbacks:
        await pipeline.run(duration_s=minutes * 60)
    gc.callbacks.remove(gc_pauses)
    times1, wall = os.times(), time.monotonic() - wall0
    user, system = times1.user - times0.user, times1.system - times0.system
    stolen = steal_s() - steal0
    stop.set()
    await probe_task
    mem_task.cancel()
    rss1 = rss_mb()
    if bus is None:
        sent = {s: dots[s].delivered for s in SEGMENTS}
    else:
        from legcap.emulation.bluez_control import EmulatorControl

        async with EmulatorControl(bus) as control:
            counts = await control.sent_counts()
        sent = {s: counts[a] for s, a in zip(SEGMENTS, addresses, strict=True)}
        await _release_bleak_manager()
    back = read_session(out)
    counters = dict(zip(SEGMENTS, pipeline.aligner.counters, strict=True))
    stall_max, stall_p99, over, probes = stalls.summary()
    peer_max, peer_p99, peer_over, peer_n, peer_cpu = await asyncio.to_thread(
        peer_result.get, True, 60.0
    )
    peer.join(5.0)
    return {
        "minutes": minutes,
        "emulation": "in-process" if bus is None else "emulated BlueZ + bleak",
        "sent": sent,
        "received": {s: counters[s].received for s in SEGMENTS},
        "recorded": {s: back.read_sensor(s).rows for s in SEGMENTS},
        "duplicates": sum(c.duplicates for c in counters.values()),
        "notify": {h.segment: h.notify for h in source.health},
        "frames": pipeline.frames,
        "rss_start_mb": rss0,
        "rss_growth_after_first_minute_mb": rss1 - (rss_settled or rss0),
        "rss_growth_per_minute_mb": rss_series,
        "cpu_percent_of_one_core": 100 * (user + system) / wall,
        "cpu_user_percent": 100 * user / wall,
        "cpu_system_percent": 100 * system / wall,
        "loop_stall_max_ms": 1e3 * stall_max,
        "loop_stall_p99_ms": 1e3 * stall_p99,
        "longest_callback_ms": 1e3 * callbacks.longest,
        "longest_callback": callbacks.name,
        "longest_callbacks": [(1e3 * t, n) for t, n in callbacks.top],
        "idle_peer_stall_max_ms": 1e3 * peer_max,
        "idle_peer_cpu_percent": 100 * peer_cpu,
        "stalls_over_target": over,
        "probes": probes,
        "idle_peer_stalls_over_target": peer_over,
        "idle_peer_probes": peer_n,
        "idle_peer_stall_p99_ms": 1e3 * peer_p99,
        "gc_pause_max_ms": [1e3 * t for t in gc_pauses.longest],
        "steal_s": stolen,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--emulate", choices=["inprocess", "bluez"], default="inprocess")
    p.add_argument(
        "--notify",
        choices=["acquire", "start"],
        default="acquire",
        help="with --emulate bluez: BlueZ AcquireNotify (default) or StartNotify",
    )
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.emulate == "bluez":
            from legcap.emulation.bluez import EmulatorProcess
            from legcap.emulation.private_bus import private_bus, use_as_system_bus

            with (
                private_bus() as bus,
                EmulatorProcess(bus, 5) as emulator,
                use_as_system_bus(bus),
            ):
                r = asyncio.run(
                    run(
                        args.minutes,
                        Path(tmp) / "rec",
                        bus,
                        emulator.addresses,
                        start_notify=args.notify == "start",
                    )
                )
        else:
            r = asyncio.run(run(args.minutes, Path(tmp) / "rec"))
    if args.json:
        print(json.dumps(r))
        return 0
    same = r["sent"] == r["received"] == r["recorded"]
    print(f"live path, five DOTs at 60 Hz ({r['emulation']}), {r['minutes']:g} min:")
    for seg in SEGMENTS:
        print(
            f"  {seg:<12} sent {r['sent'][seg]:>7}  received {r['received'][seg]:>7}  recorded {r['recorded'][seg]:>7}"
        )
    print(
        f"  sent = received = recorded: {'yes' if same else 'NO'}; duplicates {r['duplicates']} (target 0)"
    )
    if r["emulation"] != "in-process":  # in process there is no BlueZ transport to choose
        methods = ", ".join(sorted({str(m) for m in r["notify"].values()}))
        print(f"  measurement notifications through: {methods} (per sensor: {r['notify']})")
    print(
        f"  memory: {r['rss_start_mb']:.0f} MB at start, {r['rss_growth_after_first_minute_mb']:+.1f} MB after the first minute"
        f" (minute by minute: {', '.join(f'{v:+.1f}' for v in r['rss_growth_per_minute_mb'])})"
    )
    own = r["cpu_percent_of_one_core"] - r["idle_peer_cpu_percent"]
    print(
        f"  CPU: {r['cpu_percent_of_one_core']:.1f} % of one core (user {r['cpu_user_percent']:.1f}, "
        f"system {r['cpu_system_percent']:.1f}); the idle peer's probe and timers alone "
        f"{r['idle_peer_cpu_percent']:.1f} %; the live path's own: {own:.1f} % (target < 10 %)"
    )
    print(
        f"  event-loop stall: max {r['loop_stall_max_ms']:.2f} ms, p99 {r['loop_stall_p99_ms']:.2f} ms (target max < 5 ms)"
    )
    print(
        f"  peer, an idle event loop in its own process at the same time: max {r['idle_peer_stall_max_ms']:.2f} ms, "
        f"p99 {r['idle_peer_stall_p99_ms']:.2f} ms; ratio of maxima {r['loop_stall_max_ms'] / r['idle_peer_stall_max_ms']:.2f}"
    )
    print(
        f"  probes over 5 ms: {r['stalls_over_target']} of {r['probes']} here, "
        f"{r['idle_peer_stalls_over_target']} of {r['idle_peer_probes']} in the idle peer"
    )
    print(
        f"  longest single event-loop callback: {r['longest_callback_ms']:.2f} ms of CPU (target < 5 ms): {r['longest_callback']}"
    )
    others = "; ".join(f"{t:.1f} ms {n}" for t, n in r["longest_callbacks"][1:])
    print(f"  the next longest: {others or 'none over 2 ms'}")
    gcs = ", ".join(f"gen{g} {t:.2f} ms" for g, t in enumerate(r["gc_pause_max_ms"]))
    print(f"  longest garbage-collector pause: {gcs}")
    print(f"  CPU time the hypervisor stole from this VM during the run: {r['steal_s']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
