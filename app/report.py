"""One self-contained HTML report of a session (no network, no scripts): metadata, calibration,
the Table-1 errors and the CDF of the 3-D joint error when there is a reference, joint-angle
curves, and pedalling metrics per revolution. Charts are inline SVG drawn here (a polyline per
series), so the file opens anywhere and adds no dependency.

Every value that comes from the session (its folder name, subject, notes, events, device tags,
calibration fields — any of them may be a string, whatever it should be) goes through
`legcap.escaping.html`: the page shows it as text and nothing in it runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from legcap.config import SEGMENTS, Config
from legcap.escaping import html
from legcap.evaluation import Evaluation
from legcap.formats.session import Session
from legcap.kinematics import joint_angles
from legcap.pedalling import CyclingCheck, Revolutions
from legcap.processing import ProcessedSession
from legcap.types import Array

COLOURS = ("#1f77b4", "#d62728", "#17becf", "#ff7f0e", "#2ca02c", "#9467bd")


@dataclass(frozen=True)
class _Series:
    label: str
    x: Array
    y: Array


def _svg_chart(
    title: str,
    series: list[_Series],
    x_label: str,
    y_label: str,
    width: int = 760,
    height: int = 260,
) -> str:
    """A line chart as inline SVG (axes with min/max ticks, a legend); NaN breaks a line."""
    left, right, top, bottom = 60, 10, 28, 40
    xs = np.concatenate([s.x for s in series])
    ys = np.concatenate([s.y[np.isfinite(s.y)] for s in series])
    if ys.size == 0:
        return f"<p>{html(title)}: no data</p>"
    x0, x1 = float(np.nanmin(xs)), float(np.nanmax(xs))
    y0, y1 = float(ys.min()), float(ys.max())
    if y1 - y0 < 1e-9:
        y0, y1 = y0 - 1, y1 + 1
    if x1 - x0 < 1e-9:
        x1 = x0 + 1

    def px(x: Array) -> Array:
        return left + (x - x0) / (x1 - x0) * (width - left - right)

    def py(y: Array) -> Array:
        return top + (y1 - y) / (y1 - y0) * (height - top - bottom)

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11">',
        f'<text x="{width / 2}" y="16" text-anchor="middle" font-weight="bold">{html(title)}</text>',
        f'<rect x="{left}" y="{top}" width="{width - left - right}" height="{height - top - bottom}" '
        'fill="none" stroke="#999"/>',
        f'<text x="{left}" y="{height - 22}" text-anchor="middle">{x0:.4g}</text>',
        f'<text x="{width - right}" y="{height - 22}" text-anchor="end">{x1:.4g}</text>',
        f'<text x="{(left + width - right) / 2}" y="{height - 6}" text-anchor="middle">{html(x_label)}</text>',
        f'<text x="{left - 4}" y="{top + 4}" text-anchor="end">{y1:.4g}</text>',
        f'<text x="{left - 4}" y="{height - bottom}" text-anchor="end">{y0:.4g}</text>',
        f'<text x="12" y="{(top + height - bottom) / 2}" transform="rotate(-90 12 {(top + height - bottom) / 2})" '
        f'text-anchor="middle">{html(y_label)}</text>',
    ]
    for i, s in enumerate(series):
        colour = COLOURS[i % len(COLOURS)]
        step = max(1, s.x.size // 1500)  # a few thousand points are plenty for a page
        x, y = s.x[::step], s.y[::step]
        ok = np.isfinite(y)
        runs = np.split(np.arange(x.size), np.flatnonzero(np.diff(ok.astype(int)) != 0) + 1)
        for run in runs:
            if run.size > 1 and ok[run[0]]:
                pts = " ".join(
                    f"{a:.1f},{b:.1f}" for a, b in zip(px(x[run]), py(y[run]), strict=True)
                )
                parts.append(
                    f'<polyline fill="none" stroke="{colour}" stroke-width="1.2" points="{pts}"/>'
                )
        parts.append(
            f'<text x="{left + 8 + 150 * i}" y="{top + 14}" fill="{colour}">{html(s.label)}</text>'
        )
    parts.append("</svg>")
    return "\n".join(parts)


def _table(head: list[str], rows: list[list[str]]) -> str:
    h = "".join(f"<th>{html(c)}</th>" for c in head)
    body = "".join("<tr>" + "".join(f"<td>{html(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _describe(value: object) -> str:
    """A session value as plain text (a mapping as `key: value, …`, a list comma-separated); the
    caller escapes it."""
    if isinstance(value, dict):
        return ", ".join(f"{k}: {_describe(v)}" for k, v in value.items())
    if isinstance(value, list | tuple):
        return ", ".join(_describe(v) for v in value)
    return str(value)


def _fmt(v: float, digits: int = 2) -> str:
    return "–" if not math.isfinite(v) else f"{v:.{digits}f}"


def build_report(
    session: Session,
    run: ProcessedSession,
    evaluation: Evaluation | None,
    cycling: tuple[CyclingCheck, Revolutions | None],
    cdf: tuple[Array, dict[str, Array]] | None,
    progress: str = "",
) -> str:
    """The whole page: one section after the other, in the order of the module docstring.

    cdf: (fraction of frames `(M,)`, {"before"/"after": the sorted 3-D joint errors `(M,)` cm}).
    progress: the subject's progress section (legcap.progress.progress_html), already escaped.
    """
    check, revs = cycling
    sections = (
        _head(session.path.name),
        _session_section(session, run),
        _calibration_section(session, run.config),
        _accuracy_section(evaluation, cdf),
        _joint_angles_section(run),
        _pedalling_section(check, revs, run.config.rate_hz),
        [progress] if progress else [],
        ["<p style='color:#888'>Written by legcap.</p></body></html>"],
    )
    return "\n".join(line for section in sections for line in section)


def _head(name: str) -> list[str]:
    return [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>legcap report — {html(name)}</title>",
        "<style>body{font-family:sans-serif;max-width:820px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 8px;"
        "text-align:right}th{background:#f3f3f3}h2{border-bottom:1px solid #ddd}</style></head><body>",
        f"<h1>legcap report: {html(name)}</h1>",
    ]


def _session_section(session: Session, run: ProcessedSession) -> list[str]:
    """Where the recording comes from, its length and the model's settings."""
    cfg = run.config
    rec = session.recording
    meta = [
        ["folder", str(session.path)],
        ["duration", f"{run.aligned.n_ticks / cfg.rate_hz:.1f} s at {cfg.rate_hz:g} Hz"],
        ["source", str(rec.get("source", "–"))],
        ["started / ended", f"{rec.get('started', '–')} / {rec.get('ended', '–')}"],
        ["time base", str(rec.get("time_base", "–"))],
        ["filter", f"G = {cfg.filter.G}, R = {cfg.filter.R} (per-tick variances); {run.estimate}"],
        [
            "thigh L_p left / right",
            f"{cfg.body.thigh_length_m['left']:.3f} / {cfg.body.thigh_length_m['right']:.3f} m",
        ],
        [
            "shank L_d left / right",
            f"{cfg.body.shank_length_m['left']:.3f} / {cfg.body.shank_length_m['right']:.3f} m",
        ],
    ]
    subject = rec.get("subject")
    if isinstance(subject, dict):
        meta += [[f"subject {k}", str(v)] for k, v in subject.items()]
    elif subject is not None:
        meta.append(["subject", str(subject)])
    tags = [
        f"{seg} {cfg.sensors[seg].device_tag}" for seg in SEGMENTS if cfg.sensors[seg].device_tag
    ]
    if tags:
        meta.append(["device tags", ", ".join(tags)])
    meta += [[f"event {i + 1}", _describe(e)] for i, e in enumerate(session.events)]
    missing = [int(m) for m in run.filtered.missing]
    meta.append(
        ["missing samples", ", ".join(f"{s} {m}" for s, m in zip(SEGMENTS, missing, strict=True))]
    )
    return ["<h2>Session</h2>", _table(["", ""], meta)]


