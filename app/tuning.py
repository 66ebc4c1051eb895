"""Tune G and R from a session, without truth (pure numerics).

Units: g and r are the isotropic per-tick variances of the quaternion components (`G = g·I`,
`R = r·I`, docs/conventions.md). Only g/r changes the estimate; r sets the innovations' scale.

**The filter's own model and its likelihood.** The filter assumes a random-walk orientation
(variance g per tick) seen through white measurement noise (variance r). Its innovation
ν = Z − Q⁻ is then Gaussian and white with covariance S = (p⁻ + r)·I (4 components), and

    ℓ(g, r) = −½ Σ_updates [4 ln(2π s) + |ν|² / s].

Maximising ℓ (Nelder–Mead over log10 g, log10 r) is consistent and efficient when that model holds.

**When it does not.** Real and realistically simulated orientation noise is correlated in time
(the DOT's own fusion filter; the simulator's τ ≈ 0.3 s Gauss–Markov part) and the gyroscope has
a bias. Correlated noise is predictable from the last measurement, so the likelihood reads it as
motion and trusts the measurements far too much (g/r ≈ 0.04 where ≈ 5e−4 is best in simulation).
Updating only every k-th tick and rescaling (r = k·r_k) does not cure it either: the
maximum-likelihood filter's innovations are already nearly white at lags 1 and 2 (ρ ≈ 0.01), so
whiteness cannot choose k, and for k ≥ 16 the rescaled g/r stayed near 3e−4 whatever the session,
while the best g/r varies between sessions from 1e−4 to 1.5e−3. So `tune` works in two steps.

1. *Is the measurement noise white?* The gyroscope alone gives each sensor a track Γ (integrated
   with the mean of consecutive rates, more accurately than the filter's prediction). Measured
   against it, u_t = Z_t ⊗ Γ_t⁻¹ would be constant without errors, and its variogram
   V(L) = E|u_{t+L} ⊖ u_t|² (squared chordal angle, rad²) over L up to 3 s has the form

       V(L) = a + b·(1 − e^(−L/τ)) + c·L + d·L²

   (white noise a, correlated noise b with time constant τ, gyroscope and heading random walks c,
   gyroscope bias d), fitted by weighted non-negative least squares over a grid of τ. The noise is
   taken as white, and the likelihood above is maximised unchanged, unless b is at least 5 % of
   a + b with τ of one tick or more. Otherwise its autocorrelation has fallen to 0.1 % after the
   horizon H = τ·ln(b / (0.001·(a + b))) (1.5–2 s in the simulator).

2. *Correlated noise: minimise the predicted error of what the kinematics uses.* Joint positions
   depend only on each segment's long axis (its x axis: the first column of C_k^C) in the pelvis
   frame (eqs. 12–13). The filtered axis at t is compared with the axis that the measurements L
   ticks later, carried back to t by the gyroscope track, give: C(L) = mean |x̂_t − x_ref|². For
   L ≥ H the reference's noise is independent of the filter's error, so C(L) is the filter's
   mean squared axis error plus terms of the reference alone, except one: a gyroscope bias b_ω
   shifts the filter's estimate (by ≈ b_ω·T/k) and the carried-back reference (by b_ω·L·T) in the
   same direction, a cross term linear in L. Extrapolating to L = 0 from L = H and 2H removes it:
   J = 2·C(H) − C(2H) (what remains of the bias is quadratic in L and does not depend on g/r).
   g/r minimises J (a coarse grid, then a bounded Brent search on log10 g/r); r is then the
   maximum of ℓ at that ratio (closed form: the innovations scale with r, ν does not), g = r·(g/r).
   Without a pelvis sensor each sensor's axis in the navigation frame is used instead.

The segment axes come from `mountings` (q_segment = q_sensor ⊗ m, docs/conventions.md); by default the
paper's assumption, identity: the sensor's own x axis. In the realistic simulator (28 sessions:
seeds, 60 s and 120 s) the tuned filter's joint-position RMSE was at most 5 % above the best g/r
of a fine grid (the likelihood alone: 23–69 % above); in the white-noise mode the likelihood path
is kept. Limits: correlated noise below 5 % of the variance is treated as white even when, being
slow, it dominates the low frequencies; correlation times beyond 0.5 s are taken as 0.5 s.

True values for the check: a unit quaternion perturbed by a small rotation of white per-axis
variance σ² (rad²) moves each of its 4 components by (3/16)σ² on average (the perturbation
½ q ⊗ [0, δθ] lies in the 3-D tangent space: trace (σ²/4)·3, spread over 4 components). So white
orientation noise σ_θ gives r = 3σ_θ²/16, and white gyroscope noise σ_ω (rad/s) over a tick T gives
g = 3(σ_ω T)²/16 (`white_noise_truth`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import minimize, minimize_scalar, nnls

from legcap import quaternion as quat
from legcap.alignment import AlignedStreams
from legcap.compiled import njit
from legcap.kinematics import BLOCK_TICKS
from legcap.qkf import FilterResult, FilterSettings, accepted_samples, run_batch, steady_gain
from legcap.types import Array, BoolArray, IntArray

#: The search range (per-tick variances), the same as the dashboard's sliders.
LOG10_G_RANGE = (-10.0, -2.0)
LOG10_R_RANGE = (-8.0, -1.0)

#: Search range of log10 g/r for the prediction criterion (steady gain ≈ 3e−4 … 0.99).
LOG10_RATIO_RANGE = (-7.0, 2.0)

#: The variogram window (s) and the longest correlation time it resolves (s): a longer one cannot
#: be told from the linear (random-walk) term within the window.
VARIOGRAM_WINDOW_S = 3.0
MAX_CORRELATION_TIME_S = 0.5

#: Correlated noise below this fraction of the measurement noise is treated as white.
MIN_CORRELATED_FRACTION = 0.05

#: The horizon is where the correlated noise's autocorrelation has fallen to this.
RESIDUAL_CORRELATION = 1e-3

#: Steady gains at or above this mean "do not filter" (the output is within ~1 tick of the samples);
#: at or below the other, the filter runs on the gyroscope alone for many seconds.
NO_FILTERING_GAIN = 0.5
GYRO_ONLY_GAIN = 0.005

#: The reference sensor of the kinematics (frame C).
REFERENCE_SEGMENT = "pelvis"


@dataclass(frozen=True)
class TuneResult:
    """The tuned g and r, ℓ there and at the start, the cost of the search, and how it was chosen.

    criterion: "likelihood" (white measurement noise: maximum of ℓ) or "prediction" (correlated
    noise: g/r minimising the extrapolated prediction error J of the segment axes, module doc).
    correlated_fraction, correlation_time_s: the correlated share b/(a + b) of the measurement
    noise and its time constant τ from the variogram fit (τ is 0 when no correlated part was found).
    horizon_s: the prediction horizon H (0 for the likelihood).
    """

    g: float
    r: float
    log_likelihood: float
    start_log_likelihood: float
    evaluations: int
    updates: int
    criterion: str = "likelihood"
    correlated_fraction: float = 0.0
    correlation_time_s: float = 0.0
    horizon_s: float = 0.0

    def to_json(self) -> dict[str, Any]:
        """`legcap tune --json`: every field, g and r named G and R."""
        fields = asdict(self)
        return {"G": fields.pop("g"), "R": fields.pop("r")} | fields

    def summary(self, tuned_noise: str, rate_hz: float = 60.0) -> str:
        """How G and R were chosen, the tuned noise (`tuned_noise`: G = g, R = r in the caller's
        words), ℓ at the start → at the end, and a note in words a user can act on when a value
        is at the search range's edge or the gain says "do not filter" / "gyroscope only"."""
        if self.criterion == "likelihood":
            lines = [
                "the measurement noise looks white: G and R maximise the innovation likelihood"
            ]
        else:
            lines = [
                f"the measurement noise is correlated ({100 * self.correlated_fraction:.0f} % of "
                f"it, time constant {self.correlation_time_s:.2f} s): G/R minimises the segment "
                f"axes' error predicted {self.horizon_s:.1f} s ahead, R maximises the likelihood "
                "there"
            ]
        lines.append(f"tuned: {tuned_noise}")
        lines.append(
            f"innovation log-likelihood {self.start_log_likelihood:.1f} → {self.log_likelihood:.1f}"
        )
        edges = [
            f"{name} is at the edge of the search range (1e{lo:g}–1e{hi:g})"
            for name, value, (lo, hi) in (
                ("G", self.g, LOG10_G_RANGE),
                ("R", self.r, LOG10_R_RANGE),
            )
            if min(abs(math.log10(value) - lo), abs(math.log10(value) - hi)) < 0.05
        ]
        k = steady_gain(self.g / self.r, T_s=1.0 / rate_hz)
        if edges or not GYRO_ONLY_GAIN < k < NO_FILTERING_GAIN:
            lines.append(f"note: {''.join(e + '; ' for e in edges)}{self.advice(rate_hz)}")
        return "\n".join(lines)

    def advice(self, rate_hz: float = 60.0) -> str:
        """What the tuned ratio g/r means for the user, in words they can act on."""
        k = steady_gain(self.g / self.r, T_s=1.0 / rate_hz)
        tau = 1.0 / (rate_hz * k)
        if k >= NO_FILTERING_GAIN:
            return (
                f"the measurements are cleaner than the filter's model: filtering would only add "
                f"lag (steady gain k ≈ {k:.2f}, the output follows each sample); use these values "
                "or any larger G/R, and compare with the raw error (`legcap evaluate`)"
            )
        if k <= GYRO_ONLY_GAIN:
            return (
                f"the measurements are far noisier than the gyroscope's prediction: the filter "
                f"follows the gyroscope and corrects over ≈ {tau:.0f} s; check that the session "
                "has its gyroscope data, or cap the time constant with a larger G"
            )
        return (
            f"only G/R shapes the estimate (steady gain k ≈ {k:.3f}, time constant "
            f"≈ {tau:.2f} s), so the edge itself does no harm"
        )


