"""The dashboard's cost and latency, and the whole-session recompute after a slider change.

The bundled demo replays at 1× (five sensors at 60 Hz) through the pipeline with the dashboard,
with 0, 1 and 5 websocket clients (viser's protocol, `legcap.devtools.probe`, in another process
so that their CPU is not counted). Printed per setting: this process's CPU share of one core
(peer: the same replay without the dashboard; target under 15 % with one client), bytes/s per
client, and, with one client, the latency from a sample entering the pipeline to the scene update
that shows it arriving at the client (median, p99; target p99 under 35 ms). Then the recompute of a
10-minute replay's statistics after a slider change (target under 200 ms; peer: `legcap evaluate`'s
scoring of the same session).

    python bench/bench_dashboard.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing
import pickle
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from legcap.bundled import DEMO_SESSION
from legcap.config import load_config
from legcap.devtools.background import BackgroundReplay
from legcap.devtools.probe import websocket_url
from legcap.evaluation import evaluate
from legcap.formats.session import read_session
from legcap.pipeline import Pipeline
from legcap.processing import process_session, read_recordings
from legcap.session_scores import score_session
from legcap.sources.replay import ReplaySource
from legcap.sources.simulator import SimulationSettings, simulate, write_simulation


def _clients(url: str, n: int, seconds: float, keep_messages: bool, out: str) -> None:
    """Child process: n probe clients for `seconds`; client 0 may keep (time, bytes) pairs."""
    from legcap.devtools.probe import ProbeClient

    async def main() -> list:
        kept: list[tuple[float, bytes]] = []
        clients = [ProbeClient(url) for _ in range(n)]
        for c in clients:
            await c.__aenter__()

        async def read(i: int, c: ProbeClient) -> None:
            end = time.monotonic() + seconds
            assert c.ws is not None
            while time.monotonic() < end:
                try:
                    m = await asyncio.wait_for(c.ws.recv(), end - time.monotonic())
                except TimeoutError:
                    break
                c.received_bytes += len(m)
                if keep_messages and i == 0:
                    kept.append((time.monotonic(), m))

        await asyncio.gather(*(read(i, c) for i, c in enumerate(clients)))
        for c in clients:
            await c.__aexit__()
        return [kept, [c.received_bytes for c in clients]]

    with open(out, "wb") as fh:
        pickle.dump(asyncio.run(main()), fh)


def _cpu_over(seconds: float) -> float:
    t, c = time.monotonic(), time.process_time()
    time.sleep(seconds)
    return 100 * (time.process_time() - c) / (time.monotonic() - t)


def pipeline_alone(seconds: float) -> float:
    """The peer: the same replay through the pipeline, no dashboard (CPU % of one core)."""
    session = read_session(DEMO_SESSION, load_config())
    recordings = read_recordings(session)
    result: dict[str, float] = {}

    async def run() -> None:
        source = ReplaySource(recordings, session.config, loop=True)
        pipeline = Pipeline(source, session.config, lateness_s=source.lateness_s)
        task = asyncio.create_task(pipeline.run())
        await asyncio.sleep(2.0)
        result["cpu"] = await asyncio.to_thread(_cpu_over, seconds)
        pipeline.stop()
        await task

    asyncio.run(run())
    return result["cpu"]


def with_dashboard(n_clients: int, seconds: float) -> dict:
    stamps: dict[bytes, float] = {}
    with BackgroundReplay(DEMO_SESSION) as bg:
        assert bg.served is not None and bg.pipeline is not None
        d, pipe = bg.served.dashboard, bg.pipeline
        entered = [0.0]
        take, handover = pipe._take, d.handover
        assert handover is not None
        offer, consume = handover.offer, handover.consumer
        tick_entered: dict[int, float] = {}

        def timed_take(sample):  # type: ignore[no-untyped-def]
            entered[0] = time.monotonic()
            take(sample)

        def timed_offer(frame):  # type: ignore[no-untyped-def]
            if frame is not None:
                tick_entered[frame.tick] = entered[0]  # the sample that completed the tick
            offer(frame)

        def timed_consume(frame):  # type: ignore[no-untyped-def]
            shown = d.frames_shown
            consume(frame)
            if d.frames_shown > shown:
                key = np.asarray(d.scene.h_joints.points, np.float32).tobytes()
                stamps[key] = tick_entered.pop(frame.tick, float("nan"))

        pipe._take = timed_take  # type: ignore[method-assign]
        handover.offer = timed_offer  # type: ignore[method-assign]
        handover.consumer = timed_consume
        time.sleep(2.0)
        url = websocket_url(bg.served)
        with tempfile.TemporaryDirectory() as tmp:
            out = str(Path(tmp) / "clients.pickle")
            child = None
            if n_clients:
                ctx = multiprocessing.get_context("spawn")
                child = ctx.Process(
                    target=_clients, args=(url, n_clients, seconds + 2.0, n_clients == 1, out)
                )
                child.start()
                time.sleep(2.0)  # connected, initial scene sent
            cpu = _cpu_over(seconds)
            kept, per_client = [], []
            if child is not None:
                child.join(60)
                with open(out, "rb") as fh:
                    kept, per_client = pickle.load(fh)
    latencies = []
    for t_recv, message in kept:
        for key, t_in in list(stamps.items()):
            if key in message:
                latencies.append(t_recv - t_in)
                del stamps[key]
    lat = np.array(latencies) * 1e3
    return {
        "cpu": cpu,
        "bytes_per_s": [b / (seconds + 2.0) for b in per_client],
        "latency_ms": (np.median(lat), np.percentile(lat, 99), lat.size) if lat.size else None,
    }


def recompute(minutes: float = 10.0) -> tuple[float, float]:
    """(seconds for the dashboard's rescoring, seconds for evaluate()) on a simulated session."""
    with tempfile.TemporaryDirectory() as tmp:
        cfg = load_config()
        path = Path(tmp) / "long"
        write_simulation(path, simulate(SimulationSettings(seconds=60 * minutes, seed=4)), cfg)
        session = read_session(path, cfg)
        recordings = read_recordings(session)
        reference = session.read_reference()
        assert reference is not None
        score_session(process_session(recordings, cfg), reference)  # warm
        t_score, t_eval = [], []
        for _ in range(5):
            t = time.perf_counter()
            score_session(process_session(recordings, cfg), reference)
            t_score.append(time.perf_counter() - t)
            t = time.perf_counter()
            evaluate(session, cfg, recordings=recordings)
            t_eval.append(time.perf_counter() - t)
        return min(t_score), min(t_eval)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=20.0, help="measurement per setting")
    args = p.parse_args()
    assert threading.current_thread() is threading.main_thread()
    peer = pipeline_alone(args.seconds)
    print(f"dashboard on the demo replay (5 × 60 Hz), {args.seconds:g} s per setting")
    print(f"  peer: the pipeline without the dashboard: CPU {peer:.1f} % of one core")
    for n in (0, 1, 5):
        r = with_dashboard(n, args.seconds)
        line = (
            f"  {n} client(s): CPU {r['cpu']:.1f} % of one core ({r['cpu'] / peer:.1f}× the peer)"
        )
        if r["bytes_per_s"]:
            line += f", {np.mean(r['bytes_per_s']) / 1e3:.0f} kB/s per client"
        print(line + (" (target < 15 % with one client)" if n == 1 else ""))
        if r["latency_ms"] is not None:
            med, p99, count = r["latency_ms"]
            print(
                f"    sample → scene update at the client: median {med:.1f} ms, p99 {p99:.1f} ms "
                f"over {count} updates (target p99 < 35 ms)"
            )
    t_score, t_eval = recompute()
    print(
        f"  whole-session recompute of a 10-minute replay after a slider change: {1e3 * t_score:.0f} ms "
        f"(target < 200 ms); peer legcap evaluate's scoring: {1e3 * t_eval:.0f} ms "
        f"(ratio {t_score / t_eval:.2f})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
