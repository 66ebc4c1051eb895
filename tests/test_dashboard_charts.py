"""The trace charts' data path without a browser (legcap.dashboard.charts)."""

import numpy as np

from legcap.dashboard.charts import show_trace


class Chart:
    """Stands for viser's GuiUplotHandle: records every property assignment (each one is a
    message to the browser)."""

    def __init__(self) -> None:
        object.__setattr__(self, "sent", [])
        object.__setattr__(self, "scales", {"x": {"time": False, "range": (-10.0, 0.0)}})

    def __setattr__(self, name, value) -> None:
        self.sent.append(name)
        object.__setattr__(self, name, value)


def test_time_is_seconds_before_the_newest_sample_and_the_range_follows_the_window():
    chart = Chart()
    t = np.array([100.0, 100.5, 101.0])
    show_trace(chart, t, [np.array([1.0, 2.0, 3.0])], 10.0)
    assert chart.sent == ["data"]  # same window: the x range is not resent (no re-creation)
    np.testing.assert_array_equal(chart.data[0], [-1.0, -0.5, 0.0])
    np.testing.assert_array_equal(chart.data[1], [1.0, 2.0, 3.0])
    show_trace(chart, t, [np.zeros(3)], 20.0)
    assert chart.sent == ["data", "scales", "data"]
    assert chart.scales["x"]["range"] == (-20.0, 0.0)


def test_every_curve_starts_finite_and_keeps_every_other_value():
    """uPlot's y range became NaN, and the chart empty, when a curve started with NaN (a raw
    sample missing at the window's start; no reference at all in a live session)."""
    nan = np.nan
    raw = np.array([nan, nan, 2.0, nan, 4.0])  # a leading gap and one inside
    filtered = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    reference = np.full(5, nan)  # absent
    chart = Chart()
    show_trace(chart, np.arange(5.0), [raw, filtered, reference], 10.0)
    _, raw_sent, filtered_sent, reference_sent = chart.data
    assert all(a.dtype == np.float32 for a in chart.data)
    np.testing.assert_array_equal(raw_sent, [2.0, nan, 2.0, nan, 4.0])
    np.testing.assert_array_equal(filtered_sent, filtered)
    # one value the chart already shows (the first finite one), so the y extent is unchanged
    np.testing.assert_array_equal(reference_sent, [2.0, nan, nan, nan, nan])


def test_a_chart_with_no_finite_value_is_sent_zeros_at_its_start():
    chart = Chart()
    show_trace(chart, np.arange(3.0), [np.full(3, np.nan)], 10.0)
    np.testing.assert_array_equal(chart.data[1], [0.0, np.nan, np.nan])
