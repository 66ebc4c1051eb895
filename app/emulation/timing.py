"""The live time base checked against the emulator's truth, on five in-process emulated DOTs.

`run_condition` streams a radio condition (connection-event bursts, a backlog after subscribing,
crystal drift, jitter, all at once, a reboot) through the unmodified live path (`DotSource` →
`Pipeline`) on a virtual clock, and `SensorTiming` counts, per sensor, what the issue's "must
hold" asks: every sample sent after the first 3 s reaches the filter (not late, no duplicate), no
missing tick but counted clock slips, each sample within one tick of the tick its true host time
falls on. Used by tests/test_timebase_live.py and bench/bench_timebase.py.
"""

from __future__ import annotations

import asyncio
import random
import time
from dataclasses import dataclass, replace

import numpy as np

from legcap.ble.acquisition import DotSource
from legcap.clock import VirtualClock
from legcap.config import SEGMENTS, Config, load_config
from legcap.emulation.dots import (
    EmulatedClient,
    EmulatedScanner,
    Faults,
    Radio,
    emulated_set,
)
from legcap.pipeline import Pipeline
from legcap.stream import Frame, Sample
from legcap.types import BoolArray

#: Samples taken this long (s) after a sensor's start command must all reach the filter.
SETTLED_AFTER_S = 3.0
#: Samples taken this close (s) to the run's end may still be on their way: not judged.
IN_FLIGHT_S = 0.5


def _radio(condition: str, rng: random.Random) -> Radio:
    """Each sensor's radio under a named condition (interval drawn per sensor, 7.5–50 ms)."""
    plain = Radio.typical(rng, backlog=False, drift=False)
    plain = replace(plain, jitter_s=0.0)
    if condition in ("bursts", "reboot"):
        return plain
    if condition == "backlog":
        return replace(plain, backlog_s=2.0)
    if condition in ("drift +100", "drift -100"):
        return replace(plain, drift_ppm=float(condition.split()[1]))
    if condition == "jitter":
        return replace(plain, jitter_s=0.005)
    if condition == "all":
        return replace(Radio.typical(rng), backlog_s=rng.uniform(1.0, 2.0), jitter_s=0.005)
    raise ValueError(f"unknown radio condition {condition!r}")


CONDITIONS = ("bursts", "backlog", "drift +100", "drift -100", "jitter", "all", "reboot")


@dataclass(frozen=True)
class SensorTiming:
    """One sensor's placement under a condition (counts of samples unless named otherwise).

    sent_after: delivered samples taken ≥ SETTLED_AFTER_S after the start command;
    reached: of those, the ones on a valid tick of a frame; late_after, duplicate_after: of
    those, the aligner's late and duplicate ones; dropped_after: never placed (a fast crystal's
    slip); late: all late samples (the backlog's included); missing_ticks: ticks without a
    sample between the first and last settled one; slips: the sensor's counted clock slips;
    slip_bound: |drift| × duration + 1; worst_error: largest |placed tick − true tick|;
    off_by_more: settled samples more than one tick from their true tick.
    """

    segment: str
    radio: Radio
    sent_after: int
    reached: int
    late_after: int
    duplicate_after: int
    dropped_after: int
    late: int
    missing_ticks: int
    slips: int
    slip_bound: int
    worst_error: int
    off_by_more: int

    @property
    def holds(self) -> bool:
        """Every must-hold of issue 15 part 1 for this sensor."""
        return (
            self.reached + self.dropped_after == self.sent_after
            and self.dropped_after <= self.slips <= self.slip_bound
            and self.missing_ticks <= self.slips
            and self.duplicate_after == 0
            and self.off_by_more == 0
        )


def _key(quat: np.ndarray) -> bytes:
    """A sample's identity: its quaternion as the notification carries it (float32). A periodic
    motion repeats a quaternion (the emulated BlueZ's every 20 s or so), so the n-th sample of a
    sensor with a key is matched to the n-th delivery with it (both in delivery order)."""
    return np.asarray(quat, np.float32).tobytes()


