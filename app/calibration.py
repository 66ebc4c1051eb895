"""Sensor-to-segment calibration (pure numerics): each sensor's `mounting` from a standing pose,
with the body's forward direction from the pelvis sensor or, better, from a short functional bout
(pedalling, walking, seated knee extensions: any motion in which the knees bend like hinges),
which also finds and removes heading differences between the DOTs.

Standing still with straight legs, every segment's orientation in the (shared) navigation frame is
known up to the subject's heading (docs/conventions.md): pelvis x anterior, y left, z up; thighs and
shanks x down (distal), y left, z anterior. With the sensor's mean orientation q̄ over the pose
and that target q*, the mounting is m = q̄⁻¹ ⊗ q* (so that q_segment = q_sensor ⊗ m).

The forward direction F (horizontal) is the one thing a static pose cannot give: the pelvis
sensor's own x-axis is used unless a functional step is available. The functional step fits each
knee as a hinge from the thigh's and shank's angular velocities during that bout: the hinge axis
is the body's left–right axis L, and F = L × up. Cycling studies find this more accurate than a
pose alone (Cordillet et al. 2019).

Headings. DOTs without a common heading reset each report orientation in their own navigation
frame, turned about the vertical by an unknown angle. A standing pose cannot tell such a turn from
a strap rotated about the vertical segment, but a functional bout can: the knee hinge only stays a hinge
with the right shank-to-thigh turn, and both knees' axes point left. Each sensor then gets a
`heading` (rad), the turn applied first: q_segment = R_z(heading) ⊗ q_sensor ⊗ m. It is applied
only when the sensors' headings differ by more than HEADINGS_SHARED_DEG; below that they are
taken as shared, so the anatomical difference between two knees' axes is not "corrected" away.
The pelvis sensor's heading against the thighs' shows only through the pelvis's own tilt and drop
(turns about the vertical commute): when the pelvis tilts enough (walking, pedalling) it comes
from both hips (`_pelvis_heading`), else from the pelvis sensor's x-axis, taken as pointing
forward (its strap's yaw error then stays in the pelvis mounting). After a DOT heading reset all
turns are zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from legcap import quaternion as quat
from legcap.config import SEGMENTS, SIDES
from legcap.errors import UserError
from legcap.types import Array

UP = np.array([0.0, 0.0, 1.0])
#: A standing pose is refused when a sensor turns faster than this (RMS, rad/s, bias removed) …
MAX_STILL_RATE_RAD_S = 0.15
#: … or, without a gyroscope, when its orientation spreads more than this (95th percentile, °).
MAX_STILL_SPREAD_DEG = 8.0
#: Apparent knee ab/adduction during a functional bout above which a calibration is flagged (°).
KNEE_SIDEWAYS_WARN_DEG = 4.0
#: Heading differences the knees show below this are noise or anatomy, not the DOTs (°).
HEADINGS_SHARED_DEG = 3.0


@dataclass(frozen=True)
class Calibration:
    """mounting `(5, 4)` in SEGMENTS order; forward `(3,)` the body's forward direction in the
    shared navigation frame; how it was found; the motion seen during the pose (rad/s, or ° of
    spread); heading `(5,)` the turns applied (rad, module docstring) and, with a functional bout,
    the turns found (applied only when they exceed HEADINGS_SHARED_DEG)."""

    mounting: Array
    forward: Array
    forward_from: str
    motion: dict[str, float]
    #: With a functional bout: the knees' apparent ab/adduction RMS (°) with these mountings. A
    #: hinge-like knee shows ~2–3° (noise); sensors whose headings differ show more.
    knee_sideways_deg: float | None = None
    heading: Array = field(default_factory=lambda: np.zeros(5))
    heading_found: Array | None = None
    #: Says how heading differences were removed, when there were any.
    heading_note: str | None = None
    #: With a functional bout: the motion it looked like (`classify_motion`) and the knee axes'
    #: larger angular standard error (°, `_hinge_fit`).
    functional_motion: str | None = None
    axis_se_deg: float | None = None

    @property
    def warning(self) -> str | None:
        if self.knee_sideways_deg is not None and self.knee_sideways_deg > KNEE_SIDEWAYS_WARN_DEG:
            return (
                f"the knees seem to bend sideways by {self.knee_sideways_deg:.1f}° RMS while "
                f"the functional bout (a hinge shows under {KNEE_SIDEWAYS_WARN_DEG:.0f}°): a sensor may have "
                "slipped or turned on its strap — check the straps, do a heading reset of the DOTs "
                "and calibrate again"
            )
        return None

    def summary(self) -> str:
        """Where the forward direction came from and, if any, how headings were turned."""
        lines = [f"forward direction from {self.forward_from}"]
        if self.functional_motion is not None:
            lines.append(f"functional motion seen: {self.functional_motion}")
        if self.heading_note:
            lines.append(self.heading_note)
        return "\n".join(lines)

    def table(
        self, true_mounting: ArrayLike | None = None, true_heading_deg: ArrayLike | None = None
    ) -> str:
        """Per segment: the mounting, the strap's turn from the segment (°), the heading turn
        applied (°); against a simulator's truth (mounting `(5, 4)`, heading offsets `(5,)` °)
        also the errors (°; headings relative to thigh_left's, as only differences count)."""
        truth = _truth(true_mounting, (len(SEGMENTS), 4))
        truth_deg = _truth(true_heading_deg, (len(SEGMENTS),))
        lines = []
        for j, seg in enumerate(SEGMENTS):
            m = self.mounting[j]
            strap = np.degrees(quat.angle_between(m, [1.0, 0, 0, 0]))
            line = (
                f"{seg:<12} mounting [{m[0]:+.4f}, {m[1]:+.4f}, {m[2]:+.4f}, {m[3]:+.4f}]"
                f"  (strap {strap:.1f}° from the segment)"
            )
            if self.heading[j]:
                line += f", heading turned {np.degrees(self.heading[j]):+.1f}°"
            if truth is not None:
                err = np.degrees(quat.angle_between(m, truth[j]))
                line += f"; {err:.2f}° from the simulator's truth"
            if truth_deg is not None and j != 1:
                want = np.radians(truth_deg[1] - truth_deg[j])
                got = self.heading[j] - self.heading[1]
                err = np.degrees(abs(wrap_angle(got - want)))
                line += f", heading {err:.2f}° off (relative to thigh_left)"
            lines.append(line)
        return "\n".join(lines)

    def to_mapping(
        self, standing_s: tuple[float, float], functional_s: tuple[float, float] | None
    ) -> dict[str, Any]:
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
            "heading_note": self.heading_note,
            "motion": self.functional_motion,
            "axis_uncertainty_deg": None
            if self.axis_se_deg is None
            else round(self.axis_se_deg, 2),
            "heading_rad": {
                seg: round(float(self.heading[j]), 6) for j, seg in enumerate(SEGMENTS)
            },
            "heading_found_deg": None
            if self.heading_found is None
            else {
                seg: round(float(np.degrees(self.heading_found[j])), 2)
                for j, seg in enumerate(SEGMENTS)
            },
        }