@dataclass(frozen=True)
class NoiseCorrelation:
    """The variogram fit of step 1: V(L) = a + b(1 − e^(−L/τ)) + c·L + d·L² (rad², L in ticks)."""

    white: float  # a
    correlated: float  # b
    tau_ticks: float
    random_walk: float  # c, per tick
    drift: float  # d, per tick²

    @property
    def correlated_fraction(self) -> float:
        total = self.white + self.correlated
        return self.correlated / total if total > 0 else 0.0

    @property
    def is_white(self) -> bool:
        return self.correlated_fraction < MIN_CORRELATED_FRACTION

    def horizon_ticks(self) -> int:
        """Lag after which the correlated part's autocorrelation is below RESIDUAL_CORRELATION."""
        if self.is_white:
            return 1
        lag = self.tau_ticks * math.log(self.correlated_fraction / RESIDUAL_CORRELATION)
        return max(1, math.ceil(lag))


def innovation_log_likelihood(
    aligned: AlignedStreams, g: float, r: float, max_gap_s: float = 0.5
) -> tuple[float, int]:
    """(ℓ(g, r), number of updates) of the isotropic filter over a session."""
    res = run_batch(
        aligned.Z,
        aligned.omega,
        aligned.valid,
        aligned.T,
        FilterSettings(G=g, R=r, max_gap_s=max_gap_s),
    )
    total, updates = _sum_over_updates(res, lambda nu2, s: 4.0 * np.log(2.0 * np.pi * s) + nu2 / s)
    return -0.5 * total, updates