class _Observer:
    """What the aligner made of each sample (placed µs, "ok"/"late"/"duplicate", by the sample's
    identity) and which sensors each tick gave the filter (the pipeline's frames)."""

    def __init__(self, pipeline: Pipeline) -> None:
        self.pipeline = pipeline
        self.valid: dict[int, BoolArray] = {}
        pipeline.add_sink(lambda f: self.valid.__setitem__(f.tick, f.valid), maxsize=10**7)
        self.pushed: list[dict[bytes, list[tuple[float, str]]]] = [{} for _ in SEGMENTS]
        aligner = pipeline.aligner
        push = aligner.push

        def observed(sample: Sample) -> list[Frame]:
            c = aligner.counters[sample.sensor]
            late, duplicates = c.late, c.duplicates
            out = push(sample)
            status = "late" if c.late > late else "duplicate" if c.duplicates > duplicates else "ok"
            pushed = self.pushed[sample.sensor].setdefault(_key(sample.quat), [])
            pushed.append((float(sample.time_us), status))
            return out

        aligner.push = observed  # type: ignore[method-assign]  # observe, then the real push

    def judge(
        self,
        source: DotSource,
        truths: dict[str, list[tuple[float, bytes]]],
        settled_from_s: dict[str, float],
        radios: dict[str, Radio],
        seconds: float,
        end_s: float,
    ) -> list[SensorTiming]:
        """Per sensor: `truths` (true host-clock sample time, s; identity) of every delivered
        sample, judged from `settled_from_s` (host clock, s) on, up to IN_FLIGHT_S before the
        run's end `end_s` (host clock, s: later ones may still be on their way)."""
        aligner = self.pipeline.aligner
        assert aligner.t0_us is not None
        health = {h.segment: h for h in source.health}
        return [
            _sensor_timing(
                seg, [t for t in truths[seg] if t[0] < end_s - IN_FLIGHT_S], settled_from_s[seg],
                radios[seg], self.pushed[j], self.valid,
                aligner.t0_us, aligner.period_us, seconds, j, health[seg].clock_slips,
                aligner.counters[j].late,
            )
            for j, seg in enumerate(SEGMENTS)
        ]  # fmt: skip


def _with_addresses(addresses: dict[str, str]) -> Config:
    cfg = load_config()
    return replace(
        cfg, sensors={seg: replace(cfg.sensors[seg], address=addresses[seg]) for seg in SEGMENTS}
    )


def run_condition(
    condition: str, seconds: float, seed: int = 0
) -> tuple[list[SensorTiming], Pipeline, DotSource]:
    """Stream `condition` for `seconds` (virtual time) and check every sensor's placement."""
    rng = random.Random(seed)
    clock = VirtualClock()
    faults = {seg: Faults(radio=_radio(condition, rng)) for seg in SEGMENTS}
    if condition == "reboot":  # the slowest radio: its first burst after the reboot is the oldest
        rebooted = faults[SEGMENTS[2]]
        rebooted.reboot_at_s = seconds / 2
        rebooted.radio = replace(rebooted.radio or Radio(), interval_s=0.05)
    dots = emulated_set(seconds=seconds + 10, seed=seed, faults=faults, clock=clock)
    deliveries: dict[str, list[tuple[float, float, int, int]]] = {seg: [] for seg in dots}
    for seg, d in dots.items():
        d.deliveries = deliveries[seg]
    cfg = _with_addresses({seg: d.address for seg, d in dots.items()})
    source = DotSource(
        cfg, scanner=EmulatedScanner, client_factory=EmulatedClient, clock=clock,
        scan_timeout_s=0.1,
    )  # fmt: skip
    pipeline = Pipeline(source, cfg, clock=clock)
    observer = _Observer(pipeline)
    asyncio.run(pipeline.run(duration_s=seconds))
    truths = {
        seg: [
            (d.epoch + taken, _key(d.quat[k % d.quat.shape[0]]))
            for _, taken, _, k in deliveries[seg]
        ]
        for seg, d in dots.items()
    }
    settled = {seg: d.epoch + d.stream_starts[0] + SETTLED_AFTER_S for seg, d in dots.items()}
    radios = {seg: f.radio for seg, f in faults.items() if f.radio is not None}
    end = clock.now()
    return observer.judge(source, truths, settled, radios, seconds, end), pipeline, source


