"""Tune G and R from a session: maximise the likelihood of the filter's innovations (pure numerics).

For isotropic noise the filter's innovation ν = Z − Q⁻ at an update is modelled as Gaussian with
covariance S = (p⁻ + r)·I (4 components), so the log-likelihood of a session is

    ℓ(g, r) = −½ Σ_updates [4 ln(2π s) + |ν|² / s].

Unlike the estimate (which depends on g/r only), ℓ depends on both: r sets the scale of the
innovations, g/r their time structure. `tune` maximises ℓ over (log10 g, log10 r) with
scipy's Nelder–Mead from the current values; each evaluation is one batch run of the filter.

True values for the check: a unit quaternion perturbed by a small rotation of white per-axis
variance σ² (rad²) moves each of its 4 components by (3/16)σ² on average (the perturbation
½ q ⊗ [0, δθ] lies in the 3-D tangent space: trace (σ²/4)·3, spread over 4 components). So white
orientation noise σ_θ gives r = 3σ_θ²/16, and white gyroscope noise σ_ω (rad/s) over a tick T gives
g = 3(σ_ω T)²/16 (`white_noise_truth`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from app.alignment import AlignedStreams
from app.qkf import FilterSettings, run_batch

#: The search range (per-tick variances), the same as the dashboard's sliders.
LOG10_G_RANGE = (-10.0, -2.0)
LOG10_R_RANGE = (-8.0, -1.0)


@dataclass(frozen=True)
class TuneResult:
    """The maximum-likelihood g and r, ℓ there and at the start, and the cost of the search."""

    g: float
    r: float
    log_likelihood: float
    start_log_likelihood: float
    evaluations: int
    updates: int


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
    ok = res.updated & np.isfinite(res.S)
    s = res.S[ok]
    nu2 = np.sum(res.innovation[ok] ** 2, axis=-1)
    return float(-0.5 * np.sum(4.0 * np.log(2.0 * np.pi * s) + nu2 / s)), int(s.size)


def tune(
    aligned: AlignedStreams, g0: float = 1e-6, r0: float = 4e-4, max_gap_s: float = 0.5
) -> TuneResult:
    """Maximum-likelihood isotropic g and r for one session (all sensors share them)."""
    lo = np.array([LOG10_G_RANGE[0], LOG10_R_RANGE[0]])
    hi = np.array([LOG10_G_RANGE[1], LOG10_R_RANGE[1]])

    def cost(x: np.ndarray) -> float:
        x = np.clip(x, lo, hi)
        return -innovation_log_likelihood(aligned, 10.0 ** x[0], 10.0 ** x[1], max_gap_s)[0]

    x0 = np.clip([math.log10(g0), math.log10(r0)], lo, hi)
    start = -cost(x0)
    simplex = x0 + np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])  # a decade in each direction
    found = minimize(
        cost, x0, method="Nelder-Mead",
        options={"xatol": 0.01, "fatol": 0.1, "initial_simplex": simplex},
    )  # fmt: skip
    x = np.clip(found.x, lo, hi)
    best, updates = innovation_log_likelihood(aligned, 10.0 ** x[0], 10.0 ** x[1], max_gap_s)
    return TuneResult(10.0 ** x[0], 10.0 ** x[1], best, start, int(found.nfev) + 2, updates)


def white_noise_truth(
    orientation_noise_rad: float, gyro_noise_rad_s: float, rate_hz: float
) -> tuple[float, float]:
    """(g, r) that white orientation noise σ_θ (rad, per axis) and white gyroscope noise σ_ω
    (rad/s, per axis) amount to for this filter at `rate_hz` (module docstring)."""
    T = 1.0 / rate_hz
    return 3.0 * (gyro_noise_rad_s * T) ** 2 / 16.0, 3.0 * orientation_noise_rad**2 / 16.0
