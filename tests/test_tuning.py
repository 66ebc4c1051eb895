"""Auto-tuning G and R (legcap.tuning), against known truth and a grid search.

White measurement noise: the filter's own innovation likelihood. Correlated measurement noise
(the realistic simulator): the extrapolated prediction error of the segment axes.
"""

from dataclasses import replace

import numpy as np
import pytest

import legcap.tuning
from conftest import ROOT
from legcap import quaternion as quat
from legcap.alignment import align
from legcap.config import load_config
from legcap.evaluation import evaluate
from legcap.formats.session import read_session
from legcap.processing import read_recordings
from legcap.qkf import FilterSettings, accepted_samples, run_batch
from legcap.sources.simulator import SimulationSettings, simulate, write_simulation
from legcap.tuning import (
    _AxisPrediction,
    _GyroTracks,
    innovation_log_likelihood,
    tune,
    white_noise_truth,
)


def _session(tmp_path, settings):
    path = write_simulation(tmp_path / "s", simulate(settings))
    session = read_session(path)
    return session, read_recordings(session)


def test_white_noise_truth_follows_the_tangent_space_variance():
    # 10 000 small rotations of σ = 0.05 rad per axis: each quaternion component varies by 3σ²/16
    rng = np.random.default_rng(0)
    from legcap import quaternion as quat

    v = rng.normal(0.0, 0.05, (100_000, 3))
    angle = np.linalg.norm(v, axis=1)
    q = quat.from_axis_angle(v / angle[:, None], angle)
    base = quat.normalize(np.array([0.3, -0.5, 0.6, 0.2]))
    z = quat.multiply(base, q) - base
    g, r = white_noise_truth(0.05, 0.05 * 60.0, 60.0)
    assert np.mean(np.var(z, axis=0)) == pytest.approx(r, rel=0.02)
    assert g == pytest.approx(r)  # σ_ω T = σ_θ here


def test_tuned_g_and_r_are_within_a_factor_of_two_of_the_truth_in_the_white_noise_mode(tmp_path):
    settings = SimulationSettings.white_noise(2.0, 0.2, seconds=60, seed=7, loss=0.02)
    session, recordings = _session(tmp_path, settings)
    result = tune(align(recordings, session.config))
    g, r = white_noise_truth(np.radians(2.0), 0.2, 60.0)
    assert 0.5 < result.g / g < 2.0 and 0.5 < result.r / r < 2.0
    assert result.log_likelihood > result.start_log_likelihood


def test_white_measurement_noise_is_recognised_and_tuned_by_the_likelihood(tmp_path):
    # The filter's model holds here, so its innovation likelihood is consistent: no horizon
    settings = SimulationSettings.white_noise(2.0, 0.2, seconds=60, seed=3, loss=0.02)
    session, recordings = _session(tmp_path, settings)
    result = tune(align(recordings, session.config))
    assert result.criterion == "likelihood" and result.horizon_s == 0.0
    assert result.correlated_fraction < 0.05


@pytest.fixture(scope="module")
def realistic(tmp_path_factory):
    """The realistic simulator: white plus τ = 0.3 s correlated orientation noise, gyro bias."""
    return _session(
        tmp_path_factory.mktemp("realistic"), SimulationSettings(seconds=60, seed=8, loss=0.02)
    )


def test_correlated_measurement_noise_is_found_with_its_time_constant(realistic):
    session, recordings = realistic
    lines: list[str] = []
    result = tune(align(recordings, session.config), progress=lines.append)
    assert result.criterion == "prediction"
    # long sessions take a while: each stage says so, in a few lines (issue 15)
    assert lines[0].startswith("correlated measurement noise") and len(lines) == 2
    assert f"after {result.evaluations - 3} filter runs" in lines[1]
    # the simulator's Gauss–Markov part: (1°)² of (1.5°)² + (1°)² (31 % of the variance), τ = 0.3 s
    assert 0.2 < result.correlated_fraction < 0.45
    assert result.correlation_time_s == pytest.approx(0.3, rel=0.25)
    # the horizon is where that correlation has died out (< 0.1 %): several time constants
    assert 4 * result.correlation_time_s < result.horizon_s < 8 * result.correlation_time_s


def test_the_tuned_filter_is_within_five_percent_of_the_best_grid_value(realistic):
    session, recordings = realistic
    cfg = session.config
    result = tune(align(recordings, cfg))

    def mean_after(g: float, r: float) -> float:
        c = replace(cfg, filter=replace(cfg.filter, G=g, R=r, smoother=False))  # what tune fits
        e = evaluate(session, c, recordings=recordings).rmse_cm
        return float(np.mean([v for joint in e.values() for v in joint["after"]]))

    grid = [mean_after(1e-6, 1e-6 / ratio) for ratio in np.logspace(-5, -0.5, 19)]
    assert mean_after(result.g, result.r) <= 1.05 * min(grid)


