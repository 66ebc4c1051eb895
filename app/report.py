"""One self-contained HTML report of a session for a clinician (no network, no scripts).

In order: a summary (subject, date, duration, calibration, the cadence — the only place it is
given — and the knee's range of motion and symmetry), the calibration with each strap's mounting
as an angle, the accuracy against a reference when there is one (the paper's Table 1 and the
error's CDF), then the pedalling: knee and hip flexion over the average pedal cycle (mean ± SD,
app/pedal_cycle.py) when the session pedals, else the joint angles over time and the reason
there are no pedalling metrics; then any extra sections the caller passes (`extra_sections`, e.g.
the subject's progress), and last an appendix with the technical details (quaternions, filter
settings, device tags, events, missing samples, each revolution). Charts: app/report_charts.py.
Dates are shown as ISO 8601 in UTC ("2026-12-17 13:05 UTC"); names are anatomical ("left knee
flexion"), code names appear in the appendix only.

Every value that comes from the session (its folder name, subject, notes, events, device tags,
calibration fields — any of them may be a string, whatever it should be) goes through
`legcap.escaping.html`: the page shows it as text and nothing in it runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from datetime import UTC, datetime

import numpy as np

from legcap.config import SEGMENTS, Config
from legcap.escaping import html
from legcap.evaluation import Evaluation
from legcap.formats.session import Session
from legcap.kinematics import joint_angles
from legcap.names import spoken
from legcap.pedal_cycle import PedalCycle, average_cycle
from legcap.pedalling import ANGLES, CyclingCheck, Revolutions
from legcap.processing import ProcessedSession
from legcap.report_charts import Series, line_chart
from legcap.types import Array

#: How a segment frame's axes read in words (docs/conventions.md, "Frames").
_AXIS_WORDS = {
    "pelvis": ("forward–backward", "left–right", "vertical"),
    "leg": ("long", "left–right", "forward–backward"),
}
#: An axis within this angle (°) of a segment axis is named after it.
_AXIS_TOLERANCE_DEG = 15.0


def iso_time(value: object) -> str:
    """A recording time as "2026-12-17 13:05 UTC": legcap's own "2026-12-17_13:05:00_000 UTC"
    or ISO 8601 (a zone converted to UTC; none shown without one); anything else as it is (the
    caller escapes it)."""
    text = str(value).strip()
    try:
        when = datetime.strptime(text, "%Y-%m-%d_%H:%M:%S_%f UTC").replace(tzinfo=UTC)
    except ValueError:
        try:
            when = datetime.fromisoformat(text.replace("Z", "+00:00"))
        except ValueError:
            return text
    if when.tzinfo is None:
        return f"{when:%Y-%m-%d %H:%M}"
    return f"{when.astimezone(UTC):%Y-%m-%d %H:%M} UTC"


def mounting_words(segment: str, mounting: Sequence[float]) -> str:
    """A strap's mounting quaternion (w, x, y, z) as "left thigh strap 21° from the segment,
    about its long axis" (the axis named when it lies within 15° of one of the segment's)."""
    w, v = abs(float(mounting[0])), np.asarray(mounting[1:], float)
    if float(mounting[0]) < 0:
        v = -v
    angle = math.degrees(2.0 * math.atan2(float(np.linalg.norm(v)), w))
    strap = f"{spoken(segment)} strap {angle:.0f}° from the segment"
    if angle < 0.5:
        return f"{spoken(segment)} strap aligned with the segment (0°)"
    axis = v / np.linalg.norm(v)
    nearest = int(np.argmax(np.abs(axis)))
    if math.degrees(math.acos(min(1.0, abs(float(axis[nearest]))))) > _AXIS_TOLERANCE_DEG:
        return strap
    words = _AXIS_WORDS["pelvis" if segment == "pelvis" else "leg"][nearest]
    return f"{strap}, about its {words} axis"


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


