"""Sensor-to-segment calibration (pure numerics): each sensor's `mounting` from a standing pose,
with the body's forward direction from the pelvis sensor or, better, from a short pedalling bout.

Standing still with straight legs, every segment's orientation in the (shared) navigation frame is
known up to the subject's heading (conventions.md): pelvis x anterior, y left, z up; thighs and
shanks x down (distal), y left, z anterior. With the sensor's mean orientation q̄ over the pose
and that target q*, the mounting is m = q̄⁻¹ ⊗ q* (so that q_segment = q_sensor ⊗ m).

The forward direction F (horizontal) is the one thing a static pose cannot give: the pelvis
sensor's own x-axis is used unless a functional step is available. The functional step takes the
shanks' angular velocity relative to the thighs, in the navigation frame, during pedalling: its
principal axis is the knees' flexion axis, the body's left–right axis L, and F = L × up (the
pelvis sensor only picks the sign). Cycling studies find this more accurate than a pose alone (Cordillet et al. 2019).

Assumes the sensors share one navigation frame (the DOTs' heading reset, or a common magnetic
heading): a heading offset between sensors cannot be told apart from a strap rotation about the
vertical segment in a standing pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from app import quaternion as quat
from app.config import SEGMENTS
from app.errors import UserError

Array = NDArray[np.float64]
UP = np.array([0.0, 0.0, 1.0])
#: A standing pose is refused when a sensor turns faster than this (RMS, rad/s, bias removed) …
MAX_STILL_RATE_RAD_S = 0.15
#: … or, without a gyroscope, when its orientation spreads more than this (95th percentile, °).
MAX_STILL_SPREAD_DEG = 8.0
#: Apparent knee ab/adduction while pedalling above which a calibration is flagged (°).
KNEE_SIDEWAYS_WARN_DEG = 4.0


@dataclass(frozen=True)
class Calibration:
    """mounting `(5, 4)` in SEGMENTS order; forward `(3,)` the body's forward direction in the
    navigation frame; how it was found; the motion seen during the pose (rad/s, or ° of spread)."""

    mounting: Array
    forward: Array
    forward_from: str
    motion: dict[str, float]
    #: With a pedalling bout: the knees' apparent ab/adduction RMS (°) with these mountings. A
    #: hinge-like knee shows ~2–3° (noise); sensors whose headings differ show more.
    knee_sideways_deg: float | None = None

    @property
    def warning(self) -> str | None:
        if self.knee_sideways_deg is not None and self.knee_sideways_deg > KNEE_SIDEWAYS_WARN_DEG:
            return (
                f"the knees seem to bend sideways by {self.knee_sideways_deg:.1f}° RMS while "
                f"pedalling (a hinge shows under {KNEE_SIDEWAYS_WARN_DEG:.0f}°): the sensors' "
                "headings may differ — do a heading reset of the DOTs and calibrate again"
            )
        return None

    def to_mapping(
        self, standing_s: tuple[float, float], functional_s: tuple[float, float] | None
    ) -> dict:
        """The entry for session.yaml's `calibrations` (append-only)."""
        return {
            "standing_s": [round(standing_s[0], 3), round(standing_s[1], 3)],
            "functional_s": None if functional_s is None else [round(v, 3) for v in functional_s],
            "forward_from": self.forward_from,
            "knee_sideways_deg": None
            if self.knee_sideways_deg is None
            else round(self.knee_sideways_deg, 2),
            "mounting": {
                seg: [round(float(v), 9) for v in self.mounting[j]]
                for j, seg in enumerate(SEGMENTS)
            },
        }


def _to_scipy(q: Array) -> Rotation:
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


def _from_scipy(r: Rotation) -> Array:
    q = r.as_quat()[..., [3, 0, 1, 2]]
    return np.where(q[..., :1] < 0, -q, q)


def mean_orientation(q: Array) -> Array:
    """The mean rotation of `(M, 4)` quaternions (either sign), NaN rows ignored."""
    ok = np.all(np.isfinite(q), axis=-1)
    if not ok.any():
        raise UserError("calibration: a sensor has no samples in the standing window")
    return _from_scipy(_to_scipy(q[ok]).mean())


def _check_still(seg: str, q: Array, omega: Array | None) -> float:
    """The motion measure of one sensor over the pose; raises when the subject moved."""
    if omega is not None and np.isfinite(omega).any():
        w = omega[np.all(np.isfinite(omega), axis=-1)]
        rate = float(np.sqrt(np.mean(np.sum((w - np.median(w, axis=0)) ** 2, axis=-1))))
        if rate > MAX_STILL_RATE_RAD_S:
            raise UserError(
                f"calibration rejected: {seg} moved during the standing pose (turning at "
                f"{rate:.2f} rad/s RMS, limit {MAX_STILL_RATE_RAD_S}); stand still and repeat"
            )
        return rate
    mean = mean_orientation(q)
    spread = np.degrees(quat.angle_between(q[np.all(np.isfinite(q), axis=-1)], mean))
    p95 = float(np.percentile(spread, 95))
    if p95 > MAX_STILL_SPREAD_DEG:
        raise UserError(
            f"calibration rejected: {seg} moved during the standing pose (its orientation spread "
            f"{p95:.1f}°, limit {MAX_STILL_SPREAD_DEG}°); stand still and repeat"
        )
    return p95