def _truth(value: ArrayLike | None, shape: tuple[int, ...]) -> Array | None:
    """A simulator's truth from session.yaml as finite floats of `shape`, else None: it only adds
    columns to a table, so a value that is something else is left out rather than refused."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return None
    return array if array.shape == shape and np.isfinite(array).all() else None


def mean_orientation(q: Array) -> Array:
    """The mean rotation of `(M, 4)` quaternions (either sign), NaN rows ignored."""
    ok = np.all(np.isfinite(q), axis=-1)
    if not ok.any():
        raise UserError("calibration: a sensor has no samples in the standing window")
    return quat.from_rotation(quat.to_rotation(q[ok]).mean(), nonnegative_w=True)


def _check_still(seg: str, q: Array, omega: Array | None) -> float:
    """The motion measure of one sensor over the pose; raises when the subject moved."""
    if omega is not None and np.isfinite(omega).any():
        w = omega[np.all(np.isfinite(omega), axis=-1)]
        rate = float(np.sqrt(np.mean(np.sum((w - np.median(w, axis=0)) ** 2, axis=-1))))
        if rate > MAX_STILL_RATE_RAD_S:
            raise UserError(
                f"calibration rejected: {seg} moved during the standing pose (turning at "
                f"{math.degrees(rate):.0f}°/s on average, limit "
                f"{math.degrees(MAX_STILL_RATE_RAD_S):.0f}°/s); stand still and repeat"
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
    return quat.from_rotation(Rotation.from_matrix(np.stack(mats)), nonnegative_w=True)


def _horizontal(v: Array) -> Array:
    h = v - np.dot(v, UP) * UP
    n = np.linalg.norm(h)
    if n < 0.2:
        raise UserError(
            "calibration: the direction is close to vertical; cannot take a heading from it"
        )
    unit: Array = h / n
    return unit


def _pelvis_forward(q_pelvis_mean: Array) -> Array:
    """The pelvis sensor's x-axis, made horizontal (the default mounting's forward)."""
    x = quat.rotate(q_pelvis_mean, [1.0, 0.0, 0.0])
    if np.linalg.norm(x - np.dot(x, UP) * UP) < 0.2:
        raise UserError(
            "calibration: the pelvis sensor's x-axis is nearly vertical, so it cannot say where "
            "forward is; add a functional bout (--functional START,END, needs the gyroscope)"
        )
    return _horizontal(x)


def _turn_about_up(v: Array, angle: Array | float) -> Array:
    """`v` `(..., 3)` turned about the vertical by `angle` (rad)."""
    c, s = np.cos(angle), np.sin(angle)
    x, y, z = np.broadcast_arrays(
        c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2]
    )
    return np.stack([x, y, z], -1)


def wrap_angle(angle: Array | float) -> Array:
    """Angles (rad) wrapped into [−π, π)."""
    return np.remainder(np.asarray(angle) + np.pi, 2 * np.pi) - np.pi


def _yaw(v: Array) -> float:
    """The heading (rad) of a direction's horizontal part; refuses a nearly vertical one."""
    h = _horizontal(v)
    return float(np.arctan2(h[1], h[0]))


