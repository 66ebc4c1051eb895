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
