"""The quaternion Kalman filter bank against the pinned test vector and a plain reference loop."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_file
from legcap import quaternion as quat
from legcap.qkf import FilterBank, FilterSettings, noise_diagonal, run_batch, steady_gain
from legcap.smoother import smooth

T60 = 1 / 60


def reference_loop(Z, omega, valid, T, G, R, max_gap_s=0.5, max_norm_error=0.1, record=None):
    """The filter written straight from eqs. 1–8 and conventions.md, one sensor, 4×4 matrices.

    `record` (a dict), when given, receives per tick P, the prediction's F and P⁻ (zeros at a
    (re)start) and `linked` (the tick follows from the previous one by a prediction)."""
    N = len(Z)
    if record is not None:
        record.update(
            P=np.full((N, 4, 4), np.nan), F=np.zeros((N, 4, 4)), Pm=np.zeros((N, 4, 4)),
            linked=np.zeros(N, bool),
        )  # fmt: skip
    G, R = np.diag(G), np.diag(R)
    Q = P = None
    w_last = np.zeros(3)
    since = np.inf
    out = np.full((N, 4), np.nan)
    for t in range(N):
        z = Z[t]
        ok = (
            bool(valid[t])
            and np.all(np.isfinite(z))
            and abs(np.linalg.norm(z) - 1) <= max_norm_error
        )
        since += T[t]
        fresh = since <= max_gap_s + 1e-9
        if ok and not fresh:  # (re)start from the measurement
            Q, P = z / np.linalg.norm(z), R.copy()
            w_last = omega[t] if np.all(np.isfinite(omega[t])) else np.zeros(3)
            since = 0.0
            out[t] = Q
            if record is not None:
                record["P"][t] = P
            continue
        if Q is None:
            continue
        wx, wy, wz = 0.5 * T[t] * w_last
        F = np.array(
            [[1, -wx, -wy, -wz], [wx, 1, wz, -wy], [wy, -wz, 1, wx], [wz, wy, -wx, 1]]
        )  # eq. 1
        Qm = F @ Q  # eq. 4
        Pm = F @ P @ F.T + G  # eq. 5
        if ok:
            if z @ Qm < 0:
                z = -z
            K = Pm @ np.linalg.inv(R + Pm)  # eq. 6 (H = I)
            Q = Qm + K @ (z - Qm)  # eq. 7
            P = (np.eye(4) - K) @ Pm  # eq. 8
            if np.all(np.isfinite(omega[t])):
                w_last = omega[t]
            since = 0.0
        else:
            Q, P = Qm, Pm
        Q = Q / np.linalg.norm(Q)
        if fresh or ok:
            out[t] = Q
            if record is not None:
                record["P"][t], record["F"][t], record["Pm"][t] = P, F, Pm
                record["linked"][t] = t > 0 and not np.isnan(out[t - 1, 0])
    return out


def random_session(N, n, seed, *, loss=0.05, noise=0.02, gap=None):
    """Random motion, noisy measurements with random signs, losses and optionally a long gap."""
    rng = np.random.default_rng(seed)
    w = rng.normal(0, 2.0, (N, n, 3))
    q = np.empty((N, n, 4))
    q[0] = quat.normalize(rng.normal(size=(n, 4)))
    for t in range(1, N):
        q[t] = quat.normalize(
            quat.multiply(q[t - 1], np.concatenate([np.ones((n, 1)), w[t - 1] * T60 / 2], 1))
        )
    Z = quat.normalize(q + rng.normal(0, noise, (N, n, 4))) * rng.choice([-1.0, 1.0], (N, n, 1))
    valid = rng.random((N, n)) > loss
    if gap is not None:
        start, length, sensor = gap
        valid[start : start + length, sensor] = False
    Z[~valid] = np.nan
    w_meas = np.where(valid[..., None], w + rng.normal(0, 0.01, w.shape), np.nan)
    return Z, w_meas, valid


@pytest.fixture(scope="module")
def vector():
    tv = json.loads(shared_file("reference/qkf_test_vector.json").read_text())
    Z = np.array([z if z is not None else [np.nan] * 4 for z in tv["Z"]])[:, None]
    W = np.array([w if w is not None else [np.nan] * 3 for w in tv["gyr_rad_s"]])[:, None]
    return tv, Z, W, np.array(tv["valid"])[:, None]


def test_streaming_steps_reproduce_the_pinned_test_vector(vector):
    tv, Z, W, valid = vector
    bank = FilterBank(1, FilterSettings(G=tv["g"], R=tv["r"]))
    steps = [bank.step(Z[t], W[t], valid[t], tv["T_s"]) for t in range(len(Z))]
    Q = np.concatenate([s.Q[:, 0] for s in steps])
    np.testing.assert_allclose(Q, tv["expected_Q"], atol=1e-12, rtol=0)
    np.testing.assert_allclose(
        np.concatenate([s.P[:, 0] for s in steps]), tv["expected_p"], atol=1e-15, rtol=1e-12
    )


def test_batch_pass_reproduces_the_pinned_test_vector(vector):
    tv, Z, W, valid = vector
    res = run_batch(Z, W, valid, tv["T_s"], FilterSettings(G=tv["g"], R=tv["r"]))
    np.testing.assert_allclose(res.Q[:, 0], tv["expected_Q"], atol=1e-12, rtol=0)
    np.testing.assert_allclose(res.P[:, 0], tv["expected_p"], atol=1e-15, rtol=1e-12)
    expected_k = np.array([np.nan if k is None else k for k in tv["expected_k"]])
    np.testing.assert_allclose(res.K[:, 0], expected_k, atol=1e-12, rtol=0, equal_nan=True)
    assert res.missing[0] == 1 and res.rejected[0] == 0 and res.restarts[0] == 1


@pytest.mark.parametrize("seed", [1, 2])
def test_batch_and_steps_match_the_reference_loop_on_long_random_input(seed):
    N, n = 6000, 3
    Z, W, valid = random_session(N, n, seed, gap=(2000, 40, 1))
    T = np.full(N, T60)
    settings = FilterSettings(G=1e-6, R=4e-4)
    batch = run_batch(Z, W, valid, T, settings)
    bank = FilterBank(n, settings)
    stepped = np.concatenate([bank.step(Z[t], W[t], valid[t], T[t]).Q for t in range(N)])
    for j in range(n):
        ref = reference_loop(Z[:, j], W[:, j], valid[:, j], T, np.full(4, 1e-6), np.full(4, 4e-4))
        np.testing.assert_allclose(batch.Q[:, j], ref, atol=1e-9, rtol=0, equal_nan=True)
        np.testing.assert_allclose(stepped[:, j], ref, atol=1e-9, rtol=0, equal_nan=True)
    assert batch.restarts.tolist() == [1, 2, 1]  # the 40-tick gap (0.67 s) restarts sensor 1


@pytest.mark.parametrize("G", [1e-6, (1e-6, 2e-6, 1e-6, 1e-6)], ids=["scalar", "4x4"])
def test_without_diagnostics_the_estimate_and_the_counts_are_the_same(G):
    Z, W, valid = random_session(2000, 3, 4, gap=(700, 40, 1))
    settings = FilterSettings(G=G)
    full = run_batch(Z, W, valid, T60, settings)
    lean = run_batch(Z, W, valid, T60, settings, diagnostics=False)
    for name in ("Q", "P", "updated", "missing", "rejected", "restarts"):
        np.testing.assert_array_equal(getattr(lean, name), getattr(full, name), err_msg=name)
    assert lean.K is None and lean.innovation is None and lean.S is None
    with pytest.raises(ValueError, match="without diagnostics"):
        lean.diagnostics()


def test_the_scalar_kernel_gives_every_output_of_the_4x4_one():
    """The isotropic kernel (sensors in blocks of ticks, state in locals) against the general
    4×4 kernel with the same isotropic noise, on everything the filter handles: losses, a long
    gap (restart), rejected samples, unknown rates, an odd sensor count and a partial block."""
    N, n = 1300, 3
    Z, W, valid = random_session(N, n, 7, gap=(500, 40, 2))
    Z[[100, 700], 0], valid[[100, 700], 0] = (1.5, 0.0, 0.0, 0.0), True  # off unit norm: rejected
    W[300:310, 1] = np.nan  # rates unknown while the samples arrive
    T = np.where(np.arange(N)[:, None] % 97 == 0, 0.02, T60) * np.ones(n)
    settings = FilterSettings(G=1e-6, R=4e-4)
    scalar = run_batch(Z, W, valid, T, settings)
    general = FilterBank(n, settings)
    general._full = True  # the 4×4 path with the same (isotropic) G and R
    full = general.advance(Z, W, valid, T)
    eye = np.eye(4)
    np.testing.assert_allclose(scalar.Q, full.Q, atol=1e-12, rtol=0, equal_nan=True)
    np.testing.assert_allclose(scalar.innovation, full.innovation, atol=1e-12, equal_nan=True)
    for name in ("P", "K", "S"):
        expected = getattr(full, name)
        got = getattr(scalar, name)[..., None, None] * eye
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-15, equal_nan=True)
    np.testing.assert_array_equal(scalar.updated, full.updated)
    for name in ("missing", "rejected", "restarts"):
        np.testing.assert_array_equal(getattr(scalar, name), getattr(full, name))
    assert scalar.rejected[0] == 2 and scalar.restarts[2] == 2


@pytest.mark.parametrize("G", [1e-6, (1e-6, 2e-6, 1e-6, 1e-6)], ids=["scalar", "4x4"])
def test_every_form_of_the_interval_gives_the_result_of_its_full_n_by_sensor_table(G):
    """T as a scalar, one per tick or one per sensor is read in place by the kernels (not
    expanded to (N, n) first); each must filter and smooth exactly like its expanded table."""
    N, n = 700, 3
    Z, W, valid = random_session(N, n, 11, gap=(300, 40, 1))
    per_tick = np.where(np.arange(N) % 89 == 0, 0.02, T60)
    per_sensor = np.array([[T60, 0.017, 0.016]])
    settings = FilterSettings(G=G, R=4e-4)
    for T in (T60, per_tick, per_sensor):
        table = np.broadcast_to(T[:, None] if np.ndim(T) == 1 else T, (N, n)).copy()
        got, expected = run_batch(Z, W, valid, T, settings), run_batch(Z, W, valid, table, settings)
        for name in ("Q", "P", "K", "S", "innovation"):
            np.testing.assert_array_equal(getattr(got, name), getattr(expected, name))
        smoothed = smooth(Z, W, valid, T, got, settings)
        np.testing.assert_array_equal(smoothed.Q, smooth(Z, W, valid, table, expected, settings).Q)
    with pytest.raises(ValueError):
        run_batch(Z, W, valid, np.full((N, n + 1), T60), settings)


def test_diagonal_noise_follows_the_general_equations():
    N, n = 1500, 2
    Z, W, valid = random_session(N, n, 3)
    G, R = np.array([1e-6, 2e-6, 1e-6, 3e-6]), np.array([4e-4, 1e-4, 2e-4, 4e-4])
    res = run_batch(Z, W, valid, T60, FilterSettings(G=G, R=R))
    assert not res.isotropic and res.P.shape == (N, n, 4, 4)
    for j in range(n):
        ref = reference_loop(Z[:, j], W[:, j], valid[:, j], np.full(N, T60), G, R)
        np.testing.assert_allclose(res.Q[:, j], ref, atol=1e-9, rtol=0, equal_nan=True)


def test_a_gap_is_predicted_with_the_last_rate_and_not_updated():
    Z, W, valid = random_session(200, 1, 4, loss=0.0, gap=(100, 5, 0))
    res = run_batch(Z, W, valid, T60, FilterSettings())
    assert not res.updated[100:105, 0].any() and res.updated[105, 0]
    assert np.isnan(res.K[100:105, 0]).all() and np.all(np.isfinite(res.Q[100:105, 0]))
    # the covariance grows through the gap (G added every tick) and shrinks at the next update
    assert np.all(np.diff(res.P[99:105, 0]) > 0) and res.P[105, 0] < res.P[104, 0]
    w = W[99, 0]
    q_rate = np.concatenate([[1.0], w * T60 / 2])
    expected = quat.normalize(quat.multiply(res.Q[99, 0], q_rate))
    np.testing.assert_allclose(res.Q[100, 0], expected, atol=1e-12)


def test_rejected_samples_are_counted_and_not_fused():
    Z, W, valid = random_session(300, 2, 5, loss=0.0)
    Z[50, 0] = 0.0  # zero norm
    Z[60, 0] = [np.nan, 0, 0, 1]
    Z[70, 1] = [2.0, 0, 0, 0]  # norm far from 1
    res = run_batch(Z, W, valid, T60, FilterSettings())
    assert res.rejected.tolist() == [2, 1] and res.missing.tolist() == [0, 0]
    assert not res.updated[[50, 60], 0].any() and not res.updated[70, 1]
    stepped = FilterBank(2, FilterSettings())
    counts = sum(stepped.step(Z[t], W[t], valid[t], T60).rejected for t in range(300))
    assert counts.tolist() == [2, 1]


def test_a_sensor_silent_longer_than_the_gap_limit_is_lost_then_restarts():
    Z, W, valid = random_session(300, 1, 6, loss=0.0, gap=(100, 60, 0))
    res = run_batch(Z, W, valid, T60, FilterSettings(max_gap_s=0.5))
    assert np.all(np.isfinite(res.Q[100:130, 0]))  # 30 ticks = 0.5 s: still predicted
    assert np.all(np.isnan(res.Q[130:160, 0]))  # beyond the limit: lost, not extrapolated
    np.testing.assert_allclose(res.Q[160, 0], quat.normalize(Z[160, 0]), atol=1e-15)
    assert res.restarts[0] == 2 and res.P[160, 0] == FilterSettings().R


def test_only_the_ratio_of_g_to_r_changes_the_estimate():
    Z, W, valid = random_session(2000, 2, 7)
    a = run_batch(Z, W, valid, T60, FilterSettings(G=1e-6, R=4e-4))
    b = run_batch(Z, W, valid, T60, FilterSettings(G=1e-4, R=4e-2))
    np.testing.assert_allclose(a.Q, b.Q, atol=1e-9, equal_nan=True)
    c = run_batch(Z, W, valid, T60, FilterSettings(G=1e-5, R=4e-4))
    assert np.nanmax(np.abs(a.Q - c.Q)) > 1e-3


def test_the_gain_settles_at_the_steady_state_value():
    N = 3000
    Z = np.tile([1.0, 0, 0, 0], (N, 1, 1))
    res = run_batch(
        Z, np.zeros((N, 1, 3)), np.ones((N, 1), bool), T60, FilterSettings(G=1e-6, R=4e-4)
    )
    assert res.K[-1, 0] == pytest.approx(steady_gain(1e-6 / 4e-4), rel=1e-9)
    assert steady_gain(2.5e-3) == pytest.approx(np.sqrt(2.5e-3), rel=0.05)


def test_noise_can_change_between_steps_without_a_restart():
    Z, W, valid = random_session(400, 2, 8, loss=0.0)
    bank = FilterBank(2, FilterSettings(G=1e-6, R=4e-4))
    out = []
    for t in range(400):
        if t == 200:
            bank.set_noise(G=[1e-6, 2e-6, 2e-6, 2e-6], R=1e-4)  # now diagonal: P becomes 4×4
        out.append(bank.step(Z[t], W[t], valid[t], T60))
    assert bank.state.restarts.tolist() == [1, 1]
    assert out[199].P.shape == (1, 2) and out[200].P.shape == (1, 2, 4, 4)
    # the covariance carries over: P just after the change is the old p·I propagated
    assert np.allclose(np.diag(out[200].P[0, 0]), np.diag(out[200].P[0, 0])[0], rtol=0.5)
    # and the estimate is continuous (no jump back to the raw measurement)
    jump = quat.angle_between(out[199].Q[0], out[200].Q[0])
    assert np.all(np.degrees(jump) < 5)


def test_extreme_gains_still_follow_the_equations():
    Z, W, valid = random_session(800, 2, 9)
    G, R = np.full(4, 1.0), np.full(4, 1e-6)  # k ≈ 1: the filter follows the measurements
    res = run_batch(Z, W, valid, T60, FilterSettings(G=1.0, R=1e-6))
    for j in range(2):
        ref = reference_loop(Z[:, j], W[:, j], valid[:, j], np.full(800, T60), G, R)
        np.testing.assert_allclose(res.Q[:, j], ref, atol=1e-9, equal_nan=True)
    fused = res.updated[:, 0]
    assert np.allclose(np.abs(np.sum(res.Q[fused, 0] * Z[fused, 0], axis=1)), 1.0, atol=1e-5)


def test_one_batch_equals_the_same_ticks_fed_in_pieces():
    Z, W, valid = random_session(900, 3, 12, gap=(300, 50, 2))
    whole = run_batch(Z, W, valid, T60, FilterSettings())
    bank = FilterBank(3, FilterSettings())
    parts = [
        bank.advance(Z[a : a + 300], W[a : a + 300], valid[a : a + 300], T60) for a in (0, 300, 600)
    ]
    np.testing.assert_array_equal(np.concatenate([p.Q for p in parts]), whole.Q)
    assert (sum(p.missing for p in parts) == whole.missing).all()
    assert (bank.state.restarts == whole.restarts).all()


def test_a_sensor_that_never_sends_stays_empty_and_does_not_disturb_the_others():
    Z, W, valid = random_session(300, 2, 10)
    valid[:, 1] = False
    Z[:, 1] = np.nan
    res = run_batch(Z, W, valid, T60, FilterSettings())
    assert np.isnan(res.Q[:, 1]).all() and res.missing[1] == 300
    alone = run_batch(Z[:, :1], W[:, :1], valid[:, :1], T60, FilterSettings())
    np.testing.assert_allclose(res.Q[:, 0], alone.Q[:, 0], atol=1e-15, equal_nan=True)


def test_innovations_are_consistent_with_their_covariance_on_white_noise():
    # Truth still, white measurement noise of variance r per component: NIS averages ≈ 4 (dim).
    rng = np.random.default_rng(11)
    N, r = 20000, 1e-4
    Z = np.array([1.0, 0, 0, 0]) + rng.normal(0, np.sqrt(r), (N, 1, 4))
    res = run_batch(Z, np.zeros((N, 1, 3)), np.ones((N, 1), bool), T60, FilterSettings(G=1e-9, R=r))
    nis = res.normalized_innovation_squared[1000:, 0]
    assert 3.8 < np.mean(nis) < 4.2


def test_noise_settings_are_validated():
    with pytest.raises(ValueError, match="G"):
        noise_diagonal(-1.0, 5, "G")
    with pytest.raises(ValueError, match="shape"):
        noise_diagonal([1e-6, 1e-6], 5, "R")
    assert noise_diagonal([1, 2, 3, 4], 5).shape == (5, 4)