@dataclass(frozen=True)
class _KneeHinge:
    """One knee seen by its two sensors during a functional bout.

    turn: the rotation about the vertical (rad) that takes the shank sensor's navigation frame
    into the thigh sensor's (0 when the two DOTs share a heading); axis `(3,)`: the flexion axis
    in the thigh sensor's frame, signed so that flexion is a positive turn about it (it points to
    the subject's left); share: the weighted fraction of the relative rotation about that axis
    (0–1, `_hinge_fit`); axis_se_deg: the axis's angular standard error (°); flexion `(M,)`: the
    knee's bend since the standing pose about the axis (rad)."""

    turn: float
    axis: Array
    share: float
    axis_se_deg: float
    flexion: Array


#: Relative rates (rad/s) below this carry noise rather than flexion: they get (nearly) no weight.
HINGE_RATE_FLOOR_RAD_S = 0.5
#: Samples of a functional bout taken as independent per second (the motion's own smoothness).
INDEPENDENT_PER_S = 10.0


def _hinge_weights(w: Array) -> Array:
    """Weights `(..., M)` of relative rates `(..., M, 3)` (rad/s): the samples that carry the
    flexion count (|w|² above HINGE_RATE_FLOOR_RAD_S, fading below it); noise, near-still knees
    and the slow sideways wobble of an imperfect hinge count little."""
    r2 = np.sum(w * w, axis=-1)
    weight: Array = r2 * r2 / (r2 + HINGE_RATE_FLOOR_RAD_S**2)
    return weight


def _principal_axis(v: Array, g: Array, rate_hz: float) -> tuple[Array, float]:
    """The main direction of vectors `(M, 3)` with weights `(M,)`, S = Σ gᵢ ûᵢûᵢᵀ / Σ gᵢ, and
    its angular standard error (°): that of a principal axis from n independent samples,
    √(Σₖ λ₁λₖ / (n (λ₁ − λₖ)²)) over the two other directions, with n the weights' effective
    count (Σg)²/Σg², at most INDEPENDENT_PER_S a second (neighbouring samples at 60 Hz are
    not independent)."""
    ok = np.all(np.isfinite(v), axis=-1) & np.isfinite(g)
    v, g = v[ok], g[ok]
    r2 = np.maximum(np.sum(v * v, axis=-1), 1e-300)
    scatter = np.einsum("m,mi,mj->ij", g / r2, v, v) / max(float(g.sum()), 1e-300)
    vals, vecs = np.linalg.eigh(scatter)
    l1 = vals[-1]
    n_eff = float(g.sum() ** 2 / max(float(np.sum(g * g)), 1e-300))
    n_eff = max(1.0, min(n_eff, INDEPENDENT_PER_S * v.shape[0] / rate_hz))
    var = sum(l1 * vals[k] / max((l1 - vals[k]) ** 2, 1e-12) for k in (0, 1)) / n_eff
    return vecs[:, -1], float(np.degrees(np.sqrt(max(var, 0.0))))