def _calibration_section(session: Session, cfg: Config) -> list[str]:
    """The latest calibration and the mountings and heading turns it gave."""
    out = ["<h2>Calibration</h2>"]
    if not session.calibrations:
        out.append(
            "<p>None: the configured mountings are used (identity = the paper's assumption).</p>"
        )
        return out
    c = session.calibrations[-1]
    if not isinstance(c, dict):
        c = {}
    out.append(
        f"<p>{len(session.calibrations)} calibration(s); the latest is applied: standing "
        f"{html(_describe(c.get('standing_s', '–')))} s, pedalling "
        f"{html(_describe(c.get('functional_s') or '–'))}, forward from "
        f"{html(_describe(c.get('forward_from', '–')))}.</p>"
    )
    if c.get("heading_note"):
        out.append(f"<p>{html(str(c['heading_note']))}.</p>")
    rows = [
        [
            seg,
            ", ".join(f"{v:+.4f}" for v in cfg.sensors[seg].mounting),
            f"{math.degrees(cfg.sensors[seg].heading_rad):+.1f}",
        ]
        for seg in SEGMENTS
    ]
    out.append(_table(["sensor", "mounting w, x, y, z", "heading turn (°)"], rows))
    return out


def _accuracy_section(
    evaluation: Evaluation | None, cdf: tuple[Array, dict[str, Array]] | None
) -> list[str]:
    """Against a reference: the Table-1 errors, the knee flexion error and the error's CDF."""
    out = []
    if evaluation is not None:
        out.append("<h2>Joint position error against the reference (the paper's Table 1, cm)</h2>")
        rows = []
        for joint in ("knee_right", "ankle_right", "knee_left", "ankle_left"):
            b, a = evaluation.rmse_cm[joint]["before"], evaluation.rmse_cm[joint]["after"]
            for i, axis in enumerate("XYZ"):
                rows.append([joint if i == 0 else "", axis, _fmt(b[i], 3), _fmt(a[i], 3)])
        out.append(_table(["joint", "axis", "before filtering", "after filtering"], rows))
        if evaluation.knee_flexion_rmse_deg:
            k = evaluation.knee_flexion_rmse_deg
            out.append(
                f"<p>Knee flexion RMSE: left {_fmt(k['left']['before'])}° → {_fmt(k['left']['after'])}°, "
                f"right {_fmt(k['right']['before'])}° → {_fmt(k['right']['after'])}°.</p>"
            )
    if cdf is not None:
        prob, err = cdf
        out.append(
            _svg_chart(
                "CDF of the 3-D joint error (the paper's Figs. 8–9)",
                [
                    _Series("before filtering", err["before"], prob),
                    _Series("after filtering", err["after"], prob),
                ],
                "error (cm)",
                "fraction of frames",
            )
        )
    return out


