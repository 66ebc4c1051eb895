"""Pedalling metrics from joint angles (pure numerics): is it cycling, cadence, range of motion per
revolution, left/right symmetry.

A revolution runs from one upward crossing of the left hip flexion through its mean to the next
(the left knee rising). Cadence is 60 / the revolution's duration (rpm). Per revolution and leg: minimum,
maximum and range of motion (ROM) of knee and hip flexion (rad inside, degrees in `summary`).
Symmetry index SI = (R − L) / (0.5 (R + L)) × 100 %, per revolution, on the ROM.

Metrics are computed only where the motion is cycling: the hip flexion signals are periodic at
18–150 rpm (a clear autocorrelation peak at one period, ≥ 0.6), the legs move in anti-phase
(left/right correlation ≤ −0.5), and the hips stay flexed (5th percentile above 10°), as on a
saddle — walking is periodic and anti-phase too, but extends the hips.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import find_peaks, savgol_filter

from legcap.types import Array, IntArray

CADENCE_RANGE_RPM = (18.0, 150.0)
MIN_PERIODICITY = 0.6
MAX_LEG_CORRELATION = -0.5
MIN_SEATED_HIP_FLEXION_DEG = 10.0
ANGLES = ("knee_flexion_left", "knee_flexion_right", "hip_flexion_left", "hip_flexion_right")


@dataclass(frozen=True)
class CyclingCheck:
    cycling: bool
    reason: str
    period_s: float  # the dominant period (NaN when none)


@dataclass(frozen=True)
class Revolutions:
    """R revolutions: first/last+1 tick `(R,)`, cadence `(R,)` rpm, and per angle name (ANGLES)
    min / max / rom `(R,)` rad."""

    start: IntArray
    end: IntArray
    cadence_rpm: Array
    minimum: dict[str, Array]
    maximum: dict[str, Array]
    rom: dict[str, Array]

    def symmetry_index(self, joint: str) -> Array:
        """SI per revolution (%) of the ROM of `joint` ("knee" or "hip"): (R − L) / mean."""
        left, right = self.rom[f"{joint}_flexion_left"], self.rom[f"{joint}_flexion_right"]
        return (right - left) / (0.5 * (right + left)) * 100.0

    def summary(self) -> dict[str, float]:
        """Session means: cadence (rpm), ROM per angle (°), SI knee/hip (%), revolutions."""
        out = {"revolutions": float(self.cadence_rpm.size)}
        if self.cadence_rpm.size == 0:
            return out
        out["cadence_rpm"] = float(np.mean(self.cadence_rpm))
        for name in ANGLES:
            out[f"{name}_rom_deg"] = float(np.degrees(np.mean(self.rom[name])))
            out[f"{name}_min_deg"] = float(np.degrees(np.mean(self.minimum[name])))
            out[f"{name}_max_deg"] = float(np.degrees(np.mean(self.maximum[name])))
        for joint in ("knee", "hip"):
            out[f"{joint}_symmetry_index_percent"] = float(np.mean(self.symmetry_index(joint)))
        return out

    def per_revolution(self, rate_hz: float) -> list[dict[str, float]]:
        """Each revolution's start (s), cadence (rpm) and ROM per angle (°), as plain JSON."""
        return [
            {"start_s": float(a / rate_hz), "cadence_rpm": float(c)}
            | {f"{n}_rom_deg": float(np.degrees(self.rom[n][i])) for n in self.rom}
            for i, (a, c) in enumerate(zip(self.start, self.cadence_rpm, strict=True))
        ]

    def table(self) -> str:
        """The session means as text: cadence, min / max / ROM per angle (°), symmetry (%)."""
        m = self.summary()
        lines = [
            f"cadence {m['cadence_rpm']:.1f} rpm (mean of the revolutions)",
            f"{'angle (°)':<20} {'min':>7} {'max':>7} {'ROM':>7}   (means per revolution)",
        ]
        for n in ANGLES:
            lines.append(
                f"{n:<20} {m[n + '_min_deg']:>7.1f} {m[n + '_max_deg']:>7.1f} {m[n + '_rom_deg']:>7.1f}"
            )
        lines.append(
            f"symmetry index (R − L)/mean: knee ROM {m['knee_symmetry_index_percent']:+.1f} %, "
            f"hip ROM {m['hip_symmetry_index_percent']:+.1f} %"
        )
        return "\n".join(lines)


def _fill(x: Array) -> Array:
    """NaN gaps filled by linear interpolation (ends by the nearest value)."""
    x = np.asarray(x, float)
    ok = np.isfinite(x)
    if ok.all() or not ok.any():
        return x
    i = np.arange(x.size)
    return np.interp(i, i[ok], x[ok])


def _autocorrelation(x: Array) -> Array:
    x = x - x.mean()
    n = x.size
    spec = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(spec * np.conj(spec))[:n]
    return ac / ac[0] if ac[0] > 0 else np.zeros(n)


