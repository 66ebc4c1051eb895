"""Quaternion Kalman filter bank: the seed paper's eqs. 1–8, one filter per sensor.

State: the sensor's orientation quaternion `Q` (scalar first, sensor → navigation frame). Prediction
(eqs. 1, 4, 5): `Q⁻ = F Q = Q ⊗ [1, ωT/2]` with ω the body-frame gyroscope in rad/s, `P⁻ = F P Fᵀ + G`.
Update (eqs. 6–8) with the measured quaternion `Z` (H = I): `K = P⁻ (P⁻ + R)⁻¹`, `Q = Q⁻ + K (Z − Q⁻)`,
`P = (I − K) P⁻`. Stepping follows docs/conventions.md exactly:

- one step per tick of the session's nominal rate; `T` is the interval between the sensor's samples
  at consecutive ticks (nominal when one is missing);
- a missing or rejected sample (NaN, norm far from 1) is predicted with the last received angular
  rate and not updated; `G` is added at every tick;
- `Q(0) = Z(0)/|Z(0)|`, `P(0) = R`; before each update `Z` is moved to the hemisphere of `Q⁻`;
  `Q` is renormalised after every tick;
- after a gap longer than `max_gap_s` the sensor restarts from its next measurement (its output is
  NaN from the moment the gap exceeds the limit: a stale extrapolation is worse than none).

With isotropic noise (`G = g·I`, `R = r·I`) the covariance stays `p·I` and everything reduces to a
scalar recursion (docs/conventions.md); results then carry scalars `p`, `k`, `S` instead of 4×4 matrices.

Two entry points return the same `FilterResult`: `FilterBank.step` for live use (one tick) and
`run_batch` for a whole session. Both run the same per-tick recursion, compiled with numba: the
filter is sequential in time, and a compiled loop is 3–4× faster than the fastest exact numpy
formulation we found (README, "Dependencies"). Without numba the same code runs as plain Python.

The Rauch–Tung–Striebel backward pass over a `run_batch` result is `legcap.smoother.smooth`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from legcap.compiled import announced_if_slow, njit
from legcap.types import Array, BoolArray, IntArray

#: Gaps are compared with this slack so that 30 nominal ticks of 1/60 s are "0.5 s", not 0.5000001 s.
_GAP_SLACK_S = 1e-9


@dataclass(frozen=True)
class FilterSettings:
    """Tunable parameters of the filter bank.

    G: process-noise variance per tick of each quaternion component (dimensionless², at the nominal
       rate): a scalar (isotropic), four values (a diagonal), or one row of four per sensor.
    R: measurement-noise variance of each measured quaternion component, same shapes as G.
    max_gap_s: a sensor whose last accepted sample is older than this (s) restarts from its next one.
    max_norm_error: a measured quaternion whose norm differs from 1 by more than this is rejected.

    Only g/r changes the estimate when both are isotropic; the steady gain is about √(g/r).
    """

    G: ArrayLike = 1e-6
    R: ArrayLike = 4e-4
    max_gap_s: float = 0.5
    max_norm_error: float = 0.1


def noise_diagonal(value: ArrayLike, n_sensors: int, name: str = "noise") -> Array:
    """Expand a noise setting to its per-sensor diagonal, shape `(n_sensors, 4)`.

    Accepts a scalar, four per-component values, or an `(n_sensors, 4)` array. Every variance must be
    finite and > 0 (R = 0 would make the gain 1 and P singular).
    """
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.full((n_sensors, 4), float(a))
    elif a.shape == (4,):
        a = np.tile(a, (n_sensors, 1))
    elif a.shape != (n_sensors, 4):
        raise ValueError(
            f"{name}: expected a scalar, 4 values or ({n_sensors}, 4), got shape {a.shape}"
        )
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise ValueError(f"{name}: variances must be finite and > 0, got {value!r}")
    return a


def steady_gain(g_over_r: float, omega_rad_s: float = 0.0, T_s: float = 1 / 60) -> float:
    """Steady-state gain k of the isotropic filter for a ratio g/r (and a constant rate ω, rad/s).

    Fixed point of p⁻ = p·c + g, k = p⁻/(p⁻ + r), p = (1 − k)p⁻ with r = 1, c = 1 + T²ω²/4.
    The filter's time constant is about T/k seconds.
    """
    c = 1.0 + (T_s * omega_rad_s) ** 2 / 4.0
    g = g_over_r
    # p = (c p + g)/(c p + g + 1)  ⇔  c p² + (g + 1 − c) p − g = 0, positive root.
    b = g + 1.0 - c
    p = (-b + np.sqrt(b * b + 4.0 * c * g)) / (2.0 * c)
    pm = c * p + g
    return float(pm / (pm + 1.0))


@dataclass(frozen=True)
class FilterResult:
    """Output of the filter bank for `N` ticks and `n` sensors.

    Q: `(N, n, 4)` filtered unit quaternions (sensor → navigation), NaN where the sensor has not
       started or is lost (gap longer than `max_gap_s`).
    P: covariance after the tick: `(N, n)` scalars p (P = p·I) when the noise is isotropic, else
       `(N, n, 4, 4)`.
    K: gain of the tick's update, same shape as P, NaN where there was no update.
    innovation: `(N, n, 4)` sign-aligned `Z − Q⁻`, NaN where there was no update.
    S: innovation covariance `P⁻ + R`, same shape as P, NaN where there was no update.
    K, innovation and S (the diagnostics) are None from `run_batch(…, diagnostics=False)`: the
       batch data path keeps only the estimate (they are 52 MB of a 1-hour session).
    updated: `(N, n)` True where the tick's sample was fused.
    missing, rejected, restarts: `(n,)` counts over these ticks (missing: no sample; rejected:
       a sample that was not finite or not of unit norm; restarts: starts after a long gap, the
       first start included).
    """

    Q: Array
    P: Array
    K: Array | None
    innovation: Array | None
    S: Array | None
    updated: BoolArray
    missing: IntArray
    rejected: IntArray
    restarts: IntArray

    @property
    def isotropic(self) -> bool:
        """True when P, K and S are scalars per sensor and tick."""
        return self.P.ndim == 2

    def diagnostics(self) -> tuple[Array, Array, Array]:
        """(K, innovation, S); a ValueError when the result was made without them."""
        if self.K is None or self.innovation is None or self.S is None:
            raise ValueError("this result was made without diagnostics (diagnostics=False)")
        return self.K, self.innovation, self.S

    @property
    def normalized_innovation_squared(self) -> Array:
        """`(N, n)` νᵀ S⁻¹ ν per update (≈ 4 on average for a consistent filter), NaN elsewhere."""
        _K, nu, S = self.diagnostics()
        if self.isotropic:
            nis: Array = np.sum(nu * nu, axis=-1) / S
            return nis
        ok = self.updated
        out = np.full(ok.shape, np.nan)
        out[ok] = np.einsum("ki,ki->k", nu[ok], np.linalg.solve(S[ok], nu[ok][..., None])[..., 0])
        return out


@dataclass
class FilterState:
    """Evolving state of the bank (`n` sensors). Owned by `FilterBank`; read it, do not write it.

    Q: `(n, 4)` last quaternion (NaN before the first sample); p: `(n,)` scalar covariance, used
    while the noise is isotropic; P: `(n, 4, 4)` the covariance otherwise; omega: `(n, 3)` angular
    rate (rad/s, body frame) for the next prediction; since_accepted_s: `(n,)` time since the last
    accepted sample (inf before the first); missing, rejected, restarts: `(n,)` totals so far.
    """

    Q: Array
    p: Array
    P: Array
    omega: Array
    since_accepted_s: Array
    missing: IntArray
    rejected: IntArray
    restarts: IntArray


def accepted_samples(Z: Array, valid: BoolArray, max_norm_error: float) -> BoolArray:
    """Samples that are present, finite and of (nearly) unit norm; Z `(..., 4)`."""
    with np.errstate(invalid="ignore"):
        norm = np.sqrt(np.sum(Z * Z, axis=-1))
        accepted: BoolArray = valid & np.isfinite(norm) & (np.abs(norm - 1.0) <= max_norm_error)
    return accepted


class FilterBank:
    """`n` quaternion Kalman filters advanced together, tick by tick.

    `step` advances one tick (the live path), `advance` any number (replay, batch); `G` and `R`
    may be changed between calls with `set_noise`, and the state carries on.
    """

    def __init__(self, n_sensors: int, settings: FilterSettings | None = None) -> None:
        self.n = int(n_sensors)
        self.settings = settings or FilterSettings()
        self._G = noise_diagonal(self.settings.G, self.n, "G")
        self._R = noise_diagonal(self.settings.R, self.n, "R")
        self._full = not self._isotropic_noise()
        self.reset()

    def _isotropic_noise(self) -> bool:
        return bool(np.all(self._G == self._G[:, :1]) and np.all(self._R == self._R[:, :1]))

    def set_noise(self, G: ArrayLike | None = None, R: ArrayLike | None = None) -> None:
        """Change G and/or R from the next tick on, without a restart."""
        if G is not None:
            self._G = noise_diagonal(G, self.n, "G")
        if R is not None:
            self._R = noise_diagonal(R, self.n, "R")
        if not self._full and not self._isotropic_noise():
            # A diagonal G or R makes P non-isotropic from now on: carry p·I into 4×4 matrices.
            self._state.P[:] = self._state.p[:, None, None] * np.eye(4)
            self._full = True

    def reset(self) -> None:
        n = self.n
        self._state = FilterState(
            Q=np.full((n, 4), np.nan),
            p=np.full(n, np.nan),
            P=np.full((n, 4, 4), np.nan),
            omega=np.zeros((n, 3)),
            since_accepted_s=np.full(n, np.inf),
            missing=np.zeros(n, np.int64),
            rejected=np.zeros(n, np.int64),
            restarts=np.zeros(n, np.int64),
        )

    @property
    def state(self) -> FilterState:
        return self._state

    def step(self, Z: ArrayLike, omega: ArrayLike, valid: ArrayLike, T: ArrayLike) -> FilterResult:
        """Advance every sensor by one tick.

        Z: `(n, 4)` measured quaternions; omega: `(n, 3)` body-frame gyroscope (rad/s) of the same
        samples (NaN when unknown: the last rate is kept); valid: `(n,)` True where the tick has a
        sample; T: interval since the previous tick (s), a scalar or `(n,)`.
        Returns a `FilterResult` with N = 1; its counts are this tick's.
        """
        n = self.n
        T = np.broadcast_to(np.asarray(T, dtype=float), (n,))
        return self.advance(
            np.asarray(Z, dtype=float).reshape(1, n, 4),
            np.asarray(omega, dtype=float).reshape(1, n, 3),
            np.asarray(valid, dtype=bool).reshape(1, n),
            T.reshape(1, n),
        )

    def advance(
        self,
        Z: ArrayLike,
        omega: ArrayLike,
        valid: ArrayLike,
        T: ArrayLike,
        diagnostics: bool = True,
    ) -> FilterResult:
        """Advance N ticks: Z `(N, n, 4)`, omega `(N, n, 3)` rad/s, valid `(N, n)`, T (s) a scalar,
        `(N,)` or `(N, n)` — the interval into each tick. Counts in the result are these ticks'.
        `diagnostics`: keep K, the innovation and S (else they are None)."""
        n, st, cfg = self.n, self._state, self.settings
        Z = np.ascontiguousarray(Z, dtype=float)
        N = Z.shape[0]
        Z = Z.reshape(N, n, 4)
        omega = np.ascontiguousarray(omega, dtype=float).reshape(N, n, 3)
        valid = np.ascontiguousarray(valid, dtype=bool).reshape(N, n)
        T = _intervals(T, N, n)
        counts = np.zeros((n, 3), np.int64)
        Q = np.empty((N, n, 4))
        updated = np.empty((N, n), np.bool_)
        shape = (N, n, 4, 4) if self._full else (N, n)
        P = np.empty(shape)
        # Without diagnostics the kernels write them into one row, overwritten every tick.
        rows = N if diagnostics else min(N, 1)
        nu, K, S = (
            np.empty((rows, n, 4)),
            np.empty((rows, *shape[1:])),
            np.empty((rows, *shape[1:])),
        )
        limit = cfg.max_gap_s + _GAP_SLACK_S
        if self._full:
            _advance_full(
                Z, omega, valid, T, self._G, self._R, limit, cfg.max_norm_error,
                st.Q, st.P, st.omega, st.since_accepted_s, Q, P, K, nu, S, updated, counts,
            )  # fmt: skip
        else:
            _advance_isotropic(
                Z, omega, valid, T, self._G[:, 0].copy(), self._R[:, 0].copy(), limit,
                cfg.max_norm_error, st.Q, st.p, st.omega, st.since_accepted_s,
                Q, P, K, nu, S, updated, counts,
            )  # fmt: skip
        st.missing += counts[:, 0]
        st.rejected += counts[:, 1]
        st.restarts += counts[:, 2]
        return FilterResult(
            Q=Q, P=P, K=K if diagnostics else None, innovation=nu if diagnostics else None,
            S=S if diagnostics else None, updated=updated,
            missing=counts[:, 0].copy(), rejected=counts[:, 1].copy(), restarts=counts[:, 2].copy(),
        )  # fmt: skip


def _intervals(T: ArrayLike, N: int, n: int) -> Array:
    """T (s) — a scalar, `(N,)` per tick or anything that broadcasts to `(N, n)` — as a
    C-contiguous 2-D array of shape (1 or N, 1 or n), read through `_interval`: a scalar stays
    one number instead of an `(N, n)` copy the kernels would stream through (1.4 MB on 10 min)."""
    T = np.asarray(T, dtype=float)
    T = T.reshape(1, 1) if T.ndim == 0 else T[:, None] if T.ndim == 1 else T
    np.broadcast_to(T, (N, n))  # a view: the ValueError of a T that does not fit, nothing copied
    return np.ascontiguousarray(T)


def run_batch(
    Z: ArrayLike,
    omega: ArrayLike,
    valid: ArrayLike,
    T: ArrayLike,
    settings: FilterSettings | None = None,
    diagnostics: bool = True,
) -> FilterResult:
    """Filter a whole session from a fresh start: Z `(N, n, 4)`, omega `(N, n, 3)` rad/s, valid
    `(N, n)`, T (s) a scalar, `(N,)` or `(N, n)`. The same result as N calls of `FilterBank.step`.
    `diagnostics=False`: without K, the innovation and S (None), which the estimate does not need."""
    Z = np.asarray(Z, dtype=float)
    return FilterBank(Z.shape[1], settings).advance(Z, omega, valid, T, diagnostics)


# ------------------------------------------------------------------------------------------------
# The per-tick recursion (compiled). State arrays are updated in place; outputs are written per tick.
# ------------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _interval(T: Array, t: int, j: int) -> float:
    """The interval (s) into tick t of sensor j from an `_intervals` array."""
    interval: float = T[t if T.shape[0] > 1 else 0, j if T.shape[1] > 1 else 0]
    return interval


@njit(cache=True, inline="always")
def _begin_tick(
    Z: Array, valid: BoolArray, tt: float, t: int, j: int, tol: float, max_gap: float,
    since: Array, counts: IntArray,
) -> tuple[bool, float, bool, float]:  # fmt: skip
    """Classify sample [t, j] (tt: the interval into it, s): (accepted, |Z|, fresh = the last
    accepted sample is recent enough, time since it). Counts missing and rejected samples."""
    z = Z[t, j]
    norm = math.sqrt(z[0] * z[0] + z[1] * z[1] + z[2] * z[2] + z[3] * z[3])
    ok = valid[t, j] and math.isfinite(norm) and abs(norm - 1.0) <= tol
    if not valid[t, j]:
        counts[j, 0] += 1
    elif not ok:
        counts[j, 1] += 1
    elapsed = since[j] + tt
    return ok, norm, elapsed <= max_gap, elapsed


@njit(cache=True, inline="always")
def _keep_rate(W: Array, t: int, j: int, omega: Array, restart: bool) -> None:
    """The rate for the next prediction: this sample's gyroscope when finite, else the last one
    (zero after a restart)."""
    w = W[t, j]
    if math.isfinite(w[0]) and math.isfinite(w[1]) and math.isfinite(w[2]):
        omega[j, :] = w
    elif restart:
        omega[j, :] = 0.0


@njit(cache=True, inline="always")
def _restart(
    Z: Array, W: Array, t: int, j: int, norm: float, Q: Array, omega: Array, since: Array,
    counts: IntArray,
) -> None:  # fmt: skip
    """Start sensor j from its measurement: Q = Z/|Z| (the caller sets P = R)."""
    for i in range(4):
        Q[j, i] = Z[t, j, i] / norm
    _keep_rate(W, t, j, omega, True)
    since[j] = 0.0
    counts[j, 2] += 1


@njit(cache=True, inline="always")
def _predict_quaternion(
    Q: Array, omega: Array, j: int, T: float, m: Array
) -> tuple[float, float, float]:
    """m = Q[j] ⊗ [1, ωT/2] (eqs. 1, 4); returns h = ωT/2."""
    hx, hy, hz = 0.5 * T * omega[j, 0], 0.5 * T * omega[j, 1], 0.5 * T * omega[j, 2]
    w, x, y, z = Q[j, 0], Q[j, 1], Q[j, 2], Q[j, 3]
    m[0] = w - x * hx - y * hy - z * hz
    m[1] = x + w * hx + y * hz - z * hy
    m[2] = y - x * hz + w * hy + z * hx
    m[3] = z + x * hy - y * hx + w * hz
    return hx, hy, hz


@njit(cache=True, inline="always")
def _innovation(Z: Array, t: int, j: int, m: Array, nu: Array) -> None:
    """nu = Z − m with Z moved to the hemisphere of the prediction m."""
    z = Z[t, j]
    sign = -1.0 if z[0] * m[0] + z[1] * m[1] + z[2] * m[2] + z[3] * m[3] < 0.0 else 1.0
    for i in range(4):
        nu[i] = sign * z[i] - m[i]


@njit(cache=True, inline="always")
def _renormalise(m: Array, Q: Array, j: int) -> None:
    qn = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2] + m[3] * m[3])
    for i in range(4):
        Q[j, i] = m[i] / qn


@njit(cache=True, inline="always")
def _no_update(
    out_K: Array, out_S: Array, out_nu: Array, out_updated: BoolArray, t: int, td: int, j: int
) -> None:
    """td: the row of tick t in the diagnostics (K, S, ν), 0 when they are not kept."""
    out_K[td, j] = np.nan
    out_S[td, j] = np.nan
    for i in range(4):  # element loops: slice assignments cost views in the hot loop
        out_nu[td, j, i] = np.nan
    out_updated[t, j] = False


@njit(cache=True, inline="always")
def _update_outputs(
    out_K: Array, out_S: Array, out_nu: Array, out_updated: BoolArray, t: int, td: int, j: int,
    K: float | Array, S: float | Array, nu: Array,
) -> None:  # fmt: skip
    out_K[td, j] = K
    out_S[td, j] = S
    for i in range(4):
        out_nu[td, j, i] = nu[i]
    out_updated[t, j] = True


@njit(cache=True, inline="always")
def _state_outputs(
    out_Q: Array, out_P: Array, t: int, j: int, Q: Array, P: Array, lost: bool
) -> None:
    """The tick's Q and P, or NaN for a sensor not started or silent beyond the gap limit."""
    for i in range(4):
        out_Q[t, j, i] = np.nan if lost else Q[j, i]
    if lost:
        out_P[t, j] = np.nan
    else:
        out_P[t, j] = P[j]


