"""Forward kinematics of both legs (the seed paper's eqs. 9–14) and joint angles.

Frames (docs/conventions.md): C is the pelvis segment's frame (the pelvis sensor's own frame when
its mounting is the identity and its heading 0); segment frames have x along the segment
(distal), y to the subject's left, z = x × y (anterior when standing); the pelvis frame has x
anterior, y left, z up. With R_s = R(q_s) (segment → navigation):

    P_k = P_h + L_p · R_pelvisᵀ R_thigh[:, 0]        (eqs. 10, 13)
    P_a = P_k + L_d · R_pelvisᵀ R_shank[:, 0]        (eqs. 11, 14)

Everything is vectorised over any leading axes and propagates NaN (a missing sensor).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from legcap import quaternion as quat
from legcap.compiled import njit
from legcap.config import JOINTS, SEGMENTS, BodyModel
from legcap.types import Array

_SEG = {s: i for i, s in enumerate(SEGMENTS)}
_X = np.array([1.0, 0.0, 0.0])


def segment_orientations(
    q_sensor: ArrayLike, mounting: ArrayLike, heading: ArrayLike | None = None
) -> Array:
    """`q_segment = h ⊗ q_sensor ⊗ m`: q_sensor `(..., 5, 4)` in SEGMENTS order, mounting `(5, 4)`,
    heading `(5, 4)` the turns into the shared navigation frame (`Config.headings`; None: none)."""
    q = q_sensor if heading is None else quat.multiply(heading, q_sensor)
    return quat.multiply(q, mounting)


def _x_axis_in_pelvis(q_pelvis: Array, q_segment: Array) -> Array:
    """A segment's x-axis expressed in frame C: R_pelvisᵀ R_segment[:, 0], `(..., 3)`."""
    x_n = quat.rotate(q_segment, _X)
    return quat.rotate(quat.conjugate(q_pelvis), x_n)


