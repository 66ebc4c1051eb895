"""Quaternion Kalman filter bank: the seed paper's eqs. 1–8, one filter per sensor.

State: the sensor's orientation quaternion `Q` (scalar first, sensor → navigation frame). Prediction
(eqs. 1, 4, 5): `Q⁻ = F Q = Q ⊗ [1, ωT/2]` with ω the body-frame gyroscope in rad/s, `P⁻ = F P Fᵀ + G`.
Update (eqs. 6–8) with the measured quaternion `Z` (H = I): `K = P⁻ (P⁻ + R)⁻¹`, `Q = Q⁻ + K (Z − Q⁻)`,
`P = (I − K) P⁻`. Stepping follows conventions.md exactly:

- one step per tick of the session's nominal rate; `T` is the interval between the sensor's samples
  at consecutive ticks (nominal when one is missing);
- a missing or rejected sample (NaN, norm far from 1) is predicted with the last received angular
  rate and not updated; `G` is added at every tick;
- `Q(0) = Z(0)/|Z(0)|`, `P(0) = R`; before each update `Z` is moved to the hemisphere of `Q⁻`;
  `Q` is renormalised after every tick;
- after a gap longer than `max_gap_s` the sensor restarts from its next measurement (its output is
  NaN from the moment the gap exceeds the limit: a stale extrapolation is worse than none).

With isotropic noise (`G = g·I`, `R = r·I`) the covariance stays `p·I` and everything reduces to a
scalar recursion (conventions.md); results then carry scalars `p`, `k`, `S` instead of 4×4 matrices.

Two entry points return the same `FilterResult`: `FilterBank.step` for live use (one tick) and
`run_batch` for a whole session. For isotropic noise `run_batch` uses an exact time-vectorised
solution of the same recursion (see `_IsotropicBatch`); otherwise it steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app import quaternion as quat

Array = NDArray[np.float64]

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
    updated: `(N, n)` True where the tick's sample was fused.
    missing, rejected, restarts: `(n,)` counts over these ticks (missing: no sample; rejected:
       a sample that was not finite or not of unit norm; restarts: starts after a long gap, the
       first start included).
    """

    Q: Array
    P: Array
    K: Array
    innovation: Array
    S: Array
    updated: NDArray[np.bool_]
    missing: NDArray[np.int64]
    rejected: NDArray[np.int64]
    restarts: NDArray[np.int64]

    @property
    def isotropic(self) -> bool:
        """True when P, K and S are scalars per sensor and tick."""
        return self.P.ndim == 2

    @property
    def normalized_innovation_squared(self) -> Array:
        """`(N, n)` νᵀ S⁻¹ ν per update (≈ 4 on average for a consistent filter), NaN elsewhere."""
        nu = self.innovation
        if self.isotropic:
            return np.sum(nu * nu, axis=-1) / self.S
        ok = self.updated
        out = np.full(ok.shape, np.nan)
        out[ok] = np.einsum(
            "ki,ki->k", nu[ok], np.linalg.solve(self.S[ok], nu[ok][..., None])[..., 0]
        )
        return out


@dataclass
class FilterState:
    """Evolving state of the bank (`n` sensors). Owned by `FilterBank`; read it, do not write it.

    Q: `(n, 4)` last output quaternion (NaN before the first sample).
    P: `(n,)` scalar p or `(n, 4, 4)` covariance.
    omega: `(n, 3)` angular rate (rad/s, body frame) used for the next prediction.
    since_accepted_s: `(n,)` time since the last accepted sample (inf before the first).
    """

    Q: Array
    P: Array
    omega: Array
    since_accepted_s: Array
    missing: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    rejected: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    restarts: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))