#: Ticks per block of `_advance_isotropic`: each sensor runs a block with its state in registers
#: (sensors outer, ticks inner); a block of all sensors' inputs and outputs (~200 kB) stays in
#: the L2 cache, so the strided per-sensor access does not re-read memory once per sensor.
_BLOCK_TICKS = 256


@njit(cache=True)
def _advance_isotropic(
    Z: Array, W: Array, valid: BoolArray, T: Array, g: Array, r: Array, max_gap: float,
    tol: float, Q: Array, p: Array, omega: Array, since: Array, out_Q: Array, out_P: Array,
    out_K: Array, out_nu: Array, out_S: Array, out_updated: BoolArray, counts: IntArray,
) -> None:  # fmt: skip
    """The scalar recursion p⁻ = p(1 + |h|²) + g, k = p⁻/(p⁻ + r), p = (1 − k)p⁻.

    The same per-tick rules as `_advance_full` (`_begin_tick`, `_keep_rate`, `_restart`, …),
    written out on scalars: a sensor's state (Q, p, ω, time since its last accepted sample) lives
    in local variables through a block of ticks instead of in the state arrays, which numba cannot
    keep in registers (it cannot prove they do not alias the outputs): about 1.7× faster than the
    per-tick helpers on the state arrays (README, "Speed").
    """
    N, n = valid.shape
    keep = 1 if out_K.shape[0] == N else 0  # diagnostics kept: one row per tick, else one row
    nan = np.nan
    for b0 in range(0, N, _BLOCK_TICKS):
        b1 = min(N, b0 + _BLOCK_TICKS)
        for j in range(n):
            q0, q1, q2, q3 = Q[j, 0], Q[j, 1], Q[j, 2], Q[j, 3]
            w0, w1, w2 = omega[j, 0], omega[j, 1], omega[j, 2]
            pj, last, gj, rj = p[j], since[j], g[j], r[j]
            for t in range(b0, b1):
                z0, z1, z2, z3 = Z[t, j, 0], Z[t, j, 1], Z[t, j, 2], Z[t, j, 3]
                norm = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2 + z3 * z3)
                present = valid[t, j]
                ok = present and math.isfinite(norm) and abs(norm - 1.0) <= tol
                if not present:
                    counts[j, 0] += 1
                elif not ok:
                    counts[j, 1] += 1
                tj = _interval(T, t, j)
                elapsed = last + tj
                fresh = elapsed <= max_gap
                a0, a1, a2 = W[t, j, 0], W[t, j, 1], W[t, j, 2]
                rate_known = math.isfinite(a0) and math.isfinite(a1) and math.isfinite(a2)
                fused = False
                k = s_ = n0 = n1 = n2 = n3 = nan
                if ok and not fresh:  # (re)start from the measurement, P = R
                    q0, q1, q2, q3 = z0 / norm, z1 / norm, z2 / norm, z3 / norm
                    if rate_known:
                        w0, w1, w2 = a0, a1, a2
                    else:
                        w0, w1, w2 = 0.0, 0.0, 0.0
                    last = 0.0
                    counts[j, 2] += 1
                    pj = rj
                else:
                    hx, hy, hz = 0.5 * tj * w0, 0.5 * tj * w1, 0.5 * tj * w2
                    m0 = q0 - q1 * hx - q2 * hy - q3 * hz  # Q ⊗ [1, ωT/2] (eqs. 1, 4)
                    m1 = q1 + q0 * hx + q2 * hz - q3 * hy
                    m2 = q2 - q1 * hz + q0 * hy + q3 * hx
                    m3 = q3 + q1 * hy - q2 * hx + q0 * hz
                    pm = pj * (1.0 + hx * hx + hy * hy + hz * hz) + gj
                    if ok:
                        # Z into the hemisphere of the prediction
                        sign = -1.0 if z0 * m0 + z1 * m1 + z2 * m2 + z3 * m3 < 0.0 else 1.0
                        n0, n1 = sign * z0 - m0, sign * z1 - m1
                        n2, n3 = sign * z2 - m2, sign * z3 - m3
                        k = pm / (pm + rj)
                        m0, m1, m2, m3 = m0 + k * n0, m1 + k * n1, m2 + k * n2, m3 + k * n3
                        pj = (1.0 - k) * pm
                        s_ = pm + rj
                        if rate_known:
                            w0, w1, w2 = a0, a1, a2
                        last = 0.0
                        fused = True
                    else:
                        pj = pm
                        last = elapsed
                    qn = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2 + m3 * m3)
                    q0, q1, q2, q3 = m0 / qn, m1 / qn, m2 / qn, m3 / qn
                td = t * keep
                out_K[td, j], out_S[td, j], out_updated[t, j] = k, s_, fused
                out_nu[td, j, 0], out_nu[td, j, 1] = n0, n1
                out_nu[td, j, 2], out_nu[td, j, 3] = n2, n3
                if ok or fresh:
                    out_Q[t, j, 0], out_Q[t, j, 1] = q0, q1
                    out_Q[t, j, 2], out_Q[t, j, 3] = q2, q3
                    out_P[t, j] = pj
                else:  # not started, or silent beyond the gap limit
                    out_Q[t, j, 0] = out_Q[t, j, 1] = out_Q[t, j, 2] = out_Q[t, j, 3] = nan
                    out_P[t, j] = nan
            Q[j, 0], Q[j, 1], Q[j, 2], Q[j, 3] = q0, q1, q2, q3
            omega[j, 0], omega[j, 1], omega[j, 2] = w0, w1, w2
            p[j], since[j] = pj, last


