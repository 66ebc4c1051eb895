"""The Live view's readouts (app/dashboard/readouts.py) on sine-wave joint angles whose extremes,
cadence and symmetry follow from the sine parameters."""

import math

import numpy as np
import pytest

from legcap.dashboard.readouts import from_traces, markdown, readouts
from legcap.dashboard.traces import TraceWindow

RATE = 60.0
DEG = math.pi / 180


def _angles(seconds: float, rpm: float, knee_amp_deg: dict[str, float], hip_mean_deg: float,
            hip_amp_deg: float = 20.0) -> dict[str, np.ndarray]:  # fmt: skip
    """Knee flexion 60° ± amplitude, hip flexion mean ± 20°; the legs half a turn apart."""
    t = np.arange(int(seconds * RATE)) / RATE
    phase = 2 * math.pi * rpm / 60 * t
    out = {}
    for side, shift in (("left", 0.0), ("right", math.pi)):
        out[f"knee_flexion_{side}"] = (60 + knee_amp_deg[side] * np.sin(phase + shift)) * DEG
        out[f"hip_flexion_{side}"] = (hip_mean_deg + hip_amp_deg * np.sin(phase + shift)) * DEG
    return out


def test_pedalling_gives_cadence_rom_and_symmetry_of_the_sines():
    amp = {"left": 30.0, "right": 40.0}  # ROM 60° and 80°
    a = _angles(12.0, 75.0, amp, hip_mean_deg=45.0)
    r = readouts(a, RATE, "left")
    assert r.cadence_rpm == pytest.approx(75.0, abs=0.5)
    for side in ("left", "right"):
        x = r.sides[side]
        assert math.degrees(x.knee_rom) == pytest.approx(2 * amp[side], abs=1.0)
        assert math.degrees(x.knee_min) == pytest.approx(60 - amp[side], abs=1.0)
        assert math.degrees(x.knee_max) == pytest.approx(60 + amp[side], abs=1.0)
        assert math.degrees(x.hip_rom) == pytest.approx(40.0, abs=1.0)
        assert x.knee_now == pytest.approx(a[f"knee_flexion_{side}"][-1])
    assert r.symmetry_index_pct == pytest.approx((80 - 60) / 70 * 100, abs=1.5)
    assert "revolutions" in r.over


def test_standing_still_gives_the_last_ten_seconds_and_no_cadence():
    # hips near 0° (standing) swaying slowly: not pedalling
    a = _angles(30.0, 30.0, {"left": 5.0, "right": 5.0}, hip_mean_deg=2.0, hip_amp_deg=4.0)
    r = readouts(a, RATE)
    assert math.isnan(r.cadence_rpm)
    assert "last 10 s" in r.over and "not pedalling" in r.over
    for side in ("left", "right"):
        assert math.degrees(r.sides[side].knee_rom) == pytest.approx(10.0, abs=0.1)
        assert math.degrees(r.sides[side].hip_rom) == pytest.approx(8.0, abs=0.1)
    assert r.symmetry_index_pct == pytest.approx(0.0, abs=0.5)


def test_the_shown_text_has_degrees_units_anatomical_words_and_the_affected_side():
    a = _angles(12.0, 60.0, {"left": 30.0, "right": 30.0}, hip_mean_deg=45.0)
    text = markdown(readouts(a, RATE, "right"))
    assert "Left knee flexion" in text and "Right knee flexion" in text
    assert "rpm" in text and "°" in text and "%" in text
    right_block = text[text.index("Right knee flexion") :].splitlines()[0]
    left_block = text[text.index("Left knee flexion") :].splitlines()[0]
    assert "affected" in right_block and "affected" not in left_block
    assert "_left" not in text and "_right" not in text
    both = markdown(readouts(a, RATE, "both"))
    assert both.count("affected side") == 2
    assert "affected" not in markdown(readouts(a, RATE, "<b>x</b>"))  # only known sides


def test_an_empty_window_shows_dashes_not_numbers():
    text = markdown(from_traces(TraceWindow(100), RATE))
    assert "Left knee flexion: –" in text and "Cadence: – rpm" in text