def _hinge_fit(w: Array, rate_hz: float) -> tuple[Array, float, float]:
    """The hinge axis of relative rates `(M, 3)` (rad/s): the main direction of the weighted
    scatter of their unit vectors, S = Σ gᵢ ûᵢûᵢᵀ / Σ gᵢ (gᵢ `_hinge_weights`).

    Returns (axis `(3,)`, share λ₁/ΣΛ (0–1), angular standard error (°, `_principal_axis`))."""
    g = _hinge_weights(w)
    axis, se_deg = _principal_axis(w, g, rate_hz)
    r2 = np.maximum(np.sum(w * w, axis=-1), 1e-300)
    scatter = np.einsum("m,mi,mj->ij", g / r2, w, w)
    share = float(axis @ scatter @ axis / max(float(np.trace(scatter)), 1e-300))
    return axis, share, se_deg


def _knee_hinge(
    q_thigh: Array,
    omega_thigh: Array,
    q_shank: Array,
    omega_shank: Array,
    q_thigh_standing: Array,
    q_shank_standing: Array,
    rate_hz: float,
) -> _KneeHinge:
    """Fit the knee as a hinge: q `(M, 4)` sensor orientations and omega `(M, 3)` body-frame
    rates (rad/s, bias removed) of one leg's thigh and shank during a functional bout sampled at
    `rate_hz`, and their mean orientations `(4,)` in the standing pose (to sign the axis).

    With the right turn, the shank's angular velocity relative to the thigh, in the thigh's frame,
    keeps one direction (the hinge axis). A wrong turn adds the shank's velocity turned about the
    vertical, which changes direction in the thigh's frame as the thigh flexes — so the turn that
    makes the weighted relative velocity most one-dimensional is the heading difference of the
    two DOTs (when the thigh hardly moves, as in a seated knee extension, the turn is weakly
    seen and barely matters)."""
    u = quat.rotate(q_shank, omega_shank)  # the shank's rate in its own navigation frame
    to_thigh = quat.as_matrix(quat.conjugate(q_thigh))  # (M, 3, 3)

    def relative(turn: Array) -> Array:  # (G, M, 3) for G turns
        v = _turn_about_up(u[None], np.asarray(turn)[:, None])
        w: Array = np.einsum("mij,gmj->gmi", to_thigh, v) - omega_thigh[None]
        return w

    def bends(turn: Array) -> Array:  # (G, M, 3) rotation vectors since the standing pose
        t = np.asarray(turn)[:, None]
        standing = quat.multiply(
            quat.conjugate(q_thigh_standing), _turn_quaternion(t[:, 0], q_shank_standing)
        )
        now = quat.multiply(quat.conjugate(q_thigh)[None], _turn_quaternion(t, q_shank[None]))
        return _rotation_vectors(quat.multiply(now, quat.conjugate(standing)[:, None]))

    def off_axis(turn: Array, with_bend: bool = True) -> Array:  # the share not about one axis
        w = relative(turn)
        g = _hinge_weights(w) / np.maximum(np.sum(w * w, axis=-1), 1e-300)
        vals, vecs = np.linalg.eigh(np.einsum("gm,gmi,gmj->gij", g, w, w))
        if not with_bend:
            rates: Array = 1.0 - vals[:, -1] / vals.sum(axis=-1)
            return rates
        # The bend since the standing pose is about that same axis: it sees the turn even when
        # the thigh hardly moves during the bout (seated), and keeps an imperfect hinge's
        # sideways wobble from pulling the turn off.
        r = bends(turn)
        along = np.einsum("gmi,gi->gm", r, vecs[:, :, -1])
        bent = np.sum(along**2, axis=-1) / np.maximum(np.sum(r * r, axis=(-2, -1)), 1e-300)
        share: Array = 2.0 - vals[:, -1] / vals.sum(axis=-1) - bent
        return share

    def refined(around: float, with_bend: bool = True) -> float:
        found = minimize_scalar(
            lambda x: float(off_axis(np.array([x]), with_bend)[0]),
            bounds=(around - np.radians(2.0), around + np.radians(2.0)),
            method="bounded",
            options={"xatol": 1e-5},
        )
        return float(wrap_angle(found.x))

    def fitted(turn: float) -> tuple[Array, float, float, Array, bool]:
        axis, share, se_deg = _hinge_fit(relative(np.array([turn]))[0], rate_hz)
        # Or the axis from the bend since the standing pose, when that is more certain: an
        # imperfect hinge's sideways wobble and axial twist are fast (large rates) but small
        # angles beside the flexion (walking); a clean hinge's rates say it best (pedalling).
        r = bends(np.array([turn]))[0]
        from_bend, bend_se_deg = _principal_axis(r, np.sum(r * r, axis=-1), rate_hz)
        from_rates = se_deg <= bend_se_deg
        if not from_rates:
            axis, se_deg = from_bend, bend_se_deg
        # Sign: the knee only bends one way from straight; its flexion since the standing pose
        # is a positive turn about the axis.
        bend = bends(np.array([turn]))[0] @ axis
        if np.nanmean(bend) < 0:
            axis, bend = -axis, -bend
        return axis, share, se_deg, bend, from_rates

    grid = np.radians(np.arange(-180.0, 180.0, 2.0))
    values = off_axis(grid)
    best = float(grid[np.argmin(values)])
    # A turn by half a revolution is a second hinge when the thigh stays near one inclination
    # (standing legs, a walking or seated thigh): the knee then seems to bend backwards (past
    # −15°) or beyond 150°. Of the two, the plausible one is kept.
    other = float(wrap_angle(best + np.pi))
    near = np.abs(wrap_angle(grid - other)) <= np.radians(30.0)
    other = float(grid[near][np.argmin(values[near])])
    thigh_swing = _rotation_vectors(quat.multiply(q_thigh, quat.conjugate(q_thigh_standing)))
    swing = np.nanmean(thigh_swing - np.outer(thigh_swing @ UP, UP), axis=0)  # (3,) rad

    def implausible(fit: tuple[Array, float, float, Array, bool]) -> int:
        axis, _, _, bend, _ = fit
        low, high = np.nanpercentile(bend, [5.0, 95.0])
        beyond = bool(high > np.radians(150.0) or low < np.radians(-15.0))
        # The hip flexes the thigh forward (about the body's right) while the knee flexes
        # about the left: a thigh that swung forward on average says which way is left.
        backwards = (
            np.linalg.norm(swing) > np.radians(5.0)
            and float(quat.rotate(q_thigh_standing, axis) @ swing) > 0
        )
        return int(beyond) + int(backwards)

    fits = [(t, fitted(t)) for t in (refined(best), refined(other))]
    turn, fit = min(fits, key=lambda f: (implausible(f[1]), float(off_axis(np.array([f[0]]))[0])))
    if fit[4]:
        # The rates were the more certain (a clean hinge, pedalling): they alone set the turn.
        turn = refined(turn, with_bend=False)
        fit = fitted(turn)
    axis, share, se_deg, bend, _ = fit
    return _KneeHinge(turn, axis, share, se_deg, bend)


