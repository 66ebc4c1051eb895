"""A subject's progress: every usable session of one subject in a data folder, oldest first, with
the numbers a clinician follows — peak knee flexion and knee ROM per side, the knee symmetry
index and the cadence — as terminal text (`progress_table`), a report section with a small SVG
chart (`progress_html`) and plain JSON (`progress_json`).

The sessions come from the data folder's index (legcap.session_index), refreshed first. Angles
are radians inside; every output shows degrees and says so. Every text from a folder (its name,
the subject) is escaped for where it is shown (legcap.escaping).
"""

from __future__ import annotations

import math
from typing import Any

from legcap.config import SIDES
from legcap.escaping import html, terminal
from legcap.session_index import SessionEntry, SessionIndex

#: One colour per series of the chart: knee peak left/right, knee ROM left/right.
_COLOURS = ("#1f77b4", "#d62728", "#6baed6", "#ff9896")


def subject_progress(index: SessionIndex, subject: str) -> list[SessionEntry]:
    """The usable sessions (complete or interrupted, summarised) of `subject`, oldest first
    (by start, then name). Refreshes the index first (cheap when nothing changed)."""
    index.refresh()
    points = [e for e in index.entries(subject) if e.usable]
    points.sort(key=lambda e: (e.started, e.name))
    return points


def _deg(rad: float) -> float:
    return math.degrees(rad) if math.isfinite(rad) else math.nan


def _f(value: float, digits: int = 1, sign: bool = False) -> str:
    if not math.isfinite(value):
        return "–"
    if round(value, digits) == 0:
        value = 0.0  # not "-0.0"
    return f"{value:+.{digits}f}" if sign else f"{value:.{digits}f}"


#: Said wherever uncalibrated sessions sit among calibrated ones: their angles are not comparable.
UNCALIBRATED_NOTE = (
    "sessions marked 'no' under calibrated were recorded without a sensor-to-segment calibration: "
    "their angles assume straps aligned with the segments and are not comparable with the "
    "calibrated ones"
)

_HEAD = (
    "date",
    "session",
    "calibrated",
    "knee peak L (°)",
    "knee peak R (°)",
    "knee ROM L (°)",
    "knee ROM R (°)",
    "symmetry (%)",
    "cadence (rpm)",
)


def _cells(e: SessionEntry) -> list[str]:
    return [
        e.date or "–",
        e.name,
        "yes" if e.calibrated else "no",
        _f(_deg(e.knee_peak_rad["left"])),
        _f(_deg(e.knee_peak_rad["right"])),
        _f(_deg(e.knee_rom_rad["left"])),
        _f(_deg(e.knee_rom_rad["right"])),
        _f(e.symmetry_index_pct, sign=True),
        _f(e.cadence_rpm),
    ]


def progress_table(points: list[SessionEntry]) -> str:
    """The sessions as a terminal table (one line each, control characters made visible)."""
    if not points:
        return "no usable sessions"
    rows = [list(_HEAD)] + [[terminal(c) for c in _cells(e)] for e in points]
    widths = [max(len(r[i]) for r in rows) for i in range(len(_HEAD))]
    lines = [
        "  ".join(
            c.ljust(w) if i < 2 else c.rjust(w)
            for i, (c, w) in enumerate(zip(r, widths, strict=True))
        )
        for r in rows
    ]
    lines.append(
        "knee ROM: mean per pedal revolution (the whole session's range when not pedalling); "
        "symmetry (R − L)/mean of the knee ROM"
    )
    if mixed(points):
        lines.append(UNCALIBRATED_NOTE)
    return "\n".join(lines)


def mixed(points: list[SessionEntry]) -> bool:
    """Whether some of `points` are calibrated and some are not."""
    return len({e.calibrated for e in points}) > 1


def progress_json(subject: str, points: list[SessionEntry]) -> dict[str, Any]:
    """Plain data: the subject and each session's numbers (degrees, %, rpm; null when unknown)."""

    def num(v: float, digits: int = 2) -> float | None:
        return round(v, digits) if math.isfinite(v) else None

    return {
        "subject": subject,
        "sessions": [
            {
                "name": e.name,
                "started": e.started or None,
                "state": e.state,
                "calibrated": e.calibrated,
                "duration_s": num(e.duration_s),
                "knee_peak_deg": {s: num(_deg(e.knee_peak_rad[s])) for s in SIDES},
                "knee_rom_deg": {s: num(_deg(e.knee_rom_rad[s])) for s in SIDES},
                "hip_peak_deg": {s: num(_deg(e.hip_peak_rad[s])) for s in SIDES},
                "symmetry_index_percent": num(e.symmetry_index_pct),
                "cadence_rpm": num(e.cadence_rpm),
            }
            for e in points
        ],
    }


