"""The Rauch–Tung–Striebel backward pass over the quaternion Kalman filter (`legcap.qkf`), for
recorded sessions (`legcap.processing`): the same model, zero lag, linear in the length.

`smooth` runs over a `run_batch` result of the same inputs and settings, backward through each
segment of the forward pass (from a (re)start to the last tick before the sensor is lost or
restarts), with the forward pass's F, G and P; compiled with numba like the filter.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from legcap.compiled import announced_if_slow, njit
from legcap.qkf import (
    FilterResult,
    FilterSettings,
    _interval,
    _intervals,
    full_covariance,
    noise_diagonal,
    probe_session,
    run_batch,
)
from legcap.qkf import warm_up as warm_up_filter
from legcap.types import Array, BoolArray


def warm_up(
    settings: FilterSettings | None = None, notice: Callable[[str], None] | None = None
) -> None:
    """`legcap.qkf.warm_up(batch=True)` and the backward pass's kernel for `settings` (compiled
    the first run after an install, else loaded from numba's cache); `notice` hears when that
    takes a while."""
    settings = settings or FilterSettings()
    warm_up_filter(settings, notice, batch=True)
    full = full_covariance(settings)
    if full in _WARM:
        return
    with announced_if_slow(notice):
        probe, Z, omega, valid = probe_session(full)
        smooth(Z, omega, valid, 1 / 60, run_batch(Z, omega, valid, 1 / 60, probe), probe)
    _WARM.add(full)


#: The covariance forms (4×4 or not) whose backward pass `warm_up` has loaded in this process.
_WARM: set[bool] = set()


@njit(cache=True)
def _replay_rates(
    Z: Array, valid: BoolArray, tol: float, W: Array, updated: BoolArray, restart: BoolArray,
    out: Array,
) -> None:  # fmt: skip
    """Replay the forward pass's bookkeeping in one pass over the inputs: restart[t] = the sample
    was accepted (as `_begin_tick` decides) but not fused, i.e. the sensor (re)started there;
    out[t] = the body rate (rad/s) tick t carries into the next prediction (`_keep_rate`): a
    fused or restarting sample with a finite gyroscope sets it, a restart without one sets zero,
    anything else keeps the last."""
    N, n = updated.shape
    w = np.zeros((n, 3))
    for t in range(N):  # ticks outer, sensors inner: the arrays' memory order
        for j in range(n):
            z0, z1, z2, z3 = Z[t, j, 0], Z[t, j, 1], Z[t, j, 2], Z[t, j, 3]
            norm = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2 + z3 * z3)
            accepted = valid[t, j] and math.isfinite(norm) and abs(norm - 1.0) <= tol
            restart[t, j] = accepted and not updated[t, j]
            if restart[t, j] or updated[t, j]:
                finite = True
                for i in range(3):
                    finite = finite and math.isfinite(W[t, j, i])
                if finite:
                    for i in range(3):
                        w[j, i] = W[t, j, i]
                elif restart[t, j]:
                    for i in range(3):
                        w[j, i] = 0.0
            for i in range(3):
                out[t, j, i] = w[j, i]


def smooth(
    Z: ArrayLike,
    omega: ArrayLike,
    valid: ArrayLike,
    T: ArrayLike,
    result: FilterResult,
    settings: FilterSettings | None = None,
    overwrite: bool = False,
) -> FilterResult:
    """The RTS smoother over a `run_batch` result of the same inputs and settings.

    Backward from the last tick of each segment (a segment runs from a (re)start to the last tick
    before the sensor is lost or restarts — the forward pass's own segmentation), with the forward
    pass's F (eq. 1, the rate of `_replay_rates`), G and its P:
    `C = P_t Fᵀ (P⁻_{t+1})⁻¹`, `Q̂_t = Q_t + C (Q̂_{t+1} − F Q_t)`, `P̂_t = P_t + C (P̂_{t+1} − P⁻_{t+1}) Cᵀ`,
    with `Q̂_{t+1}` moved to the hemisphere of `F Q_t` and `Q̂_t` renormalised (as the forward pass).
    Returns `result` with Q and P replaced by the smoothed ones (the same shapes and NaNs); K,
    innovation, S and the counts stay the forward pass's. Cost: one pass, linear in N.
    `overwrite`: the smoothed Q and P are written into `result`'s arrays, which then no longer
    hold the forward pass's (no second copy: 41 MB of a 1-hour session). The backward pass reads
    Q_t and P_t before it writes tick t, and tick t+1 only where it is already smoothed.
    """
    cfg = settings or FilterSettings()
    Z = np.ascontiguousarray(Z, dtype=float)
    N, n = Z.shape[:2]
    Tn = _intervals(T, N, n)
    restart, rates = np.empty((N, n), np.bool_), np.empty((N, n, 3))
    _replay_rates(
        Z, np.ascontiguousarray(valid, dtype=bool).reshape(N, n), cfg.max_norm_error,
        np.ascontiguousarray(omega, dtype=float).reshape(N, n, 3),
        np.ascontiguousarray(result.updated), restart, rates,
    )  # fmt: skip
    G = noise_diagonal(cfg.G, n, "G")
    if overwrite:
        Qs, Ps = result.Q, result.P
    elif result.isotropic:  # writes every tick: no copy of the forward pass's Q and P first
        Qs, Ps = np.empty_like(result.Q), np.empty_like(result.P)
    else:
        Qs, Ps = result.Q.copy(), result.P.copy()
    if result.isotropic:
        _smooth_isotropic(Tn, rates, restart, G[:, 0].copy(), result.Q, result.P, Qs, Ps)
    else:
        _smooth_full(Tn, rates, restart, G, result.Q, result.P, Qs, Ps)
    return FilterResult(
        Q=Qs, P=Ps, K=result.K, innovation=result.innovation, S=result.S, updated=result.updated,
        missing=result.missing, rejected=result.rejected, restarts=result.restarts,
    )  # fmt: skip


@njit(cache=True, inline="always")
def _linked(Q: Array, restart: BoolArray, t: int, j: int) -> bool:
    """Tick t+1 follows from tick t by a prediction (both estimated, t+1 not a restart)."""
    return not (restart[t + 1, j] or math.isnan(Q[t, j, 0]) or math.isnan(Q[t + 1, j, 0]))


@njit(cache=True, inline="always")
def _smoothed_step(
    Q: Array, Qs: Array, t: int, j: int, h: tuple[float, float, float], C: Array, m: Array
) -> None:
    """Qs[t] = Q[t] + C (Qs[t+1] − F Q[t]) with Qs[t+1] sign-aligned to m = F Q[t]; renormalised."""
    hx, hy, hz = h
    w, x, y, z = Q[t, j, 0], Q[t, j, 1], Q[t, j, 2], Q[t, j, 3]
    m[0] = w - x * hx - y * hy - z * hz
    m[1] = x + w * hx + y * hz - z * hy
    m[2] = y - x * hz + w * hy + z * hx
    m[3] = z + x * hy - y * hx + w * hz
    s = Qs[t + 1, j]
    sign = -1.0 if s[0] * m[0] + s[1] * m[1] + s[2] * m[2] + s[3] * m[3] < 0.0 else 1.0
    d0, d1 = sign * s[0] - m[0], sign * s[1] - m[1]
    d2, d3 = sign * s[2] - m[2], sign * s[3] - m[3]
    norm = 0.0
    for i in range(4):
        v = Q[t, j, i] + C[i, 0] * d0 + C[i, 1] * d1 + C[i, 2] * d2 + C[i, 3] * d3
        m[i] = v
        norm += v * v
    norm = math.sqrt(norm)
    for i in range(4):
        Qs[t, j, i] = m[i] / norm


@njit(cache=True, inline="always")
def _transition(T: Array, rates: Array, t: int, j: int, F: Array) -> tuple[float, float, float]:
    """F of the prediction into tick t+1 (eq. 1) from the rate tick t carries."""
    tt = _interval(T, t + 1, j)
    hx = 0.5 * tt * rates[t, j, 0]
    hy = 0.5 * tt * rates[t, j, 1]
    hz = 0.5 * tt * rates[t, j, 2]
    F[0, 0], F[0, 1], F[0, 2], F[0, 3] = 1.0, -hx, -hy, -hz
    F[1, 0], F[1, 1], F[1, 2], F[1, 3] = hx, 1.0, hz, -hy
    F[2, 0], F[2, 1], F[2, 2], F[2, 3] = hy, -hz, 1.0, hx
    F[3, 0], F[3, 1], F[3, 2], F[3, 3] = hz, hy, -hx, 1.0
    return hx, hy, hz


@njit(cache=True)
def _smooth_isotropic(
    T: Array, rates: Array, restart: BoolArray, g: Array, Q: Array, p: Array, Qs: Array,
    ps: Array,
) -> None:  # fmt: skip
    """Scalar covariances: FᵀF = FFᵀ = c·I (c = 1 + |h|²), so C = (p/p⁻) Fᵀ and
    p̂_t = p_t + (p_t/p⁻)² c (p̂_{t+1} − p⁻).

    `_smoothed_step` and `_transition` written out on scalars, with C = a·Fᵀ never stored: F and
    C as arrays cost 32 stores and loads per tick (`smooth` on a 10-minute session of 5 sensors
    took 13.5 ms with them, 10 ms without; the same bits either way). Every tick of Qs and ps is
    written: the forward pass's where the tick does not link to the next (a segment's last tick,
    or NaN), so that `smooth` need not copy them in first (one pass less over 7 MB on 10 minutes).
    """
    N, n = p.shape
    if N == 0:
        return
    for j in range(n):
        Qs[N - 1, j, 0], Qs[N - 1, j, 1] = Q[N - 1, j, 0], Q[N - 1, j, 1]
        Qs[N - 1, j, 2], Qs[N - 1, j, 3] = Q[N - 1, j, 2], Q[N - 1, j, 3]
        ps[N - 1, j] = p[N - 1, j]
    for t in range(N - 2, -1, -1):  # ticks outer, sensors inner: the arrays' memory order
        for j in range(n):
            if not _linked(Q, restart, t, j):
                Qs[t, j, 0], Qs[t, j, 1] = Q[t, j, 0], Q[t, j, 1]
                Qs[t, j, 2], Qs[t, j, 3] = Q[t, j, 2], Q[t, j, 3]
                ps[t, j] = p[t, j]
                continue
            tt = _interval(T, t + 1, j)
            hx, hy, hz = (
                0.5 * tt * rates[t, j, 0],
                0.5 * tt * rates[t, j, 1],
                0.5 * tt * rates[t, j, 2],
            )
            c = 1.0 + hx * hx + hy * hy + hz * hz
            pm = p[t, j] * c + g[j]
            a = p[t, j] / pm
            w, x, y, z = Q[t, j, 0], Q[t, j, 1], Q[t, j, 2], Q[t, j, 3]
            m0 = w - x * hx - y * hy - z * hz  # F Q_t (eq. 1)
            m1 = x + w * hx + y * hz - z * hy
            m2 = y - x * hz + w * hy + z * hx
            m3 = z + x * hy - y * hx + w * hz
            s0, s1, s2, s3 = Qs[t + 1, j, 0], Qs[t + 1, j, 1], Qs[t + 1, j, 2], Qs[t + 1, j, 3]
            sign = -1.0 if s0 * m0 + s1 * m1 + s2 * m2 + s3 * m3 < 0.0 else 1.0
            d0, d1 = sign * s0 - m0, sign * s1 - m1
            d2, d3 = sign * s2 - m2, sign * s3 - m3
            ax, ay, az = a * hx, a * hy, a * hz  # C = a Fᵀ: rows (a, ±ah…)
            v0 = w + a * d0 + ax * d1 + ay * d2 + az * d3
            v1 = x - ax * d0 + a * d1 - az * d2 + ay * d3
            v2 = y - ay * d0 + az * d1 + a * d2 - ax * d3
            v3 = z - az * d0 - ay * d1 + ax * d2 + a * d3
            norm = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2 + v3 * v3)
            Qs[t, j, 0], Qs[t, j, 1], Qs[t, j, 2], Qs[t, j, 3] = (
                v0 / norm, v1 / norm, v2 / norm, v3 / norm,
            )  # fmt: skip
            ps[t, j] = p[t, j] + a * a * c * (ps[t + 1, j] - pm)


@njit(cache=True)
def _smooth_full(
    T: Array, rates: Array, restart: BoolArray, G: Array, Q: Array, P: Array, Qs: Array,
    Ps: Array,
) -> None:  # fmt: skip
    """4×4 covariances (diagonal G): C = P Fᵀ (P⁻)⁻¹, P̂ = P + C (P̂_{t+1} − P⁻) Cᵀ."""
    N, n = P.shape[:2]
    F, m = np.empty((4, 4)), np.empty(4)
    for t in range(N - 2, -1, -1):
        for j in range(n):
            if not _linked(Q, restart, t, j):
                continue
            h = _transition(T, rates, t, j, F)
            Pt = P[t, j]
            Pm = F @ Pt @ F.T + np.diag(G[j])
            C = np.linalg.solve(Pm, F @ Pt).T  # P Fᵀ P⁻⁻¹ (P, P⁻ symmetric)
            _smoothed_step(Q, Qs, t, j, h, C, m)
            Pn = Pt + C @ (Ps[t + 1, j] - Pm) @ C.T
            Ps[t, j] = 0.5 * (Pn + Pn.T)
