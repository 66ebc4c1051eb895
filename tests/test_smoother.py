"""The Rauch–Tung–Striebel smoother over the paper's filter (legcap.smoother.smooth): exact against a
plain backward pass written from the RTS equations, and more accurate than the filter where the
filter's model holds."""

from __future__ import annotations

import numpy as np
import pytest
from test_qkf import T60, random_session, reference_loop

from legcap import quaternion as quat
from legcap.qkf import FilterSettings, run_batch
from legcap.smoother import smooth


def reference_rts(Z, omega, valid, T, G, R):
    """One sensor, 4×4 matrices: the forward filter of test_qkf (eqs. 1–8, conventions.md) with
    each tick's P and its prediction's F and P⁻, then x̂_t = x_t + C (x̂_{t+1} − F x_t),
    C = P_t Fᵀ (P⁻)⁻¹, within each run of ticks linked by a prediction (a restart or a lost tick
    cuts the run)."""
    rec = {}
    Qs = reference_loop(Z, omega, valid, T, G, R, record=rec)
    out = Qs.copy()
    for t in range(len(Z) - 2, -1, -1):
        if not rec["linked"][t + 1]:
            continue
        F, Pm = rec["F"][t + 1], rec["Pm"][t + 1]
        C = rec["P"][t] @ F.T @ np.linalg.inv(Pm)
        m = F @ Qs[t]
        nxt = out[t + 1] if out[t + 1] @ m >= 0 else -out[t + 1]
        x = Qs[t] + C @ (nxt - m)
        out[t] = x / np.linalg.norm(x)
    return out


@pytest.mark.parametrize(
    ("G", "R"),
    [(1e-6, 4e-4), (np.array([1e-6, 2e-6, 1e-6, 3e-6]), np.array([4e-4, 1e-4, 2e-4, 4e-4]))],
    ids=["isotropic", "diagonal"],
)
def test_smoother_follows_the_rts_equations_through_losses_gaps_and_restarts(G, R):
    N, n = 3000, 3
    Z, W, valid = random_session(N, n, 7, gap=(1200, 40, 1))
    W[::97, 2] = np.nan  # gyroscope gaps: the last rate is kept, as the forward pass does
    T = np.full(N, T60)
    settings = FilterSettings(G=G, R=R)
    forward = run_batch(Z, W, valid, T, settings)
    smoothed = smooth(Z, W, valid, T, forward, settings)
    assert forward.restarts.tolist() == [1, 2, 1]
    for j in range(n):
        Gd, Rd = np.broadcast_to(G, (4,)), np.broadcast_to(R, (4,))
        ref = reference_rts(Z[:, j], W[:, j], valid[:, j], T, Gd, Rd)
        np.testing.assert_allclose(smoothed.Q[:, j], ref, atol=1e-9, rtol=0, equal_nan=True)
    # The forward pass is untouched, the NaNs (not started, lost) are the same.
    np.testing.assert_array_equal(np.isnan(smoothed.Q), np.isnan(forward.Q))
    assert smoothed.P.shape == forward.P.shape


@pytest.mark.parametrize("G", [1e-6, np.array([1e-6, 2e-6, 1e-6, 3e-6])], ids=["isotropic", "4x4"])
def test_smoothing_over_the_forward_arrays_gives_the_same_bits_and_no_diagnostics_are_needed(G):
    # The data path keeps one copy: the filter without K, ν, S, the smoother over its Q and P.
    Z, W, valid = random_session(3000, 3, 5, gap=(1200, 40, 1))
    settings = FilterSettings(G=G)
    kept = smooth(Z, W, valid, T60, run_batch(Z, W, valid, T60, settings), settings)
    lean = run_batch(Z, W, valid, T60, settings, diagnostics=False)
    Q, P = lean.Q, lean.P
    over = smooth(Z, W, valid, T60, lean, settings, overwrite=True)
    assert over.Q is Q and over.P is P
    np.testing.assert_array_equal(over.Q, kept.Q)
    np.testing.assert_array_equal(over.P, kept.P)
    assert over.K is None and over.innovation is None and over.S is None


def test_smoothed_quaternions_are_sign_continuous_and_unit():
    Z, W, valid = random_session(2000, 2, 11)
    settings = FilterSettings()
    res = smooth(Z, W, valid, T60, run_batch(Z, W, valid, T60, settings), settings)
    q = res.Q
    ok = np.isfinite(q[1:, :, 0]) & np.isfinite(q[:-1, :, 0])
    assert np.all(np.sum(q[1:] * q[:-1], axis=-1)[ok] > 0.9)
    np.testing.assert_allclose(np.linalg.norm(q[np.isfinite(q[..., 0])], axis=-1), 1.0, atol=1e-12)


def test_smoother_error_is_below_the_filters_on_white_noise():
    from legcap.sources.simulator import SimulationSettings, simulate
    from legcap.tuning import white_noise_truth

    sim = simulate(SimulationSettings.white_noise(seconds=30, seed=3))
    s = sim.settings
    g, r = white_noise_truth(np.radians(s.orientation_noise_deg), s.gyro_noise_rad_s, s.rate_hz)
    settings = FilterSettings(G=g, R=r)
    Z, W, valid = sim.q_meas, sim.gyr_meas, sim.received
    forward = run_batch(Z, W, valid, T60, settings)
    smoothed = smooth(Z, W, valid, T60, forward, settings)

    def error_deg(q):
        d = np.abs(np.sum(q * sim.q_true, axis=-1)).clip(max=1)
        return np.degrees(np.sqrt(np.nanmean((2 * np.arccos(d)) ** 2)))

    raw = error_deg(quat.normalize(Z))
    filtered, smooth_err = error_deg(forward.Q), error_deg(smoothed.Q)
    assert smooth_err < 0.85 * filtered < 0.85 * raw, (raw, filtered, smooth_err)