def _right_multiplication_matrix(q: Array) -> Array:
    """`(..., 4, 4)` matrix M with `M @ p == p ⊗ q` — the paper's F for q = [1, ωT/2]."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    m = np.stack([w, -x, -y, -z, x, w, z, -y, y, -z, w, x, z, y, -x, w], axis=-1)
    return m.reshape(*q.shape[:-1], 4, 4)


def accepted_samples(
    Z: Array, valid: NDArray[np.bool_], max_norm_error: float
) -> NDArray[np.bool_]:
    """Samples that are present, finite and of (nearly) unit norm; Z `(..., 4)`."""
    with np.errstate(invalid="ignore"):
        norm = np.sqrt(np.sum(Z * Z, axis=-1))
        return valid & np.isfinite(norm) & (np.abs(norm - 1.0) <= max_norm_error)


class FilterBank:
    """`n` quaternion Kalman filters stepped together, one tick at a time (the live path).

    `G` and `R` may be changed between steps with `set_noise`; the state carries on.
    """

    def __init__(self, n_sensors: int, settings: FilterSettings | None = None) -> None:
        self.n = int(n_sensors)
        self.settings = settings or FilterSettings()
        self._G = noise_diagonal(self.settings.G, self.n, "G")
        self._R = noise_diagonal(self.settings.R, self.n, "R")
        self.reset()

    # -- parameters ---------------------------------------------------------------------------
    @property
    def noise_is_isotropic(self) -> bool:
        return bool(np.all(self._G == self._G[:, :1]) and np.all(self._R == self._R[:, :1]))

    def set_noise(self, G: ArrayLike | None = None, R: ArrayLike | None = None) -> None:
        """Change G and/or R from the next step on, without a restart."""
        if G is not None:
            self._G = noise_diagonal(G, self.n, "G")
        if R is not None:
            self._R = noise_diagonal(R, self.n, "R")
        if self._state.P.ndim == 1 and not self.noise_is_isotropic:
            # A diagonal G or R makes P non-isotropic from now on: switch to full matrices.
            self._state.P = self._state.P[:, None, None] * np.eye(4)

    def reset(self) -> None:
        n = self.n
        self._state = FilterState(
            Q=np.full((n, 4), np.nan),
            P=np.full(n, np.nan) if self.noise_is_isotropic else np.full((n, 4, 4), np.nan),
            omega=np.zeros((n, 3)),
            since_accepted_s=np.full(n, np.inf),
            missing=np.zeros(n, np.int64),
            rejected=np.zeros(n, np.int64),
            restarts=np.zeros(n, np.int64),
        )

    @property
    def state(self) -> FilterState:
        return self._state

    # -- one tick -----------------------------------------------------------------------------
    def step(self, Z: ArrayLike, omega: ArrayLike, valid: ArrayLike, T: ArrayLike) -> FilterResult:
        """Advance every sensor by one tick.

        Z: `(n, 4)` measured quaternions; omega: `(n, 3)` body-frame gyroscope (rad/s) of the same
        samples (NaN when unknown: the last rate is kept); valid: `(n,)` True where the tick has a
        sample; T: interval since the previous tick (s), a scalar or `(n,)`.
        Returns a `FilterResult` with N = 1; its counts are this tick's.
        """
        n, st, cfg = self.n, self._state, self.settings
        Z = np.asarray(Z, dtype=float).reshape(n, 4)
        omega = np.asarray(omega, dtype=float).reshape(n, 3)
        valid = np.asarray(valid, dtype=bool).reshape(n)
        T = np.broadcast_to(np.asarray(T, dtype=float), (n,))

        ok = accepted_samples(Z, valid, cfg.max_norm_error)
        since = st.since_accepted_s + T
        restart = ok & ~(since <= cfg.max_gap_s + _GAP_SLACK_S)
        update = ok & ~restart
        lost = ~ok & ~(since <= cfg.max_gap_s + _GAP_SLACK_S)
        full = st.P.ndim == 3

        # Prediction (eqs. 4, 5) for every sensor that has a state.
        h = 0.5 * T[:, None] * st.omega
        q_rate = np.concatenate([np.ones((n, 1)), h], axis=1)
        Qm = quat.multiply(st.Q, q_rate)
        if full:
            F = _right_multiplication_matrix(q_rate)
            Pm = F @ st.P @ np.swapaxes(F, -1, -2) + self._G[:, :, None] * np.eye(4)
        else:
            Pm = st.P * (1.0 + np.sum(h * h, axis=1)) + self._G[:, 0]

        # Update (eqs. 6–8) with the sign-aligned measurement.
        Zs = np.where(np.sum(Z * Qm, axis=1, keepdims=True) < 0.0, -Z, Z)
        nu = Zs - Qm
        if full:
            S = Pm + self._R[:, :, None] * np.eye(4)
            K = np.swapaxes(np.linalg.solve(S, Pm), -1, -2)  # P⁻ S⁻¹ (both symmetric)
            Qu = Qm + (K @ nu[..., None])[..., 0]
            Pu = (np.eye(4) - K) @ Pm
            Pu = 0.5 * (Pu + np.swapaxes(Pu, -1, -2))
            u4 = update[:, None, None]
        else:
            S = Pm + self._R[:, 0]
            K = Pm / S
            Qu = Qm + K[:, None] * nu
            Pu = (1.0 - K) * Pm
            u4 = update

        Q = np.where(update[:, None], Qu, Qm)
        P = np.where(u4, Pu, Pm)
        # (Re)start from the measurement.
        Z0 = Z / np.linalg.norm(np.where(restart[:, None], Z, 1.0), axis=1, keepdims=True)
        Q = np.where(restart[:, None], Z0, Q)
        if full:
            P = np.where(restart[:, None, None], self._R[:, :, None] * np.eye(4), P)
        else:
            P = np.where(restart, self._R[:, 0], P)
        Q = quat.normalize(Q)

        gyro_ok = ok & np.all(np.isfinite(omega), axis=1)
        st.omega = np.where(gyro_ok[:, None], omega, np.where(restart[:, None], 0.0, st.omega))
        st.since_accepted_s = np.where(ok, 0.0, since)
        st.Q, st.P = Q, P
        st.missing += ~valid
        st.rejected += valid & ~ok
        st.restarts += restart

        nan_where = ~update[:, None, None] if full else ~update
        out_Q = np.where(lost[:, None], np.nan, Q)
        out_P = np.where(lost[:, None, None] if full else lost, np.nan, P)
        return FilterResult(
            Q=out_Q[None],
            P=out_P[None],
            K=np.where(nan_where, np.nan, K)[None],
            innovation=np.where(update[:, None], nu, np.nan)[None],
            S=np.where(nan_where, np.nan, S)[None],
            updated=update[None],
            missing=(~valid).astype(np.int64),
            rejected=(valid & ~ok).astype(np.int64),
            restarts=restart.astype(np.int64),
        )


# ------------------------------------------------------------------------------------------------
# Batch pass
# ------------------------------------------------------------------------------------------------


def run_batch(
    Z: ArrayLike,
    omega: ArrayLike,
    valid: ArrayLike,
    T: ArrayLike,
    settings: FilterSettings | None = None,
) -> FilterResult:
    """Filter a whole session: Z `(N, n, 4)`, omega `(N, n, 3)` rad/s, valid `(N, n)`, T (s) a
    scalar, `(N,)` or `(N, n)` — the interval into each tick. Same result as N calls of
    `FilterBank.step` (to rounding), much faster when the noise is isotropic.
    """
    settings = settings or FilterSettings()
    Z = np.asarray(Z, dtype=float)
    N, n = Z.shape[:2]
    omega = np.asarray(omega, dtype=float).reshape(N, n, 3)
    valid = np.asarray(valid, dtype=bool).reshape(N, n)
    T = np.asarray(T, dtype=float)
    T = np.broadcast_to(T[:, None] if T.ndim == 1 else T, (N, n))
    G = noise_diagonal(settings.G, n, "G")
    R = noise_diagonal(settings.R, n, "R")
    if np.all(G == G[:, :1]) and np.all(R == R[:, :1]):
        return _IsotropicBatch(settings, G[:, 0], R[:, 0]).run(Z, omega, valid, T)
    return _step_through(Z, omega, valid, T, settings)


def _step_through(
    Z: Array, omega: Array, valid: NDArray[np.bool_], T: Array, settings: FilterSettings
) -> FilterResult:
    """The batch pass as a loop of `FilterBank.step` (non-isotropic noise, and the fallback)."""
    bank = FilterBank(Z.shape[1], settings)
    steps = [bank.step(Z[t], omega[t], valid[t], T[t]) for t in range(Z.shape[0])]
    st = bank.state
    return FilterResult(
        Q=np.concatenate([s.Q for s in steps]),
        P=np.concatenate([s.P for s in steps]),
        K=np.concatenate([s.K for s in steps]),
        innovation=np.concatenate([s.innovation for s in steps]),
        S=np.concatenate([s.S for s in steps]),
        updated=np.concatenate([s.updated for s in steps]),
        missing=st.missing.copy(),
        rejected=st.rejected.copy(),
        restarts=st.restarts.copy(),
    )


def _prefix_scan(x: Array, combine) -> Array:  # type: ignore[no-untyped-def]
    """Inclusive prefix of an associative `combine(earlier, later)` over the last axis of x.

    Pairwise recursion: log2(N) levels, about 2N combines in all, each level one vectorised call.
    """
    N = x.shape[-1]
    if N == 1:
        return x.copy()
    m = N // 2
    pairs = combine(x[..., 0 : 2 * m : 2], x[..., 1 : 2 * m : 2])
    sp = _prefix_scan(pairs, combine)  # sp[i] = x[0] ∘ … ∘ x[2i+1]
    out = np.empty_like(x)
    out[..., 0] = x[..., 0]
    out[..., 1 : 2 * m : 2] = sp
    rest = x[..., 2:N:2]
    out[..., 2:N:2] = combine(sp[..., : rest.shape[-1]], rest)
    return out


def _quat_then(a: Array, b: Array) -> Array:
    """Composition for the rate scan on component-first arrays: `a ⊗ b` (a first)."""
    return quat.multiply(a, b, axis=0)


def _mobius_then(a: Array, b: Array) -> Array:
    """Composition of linear-fractional maps p ↦ (m0 p + m1)/(m2 p + m3): apply a, then b.

    Entries are non-negative, so products have no cancellation; each is rescaled (projective maps)
    so that long products neither overflow nor underflow.
    """
    a0, a1, a2, a3 = a
    b0, b1, b2, b3 = b
    out = np.stack([b0 * a0 + b1 * a2, b0 * a1 + b1 * a3, b2 * a0 + b3 * a2, b2 * a1 + b3 * a3])
    return out / out.sum(axis=0)


class _IsotropicBatch:
    """Exact time-vectorised solution of the isotropic recursion for one session.

    1. The covariance recursion p ↦ r(cp + g)/(cp + g + r) (update) or p ↦ cp + g (no update) is a
       linear-fractional map: all p(t) come from one prefix scan of 2×2 matrices.
    2. The prediction `Q ⊗ q_t` is right-multiplication by the rate quaternion. In the frame that
       turns with the gyroscope alone, `x = Q ⊗ D⁻¹` with `D_t = q̂_0 ⊗ … ⊗ q̂_t` (one prefix scan),
       the prediction is the identity (times √c) and the filter becomes a normalised exponential
       average of the de-rotated measurements `z = Z ⊗ D⁻¹`:
       `x_t ∝ (1 − k_t)√c_t x_{t−1} + k_t s_t z_t`.
    3. Given the renormalisation factors n_t = |…| and the signs s_t this is linear and solved by a
       weighted cumulative sum. n_t and s_t depend on x_{t−1}; they are found by a fixed-point
       iteration that contracts with the square of the innovation angle (about 1e−3 per pass for
       noise of a few degrees: 4 passes). A segment that does not converge is stepped instead.
    """

    max_passes = 30
    #: Stop when a pass moves x by less than this; the remaining error is this times the
    #: contraction factor (≈ 1e−3), far below the 1e−9 agreement with stepping that tests ask.
    tolerance = 1e-10

    def __init__(self, settings: FilterSettings, g: Array, r: Array) -> None:
        self.settings, self.g, self.r = settings, g, r

    def run(self, Z: Array, omega: Array, valid: NDArray[np.bool_], T: Array) -> FilterResult:
        N, n = valid.shape
        ok = accepted_samples(Z, valid, self.settings.max_norm_error)
        # Component-first, contiguous per sensor: every vectorised step below runs along time.
        Zc = np.ascontiguousarray(np.moveaxis(Z, 0, -1))
        wc = np.ascontiguousarray(np.moveaxis(omega, 0, -1))
        okc, Tc = np.ascontiguousarray(ok.T), np.ascontiguousarray(T.T)
        out = {
            "Q": np.full((n, 4, N), np.nan),
            "P": np.full((n, N), np.nan),
            "K": np.full((n, N), np.nan),
            "innovation": np.full((n, 4, N), np.nan),
            "S": np.full((n, N), np.nan),
            "updated": np.zeros((n, N), bool),
        }
        restarts = np.zeros(n, np.int64)
        for j in range(n):
            part = {key: a[j] for key, a in out.items()}
            restarts[j] = self._sensor(j, Zc[j], wc[j], okc[j], Tc[j], part)
        return FilterResult(
            Q=np.ascontiguousarray(np.moveaxis(out["Q"], -1, 0)),
            P=np.ascontiguousarray(out["P"].T),
            K=np.ascontiguousarray(out["K"].T),
            innovation=np.ascontiguousarray(np.moveaxis(out["innovation"], -1, 0)),
            S=np.ascontiguousarray(out["S"].T),
            updated=np.ascontiguousarray(out["updated"].T),
            missing=np.sum(~valid, axis=0).astype(np.int64),
            rejected=np.sum(valid & ~ok, axis=0).astype(np.int64),
            restarts=restarts,
        )

    def _sensor(
        self, j: int, Z: Array, w: Array, ok: NDArray[np.bool_], T: Array, out: dict
    ) -> int:
        """One sensor: Z `(4, N)`, w `(3, N)` rad/s, ok `(N,)`, T `(N,)`; fills `out` in place."""
        N = ok.size
        g, r, limit = self.g[j], self.r[j], self.settings.max_gap_s + _GAP_SLACK_S
        ticks = np.arange(N)

        # Time since the last accepted sample → restarts and lost ticks.
        cumT = np.cumsum(T)
        prev_ok = _shift_right(np.maximum.accumulate(np.where(ok, ticks, -1)), -1)
        since = cumT - cumT[prev_ok]
        since[prev_ok < 0] = np.inf
        fresh = since <= limit
        restart = ok & ~fresh
        if not restart.any():
            return 0
        update = ok & fresh
        seg_start = np.maximum.accumulate(np.where(restart, ticks, -1))
        active = (seg_start >= 0) & (ok | fresh)

        # Angular rate used at each tick: the last accepted finite gyroscope since the restart.
        has_w = ok & np.all(np.isfinite(w), axis=0)
        prev_w = _shift_right(np.maximum.accumulate(np.where(has_w, ticks, -1)), -1)
        use_w = (prev_w >= seg_start) & (prev_w >= 0)
        h = np.where(use_w, np.take(w, np.maximum(prev_w, 0), axis=1), 0.0)
        h *= 0.5 * T
        c = 1.0 + np.einsum("ij,ij->j", h, h)

        # 1. Covariance by a scan of linear-fractional maps.
        M = np.empty((4, N))
        np.multiply(c, np.where(update, r, 1.0), out=M[0])
        M[1] = np.where(update, r * g, g)
        np.multiply(c, update, out=M[2])
        M[3] = np.where(update, g + r, 1.0)
        M[:, restart] = np.array([[0.0], [r], [0.0], [1.0]])
        Mp = _prefix_scan(M, _mobius_then)
        p = Mp[1] / Mp[3]
        p[restart] = r
        pm = _shift_right(p, np.nan)
        pm *= c
        pm += g
        k = pm / (pm + r)
        one_minus_k = r / (pm + r)

        # 2. The gyroscope-only rotation D and the de-rotated measurements z.
        sqrt_c = np.sqrt(c)
        q_rate = np.empty((4, N))
        q_rate[0] = 1.0
        q_rate[1:] = h
        q_hat = q_rate / sqrt_c
        D = quat.normalize(_prefix_scan(q_hat, _quat_then), axis=0)
        z = quat.multiply(Z, quat.conjugate(D, axis=0), axis=0)

        # 3. Each segment between restarts.
        x = np.empty((4, N))
        starts = np.flatnonzero(restart)
        for a, b in zip(starts, np.append(starts[1:], N), strict=True):
            xs = self._segment(z[:, a:b], update[a:b], k[a:b], one_minus_k[a:b], sqrt_c[a:b])
            if xs is None:
                return self._fallback(j, Z, w, ok, T, out)
            x[:, a:b] = xs

        Q = quat.multiply(x, D, axis=0)
        Q[:, ~active] = np.nan
        Qm = quat.multiply(_shift_right(Q, np.nan), q_rate, axis=0)
        sign = np.where(np.einsum("ij,ij->j", Z, Qm) < 0.0, -1.0, 1.0)
        nu = Z * sign
        nu -= Qm
        nu[:, ~update] = np.nan

        out["Q"][:] = Q
        out["P"][:] = np.where(active, p, np.nan)
        out["K"][:] = np.where(update, k, np.nan)
        out["innovation"][:] = nu
        out["S"][:] = np.where(update, pm + r, np.nan)
        out["updated"][:] = update
        return int(restart.sum())

    def _segment(
        self,
        z: Array,
        update: NDArray[np.bool_],
        k: Array,
        one_minus_k: Array,
        sqrt_c: Array,
    ) -> Array | None:
        """De-rotated filter output x `(4, L)` for one segment (its tick 0 is the (re)start).

        Unknowns per tick t ≥ 1: s_t = ±1 and n_t = |α_t x_{t−1} + k_t s_t z_t| (α = (1−k)√c).
        With Λ_t = n_1⋯n_t and A_t = α_1⋯α_t, the unnormalised y_t = Λ_t x_t obeys
        y_t = α_t y_{t−1} + k_t s_t Λ_{t−1} z_t, so x_t ∝ Σ_{j≤t} exp(E_j) s_j z_j with
        E_j = log k_j + log Λ_{j−1} − log A_j (E_0 = 0 for the start, x_0 = z_0/|z_0|).
        """
        L = update.size
        x0 = z[:, 0] / np.linalg.norm(z[:, 0])
        if L == 1:
            return x0[:, None]
        u = update.copy()
        u[0] = False
        alpha = np.where(u, one_minus_k * sqrt_c, sqrt_c)
        alpha[0] = 1.0
        log_alpha = np.log(alpha)
        # The exponent E rises by about −log α per tick; a chunk must span less than ~600.
        chunk = int(min(512, 600.0 // (float(np.max(-log_alpha)) + 1.0)))
        if chunk < 16:
            return None
        nc = -(-L // chunk)
        Lp = nc * chunk

        # Padded work arrays: padding ticks carry no term (E = −inf) and n = 1.
        zz = np.zeros((4, Lp))
        np.copyto(zz[:, :L], z, where=u)
        kk = np.where(u, k, 0.0)
        z2 = np.einsum("ij,ij->j", zz[:, :L], zz[:, :L])
        A2 = np.ones(Lp)
        A2[:L] = alpha * alpha + kk * kk * z2
        C2 = np.zeros(Lp)
        C2[:L] = 2.0 * alpha * kk
        E0 = np.full(Lp, -np.inf)
        with np.errstate(divide="ignore"):
            E0[:L] = np.where(u, np.log(np.where(u, k, 1.0)), -np.inf) - np.cumsum(log_alpha)
        E0[0] = 0.0

        # Initial guess: each measurement aligned to the previous fused one, and n = α + k|z|.
        s = np.ones(Lp)
        idx = np.flatnonzero(u)
        if idx.size:
            zu = np.concatenate([x0[:, None], z[:, idx]], axis=1)
            sign = np.sign(np.einsum("ij,ij->j", zu[:, 1:], zu[:, :-1]))
            sign[sign == 0.0] = 1.0
            s[idx] = np.cumprod(sign)
        log_n = np.zeros(Lp)
        log_n[:L] = 0.5 * np.log(A2[:L] + C2[:L] * np.sqrt(z2))

        # Work buffers, reused by every pass (fresh large arrays cost page faults).
        x, x_old, V, diff = (np.empty((4, Lp)) for _ in range(4))
        E, W = np.empty(Lp), np.empty(Lp)
        lower = np.tri(nc, k=-1, dtype=bool) if nc > 1 else None
        for n_pass in range(self.max_passes):
            np.cumsum(log_n, out=E)
            E -= log_n
            E += E0
            Ec = E.reshape(nc, chunk)
            B = Ec.max(axis=1)
            B = B[np.maximum.accumulate(np.where(np.isfinite(B), np.arange(nc), 0))]
            np.subtract(Ec, B[:, None], out=W.reshape(nc, chunk))
            np.exp(W, out=W)
            W *= s
            np.multiply(zz, W, out=V)
            V[:, 0] = x0 * W[0]
            part = x.reshape(4, nc, chunk)
            np.cumsum(V.reshape(4, nc, chunk), axis=2, out=part)
            if lower is not None:
                gap = np.minimum(B[None, :] - B[:, None], 700.0)  # [i, m] = B_m − B_i
                part += (part[:, :, -1] @ np.where(lower, np.exp(gap), 0.0).T)[:, :, None]
            norm = np.sqrt(np.einsum("ij,ij->j", x, x))
            if not np.all(norm > 0.0):  # weights underflowed: leave this segment to stepping
                return None
            x /= norm
            if n_pass > 0:
                np.subtract(x, x_old, out=diff)
                if max(-diff.min(), diff.max()) <= self.tolerance:
                    return x[:, :L].copy()
            x, x_old = x_old, x
            d = np.einsum("ij,ij->j", x_old[:, :-1], zz[:, 1:])
            s[1:] = np.sign(d)
            s[s == 0.0] = 1.0
            d *= s[1:]
            d *= C2[1:]
            d += A2[1:]
            log_n[1:] = np.log(d)
            log_n[1:] *= 0.5
        return None

    def _fallback(
        self, j: int, Z: Array, w: Array, ok: NDArray[np.bool_], T: Array, out: dict
    ) -> int:
        """Step one sensor tick by tick (a segment the vectorised solution cannot take)."""
        settings = FilterSettings(
            G=self.g[j], R=self.r[j], max_gap_s=self.settings.max_gap_s,
            max_norm_error=self.settings.max_norm_error,
        )  # fmt: skip
        res = _step_through(Z.T[:, None], w.T[:, None], ok[:, None], T[:, None], settings)
        out["Q"][:] = res.Q[:, 0].T
        out["innovation"][:] = res.innovation[:, 0].T
        for key in ("P", "K", "S", "updated"):
            out[key][:] = getattr(res, key)[:, 0]
        return int(res.restarts[0])


def _shift_right(a: NDArray, fill: float) -> NDArray:
    """`a` delayed by one tick along its last axis, `fill` at tick 0."""
    out = np.empty_like(a)
    out[..., 0] = fill
    out[..., 1:] = a[..., :-1]
    return out
