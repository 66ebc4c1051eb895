"""The clinician's large live readouts (pure: arrays in, numbers and markdown out).

Per side: knee flexion now, its minimum, maximum and range of motion (ROM), hip flexion now and
its ROM; cadence (rpm) and the knee-ROM symmetry index SI = (R − L) / (0.5 (R + L)) × 100 %
(app/pedalling.py's definition). While the subject pedals (legcap.pedalling.pedalling_metrics
says so), min/max/ROM, cadence and SI are the means over the last LAST_REVOLUTIONS revolutions;
otherwise min/max/ROM are those of the last WINDOW_S seconds and there is no cadence.
Angles are rad inside; `markdown` shows degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from legcap import escaping
from legcap.config import SIDES
from legcap.dashboard.traces import TraceWindow
from legcap.pedalling import ANGLES, pedalling_metrics
from legcap.types import Array

WINDOW_S = 10.0
LAST_REVOLUTIONS = 5
AFFECTED = ("left", "right", "both")


@dataclass(frozen=True)
class SideReadout:
    """One leg (rad): knee flexion now / min / max / ROM, hip flexion now / ROM."""

    knee_now: float
    knee_min: float
    knee_max: float
    knee_rom: float
    hip_now: float
    hip_rom: float


@dataclass(frozen=True)
class Readouts:
    """What the Live view shows large. `over` says what min/max/ROM cover; `affected_side` is
    "left", "right", "both" or "" (unknown)."""

    sides: dict[str, SideReadout]
    cadence_rpm: float  # NaN when not pedalling
    symmetry_index_pct: float  # knee ROM, NaN when a ROM is missing
    over: str
    affected_side: str


def _last(x: Array) -> float:
    ok = np.flatnonzero(np.isfinite(x))
    return float(x[ok[-1]]) if ok.size else math.nan


def _extent(x: Array) -> tuple[float, float]:
    if not np.isfinite(x).any():
        return math.nan, math.nan
    return float(np.nanmin(x)), float(np.nanmax(x))


def _si(left: float, right: float) -> float:
    mean = 0.5 * (left + right)
    return (right - left) / mean * 100.0 if math.isfinite(mean) and mean > 0 else math.nan


def readouts(angles: dict[str, Array], rate_hz: float, affected_side: str = "") -> Readouts:
    """angles: pedalling.ANGLES → `(N,)` rad, one per tick at `rate_hz`, oldest first (the last
    WINDOW_S seconds or more; only the last WINDOW_S are used)."""
    n = int(WINDOW_S * rate_hz)
    a = {k: np.asarray(angles[k], float)[-n:] for k in ANGLES}
    side = affected_side if affected_side in AFFECTED else ""
    check, revs = pedalling_metrics(a, rate_hz)
    now = {k: _last(v) for k, v in a.items()}
    if revs is not None and revs.cadence_rpm.size:
        k = slice(-LAST_REVOLUTIONS, None)
        count = revs.cadence_rpm[k].size

        def mean(values: dict[str, Array], name: str) -> float:
            return float(np.mean(values[name][k]))

        sides = {
            s: SideReadout(
                now[f"knee_flexion_{s}"],
                mean(revs.minimum, f"knee_flexion_{s}"),
                mean(revs.maximum, f"knee_flexion_{s}"),
                mean(revs.rom, f"knee_flexion_{s}"),
                now[f"hip_flexion_{s}"],
                mean(revs.rom, f"hip_flexion_{s}"),
            )
            for s in SIDES
        }
        cadence = float(np.mean(revs.cadence_rpm[k]))
        si = float(np.mean(revs.symmetry_index("knee")[k]))
        over = f"mean of the last {count} revolution{'s' if count > 1 else ''}"
        return Readouts(sides, cadence, si, over, side)
    sides = {}
    for s in SIDES:
        lo, hi = _extent(a[f"knee_flexion_{s}"])
        hip_lo, hip_hi = _extent(a[f"hip_flexion_{s}"])
        sides[s] = SideReadout(
            now[f"knee_flexion_{s}"], lo, hi, hi - lo, now[f"hip_flexion_{s}"], hip_hi - hip_lo
        )
    seconds = a["knee_flexion_left"].size / rate_hz
    si = _si(sides["left"].knee_rom, sides["right"].knee_rom)
    over = f"last {round(seconds, 1):g} s; not pedalling: {check.reason}"
    return Readouts(sides, math.nan, si, over, side)


def from_traces(traces: TraceWindow, rate_hz: float, affected_side: str = "") -> Readouts:
    """`readouts` of the trace window's last WINDOW_S seconds."""
    idx = traces.last(WINDOW_S, rate_hz)
    with traces.lock:
        a = traces.angles[idx, : len(ANGLES)].copy()
    return readouts(dict(zip(ANGLES, a.T, strict=True)), rate_hz, affected_side)


def _deg(v: float) -> str:
    return "–" if not math.isfinite(v) else f"{math.degrees(v):.0f}°"


def markdown(r: Readouts) -> str:
    """The readouts as viser markdown: one block per leg (headings for the large numbers), then
    cadence and symmetry; the affected leg is marked."""
    lines: list[str] = []
    for s in SIDES:
        x = r.sides[s]
        mark = " ◀ affected side" if r.affected_side in (s, "both") else ""
        lines += [
            f"### {s.capitalize()} knee flexion: {_deg(x.knee_now)}{mark}",
            f"min {_deg(x.knee_min)} · max {_deg(x.knee_max)} · **ROM {_deg(x.knee_rom)}**  ",
            f"{s} hip flexion {_deg(x.hip_now)} · hip ROM {_deg(x.hip_rom)}",
            "",
        ]
    cadence = "–" if not math.isfinite(r.cadence_rpm) else f"{r.cadence_rpm:.0f}"
    si = "–" if not math.isfinite(r.symmetry_index_pct) else f"{r.symmetry_index_pct:+.0f}"
    lines += [
        f"### Cadence: {cadence} rpm · Symmetry index: {si} %",
        f"Symmetry of knee ROM, (right − left) / mean; 0 % is even. Min/max/ROM: {escaping.markdown(r.over)}.",
    ]
    return "\n".join(lines)
