"""Benchmark of legcap's quaternion Kalman filter bank against two peers, on one simulated session.

Everything runs on the same simulated pedalling session (5 sensors at 60 Hz; 10 minutes by
default, i.e. 36000 ticks × 5 = 180000 sensor-samples):

1. `legcap.qkf.run_batch` over the whole session → sensor-samples/s;
2. VQF's C++ `updateBatch` in 9D (gyroscope + accelerometer + magnetometer), one filter per
   sensor, on the same gyroscope data, with gravity and a magnetic field rotated into each sensor
   frame by the true orientation (plus noise) → samples/s, the time summed over the sensors;
3. filterpy's `KalmanFilter(dim_x=4, dim_z=4)` running legcap's model (F = right-multiplication by
   [1, ωT/2], H = I, Q = g·I, R = r·I) on a slice of every sensor → samples/s;
4. the live path as the pipeline runs it: `FilterBank.step` + `frame_kinematics` (raw and
   filtered poses), tick by tick,
   CPU time per tick (`time.process_time`) → mean and p99 per tick and the share of one core at
   60 Hz;
5. the zero-lag smoother of recorded sessions (`run_batch` + `legcap.smoother.smooth`) against the
   filter alone, at half the session and the whole (its cost: ≤ 2× the filter's, and linear);
6. the ceiling: a plain compiled loop (numba, defined here, not in the package) of the bare scalar
   recursion, one sensor at a time on contiguous per-sensor arrays, filtered quaternions only —
   no gaps, restarts, rejection, counts or covariance/gain/innovation outputs. It says how much of
   `run_batch`'s time is the recursion itself and how much the package's features.

Every contender runs on one thread (VQF's `updateBatch` is single-threaded; `run_batch` too).
VQF runs with its default parameters on the whole session per sensor, as it would be used.

The machine this runs on is shared and noisy, and a load does not hit every run alike, so
the contenders are timed in interleaved rounds: after one untimed warm-up run each, every round
runs each contender once (the order reversed every other round), and a ratio is the median over
the rounds of that round's ratio, so a load spike hits both sides of a ratio. Each run is timed
in CPU time of the process (`time.process_time`) and in wall time: on a busy machine a run's wall
time is mostly the time the scheduler gave to other processes (with a load average of 8 on 2
cores, a `run_batch` of 9 ms CPU took 20–30 ms of wall time), which says nothing about the
filter, so the ratios and targets are made of CPU times, the wall-time ratio shown beside them.
Throughputs are given at the median and the best CPU time over the `--repeats` rounds; the
smoother against the filter is timed the same way. Before any timing the script checks that
the timed `run_batch` output agrees with stepping `FilterBank`, that the filterpy loop computes
the same filter, and that the ceiling computes the same filter as `run_batch` over the whole
session (which loses and rejects nothing, so the package's features are not exercised), and
stops (exit 1) if not: a benchmark of a wrong answer is worthless.

Run from the project root, after `pip install -e ".[bench]"`:

    python bench/bench_filter.py                      # 600 s session, 9 rounds
    python bench/bench_filter.py --seconds 120 --repeats 3
    python bench/bench_filter.py --json               # the figures as one JSON object
"""

from __future__ import annotations

import argparse
import gc
import importlib
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from legcap.config import SEGMENTS, Config
from legcap.kinematics import frame_kinematics
from legcap.qkf import FilterBank, FilterSettings, run_batch
from legcap.smoother import smooth
from legcap.sources.simulator import Simulation, SimulationSettings, simulate

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

RATE_HZ = 60.0
T_S = 1.0 / RATE_HZ
SETTINGS = FilterSettings(G=1e-6, R=4e-4)
#: The project's tests ask batch and stepping to agree to 1e-9 (atol on Q); so does the benchmark.
AGREEMENT_TOLERANCE = 1e-9
TARGET_VS_VQF = 5.0  # issue 15, part 3
TARGET_VS_FILTERPY = 50.0
TARGET_LIVE_CPU_PERCENT = 2.0
TARGET_SMOOTHER_RATIO = 2.0  # filter + backward pass over the filter alone, same session
GRAVITY_WORLD = np.array([0.0, 0.0, 9.81])  # m/s², ENU: at rest the accelerometer reads +g up
MAG_WORLD = np.array([20.0, 0.0, -40.0])  # µT: a mid-latitude field, north and down components
ACC_NOISE = 0.05  # m/s², 1σ per axis
MAG_NOISE = 0.5  # µT, 1σ per axis
PEERS = ("vqf", "filterpy")