def _rotation_vectors(q: Array) -> Array:
    """Rotation vectors `(..., 3)` (rad) of unit quaternions `(..., 4)`, either sign."""
    q = np.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(n, q[..., :1])
    with np.errstate(invalid="ignore", divide="ignore"):
        out: Array = np.where(n > 1e-12, v * angle / n, 2.0 * v)
    return out


def _turn_quaternion(turn: Array | float, q: Array) -> Array:
    """A turn about the vertical (rad) applied to orientations in their navigation frame."""
    return quat.multiply(quat.from_axis_angle(UP, np.asarray(turn)), q)


@dataclass(frozen=True)
class FunctionalBout:
    """What a functional bout gave: turn `(5,)` the heading turns found (rad; turn[0] = 0),
    left the body's left direction's heading in the shared frame (rad), share the weaker knee's
    weighted hinge share (0–1), axis_se_deg the larger knee-axis standard error (°), motion the
    motion seen (`classify_motion`)."""

    turn: Array
    left: float
    share: float
    axis_se_deg: float
    motion: str


def _functional_headings(
    q: Array, omega: Array, means: Array, bias: Array | None = None, rate_hz: float = 60.0
) -> FunctionalBout:
    """The DOTs' heading offsets and the body's lateral direction from a functional bout (any
    motion in which the knees bend like hinges): q `(M, 5, 4)` sensor orientations, omega
    `(M, 5, 3)` body-frame rates (rad/s) at `rate_hz`, means `(5, 4)` the standing pose's mean
    orientations, bias `(5, 3)` the gyroscopes' standing-still rates.

    The knees' axes fix the shank-to-thigh turns (a hinge, `_knee_hinge`) and, standing
    straight, both point to the left: the thighs are turned so that they agree, half each way.
    The pelvis sensor's own heading against the thighs' cannot be seen this way (turns about the
    vertical commute with the legs'): turn[0] stays 0 here, and `calibrate` takes it from the
    hips (`_pelvis_heading`) or the pelvis sensor's x-axis when the headings differ. Raises, with the reason, when a knee did
    not move like a hinge (`check_hinge`)."""
    w = omega if bias is None else omega - bias
    turn = np.zeros(5)
    lateral, hinges = [], []
    for side in ("left", "right"):
        t, s = SEGMENTS.index(f"thigh_{side}"), SEGMENTS.index(f"shank_{side}")
        ok = np.all(np.isfinite(q[:, [t, s]]), axis=(-2, -1))
        ok &= np.all(np.isfinite(w[:, [t, s]]), axis=(-2, -1))
        if ok.sum() < 60:
            raise UserError(
                f"calibration: too few {side}-leg samples with a gyroscope in the functional window"
            )
        hinge = _knee_hinge(q[ok, t], w[ok, t], q[ok, s], w[ok, s], means[t], means[s], rate_hz)
        check_hinge(side, hinge)
        turn[s] = hinge.turn
        lateral.append(_yaw(quat.rotate(means[t], hinge.axis)))
        hinges.append(hinge)
    left = float(np.angle(np.exp(1j * lateral[0]) + np.exp(1j * lateral[1])))
    for side, heading in zip(("left", "right"), lateral, strict=True):
        t, s = SEGMENTS.index(f"thigh_{side}"), SEGMENTS.index(f"shank_{side}")
        turn[t] = wrap_angle(left - heading)
        turn[s] = wrap_angle(turn[t] + turn[s])
    motion = classify_motion(q, hinges[0].flexion, hinges[1].flexion)
    share = min(h.share for h in hinges)
    return FunctionalBout(turn, left, share, max(h.axis_se_deg for h in hinges), motion)


