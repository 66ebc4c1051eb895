"""Whole-session error statistics of a replay with a reference (pure numerics over a batch run).

The dashboard shows them (Table 1 so far and over the last window, the error CDF) and the
report prints them.

A replay with a reference is scored from the batch data path (`process_session`): the whole
session is known, so "after" is the zero-lag smoothed estimate unless the config says
`filter.smoother: false` (then it equals the live per-tick filter to 1e-9; `SessionScores.estimate`
says which). Per tick and joint the position error before and after filtering,
kept as cumulative sums so that the Table-1 RMSE over the session so far and over the last N
seconds cost O(1) per screen update. Recomputed whenever G, R or the body model change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from legcap.config import JOINTS, SEGMENTS, Config
from legcap.evaluation import JOINT_SENSORS, reference_ticks
from legcap.formats.dotcsv import SensorRecording
from legcap.formats.session import REFERENCE_JOINTS, Reference
from legcap.kinematics import BLOCK_TICKS
from legcap.processing import ProcessedSession, process_session
from legcap.types import Array

STAGES = ("before", "after")


@dataclass(frozen=True)
class SessionScores:
    """Per-tick errors of one batch run against the reference (N ticks, 4 scored joints), kept
    as cumulative sums; not the run itself, which the dashboard would otherwise hold for the
    whole replay (about 250 MB per hour of session).

    t0_us, period_s: the run's tick grid (`legcap.alignment.AlignedStreams`); estimate: what
    "after" is, "smoothed (forward–backward)" or "filtered (causal, as the paper)";
    reference_positions `(N, 6, 3)` truth in frame C (hips from the body model; NaN unknown);
    cdf: `(probabilities (101,), {stage: 3-D error (cm) at each})` over the whole session, all
    scored joints pooled (the paper's Figs. 8–9)."""

    t0_us: float
    period_s: float
    estimate: str
    reference_positions: Array
    cdf: tuple[Array, dict[str, Array]]
    _cum_sq: dict[str, Array]  # (N + 1, 4, 3) cumulative squared error (m²)
    _cum_n: Array  # (N + 1, 4) cumulative count of scored ticks

    @property
    def n_ticks(self) -> int:
        return int(self._cum_n.shape[0] - 1)

    def rmse_cm(self, first: int, last: int) -> dict[str, dict[str, list[float]]]:
        """Table 1 over ticks first..last−1: {joint: {stage: [x, y, z] cm}} (NaN when empty)."""
        first, last = max(0, first), min(self.n_ticks, last)
        n = self._cum_n[last] - self._cum_n[first] if last > first else np.zeros(4)
        out: dict[str, dict[str, list[float]]] = {}
        for j, joint in enumerate(REFERENCE_JOINTS):
            out[joint] = {}
            for stage in STAGES:
                if last <= first or n[j] == 0:
                    out[joint][stage] = [float("nan")] * 3
                    continue
                sq = self._cum_sq[stage][last, j] - self._cum_sq[stage][first, j]
                out[joint][stage] = [float(v) for v in 100 * np.sqrt(np.maximum(sq, 0) / n[j])]
        return out


#: Probabilities at which `SessionScores.cdf` gives the error.
CDF_POINTS = 101


def score_session(
    recordings: dict[str, SensorRecording] | None,
    reference: Reference,
    config: Config,
    run: ProcessedSession | None = None,
) -> SessionScores:
    """`run`: the session already through the data path with `config`, if the caller has it
    (then `recordings` may be None), else `recordings` go through it.

    The errors go a block of ticks at a time into the cumulative sums: no (N, 4, 3) error array
    per estimate, no whole-session positions (the scores of a 1-hour replay take ~75 MB)."""
    if run is None:
        if recordings is None:
            raise ValueError("score_session: needs the recordings or their run")
        run = process_session(recordings, config)
    N = run.aligned.n_ticks
    ticks = reference_ticks(reference, run.aligned, run.clock_origin_us)
    ok = ticks >= 0
    truth = np.full((N, len(JOINTS), 3), np.nan)
    scored = np.zeros((N, len(REFERENCE_JOINTS)), bool)
    columns = [JOINTS.index(joint) for joint in REFERENCE_JOINTS]
    for jj, joint in enumerate(REFERENCE_JOINTS):
        truth[ticks[ok], columns[jj]] = reference.positions[joint][ok]
        needed = [SEGMENTS.index(s) for s in JOINT_SENSORS[joint]]
        scored[ticks[ok], jj] = np.all(run.accepted[ticks[ok]][:, needed], axis=1)
    cum_sq = {stage: np.zeros((N + 1, len(REFERENCE_JOINTS), 3)) for stage in STAGES}
    counted = np.zeros_like(scored)  # scored, with a finite error after filtering
    distances: dict[str, list[Array]] = {stage: [] for stage in STAGES}
    for first in range(0, N, BLOCK_TICKS):
        b = slice(first, min(N, first + BLOCK_TICKS))
        for stage in STAGES:
            positions = run.positions_at(b, raw=stage == "before")
            if stage == "after":  # hips are the body model's, not measured
                truth[b, 0:2] = positions[:, 0:2]
            e = np.where(scored[b, :, None], positions[:, columns] - truth[b][:, columns], np.nan)
            if stage == "after":
                counted[b] = np.isfinite(e[..., 0])
            np.cumsum(np.nan_to_num(e * e), axis=0, out=cum_sq[stage][b.start + 1 : b.stop + 1])
            cum_sq[stage][b.start + 1 : b.stop + 1] += cum_sq[stage][b.start]
            d = np.linalg.norm(e, axis=-1).ravel()
            distances[stage].append(d[np.isfinite(d)])
    p = np.linspace(0.0, 1.0, CDF_POINTS)
    cdf = {}
    for stage in STAGES:
        d = np.concatenate(distances[stage])
        cdf[stage] = 100 * np.quantile(d, p) if d.size else np.full(CDF_POINTS, np.nan)
    cum_n = np.concatenate([np.zeros((1, counted.shape[1])), np.cumsum(counted, axis=0)])
    return SessionScores(
        t0_us=run.aligned.t0_us,
        period_s=run.aligned.period_s,
        estimate=run.estimate,
        reference_positions=truth,
        cdf=(p, cdf),
        _cum_sq=cum_sq,
        _cum_n=cum_n,
    )
