"""Trace charts whose time axis is fixed: x is seconds before the newest sample, −window … 0.

Why (docs/dashboard.md, "Trace charts"): viser's uPlot element keeps an auto-scaled x axis at
the same *relative* bounds across data updates — each update reads the chart's current x scale
back and stores it as a fraction of the previous data's span, and the next update reapplies
that fraction. The chart is built 0 px wide and rebuilt once its tab has been laid out; on a
busy, GPU-less browser an update can land while the scale read back is not the one just set
(measured: the x range ends up 1 s wide, a constant offset before the data, in 1600×1000
Chromium with both cores loaded or 4× CPU throttling), and from then on every update reproduces
the wrong fraction: empty axes, for good. A chart with a fixed x range (a `range`
tuple makes viser's x scale non-auto) never takes that path; uPlot still rescales y on each
redraw. Changing the window re-creates the chart once, with its new range.

uPlot starts each series' y extent at its first value that is not null, and viser's data are
typed arrays, which cannot carry null: a NaN there (a raw sample missing at the window's start,
a reference that is absent — every live session) made the whole y range NaN and the chart
empty. `show_trace` therefore starts every curve with a finite value (its own first one, or
for a curve with none, one the chart already shows), and the series draw no point markers, so
such a lone value is not drawn.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import viser
from numpy.typing import NDArray
from viser.uplot import Series

from legcap.types import Array

#: The x series' label: the axis is relative to the newest sample.
TIME_LABEL = "time (s; 0 = newest)"


def _scales(window_s: float) -> dict[str, Any]:
    return {"x": {"time": False, "range": (-float(window_s), 0.0)}}


def add_trace_chart(
    gui: viser.GuiApi, curves: Sequence[Series], title: str, window_s: float, aspect: float = 1.8
) -> viser.GuiUplotHandle:
    """A chart of `curves` over the last `window_s` seconds (the x series, `TIME_LABEL`, is
    added here). Fill it with `show_trace`."""
    blank = np.array([-float(window_s), 0.0])
    # no point markers: uPlot draws them on sparse data, and would mark the anchors
    series = [{"points": {"show": False}, **c} for c in curves]
    return gui.add_uplot(
        data=(blank, *(np.zeros(2),) * len(curves)),
        series=({"label": TIME_LABEL}, *series), title=title, scales=_scales(window_s),
        aspect=aspect,
    )  # fmt: skip


def show_trace(
    chart: viser.GuiUplotHandle, t: Array, curves: Sequence[Array], window_s: float
) -> None:
    """New data: times `t` `(n,)` (s, ascending) and one array `(n,)` per curve, in the chart's
    units. Sent as float32 (half the bytes; x is relative, so small, and keeps its precision)."""
    scales = _scales(window_s)
    if chart.scales != scales:  # the window changed: one re-creation with the new x range
        chart.scales = scales
    x = t - t[-1]
    chart.data = (np.ascontiguousarray(x, np.float32), *finite_start(curves))


def finite_start(curves: Sequence[Array]) -> tuple[NDArray[np.float32], ...]:
    """The curves `(n,)` each as float32 whose first value is finite (see the module's
    docstring): a leading NaN becomes the curve's first finite value, and a curve with none
    takes the first finite value of the chart (0 when there is none), so no y extent grows.
    Every other value is unchanged; a NaN inside a curve is drawn as a straight bridge."""
    ys = np.array(curves, np.float32, ndmin=2)
    finite = np.isfinite(ys)
    if ys.shape[1] == 0 or finite[:, 0].all():
        return tuple(ys)
    shown = ys[finite]
    first = ys[np.arange(len(ys)), finite.argmax(axis=1)]
    ys[:, 0] = np.where(finite.any(axis=1), first, shown[0] if shown.size else 0.0)
    return tuple(ys)