def test_tuning_a_real_recording_gives_plausible_values():
    session = read_session(ROOT / "recordings" / "qmt_legs", load_config())
    aligned = align(read_recordings(session), session.config)
    result = tune(aligned)
    assert result.updates > 10_000 and np.isfinite(result.log_likelihood)
    assert 1e-10 <= result.g <= 1e-2 and 1e-8 <= result.r <= 1e-1
    ll, _ = innovation_log_likelihood(aligned, result.g, result.r)
    assert ll == pytest.approx(result.log_likelihood)


def test_tune_says_in_plain_words_when_the_data_ask_for_no_filtering(tmp_path):
    # Orientation output far cleaner than the gyroscope's prediction (0.02° against 0.5 rad/s):
    # the best filter follows the samples, and the summary says what that means for the user.
    settings = SimulationSettings.white_noise(0.02, 0.5, seconds=20, seed=5)
    session, recordings = _session(tmp_path, settings)
    result = tune(align(recordings, session.config))
    text = result.summary("tuned noise", 60.0)
    assert "filtering would only add lag" in text, text
    assert "not plausible" not in text


def test_the_blocked_costs_equal_their_formulas_over_the_whole_session(realistic, monkeypatch):
    """The stages go a block of ticks at a time, so a long session's temporaries stay small; with
    blocks of 500 ticks the 60-s session has eight (the last one short), and every cost equals its
    formula written over the whole session (up to the order of summation)."""
    session, recordings = realistic
    aligned = align(recordings, session.config)
    monkeypatch.setattr(legcap.tuning, "BLOCK_TICKS", 500)
    assert aligned.n_ticks > 7 * 500 and aligned.segments[0] == "pelvis"

    g, r = 1e-7, 2e-4
    res = run_batch(aligned.Z, aligned.omega, aligned.valid, aligned.T, FilterSettings(G=g, R=r))
    _K, nu, S = res.diagnostics()
    fused = res.updated & np.isfinite(S)
    ll = -0.5 * np.sum(4.0 * np.log(2.0 * np.pi * S[fused]) + np.sum(nu[fused] ** 2, -1) / S[fused])
    got, updates = innovation_log_likelihood(aligned, g, r)
    assert got == pytest.approx(ll, rel=1e-12) and updates == fused.sum()

    tracks = _GyroTracks(aligned, 0.5)
    track, piece = tracks.track, tracks.piece
    ok = accepted_samples(aligned.Z, aligned.valid, FilterSettings().max_norm_error)[..., None]
    u = quat.multiply(
        np.where(ok, quat.normalize(np.where(ok, aligned.Z, 1.0)), np.nan), quat.conjugate(track)
    )
    np.testing.assert_array_equal(tracks.u, u)
    lags = np.array([1, 7, 90])
    V = []
    for L in lags:
        d = np.abs(np.sum(u[:-L] * u[L:], axis=-1))
        same = np.isfinite(d) & (piece[:-L] == piece[L:])
        V.append(np.mean(4.0 * (1.0 - np.minimum(d[same], 1.0) ** 2)))
    np.testing.assert_allclose(tracks.variogram(lags), V, rtol=1e-12)

    H, axes = 100, np.tile([1.0, 0.0, 0.0], (5, 1))
    criterion = _AxisPrediction(tracks, H, axes)
    n = aligned.n_ticks - 2 * H  # ticks whose both references exist

    def in_pelvis(q):  # each leg sensor relative to the pelvis sensor
        return quat.multiply(quat.conjugate(q[:, [0]]), q[:, 1:])

    c = quat.rotate(track[:n, 1:], axes[1:])
    references = [quat.rotate(in_pelvis(u)[L:][:n], c) for L in (H, 2 * H)]
    usable = np.ones((n, 4), bool)
    for L, x_ref in zip((H, 2 * H), references, strict=True):
        same = piece[L:][:n] == piece[:n]
        usable &= (same & same[:, [0]])[:, 1:] & np.all(np.isfinite(x_ref), axis=-1)
    for log10_ratio in (-4.0, -2.5):
        settings = FilterSettings(G=10.0**log10_ratio, R=1.0)
        Q = run_batch(aligned.Z, aligned.omega, aligned.valid, aligned.T, settings).Q
        x_hat = quat.rotate(in_pelvis(quat.multiply(Q, quat.conjugate(track)))[:n], c)
        both = usable & np.all(np.isfinite(x_hat), axis=-1)
        C = [np.mean(np.sum((x_hat - x_ref) ** 2, axis=-1)[both]) for x_ref in references]
        assert criterion(log10_ratio) == pytest.approx(2.0 * C[0] - C[1], rel=1e-12)