def _interval(value: object) -> str:
    """A calibration's (first, last) time as "12.3–15.3 s"; "–" when it has none."""
    if isinstance(value, list | tuple) and len(value) == 2:
        try:
            return f"{float(value[0]):.1f}–{float(value[1]):.1f} s"
        except (TypeError, ValueError):
            pass
    return "–" if value is None else _describe(value)


def _fmt(v: float, digits: int = 2) -> str:
    return "–" if not math.isfinite(v) else f"{v:.{digits}f}"


def build_report(
    session: Session,
    run: ProcessedSession,
    evaluation: Evaluation | None,
    cycling: tuple[CyclingCheck, Revolutions | None],
    cdf: tuple[Array, dict[str, Array]] | None,
    *,
    extra_sections: Sequence[str] = (),
) -> str:
    """The whole page: one section after the other, in the order of the module docstring.

    cdf: (fraction of frames `(M,)`, {"before"/"after": the sorted 3-D joint errors `(M,)` cm}).
    extra_sections: HTML fragments placed after the pedalling and before the appendix, each a
    whole section (its own `<h2>`), every session value in it already escaped.
    """
    check, revs = cycling
    angles = joint_angles(run.q_filtered)
    pedals = revs is not None and revs.cadence_rpm.size > 0
    cycle = average_cycle({n: angles[n] for n in ANGLES}, revs) if pedals and revs else None
    sections = (
        _head(session.path.name),
        _summary_section(session, run, revs if pedals else None),
        _calibration_section(session, run.config),
        _accuracy_section(evaluation, cdf),
        _pedal_cycle_section(cycle, revs, run.config.rate_hz)
        if cycle is not None and revs is not None
        else _over_time_section(run, angles, check),
        list(extra_sections),
        _appendix(session, run, revs if pedals else None),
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


def _subject_rows(subject: object) -> list[list[str]]:
    if not isinstance(subject, dict):
        return [] if subject is None else [["subject", str(subject)]]
    names = {"id": "subject", "affected_side": "affected side", "notes": "notes"}
    return [[names.get(str(k), f"subject {k}"), str(v)] for k, v in subject.items()]


def _summary_section(
    session: Session, run: ProcessedSession, revs: Revolutions | None
) -> list[str]:
    """Who, when, how long, calibrated or not, and the session's pedalling figures."""
    rec = session.recording
    rows = _subject_rows(rec.get("subject"))
    rows.append(["recording started", iso_time(rec.get("started", "–"))])
    rows.append(["recording ended", iso_time(rec.get("ended", "–"))])
    if rec.get("state") not in (None, "complete"):
        rows.append(["recording", f"{rec.get('state')}: {_describe(rec.get('reason', ''))}"])
    rows.append(["duration", f"{run.aligned.n_ticks / run.config.rate_hz:.1f} s"])
    rows.append(["calibrated", "yes" if session.calibrations else "no"])
    if revs is not None:
        m = revs.summary()
        rows += [
            [
                "cadence",
                f"{m['cadence_rpm']:.0f} rpm (mean of {int(m['revolutions'])} revolutions)",
            ],
            [
                "knee flexion range of motion, left / right",
                f"{m['knee_flexion_left_rom_deg']:.0f}° / {m['knee_flexion_right_rom_deg']:.0f}°",
            ],
            [
                "symmetry index of the knee's range (right − left) / mean",
                f"{m['knee_symmetry_index_percent']:+.1f} %",
            ],
        ]
    return ["<h2>Summary</h2>", _table(["", ""], rows)]


def _calibration_section(session: Session, cfg: Config) -> list[str]:
    """The latest calibration and each strap's mounting and heading turn, in degrees."""
    out = ["<h2>Calibration</h2>"]
    if not session.calibrations:
        out.append(
            "<p>None: the configured mountings are used (all aligned with their segments is the "
            "paper's assumption).</p>"
        )
    else:
        c = session.calibrations[-1]
        if not isinstance(c, dict):
            c = {}
        out.append(
            f"<p>{len(session.calibrations)} calibration(s); the latest is applied: standing "
            f"{html(_interval(c.get('standing_s')))}, {html(str(c.get('motion') or 'moving'))} "
            f"{html(_interval(c.get('functional_s')))} (times on the clock of the stream it was "
            "made on: a replay's position, or the live stream's time), forward from "
            f"{html(_describe(c.get('forward_from', '–')))}.</p>"
        )
        if c.get("heading_note"):
            out.append(f"<p>{html(str(c['heading_note']))}.</p>")
    rows = [
        [
            mounting_words(seg, cfg.sensors[seg].mounting),
            f"{math.degrees(cfg.sensors[seg].heading_rad):+.1f}",
        ]
        for seg in SEGMENTS
    ]
    out.append(_table(["mounting", "heading turn (°)"], rows))
    return out


def _accuracy_section(
    evaluation: Evaluation | None, cdf: tuple[Array, dict[str, Array]] | None
) -> list[str]:
    """Against a reference: the Table-1 errors, the knee flexion error and the error's CDF."""
    out = []
    if evaluation is not None:
        out.append("<h2>Joint position error against the reference (the paper's Table 1, cm)</h2>")
        rows = []
        axes = ("X (forward)", "Y (left)", "Z (up)")  # frame C, the pelvis's
        for joint in ("knee_right", "ankle_right", "knee_left", "ankle_left"):
            b, a = evaluation.rmse_cm[joint]["before"], evaluation.rmse_cm[joint]["after"]
            for i, axis in enumerate(axes):
                name = spoken(joint) if i == 0 else ""
                rows.append([name, axis, _fmt(b[i], 3), _fmt(a[i], 3)])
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
            line_chart(
                "CDF of the 3-D joint error (the paper's Figs. 8–9)",
                [
                    Series("before filtering", err["before"], prob),
                    Series("after filtering", err["after"], prob, dashed=True),
                ],
                "3-D joint position error (cm)",
                "fraction of frames",
            )
        )
    return out


