"""Hamilton quaternions, scalar first `[w, x, y, z]`, vectorised.

Every function takes the quaternion axis as `axis` (default: last) so the filter's fast path can work
on component-first `(4, N)` arrays without copies. NaN propagates (a missing sample stays missing).
`q` rotates the sensor frame b into the navigation frame n: `v_n = q ⊗ v_b ⊗ q*` (docs/conventions.md).

Two representations, one boundary. Everything in legcap holds orientations as these `[w, x, y, z]`
arrays and multiplies them here: the filter, kinematics, alignment, the sources and every file
format (the compiled kernels of qkf.py and kinematics.py spell the same product out on scalars,
since numba cannot call these). scipy's `Rotation` (scalar *last* in its own `as_quat`) is used
only where one of its algorithms is needed, and is entered and left only through `to_rotation` /
`from_rotation`:

* calibration.py: the mean of a pose's orientations, rotations from frame matrices, and a knee's
  bend as a rotation vector;
* formats/dotcsv.py: orientations from the DOT's Euler angles (`Rotation.from_euler`, ZYX);
* importers/qmt.py: the least-squares fit of a constant rotation (`Rotation.align_vectors`),
  rotation vectors between samples and their integration.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from legcap.types import Array

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def multiply(p: ArrayLike, q: ArrayLike, axis: int = -1, out: Array | None = None) -> Array:
    """Hamilton product `p ⊗ q`; shapes broadcast, the quaternion axis is `axis`.

    Written with one scratch array and in-place updates: on long arrays the temporaries of the
    plain expression cost more than the arithmetic.
    """
    pw, px, py, pz = np.moveaxis(np.asarray(p, dtype=float), axis, 0)
    qw, qx, qy, qz = np.moveaxis(np.asarray(q, dtype=float), axis, 0)
    shape = np.broadcast_shapes(pw.shape, qw.shape)
    if out is None and np.prod(shape) < 4096:  # small (a live frame): call overhead dominates
        return np.stack(
            [
                pw * qw - px * qx - py * qy - pz * qz,
                pw * qx + px * qw + py * qz - pz * qy,
                pw * qy - px * qz + py * qw + pz * qx,
                pw * qz + px * qy - py * qx + pz * qw,
            ],
            axis=axis,
        )
    if out is None:
        out = np.empty((4, *shape))
        out = np.moveaxis(out, 0, axis)
    om = np.moveaxis(out, axis, 0)
    ow, ox, oy, oz = (om[i, ...] for i in range(4))  # views, also when 0-d
    t = np.empty(shape)
    # Each row: (first product) then ± the other three, in the order of the textbook formula.
    for o, terms in (
        (ow, ((pw, qw, 1), (px, qx, -1), (py, qy, -1), (pz, qz, -1))),
        (ox, ((pw, qx, 1), (px, qw, 1), (py, qz, 1), (pz, qy, -1))),
        (oy, ((pw, qy, 1), (px, qz, -1), (py, qw, 1), (pz, qx, 1))),
        (oz, ((pw, qz, 1), (px, qy, 1), (py, qx, -1), (pz, qw, 1))),
    ):
        (a0, b0, _), *rest = terms
        np.multiply(a0, b0, out=o)
        for a, b, sign in rest:
            np.multiply(a, b, out=t)
            if sign > 0:
                o += t
            else:
                o -= t
    return out


def conjugate(q: ArrayLike, axis: int = -1) -> Array:
    """`q*` (the inverse of a unit quaternion)."""
    out = np.array(q, dtype=float, copy=True)
    sl = [slice(None)] * out.ndim
    sl[axis] = slice(1, 4)
    out[tuple(sl)] *= -1.0
    return out


def normalize(q: ArrayLike, axis: int = -1) -> Array:
    """`q / |q|` (a zero quaternion gives NaN, never a silent identity)."""
    q = np.asarray(q, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        out: Array = q / np.linalg.norm(q, axis=axis, keepdims=True)
    return out


def rotate(q: ArrayLike, v: ArrayLike) -> Array:
    """Rotate vectors: `q ⊗ [0, v] ⊗ q*`; q `(..., 4)` unit, v `(..., 3)` → `(..., 3)`."""
    out: Array = np.einsum("...ij,...j->...i", as_matrix(q), np.asarray(v, dtype=float))
    return out


def as_matrix(q: ArrayLike) -> Array:
    """Rotation matrix `R(q)` `(..., 3, 3)` mapping b → n for unit `q` `(..., 4)`.

    The paper's `C_n^b` (eq. 9) is the transpose of this.
    """
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    m = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )  # fmt: skip
    return m.reshape(*m.shape[:-1], 3, 3)


def from_axis_angle(axis: ArrayLike, angle_rad: ArrayLike) -> Array:
    """Unit quaternion for a rotation of `angle_rad` about the unit vector `axis` `(..., 3)`."""
    axis = np.asarray(axis, dtype=float)
    half = 0.5 * np.asarray(angle_rad, dtype=float)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def angle_between(p: ArrayLike, q: ArrayLike) -> Array:
    """Rotation angle (rad) taking unit `p` to unit `q`, sign-insensitive (q and −q agree)."""
    d = np.abs(np.sum(np.asarray(p, float) * np.asarray(q, float), axis=-1))
    out: Array = 2.0 * np.arccos(np.clip(d, 0.0, 1.0))
    return out


def to_rotation(q: ArrayLike) -> Rotation:
    """scipy rotation(s) of `(..., 4)` `[w, x, y, z]` (scipy normalises them)."""
    from scipy.spatial.transform import Rotation  # imported on use: scipy is slow to import

    return Rotation.from_quat(np.asarray(q, dtype=float), scalar_first=True)


def from_rotation(r: Rotation, *, nonnegative_w: bool = False) -> Array:
    """`(..., 4)` `[w, x, y, z]` of scipy rotation(s); with `nonnegative_w` the sign is chosen
    with w ≥ 0 (q and −q are the same rotation; the positive one reads more easily)."""
    q: Array = r.as_quat(scalar_first=True)
    return np.where(q[..., :1] < 0, -q, q) if nonnegative_w else q
