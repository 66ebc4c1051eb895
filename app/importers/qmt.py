"""Import qmt's real full-body IMU recording into a legcap session folder.

The source is `full_body_example_data.mat` from github.com/dlaidig/qmt (examples/, MIT licence,
© 2021 Bo Yang): 100 Hz, 100 s, one MATLAB struct per body segment with `quat` `(N, 4)` w,x,y,z,
`gyr` `(N, 3)` rad/s and `acc` `(N, 3)` m/s², and the time `t` `(N,)` s. No ground truth; the
motion is not pedalling.

Its quaternion describes a *segment* frame while its gyroscope measures in the *sensor* frame, so
the two cannot be fed to the filter as they are. Per segment we fit the constant rotation A with
`ω_segment ≈ A·gyr` (ω_segment: the body-frame rate the quaternion sequence implies) and, while
doing so, the sample alignment: in this file the rate over the interval k → k+1 is the gyroscope
sample k+1 (the quaternions were integrated from the sample that ends each interval), whereas
legcap's filter predicts k → k+1 with sample k. The importer writes `A·gyr[k + lag]` beside
`quat[k]`, so that quaternion and gyroscope agree in frame and in timing.

A fit is accepted only when it predicts the *second* half of the recording (it is fitted on the
first): see `GyroFit.fits` and the thresholds below. Otherwise `import_qmt` refuses.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io
from numpy.typing import ArrayLike
from scipy.io.matlab import MatReadError
from scipy.spatial.transform import Rotation

from legcap.config import SEGMENTS, Config, checked_rate
from legcap.errors import UserError
from legcap.formats.session import SensorSamples, write_session
from legcap.quaternion import from_rotation, to_rotation
from legcap.types import Array, BoolArray

SOURCE = "qmt full_body_example_data.mat (MIT, © 2021 Bo Yang)"
SOURCE_URL = (
    "https://github.com/dlaidig/qmt/blob/0fa8d32eb461e14d78e9ddbd569664ea59bcea19/"
    "examples/full_body_example_data.mat"
)

#: legcap segment → the qmt struct it is read from.
SEGMENT_MAP: dict[str, str] = {
    "pelvis": "hip",
    "thigh_left": "upper_leg_left",
    "thigh_right": "upper_leg_right",
    "shank_left": "lower_leg_left",
    "shank_right": "lower_leg_right",
}

# --- Fit settings and acceptance thresholds --------------------------------------------------
# Measured on the real file with the fitted rotation and alignment: validation residual RMS
# 0.012–0.032 of the rate RMS (1.9–4.1 of 61–330 deg/s) and a 0.5 s integration median of
# 0.24–0.86° on the five leg segments, at most 0.036 and 1.77° on all 16 segments. A gyroscope
# paired with another segment's quaternion (all 240 ordered pairs of the 16 segments) leaves
# 0.25–7.5 and 7.0–105°; a randomly drifting rotation (random walk, 0.05 rad per sample) 0.75–1.7
# and 3.8–79°. Each limit sits between the good fits and the wrong pairings (2.3–2.8× above the
# worst good fit, 1.75–2.5× below the best wrong pairing), and both must hold: on the little-moving
# hip one drifting rotation reached an integration median of 3.8° while its residual was 0.83.

#: A sample is informative when its gyroscope and its quaternion rate both exceed this (rad/s,
#: 20 deg/s); slower ones carry mostly noise and the quaternions' 4-decimal rounding.
#: qmt's segment frames are x anterior, y up, z to the right when standing (read off this file's
#: static start: gravity along −y of every segment, hip and knee flexion about z). These mountings
#: turn them into legcap's segment frames (x distal along the limb, y left; pelvis x anterior, z up):
#: legs x = −y_qmt, y = −z_qmt; pelvis x = x_qmt, z = y_qmt.
QMT_MOUNTING: dict[str, tuple[float, float, float, float]] = {
    "pelvis": (0.7071067811865476, -0.7071067811865476, 0.0, 0.0),
    **{
        seg: (0.5, -0.5, 0.5, -0.5)
        for seg in ("thigh_left", "thigh_right", "shank_left", "shank_right")
    },
}

MIN_RATE_RAD_S = float(np.radians(20.0))
#: At least this many informative samples (1 s at 100 Hz) in each half.
MIN_INFORMATIVE_SAMPLES = 100
#: The rate directions must span more than one axis, or the rotation about that axis is not
#: determined: second eigenvalue of mean(û ûᵀ) over the unit gyro directions (0 = one axis,
#: 0.5 = evenly in a plane; 0.02 ≈ 8–11° RMS off one axis). The real leg segments: 0.31–0.40.
MIN_AXIS_SPREAD = 0.02
#: Sample alignments tried: the quaternion rate over k → k+1 against gyr[k + lag].
LAGS: tuple[int, ...] = (-2, -1, 0, 1, 2)
#: After a first least-squares fit, samples with a residual above this many times the median
#: residual (glitches, gyroscope saturation) are dropped and the fit is repeated.
OUTLIER_FACTOR = 5.0
#: The integration check: windows of this length (s), one starting every stride (s).
WINDOW_S = 0.5
WINDOW_STRIDE_S = 0.1
#: Acceptance: validation residual RMS at most this fraction of the validation rate RMS …
MAX_RESIDUAL_FRACTION = 0.1
#: … and median 0.5 s integration error (rotated gyroscope from the quaternion) at most this (°).
MAX_INTEGRATION_MEDIAN_DEG = 4.0


@dataclass(frozen=True)
class GyroFit:
    """The constant rotation from a gyroscope's frame into its quaternion's frame, and its check.

    quaternion: A as unit [w, x, y, z] with ω_from_quat ≈ A·gyr (rotate the gyroscope with it).
    angle_deg: rotation angle of A (°). lag_samples: the quaternion rate over k → k+1 pairs with
    gyr[k + lag]. fit_samples / validation_samples: informative samples in the first (fitting)
    and second (validating) half. axis_spread: see MIN_AXIS_SPREAD.
    residual_deg_s / rate_rms_deg_s: RMS of |ω_from_quat − A·gyr| and of |ω_from_quat| on the
    second half (deg/s). integration_*: 0.5 s windows of the second half started at the quaternion
    and integrated with the (rotated / unrotated, both aligned) gyroscope, angle to the quaternion
    at the window's end (°): median and 90th percentile; motion_median_deg: median rotation of the
    quaternion itself over a window. fits: every acceptance threshold of this module holds.
    """

    quaternion: tuple[float, float, float, float]
    angle_deg: float
    lag_samples: int
    fit_samples: int
    validation_samples: int
    axis_spread: float
    residual_deg_s: float
    rate_rms_deg_s: float
    integration_median_deg: float
    integration_p90_deg: float
    unrotated_integration_median_deg: float
    unrotated_integration_p90_deg: float
    motion_median_deg: float
    fits: bool

    @property
    def residual_fraction(self) -> float:
        """Validation residual RMS / validation rate RMS (NaN without motion)."""
        if not self.rate_rms_deg_s > 0:
            return float("nan")
        return self.residual_deg_s / self.rate_rms_deg_s

    @property
    def rotation(self) -> Rotation:
        return to_rotation(self.quaternion)

    def failures(self) -> list[str]:
        """Each acceptance threshold that does not hold, as a phrase with the numbers."""
        out = []
        n_min = min(self.fit_samples, self.validation_samples)
        if n_min < MIN_INFORMATIVE_SAMPLES:
            out.append(
                f"only {n_min} samples above {np.degrees(MIN_RATE_RAD_S):.0f} deg/s in a half "
                f"(need {MIN_INFORMATIVE_SAMPLES})"
            )
            return out  # the other numbers mean nothing without motion
        if not self.axis_spread >= MIN_AXIS_SPREAD:
            out.append(
                f"the motion turns about a single axis (spread {self.axis_spread:.3f} < "
                f"{MIN_AXIS_SPREAD})"
            )
        if not self.residual_fraction <= MAX_RESIDUAL_FRACTION:
            out.append(
                f"validation residual {self.residual_deg_s:.1f} deg/s = "
                f"{self.residual_fraction:.2f} of the rate RMS {self.rate_rms_deg_s:.1f} deg/s "
                f"(limit {MAX_RESIDUAL_FRACTION})"
            )
        if not self.integration_median_deg <= MAX_INTEGRATION_MEDIAN_DEG:
            out.append(
                f"{WINDOW_S} s integration error median {self.integration_median_deg:.1f}° "
                f"(limit {MAX_INTEGRATION_MEDIAN_DEG}°; motion median "
                f"{self.motion_median_deg:.1f}°)"
            )
        return out

    def summary(self) -> str:
        """One line for progress output."""
        return (
            f"rotation {self.angle_deg:.1f}°, lag {self.lag_samples:+d} samples, residual "
            f"{self.residual_deg_s:.1f} of {self.rate_rms_deg_s:.1f} deg/s, {WINDOW_S} s "
            f"integration median/p90 {self.integration_median_deg:.2f}/"
            f"{self.integration_p90_deg:.2f}° (unrotated {self.unrotated_integration_median_deg:.1f}/"
            f"{self.unrotated_integration_p90_deg:.1f}°)"
        )

    def as_mapping(self) -> dict[str, Any]:
        """Plain YAML types (for session.yaml's `recording`)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple):
                out[f.name] = [round(float(x), 9) for x in v]
            elif isinstance(v, bool | int):
                out[f.name] = v
            else:
                out[f.name] = round(float(v), 4)
        return out


# --- The pieces of the fit ------------------------------------------------------------------


def _body_rate(quat: ArrayLike, rate_hz: float) -> Array:
    """Body-frame angular rate implied by a quaternion sequence: `(N, 4)` → `(N−1, 3)` rad/s.

    Row k is the rotation vector of q_k* ⊗ q_{k+1} times the rate, i.e. the constant rate that
    turns q_k into q_{k+1} in one sample. scipy's rotation vector is sign-insensitive, so a q/−q
    flip between samples changes nothing. Inputs need not be exactly unit (the file keeps four
    decimals).
    """
    r, ok = _rotations(quat)
    w = (r[:-1].inv() * r[1:]).as_rotvec() * rate_hz
    w[~(ok[:-1] & ok[1:])] = np.nan
    return w


def _rotations(quat: ArrayLike) -> tuple[Rotation, BoolArray]:
    """scipy rotations of `(N, 4)` w,x,y,z and which rows were usable; a non-finite or zero
    quaternion (a lost sample) becomes the identity, flagged False."""
    q = np.array(quat, dtype=float)
    norm = np.linalg.norm(q, axis=1)
    ok = np.isfinite(norm) & (norm > 0.5)  # a real sample is unit, up to rounding
    q[~ok] = (1.0, 0.0, 0.0, 0.0)
    return to_rotation(q), ok


def _shift_gyro(gyr: ArrayLike, lag: int, length: int) -> Array:
    """`out[k] = gyr[k + lag]` for k < length, NaN where that index is outside `gyr`."""
    gyr = np.asarray(gyr, dtype=float)
    out = np.full((length, 3), np.nan)
    k = np.arange(length)
    ok = (k + lag >= 0) & (k + lag < gyr.shape[0])
    out[ok] = gyr[k[ok] + lag]
    return out


def integration_errors(
    quat: ArrayLike,
    omega: ArrayLike,
    rate_hz: float,
    *,
    first: int = 0,
    window_s: float = WINDOW_S,
    stride_s: float = WINDOW_STRIDE_S,
) -> tuple[Array, Array]:
    """Integrate ω from the quaternion over windows and compare with the quaternion (°).

    quat `(N, 4)`; omega `(N, 3)` or `(N−1, 3)` rad/s in the quaternion's body frame, row k
    turning q_k into q_{k+1} (legcap's filter convention: q_{k+1} = q_k ⊗ exp(ω_k/rate)). Windows
    start at `first`, every `stride_s`, and last `window_s`; windows touching a non-finite value
    are dropped. Returns (error, motion) `(W,)` in degrees: the angle between the integrated and
    the recorded quaternion at each window's end, and the recorded rotation over the window.
    """
    q = np.asarray(quat, dtype=float)
    w = np.asarray(omega, dtype=float)
    steps = max(1, round(window_s * rate_hz))
    stride = max(1, round(stride_s * rate_hz))
    last = min(q.shape[0] - 1, w.shape[0]) - steps  # the last start with a full window
    starts = np.arange(first, last + 1, stride)
    if starts.size == 0:
        return np.empty(0), np.empty(0)
    rots, q_ok = _rotations(q)
    idx = starts[:, None] + np.arange(steps)[None, :]
    ok = np.isfinite(w[idx]).all(axis=(1, 2)) & q_ok[starts] & q_ok[starts + steps]
    starts = starts[ok]
    if starts.size == 0:
        return np.empty(0), np.empty(0)
    # One step for all windows at once: the loop runs over the window's samples only.
    start_rot = rots[starts]
    cur = start_rot
    for j in range(steps):
        cur = cur * Rotation.from_rotvec(w[starts + j] / rate_hz)
    end_rot = rots[starts + steps]
    error = np.degrees((cur.inv() * end_rot).magnitude())
    motion = np.degrees((start_rot.inv() * end_rot).magnitude())
    return error, motion


def _align(a: Array, b: Array) -> Rotation:
    """Least-squares rotation with a ≈ R·b `(M, 3)`, repeated once without gross outliers."""
    rot, _ = Rotation.align_vectors(a, b)
    res = np.linalg.norm(a - rot.apply(b), axis=1)
    keep = res <= OUTLIER_FACTOR * np.median(res)
    if MIN_INFORMATIVE_SAMPLES <= keep.sum() < keep.size:
        rot, _ = Rotation.align_vectors(a[keep], b[keep])
    return rot


def _axis_spread(v: Array) -> float:
    """Second-largest eigenvalue of mean(û ûᵀ) over the unit directions of `v` `(M, 3)`."""
    if v.shape[0] == 0:
        return 0.0
    u = v / np.linalg.norm(v, axis=1, keepdims=True)
    return float(np.linalg.eigvalsh(u.T @ u / u.shape[0])[1])


def _rms_norm(v: Array) -> float:
    return float(np.degrees(np.sqrt(np.mean(np.sum(v * v, axis=1))))) if v.size else float("nan")


def estimate_gyro_rotation(quat: ArrayLike, gyr: ArrayLike, rate_hz: float) -> GyroFit:
    """Fit the constant rotation A (and sample alignment) with ω_from_quat ≈ A·gyr.

    quat `(N, 4)` w,x,y,z (segment → earth), gyr `(N, 3)` rad/s (sensor frame), rate_hz the
    sample rate. The rotation is fitted (scipy's `Rotation.align_vectors`, a least-squares fit of
    the rate vectors, repeated without gross outliers) on the informative samples of the first half
    and checked on the second half; the lag is chosen by the first half's residual. Non-finite
    samples (and zero quaternions) are left out.
    """
    q = np.asarray(quat, dtype=float)
    g = np.asarray(gyr, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4 or g.shape != (q.shape[0], 3):
        raise ValueError(
            f"estimate_gyro_rotation: quat (N, 4) and gyr (N, 3), got {q.shape}, {g.shape}"
        )
    if q.shape[0] < 4:
        raise ValueError("estimate_gyro_rotation: need at least four samples")
    wq = _body_rate(q, rate_hz)  # (N-1, 3)
    n = wq.shape[0]
    half = n // 2
    in_fit = np.arange(n) < half

    best: tuple[float, int, Rotation, Array, Array] | None = None
    for lag in LAGS:
        gs = _shift_gyro(g, lag, n)
        finite = np.isfinite(wq).all(axis=1) & np.isfinite(gs).all(axis=1)
        moving = np.zeros(n, bool)
        moving[finite] = (np.linalg.norm(wq[finite], axis=1) > MIN_RATE_RAD_S) & (
            np.linalg.norm(gs[finite], axis=1) > MIN_RATE_RAD_S
        )
        sel = moving & in_fit
        if sel.sum() < 3:
            continue
        rot = _align(wq[sel], gs[sel])
        rms = _rms_norm(wq[sel] - rot.apply(gs[sel]))
        if best is None or rms < best[0]:
            best = (rms, lag, rot, gs, moving)

    if best is None:  # no motion at all: nothing to fit
        nan = float("nan")
        return GyroFit((1.0, 0.0, 0.0, 0.0), nan, 0, 0, 0, 0.0, nan, nan, nan, nan, nan, nan, nan,
                       fits=False)  # fmt: skip
    _, lag, rot, gs, moving = best
    fit_sel = moving & in_fit
    val = ~in_fit & np.isfinite(wq).all(axis=1) & np.isfinite(gs).all(axis=1)
    rotated = np.full_like(gs, np.nan)
    ok = np.isfinite(gs).all(axis=1)
    rotated[ok] = rot.apply(gs[ok])

    err, motion = integration_errors(q, rotated, rate_hz, first=half)
    err0, _ = integration_errors(q, gs, rate_hz, first=half)

    def pct(x: Array, p: float) -> float:
        return float(np.percentile(x, p)) if x.size else float("nan")

    quat_a = from_rotation(rot, nonnegative_w=True)
    fit = GyroFit(
        quaternion=(float(quat_a[0]), float(quat_a[1]), float(quat_a[2]), float(quat_a[3])),
        angle_deg=float(np.degrees(rot.magnitude())),
        lag_samples=int(lag),
        fit_samples=int(fit_sel.sum()),
        validation_samples=int((moving & ~in_fit).sum()),
        axis_spread=_axis_spread(gs[fit_sel]),
        residual_deg_s=_rms_norm(wq[val] - rotated[val]),
        rate_rms_deg_s=_rms_norm(wq[val]),
        integration_median_deg=pct(err, 50),
        integration_p90_deg=pct(err, 90),
        unrotated_integration_median_deg=pct(err0, 50),
        unrotated_integration_p90_deg=pct(err0, 90),
        motion_median_deg=pct(motion, 50),
        fits=False,
    )
    return dataclasses.replace(fit, fits=not fit.failures())


# --- Reading the file and writing the session ------------------------------------------------


def load_qmt(mat_path: Path) -> tuple[Array, dict[str, tuple[Array, Array]]]:
    """Read the .mat: t `(N,)` s and {qmt segment: (quat `(N, 4)`, gyr `(N, 3)` rad/s)}.

    Every struct with `quat` and `gyr` fields is returned; problems are `UserError`s naming the
    file and the variable.
    """
    mat_path = Path(mat_path)
    try:
        data = scipy.io.loadmat(mat_path, squeeze_me=True, struct_as_record=False)
    except FileNotFoundError:
        raise UserError(f"{mat_path}: file not found") from None
    except (OSError, ValueError, TypeError, NotImplementedError, MatReadError) as exc:
        raise UserError(f"{mat_path}: not a readable MATLAB file ({exc})") from None
    t = np.asarray(data.get("t", np.empty(0)), dtype=float).reshape(-1)
    if t.size < 4:
        raise UserError(f"{mat_path}: t: expected the sample times (s), a vector of 4 or more")
    segments: dict[str, tuple[Array, Array]] = {}
    for name, value in data.items():
        if name.startswith("__") or not hasattr(value, "_fieldnames"):
            continue
        if "quat" not in value._fieldnames or "gyr" not in value._fieldnames:
            continue
        q = np.asarray(value.quat, dtype=float)
        g = np.asarray(value.gyr, dtype=float)
        if q.shape != (t.size, 4) or g.shape != (t.size, 3):
            raise UserError(
                f"{mat_path}: {name}: expected quat ({t.size}, 4) and gyr ({t.size}, 3) like t, "
                f"got {q.shape} and {g.shape}"
            )
        segments[name] = (q, g)
    return t, segments


def _rate_hz(t: Array, mat_path: Path) -> float:
    dt = np.diff(t)
    step = float(np.median(dt))
    if not step > 0 or np.max(np.abs(dt - step)) > 0.01 * step:
        raise UserError(
            f"{mat_path}: t: expected evenly spaced sample times, found steps from "
            f"{dt.min():.6g} to {dt.max():.6g} s"
        )
    return 1.0 / step


def import_qmt(
    mat_path: Path,
    out_dir: Path,
    *,
    segments_only_legs: bool = True,
    progress: Callable[[str], None] | None = None,
    subject: dict[str, str] | None = None,
) -> tuple[Path, dict[str, GyroFit]]:
    """Write qmt's full-body recording as a legcap session folder at `out_dir` (must not exist).

    The five leg segments (SEGMENT_MAP) are fitted with `estimate_gyro_rotation`; if any does not
    fit, a `UserError` names it with the numbers and nothing is written. Each written sample k
    holds quat[k] (normalised) and A·gyr[k + lag] (rad/s, segment frame) at round(t[k]·1e6) µs;
    samples whose aligned gyroscope falls outside the recording are dropped at the ends. The fits
    are stored in session.yaml under `recording.gyro_rotation`. With `segments_only_legs=False`
    the file's other segments are fitted and reported too (returned under their qmt names and
    stored under `recording.other_segments`); the session still holds the five leg segments.
    Returns the session path and {segment: fit}.
    """
    mat_path, out_dir = Path(mat_path), Path(out_dir)
    say = progress or (lambda _line: None)
    t, raw = load_qmt(mat_path)
    rate = _rate_hz(t, mat_path)
    absent = [f"{name} (for {seg})" for seg, name in SEGMENT_MAP.items() if name not in raw]
    if absent:
        raise UserError(f"{mat_path}: no struct with quat and gyr for {', '.join(absent)}")
    say(f"{mat_path.name}: {t.size} samples at {rate:g} Hz ({t.size / rate:.1f} s)")

    fits: dict[str, GyroFit] = {}
    for seg in SEGMENTS:
        name = SEGMENT_MAP[seg]
        fits[seg] = estimate_gyro_rotation(*raw[name], rate)
        say(f"{seg} ← {name}: {fits[seg].summary()}")
    others: dict[str, GyroFit] = {}
    if not segments_only_legs:
        for name in sorted(set(raw) - set(SEGMENT_MAP.values())):
            others[name] = estimate_gyro_rotation(*raw[name], rate)
            say(f"({name}, not written): {others[name].summary()}")
    bad = [
        f"{seg} ({SEGMENT_MAP[seg]}): {', '.join(fits[seg].failures())}"
        for seg in SEGMENTS
        if not fits[seg].fits
    ]
    if bad:
        raise UserError(
            f"{mat_path}: no constant rotation relates gyroscope and quaternion for "
            + "; ".join(bad)
        )

    lags = [fits[s].lag_samples for s in SEGMENTS]
    lo, hi = max(0, -min(lags)), t.size - max(0, max(lags))  # keep k with every k+lag inside
    k = np.arange(lo, hi)
    time_us = np.round(t[k] * 1e6).astype(np.int64)
    sensors = {}
    for seg in SEGMENTS:
        q, g = raw[SEGMENT_MAP[seg]]
        fit = fits[seg]
        with np.errstate(invalid="ignore", divide="ignore"):  # a lost sample stays NaN
            qk = q[k] / np.linalg.norm(q[k], axis=1, keepdims=True)
        sensors[seg] = SensorSamples(
            time_us=time_us, quat=qk, gyr_rad_s=fit.rotation.apply(g[k + fit.lag_samples])
        )
    recording: dict[str, Any] = {
        "source": SOURCE,
        "source_url": SOURCE_URL,
        "licence": "MIT",
        "note": (
            "the five lower-body segments of a real 16-IMU full-body recording; no reference "
            "truth; not pedalling. quat is the qmt segment orientation; gyr was rotated into that frame "
            "(gyr_session[k] = A·gyr_qmt[k + lag_samples])."
        ),
        "segments_from": dict(SEGMENT_MAP),
        "samples_dropped_at_ends": int(t.size - k.size),
        "gyro_rotation": {seg: fits[seg].as_mapping() for seg in SEGMENTS},
    }
    if others:
        recording["other_segments"] = {name: f.as_mapping() for name, f in others.items()}
    base = Config()
    sensors_cfg = {
        seg: dataclasses.replace(
            base.sensors[seg], device_tag=SEGMENT_MAP[seg], mounting=QMT_MOUNTING[seg]
        )
        for seg in SEGMENTS
    }
    rate = checked_rate(round(rate, 6), "the qmt recording", "sampling rate")
    config = dataclasses.replace(base, rate_hz=rate, sensors=sensors_cfg)
    if subject:
        recording["subject"] = dict(subject)  # who it is of (id, affected_side)
    path = write_session(out_dir, config, sensors, recording=recording)
    say(f"wrote {path} ({k.size} samples per segment)")
    return path, {**fits, **others}