def _joint_angles_section(run: ProcessedSession) -> list[str]:
    """The filtered knee and hip angles over time, both sides in one chart per angle."""
    t: Array = np.arange(run.aligned.n_ticks, dtype=np.float64) * run.aligned.period_s
    out = [
        "<h2>Joint angles (filtered; °)</h2>",
        "<p>Knee flexion: the shank relative to the thigh about the thigh's y-axis, 0° straight, "
        "positive when the ankle moves back. Hip flexion/ab-duction: the thigh relative to the "
        "pelvis, flexion first, then ab/adduction; 0° standing.</p>",
    ]
    angles = joint_angles(run.q_filtered)
    for joint in ("knee_flexion", "hip_flexion", "hip_abduction"):
        out.append(
            _svg_chart(
                joint.replace("_", " "),
                [
                    _Series(side, t, np.degrees(angles[f"{joint}_{side}"]))
                    for side in ("left", "right")
                ],
                "time (s)",
                "°",
            )
        )
    return out


#: The range of motion columns of the pedalling table, in its order.
_ROM_ANGLES = ("knee_flexion_left", "knee_flexion_right", "hip_flexion_left", "hip_flexion_right")


def _pedalling_section(check: CyclingCheck, revs: Revolutions | None, rate_hz: float) -> list[str]:
    """Whether the session is cycling, and then cadence, symmetry and one row per revolution."""
    out = ["<h2>Pedalling</h2>"]
    if revs is None or revs.cadence_rpm.size == 0:
        out.append(f"<p>Not cycling: {html(check.reason)}; no pedalling metrics.</p>")
        return out
    m = revs.summary()
    out.append(
        f"<p>{html(check.reason)}; {int(m['revolutions'])} revolutions, mean cadence "
        f"{m['cadence_rpm']:.1f} rpm; symmetry index (R − L)/mean of the ROM: knee "
        f"{m['knee_symmetry_index_percent']:+.1f} %, hip {m['hip_symmetry_index_percent']:+.1f} %.</p>"
    )
    knee_si = revs.symmetry_index("knee")
    rows = [
        [str(i + 1), f"{revs.start[i] / rate_hz:.2f}", _fmt(revs.cadence_rpm[i], 1)]
        + [_fmt(math.degrees(revs.rom[n][i]), 1) for n in _ROM_ANGLES]
        + [_fmt(knee_si[i], 1)]
        for i in range(revs.cadence_rpm.size)
    ]
    out.append(
        _table(
            ["rev.", "start (s)", "cadence (rpm)", "knee ROM L (°)", "knee ROM R (°)",
             "hip ROM L (°)", "hip ROM R (°)", "SI knee (%)"],
            rows,
        )
    )  # fmt: skip
    return out
