"""The qmt importer: the gyroscope-to-segment rotation is fitted, checked and applied; no fit, no
session. Real-file tests use ../shared/data/qmt_fullbody (MIT, © 2021 Bo Yang); the rest build
synthetic .mat files with a known rotation."""

from pathlib import Path

import numpy as np
import pytest
import scipy.io
from scipy.spatial.transform import Rotation

from conftest import shared_file
from legcap.config import SEGMENTS
from legcap.errors import UserError
from legcap.formats.dotcsv import read_dot_csv
from legcap.formats.session import read_session
from legcap.importers.qmt import (
    MAX_INTEGRATION_MEDIAN_DEG,
    SEGMENT_MAP,
    estimate_gyro_rotation,
    import_qmt,
    integration_errors,
    load_qmt,
)

RATE = 100.0
QMT_FILE = "data/qmt_fullbody/full_body_example_data.mat"


def smooth_motion(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random rotation: body rate `(n, 3)` rad/s (four sinusoids of 0.2–2 Hz per axis,
    up to a few rad/s, with a still start) and the quaternions `(n, 4)` it integrates to, row k
    turning q_k into q_{k+1} exactly."""
    t = np.arange(n) / RATE
    f = rng.uniform(0.2, 2.0, (3, 4))
    a = rng.uniform(0.3, 1.5, (3, 4))
    ph = rng.uniform(0, 2 * np.pi, (3, 4))
    omega = np.sum(a * np.sin(2 * np.pi * f * t[:, None, None] + ph), axis=-1)
    omega *= np.clip((t - 2.0) / 2.0, 0.0, 1.0)[:, None]  # still for 2 s, like the real file
    rot = Rotation.random(rng=rng)
    quat = np.empty((n, 4))
    for k in range(n):
        quat[k] = rot.as_quat(scalar_first=True)
        rot = rot * Rotation.from_rotvec(omega[k] / RATE)
    return omega, quat


def as_recorded(
    rng: np.random.Generator,
    omega: np.ndarray,
    quat: np.ndarray,
    A: Rotation,
    lag: int,
    noise_rad_s: float = 0.01,
) -> tuple[np.ndarray, np.ndarray]:
    """What a qmt-like file holds: quaternions with four decimals and random q/−q flips, and the
    gyroscope in the sensor frame (ω = A·gyr) with white noise, sample j = the rate of
    interval j − lag."""
    n = omega.shape[0]
    j = np.clip(np.arange(n) - lag, 0, n - 1)
    gyr = A.inv().apply(omega[j]) + rng.normal(0.0, noise_rad_s, (n, 3))
    flips = rng.choice([-1.0, 1.0], size=(n, 1))
    return np.round(quat * flips, 4), gyr


def write_mat(path: Path, segments: dict[str, tuple[np.ndarray, np.ndarray]], n: int) -> Path:
    """A .mat laid out like qmt's: t (s, from 40 s) and one struct per segment."""
    data: dict = {"t": 40.0 + np.arange(n) / RATE}
    for name, (q, g) in segments.items():
        data[name] = {"acc": np.zeros((n, 3)), "gyr": g, "quat": q}
    scipy.io.savemat(path, data)
    return path


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> tuple[Path, dict[str, Rotation], dict[str, np.ndarray]]:
    """A synthetic qmt file for the five leg segments: (path, {segment: A}, {segment: ω})."""
    rng = np.random.default_rng(7)
    n = 3000
    segments, rotations, rates = {}, {}, {}
    for seg, name in SEGMENT_MAP.items():
        omega, quat = smooth_motion(rng, n)
        rotations[seg] = Rotation.random(rng=rng)
        rates[seg] = omega
        segments[name] = as_recorded(rng, omega, quat, rotations[seg], lag=1)
    path = write_mat(tmp_path_factory.mktemp("qmt") / "synthetic.mat", segments, n)
    return path, rotations, rates


@pytest.fixture(scope="module")
def real_session(tmp_path_factory) -> tuple[Path, dict]:
    mat = shared_file(QMT_FILE)
    return import_qmt(mat, tmp_path_factory.mktemp("qmt") / "real")


# --- The real recording ------------------------------------------------------------------------


def test_the_real_files_five_leg_segments_fit_a_rotation_of_89_to_165_degrees():
    _, raw = load_qmt(shared_file(QMT_FILE))
    for seg, name in SEGMENT_MAP.items():
        fit = estimate_gyro_rotation(*raw[name], RATE)
        assert fit.fits, (seg, fit.failures())
        assert 89.0 <= fit.angle_deg <= 165.0, (seg, fit.angle_deg)
        # The quaternions were integrated from the gyroscope sample that ends each interval.
        assert fit.lag_samples == 1, seg
        assert fit.residual_fraction < 0.05, (seg, fit.residual_deg_s, fit.rate_rms_deg_s)
        # The data README: 0.5–3.9° with the rotation, more than the motion without it.
        assert fit.integration_median_deg <= 3.9 and fit.integration_p90_deg <= 3.9, seg
        assert fit.unrotated_integration_median_deg > 10 * fit.integration_median_deg, seg
        assert fit.unrotated_integration_median_deg > 10.0, seg


def test_the_fitted_rotation_also_turns_the_accelerometer_onto_the_quaternions_gravity():
    """An independent check: the accelerometer was not used in the fit. While the subject
    stands still (the first 4 s), A·acc must point where the quaternion says up is."""
    path = shared_file(QMT_FILE)
    mat = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    still = mat["t"] - mat["t"][0] < 4.0
    for seg, name in SEGMENT_MAP.items():
        s = mat[name]
        fit = estimate_gyro_rotation(s.quat, s.gyr, RATE)
        up = Rotation.from_quat(s.quat[still], scalar_first=True).inv().apply([0.0, 0.0, 1.0])

        def angle(v: np.ndarray, up: np.ndarray = up) -> float:
            c = np.sum(v * up, axis=1) / np.linalg.norm(v, axis=1)
            return float(np.degrees(np.arccos(np.clip(c, -1, 1))).mean())

        assert angle(fit.rotation.apply(s.acc[still])) < 3.0, seg
        assert angle(s.acc[still]) > 45.0, seg


def test_a_gyroscope_paired_with_another_segments_quaternion_does_not_fit():
    _, raw = load_qmt(shared_file(QMT_FILE))
    # Thigh and shank of one leg move together except for the knee: the closest wrong pairing.
    fit = estimate_gyro_rotation(raw["lower_leg_left"][0], raw["upper_leg_left"][1], RATE)
    assert not fit.fits
    assert fit.residual_fraction > 0.25
    assert fit.integration_median_deg > MAX_INTEGRATION_MEDIAN_DEG


def test_the_imported_real_session_has_gyro_consistent_with_its_quaternions(real_session):
    path, fits = real_session
    assert set(fits) == set(SEGMENTS) and all(f.fits for f in fits.values())
    times = []
    for seg in SEGMENTS:
        rec = read_dot_csv(path / f"{seg}.csv")
        assert rec.rows == 9999  # one sample dropped: the last one's gyroscope is not recorded
        times.append(rec.time_us)
        err, _ = integration_errors(rec.quat, rec.gyr_rad_s, RATE)
        assert np.median(err) < 1.0 and np.percentile(err, 90) < 2.0, seg
    assert all(np.array_equal(times[0], t) for t in times)
    assert np.all(np.diff(times[0]) == 10_000)


def test_the_imported_real_session_reads_back_with_its_fits(real_session):
    path, fits = real_session
    session = read_session(path)
    assert session.config.rate_hz == 100.0
    stored = session.recording["gyro_rotation"]
    assert "Bo Yang" in session.recording["source"]
    for seg in SEGMENTS:
        assert stored[seg]["fits"] is True
        assert stored[seg]["angle_deg"] == pytest.approx(fits[seg].angle_deg, abs=1e-3)
        rec = session.read_sensor(seg)
        err, _ = integration_errors(rec.quat, rec.gyr_rad_s, RATE)
        assert np.median(err) < 1.0, seg


# --- Synthetic data with a known rotation ------------------------------------------------------


@pytest.mark.parametrize("lag", [0, 1, -1])
def test_the_estimator_recovers_a_known_rotation_and_lag(lag):
    rng = np.random.default_rng(100 + lag)
    omega, quat = smooth_motion(rng, 4000)
    A = Rotation.random(rng=rng)
    q, g = as_recorded(rng, omega, quat, A, lag=lag, noise_rad_s=0.02)
    fit = estimate_gyro_rotation(q, g, RATE)
    assert fit.fits, fit.failures()
    assert fit.lag_samples == lag
    assert np.degrees((fit.rotation * A.inv()).magnitude()) < 0.5
    assert fit.angle_deg == pytest.approx(np.degrees(A.magnitude()), abs=0.5)
    assert fit.integration_median_deg < 0.5


def test_lost_samples_are_left_out_of_the_fit():
    rng = np.random.default_rng(5)
    omega, quat = smooth_motion(rng, 4000)
    A = Rotation.random(rng=rng)
    q, g = as_recorded(rng, omega, quat, A, lag=1)
    q[500:520] = np.nan
    q[3000] = 0.0
    g[2500:2510] = np.nan
    fit = estimate_gyro_rotation(q, g, RATE)
    assert fit.fits and fit.lag_samples == 1
    assert np.degrees((fit.rotation * A.inv()).magnitude()) < 0.5


def test_a_randomly_drifting_rotation_does_not_fit():
    rng = np.random.default_rng(3)
    omega, quat = smooth_motion(rng, 4000)
    q, g = as_recorded(rng, omega, quat, Rotation.random(rng=rng), lag=1)
    drift = Rotation.from_rotvec(np.cumsum(rng.normal(0.0, 0.05, g.shape), axis=0))
    fit = estimate_gyro_rotation(q, drift.apply(g), RATE)
    assert not fit.fits
    assert any("residual" in f for f in fit.failures())


def test_a_still_recording_is_not_fitted_for_lack_of_motion():
    n = 2000
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    g = np.random.default_rng(0).normal(0.0, 0.005, (n, 3))
    fit = estimate_gyro_rotation(q, g, RATE)
    assert not fit.fits
    assert "samples above" in fit.failures()[0]


def test_a_synthetic_file_imports_with_the_gyro_rotated_into_the_segment_frame(synthetic, tmp_path):
    mat, rotations, rates = synthetic
    lines: list[str] = []
    path, fits = import_qmt(mat, tmp_path / "s", progress=lines.append)
    assert any(line.startswith("thigh_left ← upper_leg_left") for line in lines)
    for seg in SEGMENTS:
        assert np.degrees((fits[seg].rotation * rotations[seg].inv()).magnitude()) < 0.5
        rec = read_dot_csv(path / f"{seg}.csv")
        # Written sample k holds the rate of interval k → k+1 in the segment frame.
        np.testing.assert_allclose(rec.gyr_rad_s, rates[seg][: rec.rows], atol=0.1)
        assert rec.time_us[0] == 40_000_000


def test_the_import_refuses_a_segment_without_a_constant_rotation_and_writes_nothing(
    synthetic, tmp_path
):
    mat, _, _ = synthetic
    _, raw = load_qmt(mat)
    # The left shank's gyroscope with the right shank's quaternion: no rotation relates them.
    raw["lower_leg_left"] = (raw["lower_leg_left"][0], raw["lower_leg_right"][1])
    bad = write_mat(tmp_path / "bad.mat", raw, raw["hip"][0].shape[0])
    with pytest.raises(UserError) as exc:
        import_qmt(bad, tmp_path / "s")
    message = str(exc.value)
    assert "\n" not in message
    assert "shank_left (lower_leg_left)" in message and "residual" in message
    assert "thigh_left" not in message  # only the failing segment is named
    assert not (tmp_path / "s").exists()
    assert list(tmp_path.iterdir()) == [tmp_path / "bad.mat"]


def test_other_segments_are_fitted_and_reported_when_asked(synthetic, tmp_path):
    mat, _, _ = synthetic
    _, raw = load_qmt(mat)
    rng = np.random.default_rng(11)
    omega, quat = smooth_motion(rng, raw["hip"][0].shape[0])
    raw["head"] = as_recorded(rng, omega, quat, Rotation.random(rng=rng), lag=1)
    full = write_mat(tmp_path / "full.mat", raw, omega.shape[0])
    path, fits = import_qmt(full, tmp_path / "s", segments_only_legs=False)
    assert fits["head"].fits and set(fits) == {*SEGMENTS, "head"}
    assert not (path / "head.csv").exists()
    _, only_legs = import_qmt(full, tmp_path / "s2")
    assert set(only_legs) == set(SEGMENTS)


def test_a_file_without_a_leg_segment_or_not_a_mat_file_is_a_user_error(synthetic, tmp_path):
    mat, _, _ = synthetic
    _, raw = load_qmt(mat)
    del raw["upper_leg_right"]
    partial = write_mat(tmp_path / "partial.mat", raw, raw["hip"][0].shape[0])
    with pytest.raises(UserError, match=r"upper_leg_right \(for thigh_right\)"):
        import_qmt(partial, tmp_path / "s")
    for content in ("short\n", "not a MATLAB file, just a line of text that is long enough\n" * 9):
        text = tmp_path / "notes.mat"
        text.write_text(content)
        with pytest.raises(UserError, match="not a readable MATLAB file"):
            import_qmt(text, tmp_path / "s")