#: The pelvis's heading is taken from the hips when the hips' off-axis share changes by at least
#: this much over the turns tried (else the pelvis's own motion cannot show it).
MIN_PELVIS_CONTRAST = 0.01
#: … and the pelvis tilts or drops at least this fast (RMS, rad/s; pedalling ~0.1, walking ~0.3,
#: a seated subject hardly at all).
MIN_PELVIS_TILT_RATE_RAD_S = 0.05


def _pelvis_heading(q: Array, w: Array, turn: Array) -> float | None:
    """The turn (rad) taking the pelvis DOT's navigation frame into the legs' shared one, from
    both hips during a functional bout (q `(M, 5, 4)`, w `(M, 5, 3)` rad/s with the bias
    removed, turn `(5,)` the legs' turns), or None when the bout cannot show it.

    Both thighs flex mostly about the pelvis's one left–right axis. Turns about the vertical
    commute, so a wrong pelvis turn shows only through the pelvis's own tilt and obliquity (which
    it then mixes into the hips' rotation): the turn that keeps both hips' weighted relative
    rotation, in the pelvis sensor's frame, closest to one axis is taken. It beats the pelvis
    sensor's x-axis, which points wherever its strap does."""
    ok = np.all(np.isfinite(q[:, :3]), axis=(-2, -1)) & np.all(np.isfinite(w[:, :3]), axis=(-2, -1))
    if ok.sum() < 60:
        return None
    tilting = quat.rotate(q[ok, 0], w[ok, 0])  # the pelvis's rate in its navigation frame
    tilting = tilting - np.outer(tilting @ UP, UP)
    if float(np.sqrt(np.mean(np.sum(tilting**2, axis=-1)))) < MIN_PELVIS_TILT_RATE_RAD_S:
        return None
    to_pelvis = quat.as_matrix(quat.conjugate(q[ok, 0]))
    thighs = [_turn_about_up(quat.rotate(q[ok, t], w[ok, t]), turn[t]) for t in (1, 2)]

    def off_axis(h: Array) -> Array:  # (G,) for G turns of the pelvis
        u = _turn_about_up(np.stack(thighs)[None], -np.asarray(h)[:, None, None])
        r = np.einsum("mij,gkmj->gkmi", to_pelvis, u) - w[ok, 0][None, None]
        r = r.reshape(len(h), -1, 3)
        g = _hinge_weights(r) / np.maximum(np.sum(r * r, axis=-1), 1e-300)
        vals = np.linalg.eigvalsh(np.einsum("gm,gmi,gmj->gij", g, r, r))
        share: Array = 1.0 - vals[:, -1] / vals.sum(axis=-1)
        return share

    grid = np.radians(np.arange(-180.0, 180.0, 4.0))
    values = off_axis(grid)
    if float(values.max() - values.min()) < MIN_PELVIS_CONTRAST:
        return None
    best = float(grid[np.argmin(values)])
    found = minimize_scalar(
        lambda x: float(off_axis(np.array([x]))[0]),
        bounds=(best - np.radians(4.0), best + np.radians(4.0)),
        method="bounded",
        options={"xatol": 1e-4},
    )
    return float(wrap_angle(found.x))