_ANGLE_NOTE = (
    "<p>Knee flexion: the shank relative to the thigh, 0° straight, positive when the ankle "
    "moves back. Hip flexion: the thigh relative to the pelvis, 0° standing, positive when the "
    "knee moves forward.</p>"
)


def _pedal_cycle_section(cycle: PedalCycle, revs: Revolutions, rate_hz: float) -> list[str]:
    """Knee and hip flexion over the average pedal cycle, both legs, and the session's means."""
    seconds = float(np.sum(revs.end - revs.start)) / rate_hz
    skipped = cycle.skipped["left"] + cycle.skipped["right"]
    out = [
        "<h2>Pedalling: the average pedal cycle</h2>",
        f"<p>{revs.cadence_rpm.size} revolutions over {seconds:.0f} s of pedalling. Each leg's "
        "curves run from that leg's peak hip flexion (0 %, the knee at its highest) to the next "
        "one (100 %), time-normalised per revolution; the line is the mean and the band ± 1 "
        f"standard deviation across {cycle.cycles['left']} left and {cycle.cycles['right']} "
        "right revolutions"
        + (f" ({skipped} with missing samples left out)" if skipped else "")
        + ".</p>",
        _ANGLE_NOTE,
    ]
    for joint in ("knee", "hip"):
        series = [
            Series(
                f"{side} {joint} flexion",
                cycle.phase_pct,
                np.degrees(cycle.mean[f"{joint}_flexion_{side}"]),
                spread=np.degrees(cycle.sd[f"{joint}_flexion_{side}"]),
                dashed=side == "right",
            )
            for side in ("left", "right")
        ]
        out.append(
            line_chart(
                f"{joint.capitalize()} flexion over the average pedal cycle (mean ± SD)",
                series,
                "pedal cycle (% of the revolution, 0 = that leg's peak hip flexion)",
                "flexion (°)",
            )
        )
    m = revs.summary()
    rows = [
        [spoken(n)] + [f"{m[f'{n}_{k}_deg']:.1f}" for k in ("min", "max", "rom")] for n in ANGLES
    ]
    out.append(_table(["angle", "minimum (°)", "maximum (°)", "range of motion (°)"], rows))
    out.append(
        f"<p>Means per revolution. Symmetry index (right − left) / mean of the range of motion: "
        f"knee {m['knee_symmetry_index_percent']:+.1f} %, hip "
        f"{m['hip_symmetry_index_percent']:+.1f} %.</p>"
    )
    return out


