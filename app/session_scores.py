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
from functools import cached_property

import numpy as np

from legcap.config import JOINTS, SEGMENTS, Config
from legcap.evaluation import JOINT_SENSORS, reference_ticks
from legcap.formats.dotcsv import SensorRecording
from legcap.formats.session import REFERENCE_JOINTS, Reference
from legcap.processing import ProcessedSession, process_session
from legcap.types import Array

STAGES = ("before", "after")


@dataclass(frozen=True)
class SessionScores:
    """Per-tick errors of one batch run against the reference (N ticks, 4 scored joints).

    error `{stage: (N, 4, 3)}` estimate − truth (m), NaN where a tick is not scored;
    reference_positions `(N, 6, 3)` truth in frame C (hips from the body model; NaN unknown)."""

    run: ProcessedSession
    error: dict[str, Array]
    reference_positions: Array
    _cum_sq: dict[str, Array]  # (N + 1, 4, 3) cumulative squared error
    _cum_n: Array  # (N + 1, 4) cumulative count of scored ticks

    @property
    def estimate(self) -> str:
        """What "after" is: "smoothed (forward–backward)" or "filtered (causal, as the paper)"."""
        return self.run.estimate

    @property
    def n_ticks(self) -> int:
        return self.run.aligned.n_ticks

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

    @cached_property
    def cdf(self) -> tuple[Array, dict[str, Array]]:
        """`error_cdf_cm()`, computed once per set of parameters (the panels ask at 2 Hz)."""
        return self.error_cdf_cm()

    def error_cdf_cm(self, points: int = 101) -> tuple[Array, dict[str, Array]]:
        """The CDF of the 3-D joint error over the whole session, all scored joints pooled (the
        paper's Figs. 8–9): (probabilities `(points,)`, {stage: error cm at each probability})."""
        p = np.linspace(0.0, 1.0, points)
        out = {}
        for stage in STAGES:
            d = np.linalg.norm(self.error[stage], axis=-1).ravel()
            d = d[np.isfinite(d)]
            out[stage] = 100 * np.quantile(d, p) if d.size else np.full(points, np.nan)
        return p, out


def score_session(
    recordings: dict[str, SensorRecording] | None,
    reference: Reference,
    config: Config,
    run: ProcessedSession | None = None,
) -> SessionScores:
    """`run`: the session already through the data path with `config`, if the caller has it
    (then `recordings` may be None), else `recordings` go through it."""
    if run is None:
        if recordings is None:
            raise ValueError("score_session: needs the recordings or their run")
        run = process_session(recordings, config)
    N = run.aligned.n_ticks
    ticks = reference_ticks(reference, run.aligned, run.clock_origin_us)
    ok = ticks >= 0
    k = ticks[ok]
    truth = np.full((N, len(JOINTS), 3), np.nan)
    truth[:, 0:2] = run.positions_filtered[:, 0:2]  # hips are the body model's, not measured
    error = {stage: np.full((N, len(REFERENCE_JOINTS), 3), np.nan) for stage in STAGES}
    positions = {"before": run.positions_raw, "after": run.positions_filtered}
    for jj, joint in enumerate(REFERENCE_JOINTS):
        j = JOINTS.index(joint)
        truth[k, j] = reference.positions[joint][ok]
        needed = [SEGMENTS.index(s) for s in JOINT_SENSORS[joint]]
        scored = np.zeros(N, bool)
        scored[k] = np.all(run.accepted[k][:, needed], axis=1)
        for stage in STAGES:
            e = positions[stage][:, j] - truth[:, j]
            error[stage][scored, jj] = e[scored]
    cum_sq = {}
    for stage in STAGES:
        sq = np.nan_to_num(error[stage] ** 2)
        cum_sq[stage] = np.concatenate([np.zeros((1, *sq.shape[1:])), np.cumsum(sq, axis=0)])
    counted = np.isfinite(error["after"][..., 0])
    cum_n = np.concatenate([np.zeros((1, counted.shape[1])), np.cumsum(counted, axis=0)])
    return SessionScores(run, error, truth, cum_sq, cum_n)