#: A functional bout is refused when a knee bends less than this (5th–95th percentile, °) …
MIN_FLEXION_RANGE_DEG = 15.0
#: … or less of its weighted rotation is about one axis (walking gives ~0.75 unweighted) …
MIN_HINGE_SHARE = 0.6
#: … or its axis is less certain than this (angular standard error, °).
MAX_AXIS_SE_DEG = 3.0


def check_hinge(side: str, hinge: _KneeHinge) -> None:
    """Refuses, with the reason, a knee that did not move like a hinge in the functional bout."""
    bend = np.degrees(hinge.flexion[np.isfinite(hinge.flexion)])
    span = float(np.percentile(bend, 95) - np.percentile(bend, 5)) if bend.size else 0.0
    where = f"calibration: the {side} knee"
    advice = (
        "choose a window where the knees bend and straighten again (pedalling, walking, seated "
        "knee extensions, squats), or calibrate from the standing pose alone"
    )
    if span < MIN_FLEXION_RANGE_DEG:
        raise UserError(
            f"{where} hardly bent in the functional window ({span:.0f}° of flexion, at least "
            f"{MIN_FLEXION_RANGE_DEG:.0f}° needed): {advice}"
        )
    if hinge.share < MIN_HINGE_SHARE or hinge.axis_se_deg > MAX_AXIS_SE_DEG:
        raise UserError(
            f"{where} did not turn like a hinge in the functional window "
            f"({100 * hinge.share:.0f} % of its weighted rotation about one axis, axis uncertain "
            f"by {hinge.axis_se_deg:.1f}°; a hinge-like bout gives over "
            f"{100 * MIN_HINGE_SHARE:.0f} % and under {MAX_AXIS_SE_DEG:.0f}°): {advice}"
        )


def classify_motion(q: Array, flexion_left: Array, flexion_right: Array) -> str:
    """The motion a functional bout looks like, from q `(M, 5, 4)` sensor orientations and the
    knees' flexion since the standing pose `(M',)` (rad): "knee extension" when the thighs stay
    still (seated) while the knees move, "squats or sit-to-stand" when both knees bend together,
    "pedalling" when the knees take turns and never straighten, "walking" when they take turns
    and do; otherwise "hinge-like motion of both knees"."""
    thigh_spread = 0.0
    for side in SIDES:
        qt = q[:, SEGMENTS.index(f"thigh_{side}")]
        qt = qt[np.all(np.isfinite(qt), axis=-1)]
        spread = np.degrees(quat.angle_between(qt, mean_orientation(qt)))
        thigh_spread = max(thigh_spread, float(np.percentile(spread, 95)))
    n = min(flexion_left.size, flexion_right.size)
    fl, fr = np.degrees(flexion_left[:n]), np.degrees(flexion_right[:n])
    together = float(np.corrcoef(fl, fr)[0, 1]) if n > 2 else 0.0
    lowest = min(float(np.percentile(fl, 5)), float(np.percentile(fr, 5)))
    if thigh_spread < 12.0:
        return "knee extension"
    if together > 0.5:
        return "squats or sit-to-stand"
    if together < 0.2:
        return "pedalling" if lowest > 20.0 else "walking"
    return "hinge-like motion of both knees"