@dataclass(frozen=True)
class Contender:
    """One timed peer: `make_run` builds fresh filter state (untimed) and returns the timed call."""

    name: str
    samples: int
    make_run: Callable[[], Callable[[], object]]


@dataclass(frozen=True)
class Throughput:
    """One contender's CPU and wall times (s) over the rounds, `samples` sensor-samples each."""

    name: str
    samples: int
    times_s: tuple[float, ...]  # CPU time of the process
    wall_s: tuple[float, ...]

    @property
    def best_s(self) -> float:
        return min(self.times_s)

    @property
    def median_s(self) -> float:
        return float(np.median(self.times_s))

    @property
    def per_second(self) -> float:
        """From the median time: the figure the ratios are made of."""
        return self.samples / self.median_s

    def ratio_over(self, other: Throughput, wall: bool = False) -> tuple[float, float, float]:
        """(median, lowest, highest) over the rounds of this one's speed over `other`'s, both
        timed in the same round (CPU times, or wall times with `wall`)."""
        mine, theirs = (self.wall_s, other.wall_s) if wall else (self.times_s, other.times_s)
        r = np.array(
            [(o / other.samples) / (t / self.samples) for t, o in zip(mine, theirs, strict=True)]
        )
        return float(np.median(r)), float(r.min()), float(r.max())


@dataclass(frozen=True)
class LiveCost:
    """CPU time of the live path per tick (all five sensors), in seconds."""

    ticks: int
    mean_s: float
    p99_s: float

    @property
    def core_percent(self) -> float:
        """Share of one core at the nominal rate: one tick's cost, 60 times a second."""
        return self.mean_s * RATE_HZ * 100.0


@dataclass(frozen=True)
class Checks:
    """Largest |ΔQ| (same sign, NaN patterns must match) against stepping `FilterBank`."""

    ticks: int
    batch: float
    filterpy: float
    ceiling: float  # against run_batch, over the whole session

    @property
    def ok(self) -> bool:
        return max(self.batch, self.filterpy, self.ceiling) <= AGREEMENT_TOLERANCE


