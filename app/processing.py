"""The batch data path every command uses: a session's files → alignment → filter → kinematics.

`read_recordings` reads a session's sensor files, `process_session` aligns them on the tick grid,
runs the filter bank over the whole session (`legcap.qkf.run_batch`) — followed by its zero-lag
Rauch–Tung–Striebel backward pass (`legcap.smoother.smooth`), both stepping with each interval's rate
(`interval_rates`), unless the config says `filter.smoother: false` (`--causal`: the paper's
filter) — and the kinematics on the raw and the estimated orientations. The live path
(`legcap.qkf.FilterBank.step`) is always causal: a smoother needs the samples after the tick.
Evaluation, pedalling metrics, the report, the exports and the dashboard's whole-session
statistics start from its `ProcessedSession`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from legcap import quaternion as quat
from legcap.alignment import AlignedStreams, align, common_clock_origin
from legcap.config import JOINTS, SEGMENTS, Config
from legcap.formats.dotcsv import SensorRecording
from legcap.formats.session import Session
from legcap.kinematics import BLOCK_TICKS, joint_positions, segment_orientations
from legcap.qkf import FilterResult, FilterSettings, accepted_samples, run_batch, warm_up
from legcap.smoother import smooth
from legcap.smoother import warm_up as warm_up_smoother
from legcap.types import Array, BoolArray, IntArray

#: Receives one line of progress or warning text.
Progress = Callable[[str], None]

#: How each estimate is named in every output.
SMOOTHED = "smoothed (forward–backward)"
CAUSAL = "filtered (causal, as the paper)"


@dataclass(frozen=True)
class ProcessedSession:
    """A session through the data path. N ticks; arrays in SEGMENTS / JOINTS order.

    filtered: the filter's result (its estimate only: K, innovation and S are None), its Q and P
    the smoothed ones when `smoothed`.
    accepted `(N, 5)`: a usable sample at the tick; q_raw / q_filtered `(N, 5, 4)` segment
    orientations from the raw and the estimated (filtered or smoothed) quaternions;
    clock_origin_us: the raw clock value the files were unwrapped against
    (`legcap.alignment.common_clock_origin`), to place a reference's rows on the ticks.
    Joint positions in frame C (m) come from the orientations when asked for: `positions_at`
    for some ticks, `positions_raw` / `positions_filtered` `(N, 6, 3)` for all (kept once made);
    a command that needs only some of them does not hold 62 MB per hour of session.
    """

    config: Config
    aligned: AlignedStreams
    filtered: FilterResult
    accepted: BoolArray
    q_raw: Array
    q_filtered: Array
    clock_origin_us: int
    smoothed: bool = False

    @property
    def estimate(self) -> str:
        """Which estimate `filtered` holds, in the words every output uses."""
        return SMOOTHED if self.smoothed else CAUSAL

    def positions_at(self, ticks: IntArray | slice, raw: bool = False) -> Array:
        """`(len(ticks), 6, 3)` joint positions in frame C (m) at `ticks` (indices or a slice),
        from the raw orientations when `raw`, else from the estimate; made a block at a time."""
        q = self.q_raw if raw else self.q_filtered
        index = np.arange(q.shape[0])[ticks]
        out = np.empty((index.size, len(JOINTS), 3))
        for first in range(0, index.size, BLOCK_TICKS):
            b = slice(first, first + BLOCK_TICKS)
            out[b] = joint_positions(q[index[b]], self.config.body)
        return out

    @cached_property
    def positions_raw(self) -> Array:
        """`(N, 6, 3)` joint positions in frame C (m) from the raw orientations."""
        return self.positions_at(slice(None), raw=True)

    @cached_property
    def positions_filtered(self) -> Array:
        """`(N, 6, 3)` joint positions in frame C (m) from the estimate."""
        return self.positions_at(slice(None))


def filter_settings(config: Config) -> FilterSettings:
    return FilterSettings(G=config.filter.G, R=config.filter.R, max_gap_s=config.filter.max_gap_s)


def interval_rates(omega: Array) -> Array:
    """`(N, n, 3)` the body rate (rad/s) over each step t → t+1: the mean of the gyroscope samples
    at t and t+1 where both are finite, else the sample at t.

    The paper's filter steps t → t+1 with the rate sampled at t, off by about ½αT² per tick at
    angular acceleration α; on DOT-like walking at 1 Hz that costs ~1.2° of knee flexion, more
    than the measurement noise (README, "The smoother")."""
    out = omega.copy()
    finite = np.all(np.isfinite(omega), axis=-1)
    both = (finite[:-1] & finite[1:])[..., None]
    # In place where both are finite: no (N, n, 3) temporaries (25 MB each on a 1-hour session).
    np.add(omega[:-1], omega[1:], out=out[:-1], where=both)
    np.multiply(out[:-1], 0.5, out=out[:-1], where=both)
    return out


def process_session(
    recordings: dict[str, SensorRecording], config: Config, progress: Progress | None = None
) -> ProcessedSession:
    """Align, filter (batch; smoothed when `config.filter.smoother`) and run the kinematics on the
    raw and the estimated orientations."""
    aligned, origin = align(recordings, config), common_clock_origin(recordings)
    # Nothing past the alignment needs the files: a caller's temporary
    # (`process_session(read_recordings(…), …)`) is freed here, before the filter's peak.
    del recordings
    return process_aligned(aligned, origin, config, progress)


def process_aligned(
    aligned: AlignedStreams, origin_us: int, config: Config, progress: Progress | None = None
) -> ProcessedSession:
    """`process_session` from the aligned streams (`origin_us`: their `common_clock_origin`)."""
    say = progress or (lambda _msg: None)
    say(f"aligned {aligned.n_ticks} ticks at {config.rate_hz:g} Hz")
    settings = filter_settings(config)
    smoothed = config.filter.smoother
    # Says so when it compiles (the first run after an install).
    if smoothed:
        warm_up_smoother(settings, notice=progress)
    else:
        warm_up(settings, notice=progress, batch=True)
    t = time.perf_counter()
    # Offline the next gyroscope sample is known: the smoother's pass steps with each interval's
    # rate, the causal filter (the paper's, the live path's) with the rate of the tick before.
    omega = interval_rates(aligned.omega) if smoothed else aligned.omega
    # Only the estimate is kept (tune runs its own filter for the innovations), and the smoother
    # writes over the forward pass: two (N, n, 4) arrays less at the peak.
    filtered = run_batch(aligned.Z, omega, aligned.valid, aligned.T, settings, diagnostics=False)
    if smoothed:
        filtered = smooth(
            aligned.Z, omega, aligned.valid, aligned.T, filtered, settings, overwrite=True
        )
    del omega
    what = "filtered and smoothed" if smoothed else "filtered"
    say(
        f"{what} {aligned.n_ticks} ticks × {len(SEGMENTS)} sensors "
        f"in {time.perf_counter() - t:.2f} s"
    )
    accepted, q_raw, q_filtered = _orientations(
        aligned, filtered.Q, config, settings.max_norm_error
    )
    return ProcessedSession(
        config=config,
        aligned=aligned,
        filtered=filtered,
        accepted=accepted,
        q_raw=q_raw,
        q_filtered=q_filtered,
        clock_origin_us=origin_us,
        smoothed=smoothed,
    )


def _orientations(
    aligned: AlignedStreams, Q: Array, config: Config, max_norm_error: float
) -> tuple[BoolArray, Array, Array]:
    """(accepted `(N, n)`, q_raw and q_filtered `(N, n, 4)`), a block of ticks at a time into
    arrays made once: every step is per tick, so the values are those of the whole session at
    once, without its (N, n, 4) temporaries (a 1-hour session's are 35 MB each)."""
    N, n = aligned.valid.shape
    mounting, heading = config.mountings(), config.headings()
    accepted = np.empty((N, n), bool)
    q_raw, q_filtered = np.empty((N, n, 4)), np.empty((N, n, 4))
    for first in range(0, N, BLOCK_TICKS):
        b = slice(first, first + BLOCK_TICKS)
        ok = accepted[b] = accepted_samples(aligned.Z[b], aligned.valid[b], max_norm_error)
        z_raw = np.where(ok[..., None], quat.normalize(aligned.Z[b]), np.nan)
        q_raw[b] = segment_orientations(z_raw, mounting, heading)
        q_filtered[b] = segment_orientations(Q[b], mounting, heading)
    return accepted, q_raw, q_filtered


def read_recordings(
    session: Session, progress: Progress | None = None, warn: Progress | None = None
) -> dict[str, SensorRecording]:
    """Every sensor file of a session; skipped bad lines are reported through `warn`."""
    say = progress or (lambda _msg: None)
    out = {}
    for i, seg in enumerate(SEGMENTS, start=1):
        rec = out[seg] = session.read_sensor(seg)
        if rec.bad_lines and warn is not None:
            no, why = rec.bad_lines[0]
            warn(f"{rec.path}: skipped {len(rec.bad_lines)} bad line(s), first: line {no}: {why}")
        say(f"read {seg} ({rec.rows} samples) [{i}/{len(SEGMENTS)}]")
    return out
