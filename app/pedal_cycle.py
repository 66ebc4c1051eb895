"""The average pedal cycle (pure numerics): each leg's knee and hip flexion over one revolution,
time-normalised, as the mean ± standard deviation across revolutions.

Phase 0 % of a leg is the peak of that leg's own hip flexion (the knee at its highest), 100 % the
next one; the left leg's curves are cut at the left hip's peaks, the right leg's at the right
hip's. Each cycle is resampled to `PHASE_POINTS` points by linear interpolation between ticks, so
revolutions of different durations line up. A cycle with a missing sample (NaN) in any of its
leg's angles is skipped and counted; the cut points are found on a smoothed hip flexion (gaps
filled), as in app/pedalling.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from legcap.pedalling import ANGLES, Revolutions, _smooth
from legcap.types import Array, IntArray

#: Points of one cycle, 0 … 100 % of the phase in steps of 1 %.
PHASE_POINTS = 101
SIDES = ("left", "right")


@dataclass(frozen=True)
class PedalCycle:
    """phase_pct `(101,)`; per angle name (app/pedalling.py ANGLES) the mean and the sample
    standard deviation (ddof 1; NaN with fewer than two cycles) `(101,)` rad; per side the
    cycles averaged and the cycles skipped for a gap."""

    phase_pct: Array
    mean: dict[str, Array]
    sd: dict[str, Array]
    cycles: dict[str, int]
    skipped: dict[str, int]


def _peaks(hip: Array, start: IntArray, end: IntArray) -> Array:
    """The fractional tick of the maximum of `hip` `(N,)` within each revolution [start, end):
    the highest tick refined by a parabola through it and its neighbours, `(R,)`."""
    length = int(np.max(end - start))
    ticks = start[:, None] + np.arange(length)[None, :]  # (R, L)
    inside = ticks < end[:, None]
    values = np.where(inside, hip[np.minimum(ticks, hip.size - 1)], -np.inf)
    top = start + np.argmax(values, axis=1)
    lo, hi = np.maximum(top - 1, 0), np.minimum(top + 1, hip.size - 1)
    a, b, c = hip[lo], hip[top], hip[hi]
    curve = a - 2.0 * b + c
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.where(curve < 0, 0.5 * (a - c) / curve, 0.0)
    peaks: Array = top + np.clip(shift, -0.5, 0.5)
    return peaks


def average_cycle(angles: dict[str, Array], revs: Revolutions) -> PedalCycle:
    """The average cycle of each leg.

    angles: ANGLES → `(N,)` rad, one value per tick; revs: the revolutions of the same ticks
    (app/pedalling.py `revolutions`). A leg's cycle runs from its hip peak in one revolution to
    its hip peak in the next, when the two revolutions touch (a pause between them breaks it)."""
    phase = np.linspace(0.0, 1.0, PHASE_POINTS)
    mean: dict[str, Array] = {}
    sd: dict[str, Array] = {}
    cycles: dict[str, int] = {}
    skipped: dict[str, int] = {}
    n = angles["hip_flexion_left"].size
    ticks = np.arange(n, dtype=np.float64)
    for side in SIDES:
        names = [a for a in ANGLES if a.endswith(side)]
        if revs.start.size < 2:
            mean |= {a: np.full(PHASE_POINTS, np.nan) for a in names}
            sd |= {a: np.full(PHASE_POINTS, np.nan) for a in names}
            cycles[side], skipped[side] = 0, 0
            continue
        period = float(np.median(revs.end - revs.start))
        smooth = _smooth(np.asarray(angles[f"hip_flexion_{side}"], float), int(0.15 * period))
        peaks = _peaks(smooth, revs.start, revs.end)
        touching = revs.start[1:] <= revs.end[:-1]
        a, b = peaks[:-1][touching], peaks[1:][touching]
        # A gap anywhere from the tick before the cut to the tick after the next one spoils it.
        bad = np.zeros(n + 1, np.int64)
        for name in names:
            bad[1:] += np.cumsum(~np.isfinite(angles[name]))
        first = np.clip(np.floor(a).astype(np.int64), 0, n - 1)
        last = np.clip(np.ceil(b).astype(np.int64) + 1, 1, n)
        clean = bad[last] == bad[first]
        where = a[clean, None] + phase[None, :] * (b - a)[clean, None]  # (C, 101) ticks
        cycles[side], skipped[side] = int(clean.sum()), int((~clean).sum())
        for name in names:
            curves = np.interp(where, ticks, np.asarray(angles[name], float))
            mean[name] = curves.mean(axis=0) if curves.size else np.full(PHASE_POINTS, np.nan)
            sd[name] = (
                curves.std(axis=0, ddof=1)
                if curves.shape[0] >= 2
                else np.full(PHASE_POINTS, np.nan)
            )
    return PedalCycle(phase * 100.0, mean, sd, cycles, skipped)