@njit(cache=True)
def _advance_full(
    Z: Array, W: Array, valid: BoolArray, T: Array, G: Array, R: Array, max_gap: float,
    tol: float, Q: Array, P: Array, omega: Array, since: Array, out_Q: Array, out_P: Array,
    out_K: Array, out_nu: Array, out_S: Array, out_updated: BoolArray, counts: IntArray,
) -> None:  # fmt: skip
    """The general recursion with 4×4 covariances (eqs. 5, 6, 8) for diagonal G and R."""
    N, n = valid.shape
    keep = 1 if out_K.shape[0] == N else 0  # diagnostics kept: one row per tick, else one row
    m, nu = np.empty(4), np.empty(4)
    F, eye = np.empty((4, 4)), np.eye(4)
    for t in range(N):
        td = t * keep
        for j in range(n):
            tt = _interval(T, t, j)
            ok, norm, fresh, elapsed = _begin_tick(Z, valid, tt, t, j, tol, max_gap, since, counts)
            _no_update(out_K, out_S, out_nu, out_updated, t, td, j)
            if ok and not fresh:
                _restart(Z, W, t, j, norm, Q, omega, since, counts)
                P[j] = np.diag(R[j])
            else:
                hx, hy, hz = _predict_quaternion(Q, omega, j, tt, m)
                F[0, 0], F[0, 1], F[0, 2], F[0, 3] = 1.0, -hx, -hy, -hz  # eq. 1
                F[1, 0], F[1, 1], F[1, 2], F[1, 3] = hx, 1.0, hz, -hy
                F[2, 0], F[2, 1], F[2, 2], F[2, 3] = hy, -hz, 1.0, hx
                F[3, 0], F[3, 1], F[3, 2], F[3, 3] = hz, hy, -hx, 1.0
                Pm = F @ P[j] @ F.T + np.diag(G[j])
                if ok:
                    _innovation(Z, t, j, m, nu)
                    S = Pm + np.diag(R[j])
                    K = np.linalg.solve(S, Pm).T  # P⁻ S⁻¹ (both symmetric)
                    m += K @ nu
                    Pn = (eye - K) @ Pm
                    P[j] = 0.5 * (Pn + Pn.T)
                    _keep_rate(W, t, j, omega, False)
                    since[j] = 0.0
                    _update_outputs(out_K, out_S, out_nu, out_updated, t, td, j, K, S, nu)
                else:
                    P[j] = Pm
                    since[j] = elapsed
                _renormalise(m, Q, j)
            _state_outputs(out_Q, out_P, t, j, Q, P, not (ok or fresh))