def check_cycling(hip_left: Array, hip_right: Array, rate_hz: float) -> CyclingCheck:
    """Whether the hip flexion signals (rad, one per tick) look like pedalling."""
    left, right = _fill(hip_left), _fill(hip_right)
    if left.size < 3 * rate_hz or not np.isfinite(left).all() or not np.isfinite(right).all():
        return CyclingCheck(False, "less than 3 s of hip flexion", float("nan"))
    if np.std(left) < np.radians(3.0) or np.std(right) < np.radians(3.0):
        return CyclingCheck(False, "the hips hardly move (< 3° standard deviation)", float("nan"))
    lowest = float(np.degrees(min(np.percentile(left, 5), np.percentile(right, 5))))
    if lowest < MIN_SEATED_HIP_FLEXION_DEG:
        return CyclingCheck(
            False,
            f"the hips extend to {lowest:.0f}° (seated pedalling keeps them above "
            f"{MIN_SEATED_HIP_FLEXION_DEG:.0f}°; walking does not)",
            float("nan"),
        )
    ac = _autocorrelation(left)
    lo = int(rate_hz * 60.0 / CADENCE_RANGE_RPM[1])
    hi = min(ac.size - 1, int(rate_hz * 60.0 / CADENCE_RANGE_RPM[0]))
    if hi <= lo + 1:
        return CyclingCheck(False, "too short for one revolution", float("nan"))
    peaks, _ = find_peaks(ac[lo:hi])
    if peaks.size == 0:
        return CyclingCheck(False, "no periodic motion at 18–150 rpm", float("nan"))
    best = lo + peaks[np.argmax(ac[lo:hi][peaks])]
    period = best / rate_hz
    if ac[best] < MIN_PERIODICITY:
        return CyclingCheck(False, f"not periodic enough (autocorrelation {ac[best]:.2f})", period)
    corr = float(np.corrcoef(left, right)[0, 1])
    if corr > MAX_LEG_CORRELATION:
        return CyclingCheck(
            False, f"the legs are not in anti-phase (correlation {corr:.2f})", period
        )
    return CyclingCheck(True, f"cycling at {60.0 / period:.0f} rpm", period)


def _smooth(x: Array, window: int) -> Array:
    """Savitzky–Golay (cubic): removes sensor noise but keeps the extremes of the motion."""
    window = max(5, window | 1)
    return savgol_filter(_fill(x), window, 3) if x.size > window else _fill(x)


def revolutions(angles: dict[str, Array], rate_hz: float, period_s: float) -> Revolutions:
    """Split into revolutions where the left hip flexion rises through its mean, and measure
    each one.

    angles: ANGLES → `(N,)` rad; period_s: the dominant period (from `check_cycling`). The
    crossing times are interpolated between ticks (a revolution's cadence to a fraction of a
    tick); extremes are read from the signals smoothed over 0.15 of a period."""
    window = int(0.15 * period_s * rate_hz)
    smooth = {n: _smooth(angles[n], window) for n in ANGLES}
    hip = smooth["hip_flexion_left"] - np.mean(smooth["hip_flexion_left"])
    k = np.flatnonzero((hip[:-1] < 0) & (hip[1:] >= 0))
    crossings = k + (-hip[k]) / (hip[k + 1] - hip[k])  # fractional tick of each upward crossing
    # A noisy signal can cross twice within one rise: keep crossings ≥ 0.6 periods apart.
    kept: list[float] = []
    for c in crossings:
        if not kept or c - kept[-1] >= 0.6 * period_s * rate_hz:
            kept.append(float(c))
    edges = np.array(kept)
    start, end = edges[:-1], edges[1:]
    cadence = 60.0 * rate_hz / (end - start) if start.size else np.zeros(0)
    a, b = np.ceil(start).astype(np.int64), np.floor(end).astype(np.int64) + 1
    mins = {n: np.array([smooth[n][i:j].min() for i, j in zip(a, b, strict=True)]) for n in ANGLES}
    maxs = {n: np.array([smooth[n][i:j].max() for i, j in zip(a, b, strict=True)]) for n in ANGLES}
    rom = {n: maxs[n] - mins[n] for n in ANGLES}
    return Revolutions(a, b, cadence, mins, maxs, rom)


WINDOW_S, HOP_S = 10.0, 2.5


def _concatenate(parts: list[Revolutions]) -> Revolutions:
    def cat(key: str) -> NDArray[Any]:  # start and end are counts, the rest floats
        return np.concatenate([getattr(r, key) for r in parts])

    def per(key: str) -> dict[str, Array]:
        return {n: np.concatenate([getattr(r, key)[n] for r in parts]) for n in ANGLES}

    return Revolutions(
        cat("start"), cat("end"), cat("cadence_rpm"), per("minimum"), per("maximum"), per("rom")
    )


def pedalling_metrics(
    angles: dict[str, Array], rate_hz: float
) -> tuple[CyclingCheck, Revolutions | None]:
    """The check, and the revolutions where the motion is cycling.

    A session may pedal only part of the time (a standing calibration first, pauses): the check
    runs on 10 s windows every 2.5 s, and revolutions are counted on each stretch covered by
    windows that pass (the revolution ticks stay those of the whole signal)."""
    n = angles["hip_flexion_left"].size
    whole = check_cycling(angles["hip_flexion_left"], angles["hip_flexion_right"], rate_hz)
    if n <= WINDOW_S * rate_hz:
        return whole, (revolutions(angles, rate_hz, whole.period_s) if whole.cycling else None)
    w, hop = int(WINDOW_S * rate_hz), int(HOP_S * rate_hz)
    covered = np.zeros(n, bool)
    periods, reasons = [], []
    for a in range(0, n - w + 1, hop):
        c = check_cycling(
            angles["hip_flexion_left"][a : a + w], angles["hip_flexion_right"][a : a + w], rate_hz
        )
        if c.cycling:
            covered[a : a + w] = True
            periods.append(c.period_s)
        else:
            reasons.append(c.reason)
    if not covered.any():
        return CyclingCheck(False, reasons[0] if reasons else whole.reason, float("nan")), None
    period = float(np.median(periods))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], covered.astype(int), [0]])))
    parts = []
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        part = revolutions({k: v[a:b] for k, v in angles.items()}, rate_hz, period)
        parts.append(replace(part, start=part.start + a, end=part.end + a))
    seconds = covered.sum() / rate_hz
    check = CyclingCheck(
        True, f"cycling at {60.0 / period:.0f} rpm for {seconds:.0f} of {n / rate_hz:.0f} s", period
    )
    return check, _concatenate(parts)
