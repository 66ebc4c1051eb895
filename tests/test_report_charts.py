"""The report's SVG charts: round ticks that cover the data, a legend beside the curves, a band."""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from legcap.report_charts import Series, line_chart, nice_ticks

SVG = "{http://www.w3.org/2000/svg}"


def _is_round(step):
    mantissa = step / 10 ** math.floor(math.log10(step))
    return any(math.isclose(mantissa, m, rel_tol=1e-9) for m in (1, 2, 5, 10))


@pytest.mark.parametrize(
    ("lo", "hi"),
    [(0, 1), (-3.7, 112.4), (0.013, 0.049), (61.2, 61.9), (-180, 180), (1e4, 7.3e4), (5, 5)],
)
def test_ticks_are_round_evenly_spaced_and_cover_the_data(lo, hi):
    ticks = nice_ticks(lo, hi)
    steps = np.diff(ticks)
    assert 3 <= len(ticks) <= 12
    np.testing.assert_allclose(steps, steps[0], rtol=1e-9)
    assert _is_round(steps[0])
    assert ticks[0] <= lo and ticks[-1] >= hi
    assert all(math.isclose(t / steps[0], round(t / steps[0]), abs_tol=1e-9) for t in ticks)


def test_ticks_for_a_knee_range_in_degrees_are_the_obvious_ones():
    assert nice_ticks(28.0, 112.0, target=5) == [20, 40, 60, 80, 100, 120]


def _box(element):
    x, y = float(element.get("x")), float(element.get("y"))
    return x, y, x + float(element.get("width")), y + float(element.get("height"))


@pytest.fixture(scope="module")
def chart():
    x = np.linspace(0, 100, 101)
    y = 70 + 40 * np.cos(2 * np.pi * x / 100)
    return line_chart(
        "Left <knee> flexion",
        [
            Series("left knee flexion", x, y, spread=np.full(x.size, 5.0)),
            Series("right & <b>", x, y[::-1], dashed=True),
        ],
        "phase of the pedal cycle (%)",
        "flexion (°)",
    )


def test_the_chart_parses_and_its_legend_sits_outside_the_plot_area(chart):
    root = ET.fromstring(chart)
    rects = {r.get("class"): _box(r) for r in root.iter(f"{SVG}rect")}
    px0, py0, px1, py1 = rects["plot"]
    lx0, ly0, lx1, ly1 = rects["legend"]
    assert lx0 >= px1 or lx1 <= px0 or ly0 >= py1 or ly1 <= py0
    assert lx1 <= float(root.get("width")) and ly1 <= float(root.get("height"))


def test_the_chart_has_gridlines_a_band_units_and_escaped_labels(chart):
    root = ET.fromstring(chart)
    lines = list(root.iter(f"{SVG}polyline"))
    assert sum(p.get("class") == "grid" for p in lines) >= 6
    bands = [p for p in lines if p.get("class") == "band"]
    assert len(bands) == 1 and bands[0].get("fill") not in (None, "none")
    texts = [t.text for t in root.iter(f"{SVG}text")]
    assert "phase of the pedal cycle (%)" in texts and "flexion (°)" in texts
    assert "Left <knee> flexion" in texts and "right & <b>" in texts  # shown as text, parsed back
    assert "<b>" not in chart and "<knee>" not in chart
    # The band reaches 5 beyond the curve's extremes: the y ticks cover 25 … 115.
    numbers = [float(t.replace("−", "-")) for t in texts if t and t.lstrip("−").isdigit()]
    assert min(numbers) <= 25 and max(numbers) >= 115


def test_a_chart_without_any_finite_value_says_no_data():
    empty = line_chart("hip", [Series("left", np.arange(3.0), np.full(3, np.nan))], "t (s)", "°")
    assert "no data" in empty and "<svg" not in empty
