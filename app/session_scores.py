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

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from legcap.config import JOINTS, SEGMENTS, SIDES
from legcap.evaluation import JOINT_SENSORS, reference_ticks
from legcap.formats.session import REFERENCE_JOINTS, Reference
from legcap.kinematics import BLOCK_TICKS
from legcap.processing import ProcessedSession
from legcap.types import Array, IntArray

STAGES = ("before", "after")

#: Probabilities at which `SessionScores.cdf` gives the error.
CDF_POINTS = 101

#: The error CDF: (probabilities `(CDF_POINTS,)`, {stage: 3-D joint error (cm) at each}).
ErrorCdf = tuple[Array, dict[str, Array]]


@dataclass(frozen=True)
class SessionScores:
    """Per-tick errors of one batch run against the reference (N ticks, 4 scored joints), kept
    as cumulative sums; not the run itself, which the dashboard would otherwise hold for the
    whole replay (about 250 MB per hour of session).

    t0_us, period_s: the run's tick grid (`legcap.alignment.AlignedStreams`); estimate: what
    "after" is, "smoothed (forward–backward)" or "filtered (causal, as the paper)";
    reference, hips `(2, 3)` (the body model's hip positions, m): what `reference_at` gives;
    cdf: `(probabilities (101,), {stage: 3-D error (cm) at each})` over the whole session, all
    scored joints pooled (the paper's Figs. 8–9)."""

    t0_us: float
    period_s: float
    estimate: str
    reference: Reference
    hips: Array
    cdf: ErrorCdf
    _rows: IntArray  # (N,) the reference row on each tick, −1 where none
    _cum_sq: dict[str, Array]  # (N + 1, 4, 3) cumulative squared error (m²)
    _cum_n: Array  # (N + 1, 4) cumulative count of scored ticks

    @property
    def n_ticks(self) -> int:
        return int(self._cum_n.shape[0] - 1)

    def reference_at(self, tick: int) -> Array:
        """`(6, 3)` the truth in frame C (m) at a tick, JOINTS order: the hips from the body
        model, the other joints from the reference's row on the tick (NaN where it has none)."""
        out = np.full((len(JOINTS), 3), np.nan)
        row = int(self._rows[tick])
        if row >= 0:
            out[0:2] = self.hips
            for joint in REFERENCE_JOINTS:
                out[JOINTS.index(joint)] = self.reference.positions[joint][row]
        return out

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


def score_session(run: ProcessedSession, reference: Reference) -> SessionScores:
    """The scores of `run` (`legcap.processing.process_session` of the session with the config
    to score) against the session's reference.

    The errors go a block of ticks at a time into the cumulative sums: no (N, 4, 3) error array
    per estimate, no whole-session positions (the scores of a 1-hour replay take ~75 MB)."""
    N = run.aligned.n_ticks
    rows = _reference_rows(run, reference)
    cum_sq = {stage: np.zeros((N + 1, len(REFERENCE_JOINTS), 3)) for stage in STAGES}
    counted = np.zeros((N, len(REFERENCE_JOINTS)), bool)  # scored, a finite error after filtering
    distances: dict[str, list[Array]] = {stage: [] for stage in STAGES}
    for b, stage, e in _block_errors(run, reference, rows):
        if stage == "after":
            counted[b] = np.isfinite(e[..., 0])
        np.cumsum(np.nan_to_num(e * e), axis=0, out=cum_sq[stage][b.start + 1 : b.stop + 1])
        cum_sq[stage][b.start + 1 : b.stop + 1] += cum_sq[stage][b.start]
        distances[stage].append(_finite_norms(e))
    cum_n = np.concatenate([np.zeros((1, counted.shape[1])), np.cumsum(counted, axis=0)])
    return SessionScores(
        t0_us=run.aligned.t0_us,
        period_s=run.aligned.period_s,
        estimate=run.estimate,
        reference=reference,
        hips=np.array([run.config.body.hip_position_m[side] for side in SIDES], dtype=float),
        cdf=_cdf(distances),
        _rows=rows,
        _cum_sq=cum_sq,
        _cum_n=cum_n,
    )


def error_cdf(run: ProcessedSession, reference: Reference) -> ErrorCdf:
    """`SessionScores.cdf` alone (the report's), without the per-tick sums the dashboard needs."""
    distances: dict[str, list[Array]] = {stage: [] for stage in STAGES}
    for _b, stage, e in _block_errors(run, reference, _reference_rows(run, reference)):
        distances[stage].append(_finite_norms(e))
    return _cdf(distances)


def _reference_rows(run: ProcessedSession, reference: Reference) -> IntArray:
    """`(N,)` the reference row on each tick of `run`, −1 where none."""
    ticks = reference_ticks(reference, run.aligned, run.clock_origin_us)
    rows = np.full(run.aligned.n_ticks, -1, np.int64)
    rows[ticks[ticks >= 0]] = np.flatnonzero(ticks >= 0)
    return rows


def _block_errors(
    run: ProcessedSession, reference: Reference, rows: IntArray
) -> Iterator[tuple[slice, str, Array]]:
    """(ticks, stage, `(ticks, 4, 3)` estimate − truth (m), NaN where a tick is not scored: no
    reference row, or a sensor the joint needs without a sample), a block of ticks at a time."""
    N = run.aligned.n_ticks
    needed = [[SEGMENTS.index(s) for s in JOINT_SENSORS[joint]] for joint in REFERENCE_JOINTS]
    columns = [JOINTS.index(joint) for joint in REFERENCE_JOINTS]
    for first in range(0, N, BLOCK_TICKS):
        b = slice(first, min(N, first + BLOCK_TICKS))
        r = rows[b]
        truth = np.full((r.size, len(REFERENCE_JOINTS), 3), np.nan)
        scored = np.zeros((r.size, len(REFERENCE_JOINTS)), bool)
        for jj, joint in enumerate(REFERENCE_JOINTS):
            truth[r >= 0, jj] = reference.positions[joint][r[r >= 0]]
            scored[:, jj] = (r >= 0) & np.all(run.accepted[b][:, needed[jj]], axis=1)
        for stage in STAGES:
            error = run.positions_at(b, raw=stage == "before")[:, columns] - truth
            yield b, stage, np.where(scored[..., None], error, np.nan)


def _finite_norms(e: Array) -> Array:
    d: Array = np.linalg.norm(e, axis=-1).ravel()
    return d[np.isfinite(d)]


def _cdf(distances: dict[str, list[Array]]) -> ErrorCdf:
    p = np.linspace(0.0, 1.0, CDF_POINTS)
    cdf = {}
    for stage in STAGES:
        d = np.concatenate(distances[stage])
        cdf[stage] = 100 * np.quantile(d, p) if d.size else np.full(CDF_POINTS, np.nan)
    return p, cdf
