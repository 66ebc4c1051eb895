"""Line charts for the report as inline SVG (no script, no dependency): ticks at round values
(steps of 1, 2 or 5 × a power of ten), gridlines, axis titles with their units, a legend to the
right of the plot area (never on the curves), and a shaded band (mean ± SD) under a line.

Only `svg`, `rect`, `polyline` and `text` elements are written (a band is a filled polyline): the
report's safety test (tests/test_hostile_cli.py) allows no others. Every label goes through
`legcap.escaping.html`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from legcap.escaping import html
from legcap.types import Array, BoolArray, IntArray

COLOURS = ("#1f77b4", "#d62728", "#17becf", "#ff7f0e", "#2ca02c", "#9467bd")
#: The legend's column, to the right of the plot area (px).
LEGEND_WIDTH = 170
#: Points drawn per series at most (a page needs no more).
MAX_POINTS = 1500


@dataclass(frozen=True)
class Series:
    """One line: x `(N,)`, y `(N,)` (NaN breaks it); `spread` `(N,)` ≥ 0 shades y ± spread."""

    label: str
    x: Array
    y: Array
    spread: Array | None = None
    dashed: bool = False


def nice_ticks(lo: float, hi: float, target: int = 6) -> list[float]:
    """Round tick values covering [lo, hi]: about `target` of them, a step of 1, 2 or 5 × 10^k,
    the first at or below lo and the last at or above hi."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"tick range must be finite, got {lo}, {hi}")
    if hi < lo:
        lo, hi = hi, lo
    if hi - lo < 1e-12:
        lo, hi = lo - 1.0, hi + 1.0
    span = math.floor(math.log10((hi - lo) / max(1, target - 1)))
    steps = [m * 10.0**k for k in (span - 1, span, span + 1) for m in (1.0, 2.0, 5.0)]

    def count(step: float) -> int:
        return math.ceil(hi / step - 1e-9) - math.floor(lo / step + 1e-9) + 1

    # the step whose tick count is nearest the target; on a tie the finer one
    step = min(steps, key=lambda s: (abs(count(s) - target), s))
    first, last = math.floor(lo / step + 1e-9), math.ceil(hi / step - 1e-9)
    # round() keeps 0.1 + 0.2-style sums off the labels
    return [round(i * step, 12) for i in range(first, last + 1)]


def _label(v: float, ticks: list[float]) -> str:
    step = ticks[1] - ticks[0] if len(ticks) > 1 else 1.0
    digits = max(0, -math.floor(math.log10(step) + 1e-9))
    return f"{v:.{digits}f}".replace("-", "−")


@dataclass(frozen=True)
class _Frame:
    """The plot area (px) and the data ranges it shows."""

    left: float
    top: float
    width: float
    height: float
    x: tuple[float, float]
    y: tuple[float, float]

    def px(self, v: Array) -> Array:
        return self.left + (v - self.x[0]) / (self.x[1] - self.x[0]) * self.width

    def py(self, v: Array) -> Array:
        return self.top + (self.y[1] - v) / (self.y[1] - self.y[0]) * self.height


def _points(xs: Array, ys: Array) -> str:
    return " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(xs, ys, strict=True))


def _runs(ok: BoolArray) -> list[IntArray]:
    """Index runs where `ok` holds throughout."""
    runs = np.split(
        np.arange(ok.size, dtype=np.int64), np.flatnonzero(np.diff(ok.astype(int)) != 0) + 1
    )
    return [r for r in runs if r.size > 1 and ok[r[0]]]


def _axes(f: _Frame, xt: list[float], yt: list[float], x_title: str, y_title: str) -> list[str]:
    bottom = f.top + f.height
    parts = [
        f'<rect class="plot" x="{f.left}" y="{f.top}" width="{f.width}" height="{f.height}" '
        'fill="none" stroke="#888"/>'
    ]
    for v in xt:
        x = float(f.px(np.array(v)))
        parts.append(
            f'<polyline class="grid" fill="none" stroke="#e4e4e4" points="{x:.1f},{f.top} {x:.1f},{bottom}"/>'
        )
        parts.append(
            f'<text x="{x:.1f}" y="{bottom + 14}" text-anchor="middle">{_label(v, xt)}</text>'
        )
    for v in yt:
        y = float(f.py(np.array(v)))
        parts.append(
            f'<polyline class="grid" fill="none" stroke="#e4e4e4" '
            f'points="{f.left},{y:.1f} {f.left + f.width},{y:.1f}"/>'
        )
        parts.append(
            f'<text x="{f.left - 5}" y="{y + 4:.1f}" text-anchor="end">{_label(v, yt)}</text>'
        )
    mid_y = f.top + f.height / 2
    parts += [
        f'<text x="{f.left + f.width / 2}" y="{bottom + 32}" text-anchor="middle">{html(x_title)}</text>',
        f'<text x="14" y="{mid_y}" transform="rotate(-90 14 {mid_y})" text-anchor="middle">'
        f"{html(y_title)}</text>",
    ]
    return parts