# ------------------------------------------------------------------------------------------------
# Setup
# ------------------------------------------------------------------------------------------------


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Benchmark legcap's QKF bank against VQF and filterpy.")
    p.add_argument("--seconds", type=float, default=600.0, help="session length in s (600)")
    p.add_argument("--repeats", type=int, default=9, help="interleaved timing rounds (9)")
    p.add_argument("--filterpy-seconds", type=float, default=20.0, help="filterpy slice in s (20)")
    p.add_argument("--live-seconds", type=float, default=120.0, help="live-path slice in s (120)")
    p.add_argument("--check-seconds", type=float, default=20.0, help="agreement slice in s (20)")
    p.add_argument("--seed", type=int, default=0, help="simulator seed (0)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error("--repeats must be ≥ 1")
    for name in ("seconds", "filterpy_seconds", "live_seconds", "check_seconds"):
        if not getattr(args, name) > 0:
            p.error(f"--{name.replace('_', '-')} must be > 0")
    return args


def require_peers() -> None:
    """Exit 2 with one clear line if a peer library (the `bench` extra) is missing."""
    for name in PEERS:
        try:
            importlib.import_module(name)
        except ImportError:
            print(
                f'bench_filter: "{name}" is not installed; run pip install -e ".[bench]"',
                file=sys.stderr,
            )
            sys.exit(2)


def progress(message: str) -> None:
    """Progress goes to stderr so that `--json` output on stdout stays one clean object."""
    print(message, file=sys.stderr, flush=True)


def machine_info() -> dict[str, Any]:
    info: dict[str, Any] = {
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
    }
    for dist in ("numpy", "scipy", *PEERS):
        info[dist] = metadata.version(dist)
    return info


def ticks_in(seconds: float, total: int) -> int:
    """Ticks in `seconds` at the nominal rate, at least 2 and at most the session's."""
    return max(2, min(total, round(seconds * RATE_HZ)))


def interleaved(contenders: list[Contender], rounds: int) -> list[Throughput]:
    """CPU and wall times of every contender over `rounds` rounds, each running once a round.

    One untimed run of each first (numba's cached code loaded, VQF's and numpy's first-call costs,
    caches and pages warm). The order is reversed every other round, so that neither side of a
    ratio always runs right after the same neighbour. Garbage collection is off while timing, as in
    `timeit`: a collection landing in one run would be noise, not a property of the filter.
    """
    for c in contenders:
        c.make_run()()
    cpu: list[list[float]] = [[] for _ in contenders]
    wall: list[list[float]] = [[] for _ in contenders]
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        for k in range(rounds):
            order = range(len(contenders)) if k % 2 == 0 else reversed(range(len(contenders)))
            for i in order:
                run = contenders[i].make_run()
                c0, t0 = time.process_time(), time.perf_counter()
                run()
                wall[i].append(time.perf_counter() - t0)
                cpu[i].append(time.process_time() - c0)
    finally:
        if was_enabled:
            gc.enable()
    return [
        Throughput(c.name, c.samples, tuple(t), tuple(w))
        for c, t, w in zip(contenders, cpu, wall, strict=True)
    ]


# ------------------------------------------------------------------------------------------------
# legcap
# ------------------------------------------------------------------------------------------------


def batch_Q(sim: Simulation) -> Array:
    return run_batch(sim.q_meas, sim.gyr_meas, sim.received, T_S, SETTINGS).Q


def stepped_Q(sim: Simulation, ticks: int) -> Array:
    """The reference answer: the live `FilterBank.step`, tick by tick."""
    bank = FilterBank(len(SEGMENTS), SETTINGS)
    steps = [
        bank.step(sim.q_meas[t], sim.gyr_meas[t], sim.received[t], T_S).Q for t in range(ticks)
    ]
    return np.concatenate(steps)


def batch_inputs(sim: Simulation, ticks: int | None = None) -> tuple[Array, Array, BoolArray]:
    """C-contiguous copies of the session's first `ticks` (all by default), made outside the
    clock as the peers' inputs are: the simulator's quaternions are a strided view, which
    `run_batch` would otherwise copy inside the clock."""
    end = sim.received.shape[0] if ticks is None else ticks
    return (
        np.ascontiguousarray(sim.q_meas[:end]),
        np.ascontiguousarray(sim.gyr_meas[:end]),
        np.ascontiguousarray(sim.received[:end]),
    )


def _filter_run(Z: Array, W: Array, ok: BoolArray) -> Callable[[], object]:
    return lambda: run_batch(Z, W, ok, T_S, SETTINGS)


def batch_contender(inputs: tuple[Array, Array, BoolArray]) -> Contender:
    return Contender("legcap run_batch", inputs[2].size, lambda: _filter_run(*inputs))


def _smoother_run(Z: Array, W: Array, ok: BoolArray) -> Callable[[], object]:
    return lambda: smooth(Z, W, ok, T_S, run_batch(Z, W, ok, T_S, SETTINGS), SETTINGS)


def time_smoother(sim: Simulation, rounds: int) -> list[dict[str, float]]:
    """Filter alone vs filter + backward pass at half the session and all of it, interleaved:
    median CPU times and the median over the rounds of the round's smoother/filter ratio."""
    out = []
    N = sim.received.shape[0]
    for ticks in (N // 2, N):
        data = batch_inputs(sim, ticks)
        size = data[2].size
        f, s = interleaved(
            [
                Contender("filter", size, lambda d=data: _filter_run(*d)),
                Contender("smoother", size, lambda d=data: _smoother_run(*d)),
            ],
            rounds,
        )
        ratio = f.ratio_over(s)[0]  # the filter's speed over the smoother's = time ratio
        out.append(
            {"ticks": ticks, "filter_s": f.median_s, "smoother_s": s.median_s, "ratio": ratio}
        )
    return out


def live_cost(sim: Simulation, ticks: int, config: Config) -> LiveCost:
    """CPU time per tick of what the live app does with each tick: filter, then kinematics.

    CPU time, not wall time: the question is how much of a core the live path takes, and wall
    time would also count whatever else the machine is doing.
    """
    mounting, body = config.mountings(), config.body
    bank = FilterBank(len(SEGMENTS), SETTINGS)
    # One second on a throwaway bank first, so that first-call costs (imports, caches) are not
    # charged to the session's first ticks.
    warm = FilterBank(len(SEGMENTS), SETTINGS)
    for t in range(min(ticks, round(RATE_HZ))):
        res = warm.step(sim.q_meas[t], sim.gyr_meas[t], sim.received[t], T_S)
        frame_kinematics(np.stack([sim.q_meas[t], res.Q[0]]), mounting, body)
    cost = np.empty(ticks)
    for t in range(ticks):
        t0 = time.process_time()
        res = bank.step(sim.q_meas[t], sim.gyr_meas[t], sim.received[t], T_S)
        frame_kinematics(np.stack([sim.q_meas[t], res.Q[0]]), mounting, body)
        cost[t] = time.process_time() - t0
    return LiveCost(ticks, float(cost.mean()), float(np.percentile(cost, 99)))


# ------------------------------------------------------------------------------------------------
# VQF (C++)
# ------------------------------------------------------------------------------------------------


def vqf_inputs(sim: Simulation, seed: int) -> list[tuple[Array, Array, Array]]:
    """Per sensor: C-contiguous float64 (N, 3) gyroscope, accelerometer and magnetometer.

    The accelerometer and magnetometer are the world vectors seen in the sensor frame through the
    true orientation (sensor → world, so world → sensor is its inverse), plus white noise.
    """
    # Its own stream, so the simulated session does not depend on whether VQF is benchmarked.
    rng = np.random.default_rng(seed + 1)
    N = sim.q_true.shape[0]
    out = []
    for j in range(len(SEGMENTS)):
        to_sensor = Rotation.from_quat(sim.q_true[:, j], scalar_first=True).inv()
        acc = to_sensor.apply(GRAVITY_WORLD) + rng.normal(0.0, ACC_NOISE, (N, 3))
        mag = to_sensor.apply(MAG_WORLD) + rng.normal(0.0, MAG_NOISE, (N, 3))
        gyr = np.ascontiguousarray(sim.gyr_meas[:, j], dtype=np.float64)
        out.append((gyr, np.ascontiguousarray(acc), np.ascontiguousarray(mag)))
    return out


def vqf_contender(inputs: list[tuple[Array, Array, Array]]) -> Contender:
    from vqf import VQF

    def make_run() -> Callable[[], object]:
        filters = [VQF(T_S) for _ in inputs]  # constructed outside the clock

        def run() -> None:
            for f, (gyr, acc, mag) in zip(filters, inputs, strict=True):
                f.updateBatch(gyr, acc, mag)

        return run

    samples = sum(gyr.shape[0] for gyr, _, _ in inputs)
    return Contender("VQF C++ updateBatch (9D)", samples, make_run)


# ------------------------------------------------------------------------------------------------
# filterpy
# ------------------------------------------------------------------------------------------------


def transition_matrices(gyr: Array) -> Array:
    """`(M, 4, 4)` F with F·p = p ⊗ q for q = [1, ωT/2]: the prediction of legcap's model."""
    h = 0.5 * T_S * gyr
    w = np.ones(len(gyr))
    x, y, z = h.T
    rows = [w, -x, -y, -z, x, w, z, -y, y, -z, w, x, z, y, -x, w]
    return np.stack(rows, axis=-1).reshape(-1, 4, 4)


def new_filterpy(z0: Array) -> Any:
    """A filterpy filter started like legcap's: Q(0) = Z(0)/|Z(0)|, P(0) = R."""
    from filterpy.kalman import KalmanFilter

    g, r = float(SETTINGS.G), float(SETTINGS.R)  # type: ignore[arg-type]
    kf = KalmanFilter(dim_x=4, dim_z=4)
    kf.x = (z0 / np.linalg.norm(z0)).reshape(4, 1)
    kf.P = r * np.eye(4)
    kf.Q = g * np.eye(4)
    kf.R = r * np.eye(4)
    kf.H = np.eye(4)
    return kf


def run_filterpy(kf: Any, F: Array, Z: Array) -> Array:
    """Filter one sensor's Z `(M, 4)`; F[t − 1] predicts into tick t (the previous tick's rate,
    as legcap does). The simulated session loses no samples, so there is no gap handling here."""
    Q = np.empty_like(Z)
    Q[0] = kf.x[:, 0]
    for t in range(1, len(Z)):
        kf.predict(F=F[t - 1])
        z = Z[t]
        if z @ kf.x[:, 0] < 0.0:  # measurement into the prediction's hemisphere
            z = -z
        kf.update(z)
        kf.x /= np.linalg.norm(kf.x)  # legcap renormalises after every tick
        Q[t] = kf.x[:, 0]
    return Q


def filterpy_Q(sim: Simulation, ticks: int) -> Array:
    out = np.empty((ticks, len(SEGMENTS), 4))
    for j in range(len(SEGMENTS)):
        F = transition_matrices(sim.gyr_meas[: ticks - 1, j])
        out[:, j] = run_filterpy(new_filterpy(sim.q_meas[0, j]), F, sim.q_meas[:ticks, j])
    return out


def filterpy_contender(sim: Simulation, ticks: int) -> Contender:
    # F is built vectorised outside the clock: that favours filterpy, so the ratio is conservative.
    Fs = [transition_matrices(sim.gyr_meas[: ticks - 1, j]) for j in range(len(SEGMENTS))]
    Zs = [np.ascontiguousarray(sim.q_meas[:ticks, j]) for j in range(len(SEGMENTS))]

    def make_run() -> Callable[[], object]:
        filters = [new_filterpy(Z[0]) for Z in Zs]

        def run() -> None:
            for kf, F, Z in zip(filters, Fs, Zs, strict=True):
                run_filterpy(kf, F, Z)

        return run

    return Contender("filterpy KalmanFilter", ticks * len(SEGMENTS), make_run)


# ------------------------------------------------------------------------------------------------
# The ceiling: the bare recursion, compiled
# ------------------------------------------------------------------------------------------------


@njit(cache=False)
def ceiling_filter(Z: Array, W: Array, T: float, g: float, r: float) -> Array:
    """One sensor's filtered quaternions `(N, 4)` from Z `(N, 4)` and its gyroscope W `(N, 3)`
    (rad/s), interval T (s), isotropic noise g, r.

    legcap's isotropic model and nothing else, with `_advance_isotropic`'s arithmetic in the same
    order (so the result is the same to the last bit on a clean session): Q(0) = Z(0)/|Z(0)|,
    p(0) = r; per tick Q⁻ = Q ⊗ [1, ωT/2] with the previous tick's rate, p⁻ = p(1 + |ωT/2|²) + g,
    k = p⁻/(p⁻ + r), Q = Q⁻ + k(±Z − Q⁻) with Z in Q⁻'s hemisphere, renormalised, p = (1 − k)p⁻.
    """
    N = Z.shape[0]
    out = np.empty((N, 4))
    norm = math.sqrt(Z[0, 0] ** 2 + Z[0, 1] ** 2 + Z[0, 2] ** 2 + Z[0, 3] ** 2)
    q0, q1, q2, q3 = Z[0, 0] / norm, Z[0, 1] / norm, Z[0, 2] / norm, Z[0, 3] / norm
    p = r
    out[0, 0], out[0, 1], out[0, 2], out[0, 3] = q0, q1, q2, q3
    for t in range(1, N):
        hx, hy, hz = 0.5 * T * W[t - 1, 0], 0.5 * T * W[t - 1, 1], 0.5 * T * W[t - 1, 2]
        m0 = q0 - q1 * hx - q2 * hy - q3 * hz
        m1 = q1 + q0 * hx + q2 * hz - q3 * hy
        m2 = q2 - q1 * hz + q0 * hy + q3 * hx
        m3 = q3 + q1 * hy - q2 * hx + q0 * hz
        pm = p * (1.0 + hx * hx + hy * hy + hz * hz) + g
        z0, z1, z2, z3 = Z[t, 0], Z[t, 1], Z[t, 2], Z[t, 3]
        sign = -1.0 if z0 * m0 + z1 * m1 + z2 * m2 + z3 * m3 < 0.0 else 1.0
        k = pm / (pm + r)
        m0 += k * (sign * z0 - m0)
        m1 += k * (sign * z1 - m1)
        m2 += k * (sign * z2 - m2)
        m3 += k * (sign * z3 - m3)
        qn = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2 + m3 * m3)
        q0, q1, q2, q3 = m0 / qn, m1 / qn, m2 / qn, m3 / qn
        p = (1.0 - k) * pm
        out[t, 0], out[t, 1], out[t, 2], out[t, 3] = q0, q1, q2, q3
    return out


def ceiling_inputs(sim: Simulation) -> list[tuple[Array, Array]]:
    """Per sensor: C-contiguous (N, 4) quaternions and (N, 3) gyroscope, as VQF gets its data."""
    return [
        (np.ascontiguousarray(sim.q_meas[:, j]), np.ascontiguousarray(sim.gyr_meas[:, j]))
        for j in range(len(SEGMENTS))
    ]


def ceiling_Q(inputs: list[tuple[Array, Array]]) -> Array:
    g, r = float(SETTINGS.G), float(SETTINGS.R)  # type: ignore[arg-type]
    return np.stack([ceiling_filter(Z, W, T_S, g, r) for Z, W in inputs], axis=1)


def ceiling_contender(inputs: list[tuple[Array, Array]]) -> Contender:
    def make_run() -> Callable[[], object]:
        g, r = float(SETTINGS.G), float(SETTINGS.R)  # type: ignore[arg-type]
        return lambda: [ceiling_filter(Z, W, T_S, g, r) for Z, W in inputs]

    samples = sum(Z.shape[0] for Z, _ in inputs)
    return Contender("ceiling (bare loop, numba)", samples, make_run)


# ------------------------------------------------------------------------------------------------
# Checks and report
# ------------------------------------------------------------------------------------------------


def max_abs_diff(a: Array, b: Array) -> float:
    """Largest |a − b| (same sign: the filters' outputs are continuous, not sign-normalised);
    inf when their NaN patterns differ, since one then answers where the other does not."""
    if not np.array_equal(np.isnan(a), np.isnan(b)):
        return float("inf")
    d = np.abs(a - b)
    return float(np.max(d[~np.isnan(d)], initial=0.0))


def check(sim: Simulation, full_batch_Q: Array, ticks: int) -> Checks:
    """Compare the timed batch output and the filterpy loop with stepping, on the first ticks, and
    the ceiling with the batch output over the whole session (the simulated session loses and
    rejects nothing, so the two must compute the same filter everywhere)."""
    reference = stepped_Q(sim, ticks)
    return Checks(
        ticks=ticks,
        batch=max_abs_diff(full_batch_Q[:ticks], reference),
        filterpy=max_abs_diff(filterpy_Q(sim, ticks), reference),
        ceiling=max_abs_diff(ceiling_Q(ceiling_inputs(sim)), full_batch_Q),
    )


def ratio_entry(a: Throughput, b: Throughput, target: float | None = None) -> dict[str, Any]:
    """a's speed over b's: the median over the rounds, and the lowest and highest round."""
    median, low, high = a.ratio_over(b)
    entry: dict[str, Any] = {
        "value": median,
        "lowest": low,
        "highest": high,
        "wall": a.ratio_over(b, wall=True)[0],
    }
    if target is not None:
        entry |= {"target": target, "met": bool(median >= target)}
    return entry


def figures(
    args: argparse.Namespace,
    sim: Simulation,
    checks: Checks,
    contenders: list[Throughput],
    filterpy_round: tuple[Throughput, Throughput],
    live: LiveCost,
    smoother: list[dict[str, float]],
) -> dict[str, Any]:
    batch, vqf, ceiling = contenders
    fp = filterpy_round[1]
    half, whole = smoother
    return {
        "machine": machine_info(),
        "session": {
            "seconds": sim.received.shape[0] / RATE_HZ,
            "ticks": sim.received.shape[0],
            "sensors": sim.received.shape[1],
            "sensor_samples": sim.received.size,
            "seed": args.seed,
            "repeats": args.repeats,
        },
        "checks": {
            "ticks": checks.ticks,
            "batch_vs_step_max_abs_dQ": checks.batch,
            "filterpy_vs_step_max_abs_dQ": checks.filterpy,
            "ceiling_vs_batch_max_abs_dQ": checks.ceiling,
            "tolerance": AGREEMENT_TOLERANCE,
        },
        "throughput": {
            c.name: {
                "samples": c.samples,
                "best_s": c.best_s,
                "median_s": c.median_s,
                "median_wall_s": float(np.median(c.wall_s)),
                "samples_per_s": c.per_second,  # at the median time
                "best_samples_per_s": c.samples / c.best_s,
            }
            for c in (batch, vqf, fp, ceiling)
        },
        "ratios": {
            "legcap_batch_over_vqf_cpp_9d": ratio_entry(batch, vqf, TARGET_VS_VQF),
            "legcap_batch_over_filterpy": ratio_entry(*filterpy_round, TARGET_VS_FILTERPY),
        },
        # No target: how close run_batch, with its features and outputs, comes to the bare loop.
        "ceiling": {
            "legcap_batch_over_ceiling": ratio_entry(batch, ceiling),
            "ceiling_over_vqf_cpp_9d": ratio_entry(ceiling, vqf),
        },
        "live": {
            "ticks": live.ticks,
            "mean_us_per_tick": live.mean_s * 1e6,
            "p99_us_per_tick": live.p99_s * 1e6,
            "core_percent": live.core_percent,
            "target_percent": TARGET_LIVE_CPU_PERCENT,
            "met": bool(live.core_percent < TARGET_LIVE_CPU_PERCENT),
        },
        "smoother": {
            "runs": smoother,
            "target_ratio": TARGET_SMOOTHER_RATIO,
            "met": bool(max(r["ratio"] for r in smoother) <= TARGET_SMOOTHER_RATIO),
            # time per tick at the whole length over that at half: 1 when linear
            "per_tick_growth": (whole["smoother_s"] / whole["ticks"])
            / (half["smoother_s"] / half["ticks"]),
        },
    }


def ratio_text(value: float) -> str:
    return f"{value:.2f}×" if value < 10 else f"{value:.1f}×"


def rate_text(per_second: float) -> str:
    return f"{per_second / 1e6:.2f} M" if per_second >= 1e6 else f"{per_second / 1e3:.1f} k"


def print_table(fig: dict[str, Any]) -> None:
    m, s, c, live = fig["machine"], fig["session"], fig["checks"], fig["live"]
    print(
        f"machine: Python {m['python']} ({m['implementation']}), numpy {m['numpy']}, "
        f"scipy {m['scipy']}, vqf {m['vqf']}, filterpy {m['filterpy']}, "
        f"os.cpu_count() = {m['cpu_count']}, {m['platform']}"
    )
    print(
        f"session: {s['seconds']:g} s simulated pedalling (seed {s['seed']}), {s['sensors']} "
        f"sensors at {RATE_HZ:g} Hz = {s['sensor_samples']} sensor-samples; {s['repeats']} "
        f"interleaved rounds; load average (1 min) {m['load_before']:.2f} before, "
        f"{m['load_after']:.2f} after"
    )
    print(
        f"check ({c['ticks']} ticks, vs FilterBank.step): run_batch max |ΔQ| = "
        f"{c['batch_vs_step_max_abs_dQ']:.1e}, filterpy max |ΔQ| = "
        f"{c['filterpy_vs_step_max_abs_dQ']:.1e}; ceiling vs run_batch (whole session) max |ΔQ| = "
        f"{c['ceiling_vs_batch_max_abs_dQ']:.1e} (tolerance {c['tolerance']:.0e})"
    )
    print()
    print(
        f"{'contender':<28}{'samples':>9}{'CPU s: median':>15}{'best':>8}{'wall':>8}"
        f"{'sensor-samples/s (CPU: median, best)':>38}"
    )
    for name, t in fig["throughput"].items():
        rates = f"{rate_text(t['samples_per_s'])}, {rate_text(t['best_samples_per_s'])}"
        print(
            f"{name:<28}{t['samples']:>9}{t['median_s']:>15.4f}{t['best_s']:>8.4f}"
            f"{t['median_wall_s']:>8.4f}{rates:>38}"
        )
    print()
    rows = [
        ("legcap batch / VQF C++ (9D)", fig["ratios"]["legcap_batch_over_vqf_cpp_9d"]),
        ("legcap batch / filterpy", fig["ratios"]["legcap_batch_over_filterpy"]),
        ("legcap batch / ceiling", fig["ceiling"]["legcap_batch_over_ceiling"]),
        ("ceiling / VQF C++ (9D)", fig["ceiling"]["ceiling_over_vqf_cpp_9d"]),
    ]
    print(
        f"{'ratio (CPU, median of rounds)':<32}{'value':>10}{'rounds':>18}{'wall':>9}{'target':>10}"
        "  met"
    )
    for label, r in rows:
        spread = f"{ratio_text(r['lowest'])}–{ratio_text(r['highest'])}"
        target, met = "", ""
        if "target" in r:
            target, met = f"≥ {r['target']:g}×", "yes" if r["met"] else "NO"
        print(
            f"{label:<32}{ratio_text(r['value']):>10}{spread:>18}{ratio_text(r['wall']):>9}"
            f"{target:>10}  {met}"
        )
    print("(all single-threaded)")
    print()
    print(
        f"live filter + kinematics: {live['core_percent']:.2f} % of one core "
        f"(target < {live['target_percent']:g} %: {'met' if live['met'] else 'NOT met'}); "
        f"CPU per tick mean {live['mean_us_per_tick']:.0f} µs, p99 {live['p99_us_per_tick']:.0f} µs "
        f"over {live['ticks']} ticks of 5 sensors"
    )
    sm = fig["smoother"]
    print()
    for r in sm["runs"]:
        print(
            f"smoother (filter + backward pass), {r['ticks']} ticks: CPU {r['smoother_s']:.4f} s"
            f", filter alone {r['filter_s']:.4f} s: {r['ratio']:.2f}× (median of the rounds; ≤ "
            f"{sm['target_ratio']:g}×: {'met' if r['ratio'] <= sm['target_ratio'] else 'NOT met'})"
        )
    print(f"smoother time per tick, whole / half session: {sm['per_tick_growth']:.2f} (1 = linear)")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    require_peers()
    progress(f"simulating {args.seconds:g} s …")
    sim = simulate(SimulationSettings(seconds=args.seconds, seed=args.seed, rate_hz=RATE_HZ))
    N = sim.received.shape[0]

    progress("checking run_batch, filterpy and the ceiling …")
    checks = check(sim, batch_Q(sim), ticks_in(args.check_seconds, N))
    if not checks.ok:
        print(
            f"bench_filter: outputs disagree (run_batch vs step {checks.batch:.1e}, filterpy vs "
            f"step {checks.filterpy:.1e}, ceiling vs run_batch {checks.ceiling:.1e}; tolerance "
            f"{AGREEMENT_TOLERANCE:.0e}); not timing a wrong answer",
            file=sys.stderr,
        )
        return 1

    progress("timing run_batch, VQF and the ceiling, interleaved …")
    load_before = os.getloadavg()[0]
    inputs = batch_inputs(sim)
    contenders = interleaved(
        [
            batch_contender(inputs),
            vqf_contender(vqf_inputs(sim, args.seed)),
            ceiling_contender(ceiling_inputs(sim)),
        ],
        args.repeats,
    )
    # filterpy in rounds of its own: its half second of Python objects between the others left
    # glibc's heap so that run_batch's next outputs came from fresh pages (~1600 page faults,
    # ~5 ms a run on this VM), a cost of the neighbour, not of either filter.
    progress("timing run_batch and filterpy, interleaved …")
    filterpy_round = interleaved(
        [batch_contender(inputs), filterpy_contender(sim, ticks_in(args.filterpy_seconds, N))],
        args.repeats,
    )
    progress("measuring the live path …")
    live = live_cost(sim, ticks_in(args.live_seconds, N), Config())
    progress("timing the smoother against the filter …")
    smoother = time_smoother(sim, args.repeats)

    fig = figures(
        args, sim, checks, contenders, (filterpy_round[0], filterpy_round[1]), live, smoother
    )
    fig["machine"] |= {"load_before": load_before, "load_after": os.getloadavg()[0]}
    if args.json:
        print(json.dumps(fig, indent=2))
    else:
        print_table(fig)
    return 0


if __name__ == "__main__":
    sys.exit(main())