def warm_up(
    settings: FilterSettings | None = None,
    notice: Callable[[str], None] | None = None,
    *,
    batch: bool = False,
) -> None:
    """Compile (the first run after an install) or load from numba's cache the kernel that
    `settings` need — the scalar recursion for isotropic noise, the 4×4 one otherwise — as the
    live `FilterBank.step` calls it, and with `batch` as `run_batch` calls it (numba specialises
    on its arrays' layout); so that a first tick does not wait for them. `notice` hears when that
    takes a while (compiling). The smoother's: `legcap.smoother.warm_up`.

    Only one kernel: compiling both doubled the first start. A diagonal G or R set while running
    compiles the 4×4 kernel then (the dashboard's noise controls are isotropic).
    """
    settings = settings or FilterSettings()
    full = full_covariance(settings)
    wanted = {(full, "step")} | ({(full, "batch")} if batch else set())
    if wanted <= _WARM:  # loaded in this process already: nothing to do
        return
    with announced_if_slow(notice):
        probe, Z, omega, valid = probe_session(full)
        FilterBank(1, probe).step(Z[0], omega[0], valid[0], 1 / 60)
        if batch:
            run_batch(Z, omega, valid, 1 / 60, probe)
    _WARM.update(wanted)


def full_covariance(settings: FilterSettings) -> bool:
    """True when G or R is not isotropic, so the filter runs with 4×4 covariances."""
    rows = [np.atleast_2d(np.asarray(v, float)) for v in (settings.G, settings.R)]
    return not all(np.all(a == a[:, :1]) for a in rows)  # as FilterBank decides


def probe_session(full: bool) -> tuple[FilterSettings, Array, Array, BoolArray]:
    """What a warm-up runs: settings whose noise is isotropic or not (`full`), and (Z, omega,
    valid) of two ticks of one still sensor."""
    settings = FilterSettings(G=(1e-6, 1e-6, 1e-6, 2e-6) if full else 1e-6)
    return settings, np.array([[[1.0, 0, 0, 0]]] * 2), np.zeros((2, 1, 3)), np.ones((2, 1), bool)


#: (4×4 noise, path) pairs `warm_up` has loaded in this process.
_WARM: set[tuple[bool, str]] = set()