def _legend(series: list[Series], x: float, top: float) -> list[str]:
    height = 10 + 18 * len(series)
    parts = [
        f'<rect class="legend" x="{x}" y="{top}" width="{LEGEND_WIDTH - 10}" height="{height}" '
        'fill="#fff" stroke="#ccc"/>'
    ]
    for i, s in enumerate(series):
        colour = COLOURS[i % len(COLOURS)]
        y = top + 14 + 18 * i
        dash = ' stroke-dasharray="5,3"' if s.dashed else ""
        if s.spread is not None:  # the band's swatch behind the line's
            parts.append(
                f'<rect x="{x + 6}" y="{y - 9}" width="20" height="10" fill="{colour}" '
                'fill-opacity="0.18" stroke="none"/>'
            )
        parts.append(
            f'<polyline fill="none" stroke="{colour}" stroke-width="2"{dash} '
            f'points="{x + 6},{y - 4} {x + 26},{y - 4}"/>'
        )
        parts.append(f'<text x="{x + 32}" y="{y}">{html(s.label)}</text>')
    return parts


def _series(f: _Frame, s: Series, colour: str) -> list[str]:
    step = max(1, s.x.size // MAX_POINTS)
    x, y = s.x[::step], s.y[::step]
    parts = []
    if s.spread is not None:
        spread = s.spread[::step]
        for run in _runs(np.isfinite(y) & np.isfinite(spread)):
            xs = np.concatenate([x[run], x[run][::-1]])
            ys = np.concatenate([(y + spread)[run], (y - spread)[run][::-1]])
            parts.append(
                f'<polyline class="band" fill="{colour}" fill-opacity="0.18" stroke="none" '
                f'points="{_points(f.px(xs), f.py(ys))}"/>'
            )
    dash = ' stroke-dasharray="5,3"' if s.dashed else ""
    for run in _runs(np.isfinite(y)):
        parts.append(
            f'<polyline fill="none" stroke="{colour}" stroke-width="1.4"{dash} '
            f'points="{_points(f.px(x[run]), f.py(y[run]))}"/>'
        )
    return parts


def line_chart(
    title: str,
    series: list[Series],
    x_title: str,
    y_title: str,
    width: int = 760,
    height: int = 280,
) -> str:
    """A chart as one `<svg>` element: the series over round ticks covering all their values
    (bands included), the legend in its own column right of the plot area; "no data" text when
    no value is finite. Titles should carry their units, e.g. "time (s)"."""
    lows, highs = [], []
    for s in series:
        spread = np.zeros_like(s.y) if s.spread is None else s.spread
        for v in (s.y - spread, s.y + spread):
            v = v[np.isfinite(v)]
            if v.size:
                lows.append(float(v.min()))
                highs.append(float(v.max()))
    xs = np.concatenate([s.x[np.isfinite(s.x)] for s in series]) if series else np.zeros(0)
    if not lows or xs.size == 0:
        return f"<p>{html(title)}: no data</p>"
    xt = nice_ticks(float(xs.min()), float(xs.max()))
    yt = nice_ticks(min(lows), max(highs), target=5)
    left, top = 64.0, 30.0
    frame = _Frame(
        left,
        top,
        width - left - LEGEND_WIDTH - 10,
        height - top - 48,
        (xt[0], xt[-1]),
        (yt[0], yt[-1]),
    )
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11">',
        f'<text x="{left}" y="18" font-weight="bold" font-size="13">{html(title)}</text>',
        *_axes(frame, xt, yt, x_title, y_title),
    ]
    for i, s in enumerate(series):
        parts += _series(frame, s, COLOURS[i % len(COLOURS)])
    parts += _legend(series, left + frame.width + 10, top)
    parts.append("</svg>")
    return "\n".join(parts)
