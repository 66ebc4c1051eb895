"""What the dashboard's controls may set, and how (pure: validation, slider scales, derived values).

Every value that comes from a browser passes through `Limits.clamp` before it reaches the
pipeline: viser does not enforce a slider's range, and a number box sends a value per keystroke.
Lengths are in metres and noises are per-tick variances (dimensionless), as everywhere inside the
code; the screen shows cm and log10 of the noises and says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from legcap import qkf
from legcap.config import SIDES, BodyModel
from legcap.escaping import excerpt


@dataclass(frozen=True)
class Limits:
    """A value's accepted range; `log=True` means the slider moves log10 of the value."""

    label: str
    low: float
    high: float
    unit: str
    log: bool = False

    def clamp(self, value: object) -> tuple[float | None, str | None]:
        """(accepted value or None, message or None). Non-numbers and NaN are refused; numbers
        outside the range are clamped and said so."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            return None, f"{self.label}: expected a number, got {excerpt(value)}; value kept"
        v = float(value)
        if not math.isfinite(v):
            return None, f"{self.label}: expected a finite number, got {v}; value kept"
        if v < self.low or v > self.high:
            c = min(max(v, self.low), self.high)
            return (
                c,
                f"{self.label}: {v:g} is outside {self.low:g}–{self.high:g} {self.unit}; set to {c:g}",
            )
        return v, None


THIGH = Limits("thigh length L_p", 0.20, 0.70, "m")
SHANK = Limits("shank length L_d", 0.20, 0.70, "m")
HEIGHT = Limits("body height", 1.00, 2.30, "m")
G_LIMITS = Limits("process noise G", 1e-10, 1e-2, "(per-tick variance)", log=True)
R_LIMITS = Limits("measurement noise R", 1e-8, 1e-1, "(per-tick variance)", log=True)
WINDOW = Limits("statistics window", 2.0, 60.0, "s")
SPEED = Limits("replay speed", 0.25, 8.0, "×")

#: Segment lengths as fractions of body height H (Winter, Biomechanics and Motor Control of Human
#: Movement, 4th ed., 2009, Fig. 4.1): hip–knee 0.245 H, knee–ankle 0.246 H, hip width 0.191 H.
WINTER_THIGH, WINTER_SHANK, WINTER_HIP_WIDTH = 0.245, 0.246, 0.191


def body_from_height(height_m: float, body: BodyModel) -> BodyModel:
    """Anthropometric lengths for a body height (m), from Winter's table.

    The hip joint centres are put half of Winter's hip width apart (0.0955 H, ±0.048 H from the
    midline: the hip width is measured across the trochanters, the joint centres lie inside); their
    anterior and vertical offsets from the pelvis sensor are kept from `body`."""
    lateral = 0.25 * WINTER_HIP_WIDTH * height_m
    hips = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        x, _y, z = body.hip_position_m[side]
        hips[side] = (x, sign * lateral, z)
    return BodyModel(
        thigh_length_m={s: round(WINTER_THIGH * height_m, 3) for s in SIDES},
        shank_length_m={s: round(WINTER_SHANK * height_m, 3) for s in SIDES},
        hip_position_m=hips,
    )


def steady_gain(g: float, r: float) -> float:
    """Steady-state Kalman gain per quaternion component for isotropic G = g·I, R = r·I, at
    rest (≈ √(g/r) when g ≪ r; docs/conventions.md: only g/r changes the estimate)."""
    return qkf.steady_gain(g / r)


def time_constant_s(g: float, r: float, rate_hz: float) -> float:
    """How long the filter takes to follow 63 % of a step in the measurements (s)."""
    k = steady_gain(g, r)
    return -1.0 / (rate_hz * math.log1p(-k)) if k < 1.0 else 0.0
