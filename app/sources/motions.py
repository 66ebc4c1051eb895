"""Motion generators for the simulator: the truth joint angles of one motion over time.

Each generator maps times t `(N,)` (s) and the motion's cycle angle phi `(N,)` (rad; one cycle is
2π: a crank revolution, a stride, one leg's knee extension, one sit-to-stand, one squat) to a
`Pose`: the pelvis's own orientation and, per leg, hip flexion/abduction/rotation and knee
flexion (plus, for an imperfect hinge, knee ab/adduction and rotation), all in rad. The simulator
(legcap.sources.simulator) multiplies everything but the body's heading by its standing envelope
(0 during `standing_s`, so the first pose is upright with straight legs) and composes segment
orientations through legcap.kinematics' inverse kinematics, so every motion goes through the same
truth/reference/sensor pipeline.

Angle signs are legcap.kinematics': pelvis pitch positive = anterior tilt (the front goes down),
roll positive = the right side goes down, yaw about the vertical; hip flexion positive = knee
forward; knee flexion positive = ankle backward.

The motions:

- pedalling: a rehabilitation bicycle (hip 20–60°, knee 30–110° by default, legs in anti-phase),
  the pelvis nearly still, tilted by the seed's `tilt`;
- walking: one stride per cycle (legs half a cycle apart); hip −10°→+30°, knee ~5° at heel
  strike, a ~15° loading bump, ~60° in swing; the pelvis tilts (±2°, twice per stride), drops
  (obliquity ±4°) and turns (±4°) with the steps while the body keeps its heading (the
  simulator's `turn_deg` turns it once, halfway). The knee also ab/adducts (±5°) and rotates
  (±12.5°) at twice the stride rate, so its relative angular velocity is ~77 % about one axis
  (an imperfect hinge, as real walking knees are);
- knee-extension: seated (pelvis 5° posterior tilt, hips ~85° flexed, thighs near horizontal),
  one knee extends 90°→5° and returns per cycle, the legs alternating; the knee rotates ~4° with
  the extension (screw-home), a near-perfect hinge;
- sit-to-stand: from sitting (hip ~83°, knee ~90°) to standing and back per cycle, the pelvis
  tilting forward ~20° at seat-off;
- squats: from standing to hip ~90°, knee ~90° and back per cycle, the pelvis tilting forward.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from legcap.config import SIDES
from legcap.types import Array

#: The motions `legcap simulate --motion` offers, the default first.
MOTIONS = ("pedalling", "walking", "knee-extension", "sit-to-stand", "squats")

#: Each non-pedalling motion's cycle (s) when SimulationSettings.cycle_s is 0 (pedalling's
#: cycle is a crank revolution at cadence_rpm): a stride of 1 s, a knee extension every 2.5 s
#: (0.4 Hz; 0.2 Hz per leg), one sit-to-stand in 5 s, one squat in 3 s.
DEFAULT_CYCLE_S = {"walking": 1.0, "knee-extension": 2.5, "sit-to-stand": 5.0, "squats": 3.0}


#: Each leg's truth angles, in Pose.legs and Simulation.angles as `<angle>_<side>`.
LEG_ANGLES = (
    "hip_flexion", "hip_abduction", "hip_rotation", "knee_flexion", "knee_abduction",
    "knee_rotation",
)  # fmt: skip


@dataclass(frozen=True)
class Pose:
    """Truth angles over time (rad), each `(N,)`, before the standing envelope.

    pelvis_yaw is relative to the body's heading. legs: keyed `<angle>_<side>` for hip_flexion,
    hip_abduction, hip_rotation and knee_flexion, and knee_abduction and knee_rotation unless the
    knee is a pure hinge."""

    pelvis_yaw: Array
    pelvis_pitch: Array
    pelvis_roll: Array
    legs: dict[str, Array]


def _leg(
    side: str, hip: Array, abd: Array, rot: Array, knee: Array, *knee_off: Array
) -> dict[str, Array]:
    """One leg's angles under Pose.legs' keys; knee_off: the knee's ab/adduction and rotation."""
    values = (hip, abd, rot, knee, *knee_off)
    return {f"{n}_{side}": v for n, v in zip(LEG_ANGLES, values, strict=False)}


def _sway(t: Array) -> Array:
    """A still subject's slow heading sway (rad): ±0.5° over 20 s."""
    sway: Array = np.radians(0.5) * np.sin(2 * np.pi * 0.05 * t)
    return sway


MotionFunction = Callable[[Array, Array, float, "PedallingRanges"], Pose]


@dataclass(frozen=True)
class PedallingRanges:
    """Pedalling's ranges over a revolution (rad): hip and knee flexion (min, max)."""

    hip: tuple[float, float]
    knee: tuple[float, float]


def _bump(a: Array, centre: float, kappa: float) -> Array:
    """A periodic bump of height 1 at `centre` (rad), narrower for larger kappa (von Mises)."""
    return np.exp(kappa * (np.cos(a - centre) - 1.0))


def _rise(u: Array) -> Array:
    """0 at u = 0 and 1, 1 at u = ½, with zero slope at both ends (u in [0, 1])."""
    return 0.5 - 0.5 * np.cos(2 * np.pi * u)


def _leg_phase(phi: Array, side: str) -> Array:
    """The right leg half a cycle behind the left."""
    return phi + (0.0 if side == "left" else np.pi)