# -- On DOT-like output (the device's own fusion and smoothing): never worse than raw -------------

MOTIONS = {
    "walking 1 Hz": {"motion": "walking", "cycle_s": 1.0},
    "pedalling 60 rpm": {"cadence_rpm": 60.0},
    "pedalling 90 rpm": {"cadence_rpm": 90.0},
}


@pytest.fixture(scope="module", params=list(MOTIONS))
def dot_like_scores(request, tmp_path_factory):
    """{estimate: (knee/ankle 3-D position RMSE cm per joint, knee flexion RMSE ° per side)} of
    a 30 s DOT-like session at the default G and R, raw / filtered / smoothed."""
    from dataclasses import replace

    from legcap.evaluation import evaluate
    from legcap.formats.session import read_session
    from legcap.sources.simulator import SimulationSettings, simulate, write_simulation

    settings = SimulationSettings.dot_like(seconds=30, seed=1, **MOTIONS[request.param])
    path = write_simulation(tmp_path_factory.mktemp("dot") / "s", simulate(settings))
    session = read_session(path)
    out = {}
    for name, smoother in (("filtered", False), ("smoothed", True)):
        cfg = replace(session.config, filter=replace(session.config.filter, smoother=smoother))
        e = evaluate(session, cfg)
        for stage, key in (("before", "raw"), ("after", name)):
            pos = {j: float(np.linalg.norm(v[stage])) for j, v in e.rmse_cm.items()}
            flex = {side: v[stage] for side, v in e.knee_flexion_rmse_deg.items()}
            out[key] = (pos, flex)
    return request.param, out


def test_on_dot_like_output_filtered_and_smoothed_positions_are_never_worse_than_raw(
    dot_like_scores,
):
    motion, s = dot_like_scores
    for joint, raw in s["raw"][0].items():
        filtered, smoothed = s["filtered"][0][joint], s["smoothed"][0][joint]
        assert smoothed <= filtered <= raw, (motion, joint, raw, filtered, smoothed)


def test_on_dot_like_output_smoothed_knee_flexion_is_never_worse_than_filtered_or_raw(
    dot_like_scores,
):
    motion, s = dot_like_scores
    for side, raw in s["raw"][1].items():
        filtered, smoothed = s["filtered"][1][side], s["smoothed"][1][side]
        assert filtered <= raw and smoothed <= raw, (motion, side, raw, filtered, smoothed)
        assert smoothed <= filtered, (motion, side, raw, filtered, smoothed)


def test_on_the_demo_session_both_estimates_remove_at_least_30_percent_of_the_position_error():
    from dataclasses import replace

    from legcap.bundled import DEMO_SESSION
    from legcap.config import load_config
    from legcap.evaluation import evaluate
    from legcap.formats.session import read_session

    session = read_session(DEMO_SESSION, load_config())
    for smoother in (False, True):
        cfg = replace(session.config, filter=replace(session.config.filter, smoother=smoother))
        e = evaluate(session, cfg)
        for joint, v in e.rmse_cm.items():
            before, after = np.linalg.norm(v["before"]), np.linalg.norm(v["after"])
            assert after <= 0.7 * before, (smoother, joint, before, after)


def test_interval_rates_average_each_step_and_keep_the_tick_rate_next_to_a_gap():
    from legcap.processing import interval_rates

    w = np.array([[1.0, 0, 0], [3.0, 0, 0], [np.nan] * 3, [5.0, 0, 0], [7.0, 0, 0]])[:, None]
    got = interval_rates(w)[:, 0, 0]
    np.testing.assert_array_equal(got, [2.0, 3.0, np.nan, 6.0, 7.0])


def test_the_config_key_takes_true_or_false_only():
    from legcap.config import Config, parse_config_mapping
    from legcap.errors import UserError

    cfg = parse_config_mapping({"filter": {"smoother": False}}, "test.yaml", Config())
    assert cfg.filter.smoother is False and Config().filter.smoother is True
    for bad in ("yes", 1, None, [True]):
        with pytest.raises(UserError, match=r"test.yaml: filter.smoother: expected true or false"):
            parse_config_mapping({"filter": {"smoother": bad}}, "test.yaml", Config())


def test_legcap_evaluate_names_its_estimate_and_causal_gives_the_papers_filter(tmp_path):
    import json
    import subprocess
    import sys

    from legcap.sources.simulator import SimulationSettings, simulate, write_simulation

    path = write_simulation(tmp_path / "s", simulate(SimulationSettings(seconds=20, seed=2)))
    runs = {}
    for extra in ([], ["--causal"]):
        out = subprocess.run(
            [sys.executable, "-m", "legcap", "evaluate", str(path), "--json", *extra],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        runs[bool(extra)] = json.loads(out.stdout)
    assert runs[False]["estimate"] == "smoothed (forward–backward)"
    assert runs[True]["estimate"] == "filtered (causal, as the paper)"
    assert (
        runs[False]["rmse_cm"]["knee_left"]["after"] != runs[True]["rmse_cm"]["knee_left"]["after"]
    )