def _blocks(n_ticks: int) -> list[slice]:
    """Blocks of BLOCK_TICKS ticks: the stages below work a block at a time, so their
    temporaries take a few MB, not several whole-session `(N, n, 4)` arrays."""
    return [slice(a, min(a + BLOCK_TICKS, n_ticks)) for a in range(0, n_ticks, BLOCK_TICKS)]


def _sum_over_updates(
    res: FilterResult, term: Callable[[Array, Array], Array]
) -> tuple[float, int]:
    """(Σ term(|ν|², s), number of updates) over the fused samples of `res` (isotropic: S is
    `(N, n)` scalars s)."""
    _K, nu, S = res.diagnostics()
    total, updates = 0.0, 0
    for b in _blocks(S.shape[0]):
        ok = res.updated[b] & np.isfinite(S[b])
        s = S[b][ok]
        total += float(np.sum(term(np.sum(nu[b][ok] ** 2, axis=-1), s)))
        updates += int(s.size)
    return total, updates


def tune(
    aligned: AlignedStreams,
    g0: float = 1e-6,
    r0: float = 4e-4,
    max_gap_s: float = 0.5,
    *,
    mountings: ArrayLike | None = None,
    progress: Callable[[str], None] | None = None,
) -> TuneResult:
    """Isotropic g and r for one session (all sensors share them); see the module docstring.

    g0, r0: the start of the likelihood search (and of `start_log_likelihood`); max_gap_s: the
    filter's restart limit; mountings: `(n, 4)` sensor → segment quaternions in `aligned.segments`
    order (default identity: the segment axis is the sensor's x axis); progress: receives a line
    at each stage (a few in all).
    """
    say = progress or (lambda _msg: None)
    start, _ = innovation_log_likelihood(aligned, *_clip_noise(g0, r0), max_gap_s)
    tracks = _GyroTracks(aligned, max_gap_s)
    noise = tracks.noise_correlation()
    if noise.is_white:
        del tracks  # the likelihood path does not use them
        say("white measurement noise: maximum-likelihood search over g and r")
        return _maximum_likelihood(aligned, g0, r0, max_gap_s, start, noise)
    horizon = max(1, min(noise.horizon_ticks(), aligned.n_ticks // 8))
    say(f"correlated measurement noise: searching g/r by the {horizon}-tick axis prediction")
    criterion = _AxisPrediction(tracks, horizon, _segment_axes(aligned, mountings))
    tracks.drop_measurements()
    ratio, evaluations = criterion.minimise()
    del criterion, tracks  # their whole-session arrays, before the last two filter runs
    say(f"g/r found after {evaluations} filter runs; scaling g and r")
    g, r, ll, updates = _scale_at_ratio(aligned, ratio, max_gap_s)
    return TuneResult(
        g, r, ll, start, evaluations + 3, updates, "prediction",
        noise.correlated_fraction, noise.tau_ticks * aligned.period_s, horizon * aligned.period_s,
    )  # fmt: skip


def white_noise_truth(
    orientation_noise_rad: float, gyro_noise_rad_s: float, rate_hz: float
) -> tuple[float, float]:
    """(g, r) that white orientation noise σ_θ (rad, per axis) and white gyroscope noise σ_ω
    (rad/s, per axis) amount to for this filter at `rate_hz` (module docstring)."""
    T = 1.0 / rate_hz
    return 3.0 * (gyro_noise_rad_s * T) ** 2 / 16.0, 3.0 * orientation_noise_rad**2 / 16.0


# ------------------------------------------------------------------------------------------------
# The likelihood path (white measurement noise)
# ------------------------------------------------------------------------------------------------


def _clip_noise(g: float, r: float) -> tuple[float, float]:
    lg = float(np.clip(math.log10(g), *LOG10_G_RANGE))
    lr = float(np.clip(math.log10(r), *LOG10_R_RANGE))
    return 10.0**lg, 10.0**lr


def _clip_keeping_ratio(ratio: float, r: float) -> tuple[float, float]:
    """(g, r) = (ratio·r, r) moved into the search range, keeping g/r (which sets the estimate)
    unless the two ranges cannot both hold."""
    lq = math.log10(ratio)
    lr = float(np.clip(math.log10(r), *LOG10_R_RANGE))
    lr = float(np.clip(lr, LOG10_G_RANGE[0] - lq, LOG10_G_RANGE[1] - lq))  # g in its range
    lr = float(np.clip(lr, *LOG10_R_RANGE))
    return 10.0 ** float(np.clip(lq + lr, *LOG10_G_RANGE)), 10.0**lr


def _maximum_likelihood(
    aligned: AlignedStreams,
    g0: float,
    r0: float,
    max_gap_s: float,
    start: float,
    noise: NoiseCorrelation,
) -> TuneResult:
    lo = np.array([LOG10_G_RANGE[0], LOG10_R_RANGE[0]])
    hi = np.array([LOG10_G_RANGE[1], LOG10_R_RANGE[1]])

    def cost(x: Array) -> float:
        x = np.clip(x, lo, hi)
        return -innovation_log_likelihood(aligned, 10.0 ** x[0], 10.0 ** x[1], max_gap_s)[0]

    x0 = np.clip([math.log10(g0), math.log10(r0)], lo, hi)
    simplex = x0 + np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])  # a decade in each direction
    found = minimize(
        cost, x0, method="Nelder-Mead",
        options={"xatol": 0.01, "fatol": 0.1, "initial_simplex": simplex},
    )  # fmt: skip
    x = np.clip(found.x, lo, hi)
    best, updates = innovation_log_likelihood(aligned, 10.0 ** x[0], 10.0 ** x[1], max_gap_s)
    return TuneResult(
        10.0 ** x[0], 10.0 ** x[1], best, start, int(found.nfev) + 2, updates, "likelihood",
        noise.correlated_fraction, noise.tau_ticks * aligned.period_s,
    )  # fmt: skip