def _x_axes(q: Array) -> Array:
    """First columns of R(q) (the segments' x-axes in the navigation frame), `(..., 3)`."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], axis=-1)


def joint_positions(q_segment: ArrayLike, body: BodyModel) -> Array:
    """Hip, knee and ankle positions in frame C (m), `(..., 6, 3)` in JOINTS order.

    q_segment: `(..., 5, 4)` segment orientations (sensor ⊗ mounting) in SEGMENTS order.
    NaN in a segment makes the joints that depend on it NaN (a missing pelvis: all of them).
    """
    q = np.asarray(q_segment, dtype=float)
    # One matrix per frame for the pelvis and one x-axis per leg segment: cheap for a single live
    # frame as well as for a whole session.
    Rp = quat.as_matrix(q[..., 0, :])  # (..., 3, 3)
    axes = np.einsum("...ji,...sj->...si", Rp, _x_axes(q[..., 1:, :]))  # Rpᵀ x, (..., 4, 3)
    lengths = np.array(
        [[body.thigh_length_m[s]] for s in ("left", "right")]
        + [[body.shank_length_m[s]] for s in ("left", "right")]
    )  # rows in SEGMENTS[1:] order: thigh_left, thigh_right, shank_left, shank_right
    limbs = axes * lengths
    hips = np.array([body.hip_position_m["left"], body.hip_position_m["right"]], dtype=float)
    out = np.empty((*q.shape[:-2], len(JOINTS), 3))
    out[..., 0:2, :] = hips + 0.0 * limbs[..., 0:2, :]  # NaN from the pelvis reaches the hips
    out[..., 2:4, :] = hips + limbs[..., 0:2, :]
    out[..., 4:6, :] = out[..., 2:4, :] + limbs[..., 2:4, :]
    return out


def knee_flexion(q_thigh: ArrayLike, q_shank: ArrayLike) -> Array:
    """Knee flexion (rad): rotation of the shank relative to the thigh about the thigh's y-axis,
    positive when the ankle moves posteriorly, 0 for a straight leg.

    Decomposition R_thighᵀ R_shank = R_y(flexion) R_z(ab/adduction) R_x(rotation) (flexion first);
    the shank's x-axis in the thigh frame is [cos f cos a, sin a, −sin f cos a].
    """
    e = quat.rotate(quat.conjugate(q_thigh), quat.rotate(q_shank, _X))
    return np.arctan2(-e[..., 2], e[..., 0])


def hip_angles(q_pelvis: ArrayLike, q_thigh: ArrayLike, side: str) -> tuple[Array, Array]:
    """Hip flexion and abduction (rad) of one leg, both 0 standing.

    The thigh relative to its standing pose, in pelvis axes, is R_y(−flexion) R_x(a) R_z(rotation)
    (flexion first); the thigh axis in frame C is d = [sin f cos a, sin a, −cos f cos a].
    Flexion is positive when the knee moves anteriorly; abduction positive when the knee moves
    away from the midline (a for the left leg, −a for the right).
    """
    d = _x_axis_in_pelvis(np.asarray(q_pelvis, float), np.asarray(q_thigh, float))
    flexion = np.arctan2(d[..., 0], -d[..., 2])
    a = np.arcsin(np.clip(d[..., 1], -1.0, 1.0))
    return flexion, (a if side == "left" else -a)


#: Ticks per block of a whole session's kinematics: each block's temporaries take a few MB.
BLOCK_TICKS = 1 << 14


def joint_angles(q_segment: ArrayLike) -> dict[str, Array]:
    """Knee flexion and hip flexion/abduction per leg (rad), from `(..., 5, 4)` segment
    orientations. Keys: knee_flexion_<side>, hip_flexion_<side>, hip_abduction_<side>.

    The same angles as `knee_flexion` and `hip_angles`, from one rotation matrix per segment
    (cheap enough for every live frame). A whole session `(N, 5, 4)` goes a block of ticks at a
    time, so its (N, 5, 3, 3) matrices are never all held (78 MB for a 1-hour session).
    """
    q = np.asarray(q_segment, dtype=float)
    if q.ndim == 3 and q.shape[0] > BLOCK_TICKS:
        blocks = [joint_angles(q[a : a + BLOCK_TICKS]) for a in range(0, q.shape[0], BLOCK_TICKS)]
        return {key: np.concatenate([b[key] for b in blocks]) for key in blocks[0]}
    R = quat.as_matrix(q)  # (..., 5, 3, 3)
    x = R[..., :, 0]  # each segment's x-axis in the navigation frame
    out: dict[str, Array] = {}
    for side in ("left", "right"):
        t, sh = _SEG[f"thigh_{side}"], _SEG[f"shank_{side}"]
        e = np.einsum("...ji,...j->...i", R[..., t, :, :], x[..., sh, :])  # shank x in thigh
        d = np.einsum("...ji,...j->...i", R[..., 0, :, :], x[..., t, :])  # thigh x in pelvis
        out[f"knee_flexion_{side}"] = np.arctan2(-e[..., 2], e[..., 0])
        out[f"hip_flexion_{side}"] = np.arctan2(d[..., 0], -d[..., 2])
        a = np.arcsin(np.clip(d[..., 1], -1.0, 1.0))
        out[f"hip_abduction_{side}"] = a if side == "left" else -a
    return out


#: The thigh's standing orientation relative to the pelvis: thigh x down (−z_C), y left, z anterior.
THIGH_STANDING_IN_PELVIS = quat.normalize(np.array([1.0, 0.0, 1.0, 0.0]))  # R_y(90°)


def thigh_from_hip_angles(
    q_pelvis: ArrayLike, flexion: ArrayLike, abduction: ArrayLike, rotation: ArrayLike, side: str
) -> Array:
    """Inverse of `hip_angles` (plus long-axis rotation, rad): the thigh segment orientation."""
    a = np.asarray(abduction, float) * (1.0 if side == "left" else -1.0)
    y, x, z = np.eye(3)[1], np.eye(3)[0], np.eye(3)[2]
    H = quat.multiply(
        quat.multiply(
            quat.from_axis_angle(y, -np.asarray(flexion, float)), quat.from_axis_angle(x, a)
        ),
        quat.from_axis_angle(z, np.asarray(rotation, float)),
    )
    return quat.multiply(quat.multiply(q_pelvis, H), THIGH_STANDING_IN_PELVIS)


def shank_from_knee_angle(q_thigh: ArrayLike, flexion: ArrayLike) -> Array:
    """Inverse of `knee_flexion` for a pure flexion: the shank segment orientation."""
    return quat.multiply(q_thigh, quat.from_axis_angle(np.eye(3)[1], flexion))


# ------------------------------------------------------------------------------------------------
# One live frame, compiled: the same equations as above for a handful of poses (raw, filtered),
# where numpy's per-call overhead would cost more than the arithmetic.
# ------------------------------------------------------------------------------------------------


@njit(cache=True)
def _multiply(
    a0: float, a1: float, a2: float, a3: float, b0: float, b1: float, b2: float, b3: float
) -> tuple[float, float, float, float]:
    return (
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    )


@njit(cache=True)
def _frame_kernel(
    q_sensor: Array, mounting: Array, heading: Array, lengths: Array, hips: Array,
    q_segment: Array, positions: Array, angles: Array,
) -> None:  # fmt: skip
    K = q_sensor.shape[0]
    R = np.empty((5, 3, 3))
    for k in range(K):
        for s in range(5):
            a, b, h = q_sensor[k, s], mounting[s], heading[s]
            w, x, y, z = _multiply(h[0], h[1], h[2], h[3], a[0], a[1], a[2], a[3])
            w, x, y, z = _multiply(w, x, y, z, b[0], b[1], b[2], b[3])  # q_segment = h ⊗ q ⊗ m
            q_segment[k, s, 0], q_segment[k, s, 1], q_segment[k, s, 2], q_segment[k, s, 3] = (
                w,
                x,
                y,
                z,
            )
            R[s, 0, 0], R[s, 0, 1], R[s, 0, 2] = (
                1 - 2 * (y * y + z * z),
                2 * (x * y - w * z),
                2 * (x * z + w * y),
            )
            R[s, 1, 0], R[s, 1, 1], R[s, 1, 2] = (
                2 * (x * y + w * z),
                1 - 2 * (x * x + z * z),
                2 * (y * z - w * x),
            )
            R[s, 2, 0], R[s, 2, 1], R[s, 2, 2] = (
                2 * (x * z - w * y),
                2 * (y * z + w * x),
                1 - 2 * (x * x + y * y),
            )
        for side in range(
            2
        ):  # 0 left, 1 right; SEGMENTS: pelvis, thigh_l, thigh_r, shank_l, shank_r
            t, sh = 1 + side, 3 + side
            d = np.empty(3)  # thigh x in C: R_pᵀ R_t[:, 0]
            e = np.empty(3)  # shank x in C, and in the thigh frame
            ee = np.empty(3)
            for i in range(3):
                d[i] = R[0, 0, i] * R[t, 0, 0] + R[0, 1, i] * R[t, 1, 0] + R[0, 2, i] * R[t, 2, 0]
                e[i] = (
                    R[0, 0, i] * R[sh, 0, 0] + R[0, 1, i] * R[sh, 1, 0] + R[0, 2, i] * R[sh, 2, 0]
                )
                ee[i] = (
                    R[t, 0, i] * R[sh, 0, 0] + R[t, 1, i] * R[sh, 1, 0] + R[t, 2, i] * R[sh, 2, 0]
                )
            nan_p = 0.0 * (d[0] + d[1] + d[2])  # a missing pelvis makes the hips missing too
            for i in range(3):
                positions[k, side, i] = hips[side, i] + nan_p
                positions[k, 2 + side, i] = hips[side, i] + lengths[side] * d[i]
                positions[k, 4 + side, i] = positions[k, 2 + side, i] + lengths[2 + side] * e[i]
            a = math.asin(min(1.0, max(-1.0, d[1]))) if d[1] == d[1] else np.nan
            angles[k, 3 * side + 0] = math.atan2(-ee[2], ee[0])  # knee flexion
            angles[k, 3 * side + 1] = math.atan2(d[0], -d[2])  # hip flexion
            angles[k, 3 * side + 2] = a if side == 0 else -a  # hip abduction


#: Order of `frame_kinematics`' angles.
FRAME_ANGLES = tuple(
    f"{name}_{side}"
    for side in ("left", "right")
    for name in ("knee_flexion", "hip_flexion", "hip_abduction")
)


def frame_kinematics(
    q_sensor: ArrayLike, mounting: ArrayLike, body: BodyModel, heading: ArrayLike | None = None
) -> tuple[Array, Array, Array]:
    """Segment orientations `(K, 5, 4)`, joint positions `(K, 6, 3)` (m, frame C) and angles
    `(K, 6)` (rad, FRAME_ANGLES order) for K sensor poses `(K, 5, 4)`: `segment_orientations`,
    `joint_positions` and `joint_angles` in one compiled call, for the live path."""
    h = np.tile([1.0, 0.0, 0.0, 0.0], (5, 1)) if heading is None else heading
    q = np.ascontiguousarray(q_sensor, dtype=float)
    lengths = np.array(
        [
            body.thigh_length_m["left"],
            body.thigh_length_m["right"],
            body.shank_length_m["left"],
            body.shank_length_m["right"],
        ]
    )
    hips = np.array([body.hip_position_m["left"], body.hip_position_m["right"]], dtype=float)
    K = q.shape[0]
    q_segment, positions, angles = np.empty((K, 5, 4)), np.empty((K, 6, 3)), np.empty((K, 6))
    _frame_kernel(
        q,
        np.ascontiguousarray(mounting, dtype=float),
        np.ascontiguousarray(h, dtype=float),
        lengths,
        hips,
        q_segment,
        positions,
        angles,
    )
    return q_segment, positions, angles