def _over_time_section(
    run: ProcessedSession, angles: dict[str, Array], check: CyclingCheck
) -> list[str]:
    """A session that does not pedal: why there are no pedalling metrics, and the angles over
    time, both legs in one chart per angle."""
    t: Array = np.arange(run.aligned.n_ticks, dtype=np.float64) * run.aligned.period_s
    out = [
        "<h2>Joint angles over time</h2>",
        f"<p>Not cycling: {html(check.reason)}; no pedalling metrics.</p>",
        _ANGLE_NOTE.replace("</p>", " Hip abduction: the thigh away from the midline.</p>"),
    ]
    for joint in ("knee_flexion", "hip_flexion", "hip_abduction"):
        words = joint.replace("_", " ")
        out.append(
            line_chart(
                f"{words.capitalize()} over time",
                [
                    Series(
                        f"{side} {words}",
                        t,
                        np.degrees(angles[f"{joint}_{side}"]),
                        dashed=side == "right",
                    )
                    for side in ("left", "right")
                ],
                "time (s)",
                f"{words.split()[-1]} (°)",
            )
        )
    return out


def _appendix(session: Session, run: ProcessedSession, revs: Revolutions | None) -> list[str]:
    """The technical details: where the data come from, the model's settings, the mountings as
    quaternions, device tags, events, missing samples and each revolution."""
    cfg = run.config
    rec = session.recording
    meta = [
        ["folder", str(session.path)],
        ["rate", f"{cfg.rate_hz:g} Hz"],
        ["source", str(rec.get("source", "–"))],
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
    meta += [
        [f"device tag, {spoken(seg)}", str(cfg.sensors[seg].device_tag)]
        for seg in SEGMENTS
        if cfg.sensors[seg].device_tag
    ]
    meta += [[f"event {i + 1}", _describe(e)] for i, e in enumerate(session.events)]
    missing = [int(m) for m in run.filtered.missing]
    meta.append(
        [
            "missing samples",
            ", ".join(f"{spoken(s)} {m}" for s, m in zip(SEGMENTS, missing, strict=True)),
        ]
    )
    quaternions = [
        [spoken(seg), ", ".join(f"{v:+.4f}" for v in cfg.sensors[seg].mounting)] for seg in SEGMENTS
    ]
    out = [
        "<h2>Appendix: technical details</h2>",
        _table(["", ""], meta),
        "<p>Mountings as quaternions m (q_segment = q_sensor ⊗ m):</p>",
        _table(["sensor", "mounting w, x, y, z"], quaternions),
    ]
    if revs is not None:
        knee_si = revs.symmetry_index("knee")
        rows = [
            [
                str(i + 1),
                f"{revs.start[i] / cfg.rate_hz:.2f}",
                f"{(revs.end[i] - revs.start[i]) / cfg.rate_hz:.2f}",
            ]
            + [_fmt(math.degrees(revs.rom[n][i]), 1) for n in ANGLES]
            + [_fmt(knee_si[i], 1)]
            for i in range(revs.cadence_rpm.size)
        ]
        head = [
            "rev.",
            "start (s)",
            "length (s)",
            *(f"{spoken(n)} ROM (°)" for n in ANGLES),
            "SI knee (%)",
        ]
        out.append(_table(head, rows))
    return out