def _scale_at_ratio(
    aligned: AlignedStreams, ratio: float, max_gap_s: float
) -> tuple[float, float, float, int]:
    """(g, r, ℓ, updates) with r maximising ℓ at a fixed g/r, within the search range.

    At a fixed ratio the filter's Q and ν do not depend on r and S = r·s̃, so
    ℓ = −½ Σ [4 ln(2π r s̃) + |ν|²/(r s̃)] peaks at r = Σ(|ν|²/s̃) / (4·updates).
    """
    res = run_batch(
        aligned.Z, aligned.omega, aligned.valid, aligned.T,
        FilterSettings(G=ratio, R=1.0, max_gap_s=max_gap_s),
    )  # fmt: skip
    total, updates = _sum_over_updates(res, lambda nu2, s: nu2 / s)
    del res  # before the next filter run
    g, r = _clip_keeping_ratio(ratio, total / (4.0 * updates))
    ll, updates = innovation_log_likelihood(aligned, g, r, max_gap_s)
    return g, r, ll, updates


# ------------------------------------------------------------------------------------------------
# Step 1: the gyroscope tracks and the measurement noise's correlation
# ------------------------------------------------------------------------------------------------


@njit(cache=True)
def _integrate_gyro(
    W: Array, ok: BoolArray, T: Array, max_gap: float, out_track: Array, out_piece: IntArray
) -> None:
    """Each sensor's orientation from its gyroscope alone, restarted (at identity) where the filter
    restarts. A step uses the mean of the rates at its two ends when both samples are accepted
    (the filter's own prediction uses the older one: half a tick of lag, which would otherwise
    appear as an error of the reference), else the last accepted rate, as the filter does.
    out_piece numbers the stretches between restarts (−1 before the first sample)."""
    N, n = ok.shape
    g = np.empty(4)
    for j in range(n):
        w0 = w1 = w2 = 0.0
        g[0], g[1], g[2], g[3] = 1.0, 0.0, 0.0, 0.0
        since = np.inf
        piece = -1
        for t in range(N):
            w = W[t, j]
            finite = math.isfinite(w[0]) and math.isfinite(w[1]) and math.isfinite(w[2])
            elapsed = since + T[t, j]
            if ok[t, j] and not elapsed <= max_gap:
                piece += 1
                g[0], g[1], g[2], g[3] = 1.0, 0.0, 0.0, 0.0
                if finite:
                    w0, w1, w2 = w[0], w[1], w[2]
                else:
                    w0 = w1 = w2 = 0.0
                since = 0.0
            else:
                v0, v1, v2 = w0, w1, w2
                if ok[t, j] and finite:
                    v0, v1, v2 = 0.5 * (w0 + w[0]), 0.5 * (w1 + w[1]), 0.5 * (w2 + w[2])
                hx, hy, hz = 0.5 * T[t, j] * v0, 0.5 * T[t, j] * v1, 0.5 * T[t, j] * v2
                a, b, c, d = g[0], g[1], g[2], g[3]
                g[0] = a - b * hx - c * hy - d * hz
                g[1] = b + a * hx + c * hz - d * hy
                g[2] = c - b * hz + a * hy + d * hx
                g[3] = d + b * hy - c * hx + a * hz
                norm = math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2] + g[3] * g[3])
                for i in range(4):
                    g[i] /= norm
                if ok[t, j]:
                    if finite:
                        w0, w1, w2 = w[0], w[1], w[2]
                    since = 0.0
                else:
                    since = elapsed
            for i in range(4):
                out_track[t, j, i] = g[i]
            out_piece[t, j] = piece