def pedalling(t: Array, phi: Array, tilt: float, r: PedallingRanges) -> Pose:
    """The bicycle (the expressions are those the simulator always used: same numbers)."""
    hip_lo, hip_hi = r.hip
    knee_lo, knee_hi = r.knee
    legs: dict[str, Array] = {}
    for side in SIDES:
        a = _leg_phase(phi, side)
        # Hip and knee flex together near the top of the stroke; a harmonic keeps it non-sinusoidal.
        hip = 0.5 * (hip_lo + hip_hi) + 0.5 * (hip_hi - hip_lo) * (
            0.92 * np.sin(a) + 0.08 * np.sin(2 * a)
        )
        knee = 0.5 * (knee_lo + knee_hi) + 0.5 * (knee_hi - knee_lo) * np.sin(a - np.radians(15))
        abd = np.radians(3.0) * np.sin(a + 0.5)
        legs |= _leg(side, hip, abd, np.radians(4.0) * np.sin(a + 1.0), knee)
    pitch = tilt + np.radians(0.5) * np.sin(2 * phi)  # the pelvis rocks with the pedals
    return Pose(_sway(t), pitch, np.radians(1.0) * np.sin(phi), legs)


def walking(t: Array, phi: Array, tilt: float, r: PedallingRanges) -> Pose:
    """One stride per cycle; heel strike of each leg at its phase 0."""
    legs: dict[str, Array] = {}
    for side in SIDES:
        a = _leg_phase(phi, side)
        sign = 1.0 if side == "left" else -1.0
        # Hip: most flexed at heel strike, most extended late in stance (−10°→+30°).
        hip = np.radians(10.0 + 20.0 * np.cos(a) + 1.5 * np.sin(2 * a))
        # Knee: ~5° at heel strike, a loading bump at ~15 % of the stride, ~60° in mid swing.
        knee = np.radians(
            5.0 + 12.0 * _bump(a, 0.15 * 2 * np.pi, 12.0) + 55.0 * _bump(a, 0.72 * 2 * np.pi, 5.0)
        )
        abd = np.radians(4.0) * np.sin(a + 0.3)  # adducted in stance
        rot = np.radians(5.0) * np.sin(a + 1.2)
        # The knee is no perfect hinge: ab/adduction and tibial rotation at twice the stride rate.
        k_abd = sign * np.radians(5.0) * np.sin(2 * a + 0.4)
        legs |= _leg(side, hip, abd, rot, knee, k_abd, np.radians(12.5) * np.sin(2 * a + 1.1))
    return Pose(
        np.radians(4.0) * np.sin(phi),  # the pelvis turns with the leading leg
        tilt + np.radians(2.0) * np.sin(2 * phi + 0.5),
        np.radians(4.0) * np.sin(phi + 0.2),  # drops toward the swing side
        legs,
    )


def knee_extension(t: Array, phi: Array, tilt: float, r: PedallingRanges) -> Pose:
    """Seated; the left knee extends in even cycles, the right in odd ones."""
    cycle = np.floor(phi / (2 * np.pi))
    u = phi / (2 * np.pi) - cycle
    legs: dict[str, Array] = {}
    for i, side in enumerate(SIDES):
        ext = np.where(np.mod(cycle, 2) == i, _rise(u), 0.0)  # 0 resting, 1 fully extended
        legs |= _leg(
            side,
            np.radians(85.0 + 4.0 * ext),  # the thigh lifts a little with the shank
            np.radians(2.0 + 1.0 * ext),
            np.radians(3.0 * ext),
            np.radians(90.0 - 85.0 * ext),
            np.radians(1.0 * ext),
            np.radians(-4.0 * ext),  # the tibia turns outward near extension
        )
    seated = tilt - np.radians(5.0) + 0.0 * phi  # tilted back
    return Pose(_sway(t), seated, np.radians(0.5) * np.sin(0.5 * phi), legs)


def sit_to_stand(t: Array, phi: Array, tilt: float, r: PedallingRanges) -> Pose:
    """Sitting at each cycle's start, standing at its middle."""
    stand = _rise(np.mod(phi / (2 * np.pi), 1.0))
    lean = np.sin(np.pi * stand) ** 2  # the trunk and pelvis lean forward to rise
    pitch = tilt - np.radians(5.0) * (1 - stand) + np.radians(20.0) * lean
    legs: dict[str, Array] = {}
    for side in SIDES:
        legs |= _leg(
            side,
            np.radians(88.0) * (1 - stand) + pitch - tilt,  # the thigh horizontal → vertical
            np.radians(3.0) * (1 - stand),
            np.radians(2.0) * lean,
            np.radians(3.0 + 87.0 * (1 - stand)),
        )
    return Pose(_sway(t), pitch, np.radians(0.5) * np.sin(phi), legs)


def squats(t: Array, phi: Array, tilt: float, r: PedallingRanges) -> Pose:
    """Standing at each cycle's start, at the bottom at its middle."""
    depth = _rise(np.mod(phi / (2 * np.pi), 1.0))
    legs: dict[str, Array] = {}
    for side in SIDES:
        legs |= _leg(
            side,
            np.radians(90.0) * depth,
            np.radians(5.0) * depth,  # the knees go outward
            np.radians(3.0) * depth,
            np.radians(5.0 + 85.0 * depth),
            np.radians(1.0) * depth,
            np.radians(4.0) * depth,
        )
    return Pose(_sway(t), tilt + np.radians(20.0) * depth, np.radians(0.5) * np.sin(phi), legs)


GENERATORS: dict[str, MotionFunction] = {
    "pedalling": pedalling,
    "walking": walking,
    "knee-extension": knee_extension,
    "sit-to-stand": sit_to_stand,
    "squats": squats,
}