def standing_targets(forward: Array) -> Array:
    """Segment orientations `(5, 4)` of a subject standing straight and facing `forward`."""
    f = np.asarray(forward, float)
    left = np.cross(UP, f)
    pelvis = np.column_stack([f, left, UP])
    leg = np.column_stack([-UP, left, f])  # x distal (down), y left, z = x × y = anterior
    mats = [pelvis, leg, leg, leg, leg]
    return _from_scipy(Rotation.from_matrix(np.stack(mats)))


def _horizontal(v: Array) -> Array:
    h = v - np.dot(v, UP) * UP
    n = np.linalg.norm(h)
    if n < 0.2:
        raise UserError(
            "calibration: the direction is close to vertical; cannot take a heading from it"
        )
    return h / n


def pelvis_forward(q_pelvis_mean: Array) -> Array:
    """The pelvis sensor's x-axis, made horizontal (the default mounting's forward)."""
    x = quat.rotate(q_pelvis_mean, [1.0, 0.0, 0.0])
    if np.linalg.norm(x - np.dot(x, UP) * UP) < 0.2:
        raise UserError(
            "calibration: the pelvis sensor's x-axis is nearly vertical, so it cannot say where "
            "forward is; add a pedalling bout (--pedalling START,END, needs the gyroscope)"
        )
    return _horizontal(x)


def functional_forward(q: Array, omega: Array, rough_forward: Array) -> tuple[Array, float]:
    """Forward from the knees' flexion axis during pedalling: q `(M, 5, 4)` sensor orientations,
    omega `(M, 5, 3)` body-frame rates (rad/s); `rough_forward` only chooses the sign.

    The knee is nearly a hinge: the shank's angular velocity relative to the thigh (both in the
    navigation frame) is along the flexion axis, the body's left–right axis; its principal
    direction over the bout, made horizontal, is L, and forward = L × up. (The thigh alone also
    turns about the hip's ab/adduction and rotation axes, which tilts its principal axis.)
    Returns (forward, how dominant the axis is: first eigenvalue share, 0–1)."""
    axes, shares = [], []
    for side in ("left", "right"):
        t, s = SEGMENTS.index(f"thigh_{side}"), SEGMENTS.index(f"shank_{side}")
        ok = np.all(np.isfinite(q[:, [t, s]]), axis=(-2, -1))
        ok &= np.all(np.isfinite(omega[:, [t, s]]), axis=(-2, -1))
        if ok.sum() < 60:
            raise UserError(
                f"calibration: too few {side}-leg samples with a gyroscope while pedalling"
            )
        w = quat.rotate(q[ok, s], omega[ok, s]) - quat.rotate(q[ok, t], omega[ok, t])
        vals, vecs = np.linalg.eigh(w.T @ w)
        axis = vecs[:, -1]
        if axes and np.dot(axis, axes[0]) < 0:
            axis = -axis
        axes.append(axis)
        shares.append(float(vals[-1] / vals.sum()))
    lateral = _horizontal(np.mean(axes, axis=0))
    forward = np.cross(lateral, UP)
    if np.dot(forward, rough_forward) < 0:
        forward = -forward
    return forward, float(min(shares))


def calibrate(
    q_standing: Array,
    omega_standing: Array | None,
    *,
    q_pedalling: Array | None = None,
    omega_pedalling: Array | None = None,
) -> Calibration:
    """Mountings from a standing window (`(M, 5, 4)` sensor quaternions, `(M, 5, 3)` rad/s or
    None) and optionally a pedalling window for the forward direction."""
    motion = {}
    means = np.empty((5, 4))
    for j, seg in enumerate(SEGMENTS):
        om = None if omega_standing is None else omega_standing[:, j]
        motion[seg] = _check_still(seg, q_standing[:, j], om)
        means[j] = mean_orientation(q_standing[:, j])
    forward, source = pelvis_forward(means[0]), "the pelvis sensor's x-axis"
    if q_pedalling is not None and omega_pedalling is not None:
        forward, share = functional_forward(q_pedalling, omega_pedalling, forward)
        source = f"the knees' flexion axis while pedalling ({100 * share:.0f} % of the rotation)"
    mounting = quat.multiply(quat.conjugate(means), standing_targets(forward))
    mounting = np.where(mounting[:, :1] < 0, -mounting, mounting)
    sideways = None
    if q_pedalling is not None:
        sideways = knee_sideways_rms_deg(quat.multiply(q_pedalling, mounting))
    return Calibration(mounting, forward, source, motion, sideways)


def knee_sideways_rms_deg(q_segment: Array) -> float:
    """RMS of the knees' ab/adduction (°) over `(M, 5, 4)` segment orientations: the angle of
    the shank's x-axis out of the thigh's x–z plane, both legs."""
    values = []
    for side in ("left", "right"):
        t, s = SEGMENTS.index(f"thigh_{side}"), SEGMENTS.index(f"shank_{side}")
        e = quat.rotate(
            quat.conjugate(q_segment[:, t]), quat.rotate(q_segment[:, s], [1.0, 0.0, 0.0])
        )
        values.append(np.arcsin(np.clip(e[:, 1], -1.0, 1.0)))
    v = np.concatenate(values)
    return float(np.degrees(np.sqrt(np.nanmean(v**2))))