def run_bluez(
    seconds: float, radio: str = "typical", seed: int = 0
) -> tuple[list[SensorTiming], Pipeline, DotSource]:
    """The same check through the emulated BlueZ (another process, real bleak, a private
    D-Bus) on the real clock: `radio` is its `--radio` (bursts or typical); the emulator logs
    each delivered sample's true time (`--truth`)."""
    import tempfile
    from pathlib import Path

    from legcap.emulation.bluez import EmulatorProcess
    from legcap.emulation.private_bus import private_bus, use_as_system_bus

    with tempfile.TemporaryDirectory() as tmp:
        truth_path = Path(tmp) / "truth.txt"
        args = ["--radio", radio, "--truth", str(truth_path), "--seed", str(seed)]
        with (
            private_bus() as bus,
            EmulatorProcess(bus, len(SEGMENTS), args=args) as emulator,
            use_as_system_bus(bus),
        ):
            by_segment = dict(zip(SEGMENTS, emulator.addresses, strict=True))
            cfg = _with_addresses(by_segment)
            source = DotSource(cfg, scan_timeout_s=1.0)
            pipeline = Pipeline(source, cfg)
            observer = _Observer(pipeline)
            asyncio.run(pipeline.run(duration_s=seconds))
            end = time.monotonic()
        lines = truth_path.read_text().split()
    segment_of = {a: seg for seg, a in by_segment.items()}
    truths: dict[str, list[tuple[float, bytes]]] = {seg: [] for seg in SEGMENTS}
    for address, taken, quat in zip(lines[::3], lines[1::3], lines[2::3], strict=True):
        truths[segment_of[address]].append((float(taken), bytes.fromhex(quat)))
    # the first sample comes within a period of the start command
    settled = {seg: t[0][0] + SETTLED_AFTER_S for seg, t in truths.items()}
    radios = {
        seg: Radio.typical(
            random.Random(seed * 7919 + j + 1), backlog=radio == "typical", drift=radio == "typical"
        )
        for j, seg in enumerate(SEGMENTS)
    }
    return observer.judge(source, truths, settled, radios, seconds, end), pipeline, source


def _sensor_timing(
    seg: str,
    truths: list[tuple[float, bytes]],
    settled_from_s: float,
    radio: Radio,
    pushed: dict[bytes, list[tuple[float, str]]],
    valid: dict[int, BoolArray],
    t0_us: float,
    period_us: float,
    seconds: float,
    j: int,
    slips: int,
    late: int,
) -> SensorTiming:
    reached = late_after = duplicate_after = dropped_after = off_by_more = worst = sent = 0
    ticks = []
    seen: dict[bytes, int] = {}  # deliveries of each key so far (see `_key`)
    for taken_s, key in truths:
        n = seen[key] = seen.get(key, -1) + 1
        if taken_s < settled_from_s:
            continue
        sent += 1
        got = pushed.get(key, [])
        if n >= len(got):
            dropped_after += 1
            continue
        placed_us, status = got[n]
        tick = round((placed_us - t0_us) / period_us)
        error = abs(tick - round((taken_s * 1e6 - t0_us) / period_us))
        worst, off_by_more = max(worst, error), off_by_more + (error > 1)
        if status == "late":
            late_after += 1
        elif status == "duplicate":
            duplicate_after += 1
        elif tick in valid and valid[tick][j]:
            reached += 1
            ticks.append(tick)
    missing = (max(ticks) - min(ticks) + 1 - len(set(ticks))) if ticks else 0
    rate_hz = 1e6 / period_us
    return SensorTiming(
        segment=seg, radio=radio, sent_after=sent, reached=reached, late_after=late_after,
        duplicate_after=duplicate_after, dropped_after=dropped_after, late=late,
        missing_ticks=missing, slips=slips,
        slip_bound=int(abs(radio.drift_ppm) * 1e-6 * seconds * rate_hz) + 1,
        worst_error=worst, off_by_more=off_by_more,
    )  # fmt: skip