def _chart(points: list[SessionEntry], current: str | None) -> str:
    """Knee peak flexion and ROM per side (°) against the session's order, as inline SVG; the
    `current` session's point is circled."""
    width, height, left, right, top, bottom = 640, 240, 50, 10, 34, 46
    series = [
        ("knee peak left", [_deg(e.knee_peak_rad["left"]) for e in points]),
        ("knee peak right", [_deg(e.knee_peak_rad["right"]) for e in points]),
        ("knee ROM left", [_deg(e.knee_rom_rad["left"]) for e in points]),
        ("knee ROM right", [_deg(e.knee_rom_rad["right"]) for e in points]),
    ]
    values = [v for _, ys in series for v in ys if math.isfinite(v)]
    if not values:
        return "<p>No knee flexion to chart.</p>"
    y0, y1 = min(0.0, min(values)), max(values) + 5.0
    n = len(points)

    def px(i: int) -> float:
        return left + (i + 0.5) / n * (width - left - right)

    def py(v: float) -> float:
        return top + (y1 - v) / (y1 - y0) * (height - top - bottom)

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11" '
        'role="img" aria-label="knee flexion by session">',
        f'<rect x="{left}" y="{top}" width="{width - left - right}" '
        f'height="{height - top - bottom}" fill="none" stroke="#999"/>',
        f'<text x="{left - 4}" y="{top + 4}" text-anchor="end">{y1:.0f}°</text>',
        f'<text x="{left - 4}" y="{height - bottom}" text-anchor="end">{y0:.0f}°</text>',
    ]
    for i, e in enumerate(points):
        if n <= 12 or i in (0, n - 1):
            parts.append(
                f'<text x="{px(i):.1f}" y="{height - bottom + 14}" text-anchor="middle">'
                f"{html(e.date or e.name[:10])}</text>"
            )
        if current is not None and e.name == current:
            parts.append(
                f'<line x1="{px(i):.1f}" x2="{px(i):.1f}" y1="{top}" y2="{height - bottom}" '
                'stroke="#bbb" stroke-dasharray="3,3"/>'
            )
    for k, (label, ys) in enumerate(series):
        colour = _COLOURS[k]
        pts = [(px(i), py(v)) for i, v in enumerate(ys) if math.isfinite(v)]
        if len(pts) > 1:
            line = " ".join(f"{a:.1f},{b:.1f}" for a, b in pts)
            parts.append(f'<polyline fill="none" stroke="{colour}" points="{line}"/>')
        parts += [f'<circle cx="{a:.1f}" cy="{b:.1f}" r="3" fill="{colour}"/>' for a, b in pts]
        parts.append(
            f'<text x="{left + 6 + 140 * k}" y="{top - 8}" fill="{colour}">{html(label)} (°)</text>'
        )
    parts.append("</svg>")
    return "\n".join(parts)


def progress_html(points: list[SessionEntry], current: str | None = None) -> str:
    """The report's "Progress" section: the chart and a table of every session (dates ISO
    8601, the `current` session in bold); every text from a folder escaped."""
    if not points:
        return ""
    subject = points[0].subject
    head = "".join(f"<th>{html(c)}</th>" for c in _HEAD)
    rows = []
    for e in points:
        cells = "".join(f"<td>{html(c)}</td>" for c in _cells(e))
        mark = ' style="font-weight:bold"' if current is not None and e.name == current else ""
        rows.append(f"<tr{mark}>{cells}</tr>")
    return "\n".join(
        [
            f"<h2>Progress of subject {html(subject)}</h2>",
            f"<p>{len(points)} session(s) of this subject in the same data folder, oldest first. "
            "Knee ROM is the mean per pedal revolution (the whole session's range when not "
            "pedalling); symmetry index (R − L)/mean of the knee ROM.</p>",
            f"<p><b>Note:</b> {html(UNCALIBRATED_NOTE)}.</p>" if mixed(points) else "",
            _chart(points, current),
            f"<table><tr>{head}</tr>",
            *rows,
            "</table>",
        ]
    )


def progress_page(points: list[SessionEntry]) -> str:
    """`progress_html` as a self-contained HTML page (`legcap progress SUBJECT --out FILE`)."""
    subject = points[0].subject if points else ""
    return "\n".join(
        [
            "<!DOCTYPE html><html><head><meta charset='utf-8'>",
            f"<title>legcap progress: {html(subject)}</title>",
            "<style>body{font-family:sans-serif;max-width:900px;margin:2em auto}"
            "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}</style>",
            "</head><body>",
            progress_html(points) or "<p>No usable sessions.</p>",
            "<p style='color:#888'>Written by legcap.</p></body></html>",
        ]
    )