class _GyroTracks:
    """The gyroscope tracks Γ of a session and the measurements relative to them, u = Z ⊗ Γ⁻¹."""

    def __init__(self, aligned: AlignedStreams, max_gap_s: float) -> None:
        self.aligned = aligned
        self.max_gap_s = max_gap_s
        ok = accepted_samples(aligned.Z, aligned.valid, FilterSettings().max_norm_error)
        N, n = ok.shape
        T = np.ascontiguousarray(np.broadcast_to(np.asarray(aligned.T, dtype=float), (N, n)))
        track, self.piece = np.empty((N, n, 4)), np.empty((N, n), np.int64)
        gap = max_gap_s + 1e-9  # the filter's slack (legcap.qkf)
        _integrate_gyro(
            np.ascontiguousarray(aligned.omega, dtype=float), ok, T, gap, track, self.piece
        )
        self.track = track
        self.u = np.empty_like(track)
        for b in _blocks(N):
            keep = ok[b, :, None]
            z = np.where(keep, quat.normalize(np.where(keep, aligned.Z[b], 1.0)), np.nan)
            quat.multiply(z, quat.conjugate(track[b]), out=self.u[b])

    def drop_measurements(self) -> None:
        """Free u once the variogram and the axis prediction's references are made."""
        self.u = np.empty((0, *self.u.shape[1:]))

    def variogram(self, lags: IntArray) -> Array:
        """V(L): mean squared chordal angle 4(1 − (u_t·u_{t+L})²) ≈ θ² (rad²) within pieces."""
        u, piece = self.u, self.piece
        out = np.empty(lags.size)
        for i, L in enumerate(lags):
            total, count = 0.0, 0
            for b in _blocks(max(u.shape[0] - L, 0)):
                later = slice(b.start + L, b.stop + L)
                d = np.abs(np.sum(u[b] * u[later], axis=-1))
                ok = np.isfinite(d) & (piece[b] == piece[later])
                total += float(np.sum(4.0 * (1.0 - np.minimum(d[ok], 1.0) ** 2)))
                count += int(ok.sum())
            out[i] = total / count if count else np.nan
        return out

    def noise_correlation(self) -> NoiseCorrelation:
        """Fit V(L) = a + b(1 − e^(−L/τ)) + c·L + d·L² over L = 1 tick … VARIOGRAM_WINDOW_S.

        Non-negative least squares for a, b, c, d at each τ of a grid; residuals weighted by
        1/(V·√L), about the inverse of the estimate's spread (long lags average fewer
        independent stretches). τ below a tick is indistinguishable from white noise.
        """
        rate = 1.0 / self.aligned.period_s
        longest = max(2, min(round(VARIOGRAM_WINDOW_S * rate), self.aligned.n_ticks // 4))
        lags = np.unique(np.round(np.geomspace(1, longest, 40)).astype(np.int64))
        V = self.variogram(lags)
        keep = np.isfinite(V)
        if not np.any(V[keep] > 0):  # no pairs, or noise-free data: nothing correlated to find
            return NoiseCorrelation(0.0, 0.0, 0.0, 0.0, 0.0)
        V, L = V[keep], lags[keep].astype(float)
        weight = 1.0 / (np.maximum(V, 1e-300) * np.sqrt(L))
        best: tuple[float, float, Array] | None = None
        for tau in np.geomspace(0.3, max(MAX_CORRELATION_TIME_S * rate, 1.0), 50):
            X = np.column_stack([np.ones_like(L), 1.0 - np.exp(-L / tau), L, L * L])
            scale = X.max(axis=0)
            coef, residual = nnls((X / scale) * weight[:, None], V * weight)
            if best is None or residual < best[0]:
                best = (residual, float(tau), coef / scale)
        assert best is not None
        _, tau, (a, b, c, d) = best
        if b <= 0 or tau < 1.0:  # nothing correlated, or decorrelated within a tick: white
            return NoiseCorrelation(float(a + b), 0.0, 0.0, float(c), float(d))
        return NoiseCorrelation(float(a), float(b), tau, float(c), float(d))


# ------------------------------------------------------------------------------------------------
# Step 2: the extrapolated prediction error of the segment axes
# ------------------------------------------------------------------------------------------------


def _segment_axes(aligned: AlignedStreams, mountings: ArrayLike | None) -> Array:
    """`(n, 3)` each segment's x axis in its sensor's frame: R(m)·e_x."""
    n = aligned.Z.shape[1]
    m = np.tile(quat.IDENTITY, (n, 1)) if mountings is None else np.asarray(mountings, float)
    return quat.rotate(quat.normalize(m), np.tile([1.0, 0.0, 0.0], (n, 1)))


class _AxisPrediction:
    """J(g/r) = 2·C(H) − C(2H) for the segment axes (module docstring, step 2)."""

    def __init__(self, tracks: _GyroTracks, horizon: int, axes: Array) -> None:
        self.tracks, self.lags = tracks, (horizon, 2 * horizon)
        segments = tracks.aligned.segments
        # In frame C the common factors cancel: with û = Q ⊗ Γ⁻¹ the filtered segment axis is
        # R(Γ_p)ᵀ R(û_p⁻¹ û_s) R(Γ_s) a_s and the reference's is
        # R(Γ_p)ᵀ R(u_p⁻¹ u_s)(t + L) R(Γ_s) a_s, so their distance is
        # |R(û_p⁻¹ û_s) c − R(u_p⁻¹ u_s)(t + L) c| with c = R(Γ_s) a_s (Γ, c taken at t).
        n = len(segments)
        has_ref = REFERENCE_SEGMENT in segments and n > 1
        self.ref = segments.index(REFERENCE_SEGMENT) if has_ref else None
        self.others = [j for j in range(n) if j != self.ref]
        piece = tracks.piece
        self.n_pairs = P = piece.shape[0] - self.lags[1]  # only ticks with both references
        self.c = np.empty((P, len(self.others), 3))
        for b in _blocks(P):
            self.c[b] = quat.rotate(tracks.track[b][:, self.others], axes[self.others])
        self.reference: list[Array] = []
        usable = np.ones((P, len(self.others)), bool)
        for L in self.lags:
            xr = np.empty_like(self.c)
            for b in _blocks(P):
                later = slice(b.start + L, b.stop + L)
                xr[b] = quat.rotate(self._relative(tracks.u[later]), self.c[b])
            same = piece[L:][:P] == piece[:P]
            if self.ref is not None:
                same = same & same[:, [self.ref]]  # both sensors of the pair within one piece
            usable &= same[:, self.others] & np.all(np.isfinite(xr), axis=-1)
            self.reference.append(xr)
        self.usable = usable
        self.evaluations = 0

    def _relative(self, q: Array) -> Array:
        if self.ref is None:
            return q[:, self.others]
        return quat.multiply(quat.conjugate(q[:, [self.ref]]), q[:, self.others])

    def __call__(self, log10_ratio: float) -> float:
        al, tracks = self.tracks.aligned, self.tracks
        self.evaluations += 1
        Q = run_batch(
            al.Z, al.omega, al.valid, al.T,
            FilterSettings(G=10.0**log10_ratio, R=1.0, max_gap_s=tracks.max_gap_s),
            diagnostics=False,
        ).Q  # fmt: skip
        sums, count = np.zeros(len(self.reference)), 0
        for b in _blocks(self.n_pairs):  # sums of squared distances, a block at a time
            u_hat = self._relative(quat.multiply(Q[b], quat.conjugate(tracks.track[b])))
            x_hat = quat.rotate(u_hat, self.c[b])
            ok = self.usable[b] & np.all(np.isfinite(x_hat), axis=-1)
            count += int(ok.sum())
            for i, xr in enumerate(self.reference):
                sums[i] += np.sum(np.sum((x_hat - xr[b]) ** 2, axis=-1)[ok])
        if not count:
            return math.inf
        c1, c2 = sums / count
        return float(2.0 * c1 - c2)  # L = H and 2H extrapolated to 0: J = (2H·C(H) − H·C(2H))/H

    def minimise(self) -> tuple[float, int]:
        """(g/r, evaluations): the best point of a half-decade grid, refined by Brent's method."""
        lo, hi = LOG10_RATIO_RANGE
        grid = np.arange(lo, hi + 1e-9, 0.5)
        values = [self(x) for x in grid]
        i = int(np.argmin(values))
        a, b = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
        found = minimize_scalar(self, bounds=(a, b), method="bounded", options={"xatol": 0.02})
        x = float(found.x) if found.fun <= values[i] else float(grid[i])
        return 10.0**x, self.evaluations