def calibrate(
    q_standing: Array,
    omega_standing: Array | None,
    *,
    q_functional: Array | None = None,
    omega_functional: Array | None = None,
    rate_hz: float = 60.0,
    q_pedalling: Array | None = None,
    omega_pedalling: Array | None = None,
) -> Calibration:
    """Mountings from a standing window (`(M, 5, 4)` sensor quaternions, `(M, 5, 3)` rad/s or
    None) and optionally a functional bout (any hinge-like knee motion, sampled at `rate_hz`;
    `q_pedalling`/`omega_pedalling` are older names for it) for the forward direction and the
    DOTs' headings."""
    q_fn = q_functional if q_functional is not None else q_pedalling
    w_fn = omega_functional if omega_functional is not None else omega_pedalling
    motion = {}
    means = np.empty((5, 4))
    for j, seg in enumerate(SEGMENTS):
        om = None if omega_standing is None else omega_standing[:, j]
        motion[seg] = _check_still(seg, q_standing[:, j], om)
        means[j] = mean_orientation(q_standing[:, j])
    heading, found, note, bout = np.zeros(5), None, None, None
    if q_fn is not None and w_fn is not None:
        bias = None
        if omega_standing is not None and np.isfinite(omega_standing).any():
            bias = np.nanmedian(omega_standing, axis=0)  # still: the gyroscopes' own offsets
        bout = _functional_headings(q_fn, w_fn, means, bias, rate_hz)
        found = bout.turn
        forward = np.array([np.sin(bout.left), -np.cos(bout.left), 0.0])  # left × up
        source = (
            f"the knees' flexion axis during {bout.motion} ({100 * bout.share:.0f} % of the "
            f"weighted rotation, axis within ±{bout.axis_se_deg:.1f}°)"
        )
        spread = _heading_spread_deg(found)
        if spread > HEADINGS_SHARED_DEG:
            heading = found.copy()
            pelvis = _pelvis_heading(q_fn, w_fn if bias is None else w_fn - bias, found)
            if pelvis is None:  # the pelvis did not tilt: its x-axis, taken as pointing forward
                heading[0] = wrap_angle(_yaw(forward) - _yaw(_pelvis_forward(means[0])))
            else:
                heading[0] = pelvis
            how = "its x-axis, taken as pointing forward" if pelvis is None else "the hips"
            note = (
                f"the DOTs' headings differed by up to {spread:.0f}°: turned into one frame "
                f"(the legs' from their knees, the pelvis sensor's from {how}); a heading reset "
                "of the DOTs before calibrating avoids this"
            )
    else:
        forward, source = _pelvis_forward(means[0]), "the pelvis sensor's x-axis"
    aligned = _turn_quaternion(heading, means)
    mounting = quat.multiply(quat.conjugate(aligned), standing_targets(forward))
    mounting = np.where(mounting[:, :1] < 0, -mounting, mounting)
    sideways = None
    if q_fn is not None and bout is not None:
        q = _turn_quaternion(heading, q_fn)
        sideways = knee_sideways_rms_deg(quat.multiply(q, mounting))
    return Calibration(
        mounting, forward, source, motion, sideways, heading, found, note,
        functional_motion=None if bout is None else bout.motion,
        axis_se_deg=None if bout is None else bout.axis_se_deg,
    )  # fmt: skip


def _heading_spread_deg(turn: Array) -> float:
    """The largest heading difference the knees show (°): shank against thigh, and thigh against
    thigh (`_functional_headings`' turns)."""
    t, s = (
        [SEGMENTS.index(f"thigh_{x}") for x in SIDES],
        [SEGMENTS.index(f"shank_{x}") for x in SIDES],
    )
    diffs = np.concatenate([turn[s] - turn[t], [turn[t[0]] - turn[t[1]]]])
    return float(np.degrees(np.abs(wrap_angle(diffs))).max())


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
