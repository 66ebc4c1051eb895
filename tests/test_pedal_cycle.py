"""The average pedal cycle against sine pedalling whose mean, spread and phase are known."""

import numpy as np
import pytest

from legcap.pedal_cycle import PHASE_POINTS, average_cycle
from legcap.pedalling import revolutions

RATE_HZ = 100.0
PERIOD_S = 1.05  # not a whole number of ticks: the cuts fall between ticks
REVS = 20
KNEE_LAG = 0.3  # the knee's peak, as a fraction of the cycle after the hip's
OFFSETS_DEG = np.array([-4.0, 2.0, 5.0, -1.0, 0.0, 3.0, -3.0, -2.0, 1.0, 4.0] * 2)


def _pedalling():
    """Hip flexion 40° ± 20° (the right leg half a turn behind), knee flexion 70° ± 40° peaking
    KNEE_LAG after the hip; the left knee adds OFFSETS_DEG[k] · sin²(π φ) in cycle k (φ the phase
    since the left hip's peak k), so its spread across cycles is std(OFFSETS_DEG) · sin²(π φ)."""
    t = np.arange(int((REVS + 1.5) * PERIOD_S * RATE_HZ)) / RATE_HZ
    turn = t / PERIOD_S  # revolutions since the left hip's first peak at t = 0
    deg = {
        "hip_flexion_left": 40 + 20 * np.cos(2 * np.pi * turn),
        "hip_flexion_right": 40 + 20 * np.cos(2 * np.pi * (turn - 0.5)),
        "knee_flexion_left": 70 + 40 * np.cos(2 * np.pi * (turn - KNEE_LAG)),
        "knee_flexion_right": 70 + 40 * np.cos(2 * np.pi * (turn - 0.5 - KNEE_LAG)),
    }
    k = np.floor(turn).astype(int)
    bump = np.sin(np.pi * (turn - k)) ** 2
    deg["knee_flexion_left"] += OFFSETS_DEG[np.clip(k, 0, OFFSETS_DEG.size - 1)] * bump
    return {name: np.radians(v) for name, v in deg.items()}


@pytest.fixture(scope="module")
def angles():
    return _pedalling()


def _cycle(angles):
    revs = revolutions(angles, RATE_HZ, PERIOD_S)
    return average_cycle(angles, revs)


def test_the_mean_cycle_starts_at_peak_hip_flexion_and_has_the_known_shape(angles):
    cycle = _cycle(angles)
    phase = np.linspace(0, 1, PHASE_POINTS)
    assert cycle.phase_pct[0] == 0 and cycle.phase_pct[-1] == 100
    for side in ("left", "right"):
        hip = np.degrees(cycle.mean[f"hip_flexion_{side}"])
        np.testing.assert_allclose(hip, 40 + 20 * np.cos(2 * np.pi * phase), atol=0.1)
        assert np.argmax(np.degrees(cycle.mean[f"knee_flexion_{side}"])) == round(100 * KNEE_LAG)
    right_knee = np.degrees(cycle.mean["knee_flexion_right"])
    np.testing.assert_allclose(
        right_knee, 70 + 40 * np.cos(2 * np.pi * (phase - KNEE_LAG)), atol=0.1
    )
    np.testing.assert_allclose(np.degrees(cycle.sd["knee_flexion_right"]), 0, atol=0.1)


def test_the_spread_across_revolutions_is_the_sample_sd_of_the_per_revolution_offsets(angles):
    cycle = _cycle(angles)
    # Revolutions start where the left hip rises through its mean, 3/4 of a turn in, so the
    # whole cycles are those from the hip's peaks 1 … 20: cycles 1 … 19.
    assert cycle.cycles == {"left": REVS - 1, "right": REVS - 1}
    used = OFFSETS_DEG[1:REVS]
    phase = np.linspace(0, 1, PHASE_POINTS)
    bump = np.sin(np.pi * phase) ** 2
    sd = np.degrees(cycle.sd["knee_flexion_left"])
    np.testing.assert_allclose(sd, np.std(used, ddof=1) * bump, atol=0.01)
    mean = np.degrees(cycle.mean["knee_flexion_left"])
    knee = 70 + 40 * np.cos(2 * np.pi * (phase - KNEE_LAG)) + used.mean() * bump
    np.testing.assert_allclose(mean, knee, atol=0.05)


def test_a_revolution_with_a_gap_is_skipped_and_counted(angles):
    whole = _cycle(angles)
    gappy = {k: v.copy() for k, v in angles.items()}
    middle = int(10.25 * PERIOD_S * RATE_HZ)  # a quarter turn after the left hip's peak 10
    gappy["knee_flexion_left"][middle : middle + 3] = np.nan
    cycle = _cycle(gappy)
    assert cycle.skipped == {"left": 1, "right": 0}
    assert cycle.cycles["left"] == whole.cycles["left"] - 1
    assert cycle.cycles["right"] == whole.cycles["right"]
    assert np.isfinite(cycle.mean["knee_flexion_left"]).all()


def test_too_few_revolutions_give_no_cycle():
    short = {k: v[: int(1.2 * PERIOD_S * RATE_HZ)] for k, v in _pedalling().items()}
    cycle = _cycle(short)
    assert cycle.cycles == {"left": 0, "right": 0}
    assert np.isnan(cycle.mean["knee_flexion_left"]).all()
