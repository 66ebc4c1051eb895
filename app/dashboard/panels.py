"""One browser's panels (viser GUI, per client) in three tabs: "Live view" (the clinician's:
large readouts, limb lengths, replay, display, joint angles), "Guided session" (calibration,
recording, sensors) and "Filter & signals" (G/R, gain, saving, statistics, Table 1,
CDF, quaternion and joint-position traces). Clinician-facing words are anatomical
(legcap.names).

Lengths are shown in cm, angles in degrees, G and R as log10 of the per-tick variance; the
labels say so. A viewer gets the same panels with every control disabled (and the access proxy
drops anything a viewer's browser sends besides its camera).
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np
from viser.uplot import Series

import legcap.dashboard.controls as controls
from legcap import escaping
from legcap.config import JOINTS, SEGMENTS, SIDES
from legcap.dashboard.access import VIEWER
from legcap.dashboard.callbacks import (
    ClientPanel,
    Event,
    acting,
    flag_from_browser,
    from_browser,
    notifying,
)
from legcap.dashboard.charts import add_trace_chart, show_trace
from legcap.dashboard.guided_panel import build_guided_session, refresh_guided
from legcap.dashboard.guided_session import REPLAY_AGAIN
from legcap.dashboard.panel_state import PanelState
from legcap.dashboard.readouts import from_traces
from legcap.dashboard.readouts import markdown as readouts_markdown
from legcap.dashboard.scene import legend_text
from legcap.dashboard.sessions_panel import build_sessions
from legcap.errors import UserError
from legcap.formats.session import REFERENCE_JOINTS
from legcap.names import (
    ANGLE_NAMES,
    JOINT_NAMES,
    SEGMENT_NAMES,
    code_name,
    display_names,
)
from legcap.pedalling import ANGLES, pedalling_metrics

COMPONENTS = "wxyz"
AXES = "xyz"
SCORED_LABELS = {"knee_right": "Right knee", "ankle_right": "Right ankle",
                 "knee_left": "Left knee", "ankle_left": "Left ankle"}  # fmt: skip


def _fmt(v: float, digits: int = 2) -> str:
    return "–" if not math.isfinite(v) else f"{v:.{digits}f}"


def build_panel(d: PanelState, p: ClientPanel) -> None:
    """Tabs: "Live view" (the clinician's), "Guided session", "Filter & signals"."""
    gui, h = p.client.gui, p.handles
    viewer = p.role == VIEWER
    gui.configure_theme(control_width="large", show_share_button=False, dark_mode=False)
    h["banner"] = gui.add_markdown(
        f"**legcap** — {escaping.markdown(d.ctx.title)}"
        + ("  \n*View only: this link cannot change anything.*" if viewer else "")
    )
    tabs = gui.add_tab_group()
    with tabs.add_tab("Live view") as h["tab_live"]:
        _live_view(d, p, viewer)
    with tabs.add_tab("Guided session") as h["tab_guided"]:
        _session(d, p, viewer)
    if not viewer:  # a viewer sees the current session only
        with tabs.add_tab("Sessions") as h["tab_sessions"]:
            build_sessions(d, p)
    with tabs.add_tab("Filter & signals") as h["tab_engineering"]:
        _engineering(d, p, viewer)
    refresh_text(d, p)


def _live_view(d: PanelState, p: ClientPanel, viewer: bool) -> None:
    """Large readouts, limb lengths, replay, display toggles, the joint-angle chart."""
    gui, h = p.client.gui, p.handles
    h["readouts"] = gui.add_markdown("*waiting for the first frame …*")
    _lengths(d, p, viewer)
    _replay(d, p, viewer)
    with gui.add_folder("Display"):
        axes = gui.add_checkbox("Segment axes", d.shown("axes"), disabled=viewer)
        raw = gui.add_checkbox("Raw skeleton (faint)", d.shown("raw"), disabled=viewer)
        axes.on_update(flag_from_browser(p, functools.partial(d.show, "axes")))
        raw.on_update(flag_from_browser(p, functools.partial(d.show, "raw")))
        h["legend"] = gui.add_markdown(legend_text(d.shown("raw"), d.ctx.reference is not None))
    h["angles"] = add_trace_chart(
        gui, ANGLE_SERIES, "Joint angles (°, filtered; 0° standing, knee 0° straight)", p.window_s
    )


#: The joint-angle chart's series, in TraceWindow.angles order.
ANGLE_SERIES: list[Series] = [
    {"label": f"{ANGLE_NAMES[n]} (°)", "stroke": c, "width": 2}
    for n, c in zip(
        ANGLE_NAMES, ("#1f77b4", "#d62728", "#17becf", "#ff7f0e", "#2ca02c", "#9467bd"), strict=True
    )
]


def _replay(d: PanelState, p: ClientPanel, viewer: bool) -> None:
    gui, h, src = p.client.gui, p.handles, d.sources
    r = d.ctx.replay
    if r is None:
        return
    play = gui.add_button("Play / pause", disabled=viewer)
    play.on_click(from_browser(p, lambda _v: src.replay_toggle()))
    speed = gui.add_slider("Speed (×)", 0.25, 8.0, 0.25, r.speed, disabled=viewer)
    speed.on_update(from_browser(p, src.replay_speed))
    seek = gui.add_slider("Seek (s)", 0.0, round(r.duration_s, 1), 0.5, 0.0, disabled=viewer)
    seek.on_update(from_browser(p, src.replay_seek))
    loop = gui.add_checkbox("Loop", r.loop, disabled=viewer)
    loop.on_update(flag_from_browser(p, src.replay_loop))
    h["speed"], h["seek"] = speed, seek


def _lengths(d: PanelState, p: ClientPanel, viewer: bool) -> None:
    """L_p and L_d per leg in cm (therapists adjust them while the patient pedals)."""
    gui, h = p.client.gui, p.handles
    params = d.parameters
    for kind, limits, name in (
        ("thigh", controls.THIGH, "thigh (hip to knee) L_p"),
        ("shank", controls.SHANK, "shank (knee to ankle) L_d"),
    ):
        for side in SIDES:
            lengths = getattr(params.body, f"{kind}_length_m")
            s = gui.add_slider(
                f"{side.capitalize()} {name} (cm)", 100 * limits.low, 100 * limits.high, 0.5,
                round(100 * lengths[side], 1), disabled=viewer,
                hint=f"{'hip to knee' if kind == 'thigh' else 'knee to ankle'}, {side} leg, cm",
            )  # fmt: skip
            s.on_update(from_browser(p, functools.partial(params.set_length, kind, side)))
            h[f"{kind}_{side}"] = s
    lock = gui.add_checkbox("Same lengths for both legs", params.same_both_legs, disabled=viewer)

    def set_lock(value: bool) -> None:
        params.same_both_legs = value

    lock.on_update(flag_from_browser(p, set_lock))
    h["lock"] = lock
    height = gui.add_number(
        "Body height (m)", 1.75, min=controls.HEIGHT.low, max=controls.HEIGHT.high, step=0.01,
        disabled=viewer, hint="fills thigh/shank lengths and hip spacing from Winter (2009), Fig. 4.1",
    )  # fmt: skip
    fill = gui.add_button("Fill lengths from height", disabled=viewer)
    fill.on_click(from_browser(p, lambda _v: params.set_height(height.value)))
    h["height"] = height


def _engineering(d: PanelState, p: ClientPanel, viewer: bool) -> None:
    """The filter's noises and gain, saving, statistics / Table 1 / CDF, the signal traces."""
    gui, h = p.client.gui, p.handles
    with gui.add_folder("Filter"):
        _filter(d, p, viewer)
    with gui.add_folder("Statistics"):
        h["stats"] = gui.add_markdown("waiting for data …")
        h["cdf"] = gui.add_uplot(
            data=(np.zeros(2), np.zeros(2), np.zeros(2)),
            series=(
                {"label": "error (cm)"},
                {"label": "before filtering", "stroke": "#999999", "width": 2},
                {"label": "after filtering", "stroke": "#1f5fc8", "width": 2},
            ),
            title="CDF of the 3-D joint error (whole session; x: cm)",
            scales={"x": {"time": False}},
            aspect=1.6,
            visible=d.ctx.reference is not None,
        )
    with gui.add_folder("Signals"):
        _traces(d, p)
        h["now"] = gui.add_markdown("")


def _filter(d: PanelState, p: ClientPanel, viewer: bool) -> None:
    gui, h = p.client.gui, p.handles
    params = d.parameters
    g = gui.add_slider(
        "log10 G (process noise)", math.log10(controls.G_LIMITS.low), math.log10(controls.G_LIMITS.high),
        0.05, round(math.log10(params.g), 2), disabled=viewer, hint="per-tick variance of each quaternion component",
    )  # fmt: skip
    r = gui.add_slider(
        "log10 R (measurement noise)", math.log10(controls.R_LIMITS.low), math.log10(controls.R_LIMITS.high),
        0.05, round(math.log10(params.r), 2), disabled=viewer, hint="per-tick variance of each quaternion component",
    )  # fmt: skip
    g.on_update(from_browser(p, functools.partial(params.set_noise, "G")))
    r.on_update(from_browser(p, functools.partial(params.set_noise, "R")))
    h["G"], h["R"] = g, r
    h["gain"] = gui.add_markdown(_gain_text(d))
    if d.ctx.recordings is not None:
        tune = gui.add_button("Tune G and R from this session", disabled=viewer,
                              hint="maximises the likelihood of the filter's innovations")  # fmt: skip
        tune.on_click(notifying(p, "Tuned", params.tune_noise))
    path = gui.add_text(
        "Save to", "", disabled=viewer,
        hint="a file name in the data folder's configs/ (empty: a time stamp)",
    )  # fmt: skip
    save = gui.add_button("Save current values", disabled=viewer)

    def do_save(e: Event) -> None:
        if e.client is None:
            return
        try:
            written = params.save_config(path.value)
            e.client.add_notification("Saved", f"wrote {written}", auto_close_seconds=4.0)
        except UserError as exc:
            e.client.add_notification("Not saved", str(exc), color="red", auto_close_seconds=6.0)

    save.on_click(acting(p, do_save))


def _session(d: PanelState, p: ClientPanel, viewer: bool) -> None:
    gui, h = p.client.gui, p.handles
    src = d.sources
    h["source"] = gui.add_markdown("")
    available = src.recordings_available()
    if available:
        names = tuple(p_.name for p_ in available)
        current = d.ctx.session_path.name if d.ctx.session_path else names[0]
        pick = gui.add_dropdown(
            "Recording", names, initial_value=current if current in names else names[0],
            disabled=viewer,
        )  # fmt: skip
        open_button = gui.add_button("Open this recording", disabled=viewer)
        open_button.on_click(notifying(p, "Open", lambda: src.open_recording(pick.value)))
    build_guided_session(d, p, viewer)
    h["health"] = gui.add_markdown("")


def _traces(d: PanelState, p: ClientPanel) -> None:
    gui, h = p.client.gui, p.handles
    sensor = gui.add_dropdown(
        "Sensor", display_names(SEGMENTS, SEGMENT_NAMES), initial_value=SEGMENT_NAMES[p.sensor]
    )
    joint = gui.add_dropdown(
        "Joint", display_names(JOINTS, JOINT_NAMES), initial_value=JOINT_NAMES[p.joint]
    )
    window = gui.add_slider("Window (s)", 2.0, 60.0, 1.0, p.window_s)

    def on_sensor(e: Event) -> None:
        p.sensor = code_name(e.target.value, SEGMENT_NAMES) or p.sensor

    def on_joint(e: Event) -> None:
        p.joint = code_name(e.target.value, JOINT_NAMES) or p.joint

    def on_window(e: Event) -> None:
        v, _ = controls.WINDOW.clamp(e.target.value)
        if v is not None:
            p.window_s = v

    sensor.on_update(acting(p, on_sensor))
    joint.on_update(acting(p, on_joint))
    window.on_update(acting(p, on_window))
    quat_series: list[Series] = []
    for i, c in enumerate(COMPONENTS):
        quat_series.append({"label": f"{c} raw", "stroke": SENSOR_FAINT[i], "width": 1})
        quat_series.append({"label": f"{c} filtered", "stroke": SENSOR_STRONG[i], "width": 2})
    h["quat"] = add_trace_chart(gui, quat_series, "Segment quaternion, raw vs filtered", p.window_s)
    pos_series: list[Series] = []
    for i, a in enumerate(AXES):
        pos_series.append({"label": f"{a} raw (cm)", "stroke": SENSOR_FAINT[i], "width": 1})
        pos_series.append({"label": f"{a} filtered (cm)", "stroke": SENSOR_STRONG[i], "width": 2})
    for i, a in enumerate(AXES):
        pos_series.append(
            {"label": f"{a} reference (cm)", "stroke": REF_COLOURS[i], "dash": (4, 4)}
        )
    h["pos"] = add_trace_chart(
        gui, pos_series, "Joint position in the pelvis frame (cm)", p.window_s
    )  # fmt: skip


SENSOR_FAINT = ("#bbbbbb", "#f4a6a6", "#a6d8a6", "#c7b3e0")
SENSOR_STRONG = ("#444444", "#d62728", "#2ca02c", "#9467bd")
REF_COLOURS = ("#116611", "#118811", "#11aa11")


def _gain_text(d: PanelState) -> str:
    g, r = d.parameters.g, d.parameters.r
    k = controls.steady_gain(g, r)
    tau = controls.time_constant_s(g, r, d.rate_hz)
    return (
        f"G = {g:.3g}, R = {r:.3g}, G/R = {g / r:.3g}: steady gain **k = {k:.3f}**, "
        f"time constant **{tau:.2f} s** at {d.rate_hz:g} Hz. Only G/R changes the estimate."
    )


def sync_controls(d: PanelState, p: ClientPanel) -> None:
    """Show the server's values (after a change from any browser, or a clamp)."""
    h = p.handles
    for kind in ("thigh", "shank"):
        for side in SIDES:
            lengths = getattr(d.parameters.body, f"{kind}_length_m")
            h[f"{kind}_{side}"].value = round(100 * lengths[side], 1)
    h["G"].value = round(math.log10(d.parameters.g), 2)
    h["R"].value = round(math.log10(d.parameters.r), 2)
    h["gain"].content = _gain_text(d)
    if d.ctx.live is not None:
        for seg, address in d.ctx.live.mapping().items():
            if f"sensor_{seg}" in h:
                h[f"sensor_{seg}"].value = address


MAX_POINTS = 300  # per series: a chart is ~300 px wide; more only costs bandwidth


def refresh_charts(d: PanelState, p: ClientPanel) -> None:
    """The three trace charts of one browser (at most MAX_POINTS per series; x fixed at
    −window … 0 s, legcap.dashboard.charts)."""
    tr = d.traces
    idx = tr.last(p.window_s, d.rate_hz)
    if idx.size < 2:
        return
    idx = idx[:: -(-idx.size // MAX_POINTS)]
    with tr.lock:
        t = tr.t[idx].copy()
        j = SEGMENTS.index(p.sensor)
        qr, qf = tr.q_raw[idx, j], tr.q_f[idx, j]
        k = JOINTS.index(p.joint)
        pr, pf, pref = 100 * tr.p_raw[idx, k], 100 * tr.p_f[idx, k], 100 * tr.p_ref[idx, k]
        ang = np.degrees(tr.angles[idx])
    # Hemisphere: show the filtered sign (q and −q are one rotation).
    flip = np.sum(qr * qf, axis=1) < 0
    qr = np.where(flip[:, None], -qr, qr)
    h, w = p.handles, p.window_s
    show_trace(h["quat"], t, [a for i in range(4) for a in (qr[:, i], qf[:, i])], w)
    show_trace(h["pos"], t, [*(a for i in range(3) for a in (pr[:, i], pf[:, i])), *pref.T], w)
    show_trace(h["angles"], t, list(ang.T), w)


def _table1(title: str, rmse: dict[str, dict[str, list[float]]]) -> str:
    lines = [f"**{title}**", "", "| Joint | Axis | Before (cm) | After (cm) |", "|---|---|---|---|"]
    for joint in ("knee_right", "ankle_right", "knee_left", "ankle_left"):
        for i, a in enumerate("XYZ"):
            label = SCORED_LABELS[joint] if i == 0 else ""
            b, af = rmse[joint]["before"][i], rmse[joint]["after"][i]
            lines.append(f"| {label} | {a} | {_fmt(b, 3)} | {_fmt(af, 3)} |")
    return "\n".join(lines)


def statistics_text(d: PanelState, window_s: float) -> str:
    s = d.parameters.scores
    if s is not None:
        k = d.playhead_tick()
        k = s.n_ticks if k is None else k + 1
        n = int(window_s * d.rate_hz)
        whole = s.rmse_cm(0, s.n_ticks)
        after = float(np.nanmean([v for j in REFERENCE_JOINTS for v in whole[j]["after"]]))
        so_far, recent = s.rmse_cm(0, k), s.rmse_cm(k - n, k)
        lines = [
            f"Joint position RMSE against the reference (cm), G = {d.parameters.g:.3g}, "
            f"R = {d.parameters.r:.3g}; mean after filtering **{_fmt(after, 3)} cm** (whole "
            f"session recomputed in {1e3 * d.parameters.last_rescore_s:.0f} ms; after = "
            f"{s.estimate})", "",
            _table1("Whole session (the paper's Table 1)", whole), "",
            f"**3-D RMSE (cm): so far ({k / d.rate_hz:.0f} s) and the last {window_s:g} s**", "",
            "| Joint | So far, before | So far, after | Last, before | Last, after |",
            "|---|---|---|---|---|",
        ]  # fmt: skip
        for joint in ("knee_right", "ankle_right", "knee_left", "ankle_left"):
            vals = [
                math.sqrt(sum(v * v for v in table[joint][stage]))
                for table in (so_far, recent)
                for stage in ("before", "after")
            ]
            lines.append(
                f"| {SCORED_LABELS[joint]} | " + " | ".join(_fmt(v, 3) for v in vals) + " |"
            )
        return "\n".join(lines)
    st = d.statistics
    lines = [
        "No reference: raw vs filtered, and the filter's innovations (NIS ≈ 4 when G and R fit "
        "the data).", "",
        "| Sensor | Updates | Mean NIS | RMS raw–filtered angle (°) |", "|---|---|---|---|",
    ]  # fmt: skip
    for j, seg in enumerate(SEGMENTS):
        lines.append(
            f"| {SEGMENT_NAMES[seg]} | {int(st.updates[j])} | {_fmt(float(st.mean_nis[j]))} | "
            f"{_fmt(float(np.degrees(st.rms_angle_raw_filtered[j])))} |"
        )
    lines += ["", "| Joint | RMS raw–filtered distance (cm) |", "|---|---|"]
    for j, joint in enumerate(JOINTS):
        lines.append(
            f"| {JOINT_NAMES[joint]} | {_fmt(100 * float(st.rms_joint_raw_filtered[j]))} |"
        )
    return "\n".join(lines)


def current_text(d: PanelState) -> str:
    f = d.frame
    if f is None:
        return "*waiting for the first frame …*"
    lines = [
        f"**Now** (t = {f.time_s:.2f} s) — joint positions, filtered, frame C (cm)", "",
        "| Joint | x | y | z |", "|---|---|---|---|",
    ]  # fmt: skip
    for j, joint in enumerate(JOINTS):
        x, y, z = 100 * f.positions_filtered[j]
        lines.append(f"| {JOINT_NAMES[joint]} | {_fmt(x, 1)} | {_fmt(y, 1)} | {_fmt(z, 1)} |")
    a = {k: math.degrees(v) for k, v in f.angles.items()}
    lines += [
        "",
        f"Knee flexion L {_fmt(a['knee_flexion_left'], 1)}° R {_fmt(a['knee_flexion_right'], 1)}°; "
        f"hip flexion L {_fmt(a['hip_flexion_left'], 1)}° R {_fmt(a['hip_flexion_right'], 1)}°; "
        f"hip ab(+)/adduction L {_fmt(a['hip_abduction_left'], 1)}° R {_fmt(a['hip_abduction_right'], 1)}° "
        "(flexion first, then ab/adduction; 0° standing, knee 0° straight).",
    ]
    return "\n".join(lines)


def pedalling_text(d: PanelState, window_s: float) -> str:
    """Cadence, ROM and symmetry over the last window (at least 10 s), or why there are none."""
    seconds = max(10.0, window_s)
    tr = d.traces
    idx = tr.last(seconds, d.rate_hz)
    with tr.lock:
        a = tr.angles[idx, : len(ANGLES)].copy()
    angles = dict(zip(ANGLES, a.T, strict=True))
    check, revs = pedalling_metrics(angles, d.rate_hz)
    if revs is None or revs.cadence_rpm.size == 0:
        return f"**Pedalling** (last {seconds:g} s): not cycling — {check.reason}"
    m = revs.summary()
    return (
        f"**Pedalling** (last {seconds:g} s, {int(m['revolutions'])} revolutions): "
        f"cadence **{m['cadence_rpm']:.1f} rpm**; ROM knee L {m['knee_flexion_left_rom_deg']:.0f}° "
        f"R {m['knee_flexion_right_rom_deg']:.0f}°, hip L {m['hip_flexion_left_rom_deg']:.0f}° "
        f"R {m['hip_flexion_right_rom_deg']:.0f}°; symmetry (R − L)/mean: knee "
        f"{m['knee_symmetry_index_percent']:+.1f} %, hip {m['hip_symmetry_index_percent']:+.1f} %"
    )


def source_text(d: PanelState) -> str:
    r = d.ctx.replay
    out = [f"**Source**: {escaping.markdown(d.ctx.title)}"]
    if r is not None:
        state = "paused" if r.paused else f"playing at {r.speed:g}×"
        if r.ended:  # issue 15 trial: it said "playing" while nothing came
            state = f"ended ({REPLAY_AGAIN})"
        out.append(
            f"Playhead {r.position_s:.1f} / {r.duration_s:.1f} s, {state}{', looping' if r.loop else ''}"
        )
    recording, failures = d.sources.recording_status()
    out += [f"⚠ **{escaping.markdown(message)}**" for message in failures]
    out.append(f"Recording to {escaping.markdown(recording)}" if recording else "Not recording.")
    if d.messages:
        shown = "; ".join(escaping.markdown(m) for m in d.messages[-3:])
        out.append("Last refused/clamped values: " + shown)
    return "  \n".join(out)


def health_text(d: PanelState) -> str:
    """Per-sensor health: counters from the pipeline; for live sensors also the link, the rate
    over the last refresh, the last sample's age, the battery, the clock and how notifications
    arrive (BlueZ's AcquireNotify socket or StartNotify's D-Bus signals); alerts on top."""
    f = d.frame
    if f is None:
        return ""
    live = {h.segment: h for h in d.ctx.live.health} if d.ctx.live is not None else {}
    rates = d.rates
    head = "| Sensor | Received | Samples/s | Missing | Loss % | Late |"
    if live:
        head += " Connected | Last sample (s ago) | Battery % | Clock | Notify |"
    rows = [head, "|" + "---|" * (head.count("|") - 1)]
    alerts = []
    now = time.monotonic()
    for j, (seg, c) in enumerate(zip(SEGMENTS, f.health, strict=True)):
        expected = c.missing + c.received - c.late - c.duplicates
        loss = 100 * c.missing / max(1, expected)
        row = f"| {SEGMENT_NAMES[seg]} | {c.received} | {_fmt(rates[j], 1)} | {c.missing} | {loss:.1f} | {c.late} |"
        if loss > d.ctx.loss_alert_percent:
            alerts.append(f"{SEGMENT_NAMES[seg]} losing {loss:.0f} % of samples")
        h = live.get(seg)
        if h is not None:
            age = now - h.last_sample_s if h.last_sample_s is not None else float("nan")
            battery = "?" if h.battery_percent is None else str(h.battery_percent)
            clock, notify = escaping.markdown(h.clock), escaping.markdown(h.notify or "–")
            if h.clock_slips:  # whole-tick corrections for crystal drift (legcap.ble.timebase)
                clock += f", {h.clock_slips} clock slips"
            row += (
                f" {'yes' if h.connected else '**no**'} | {_fmt(age, 1)} | {battery} | {clock} |"
                f" {notify} |"
            )
            if not h.connected:
                alerts.append(f"{SEGMENT_NAMES[seg]} disconnected")
            if h.battery_percent is not None and h.battery_percent < d.ctx.low_battery_percent:
                alerts.append(f"{SEGMENT_NAMES[seg]} battery low ({h.battery_percent} %)")
        rows.append(row)
    text = "**Sensors**\n\n" + "\n".join(rows)
    if alerts:
        text = "⚠ **" + "; ".join(alerts) + "**\n\n" + text
    return text


def refresh_text(d: PanelState, p: ClientPanel) -> None:
    h = p.handles
    h["stats"].content = statistics_text(d, p.window_s)
    h["readouts"].content = readouts_markdown(from_traces(d.traces, d.rate_hz, d.affected_side))
    h["legend"].content = legend_text(d.shown("raw"), d.ctx.reference is not None)
    h["now"].content = current_text(d) + "\n\n" + pedalling_text(d, p.window_s)
    h["source"].content = source_text(d)
    _follow_playhead(d, p)
    _tell_recording_failures(d, p)
    h["health"].content = health_text(d)
    refresh_guided(d, p)
    s = d.parameters.scores
    if s is not None and h["cdf"].visible:
        prob, cdf = s.cdf
        h["cdf"].data = _cdf_series(prob, cdf)


def _follow_playhead(d: PanelState, p: ClientPanel) -> None:
    """The Seek slider shows where the replay is: typing 0 into a slider that still showed 0
    sent nothing, so a therapist could not go back to the start."""
    seek, r = p.handles.get("seek"), d.ctx.replay
    if seek is None or r is None:
        return
    position = round(2.0 * r.position_s) / 2.0  # the slider's step, 0.5 s
    if abs(float(seek.value) - position) >= 1.0:
        seek.value = min(position, float(seek.max))


def _tell_recording_failures(d: PanelState, p: ClientPanel) -> None:
    """Each failed recording, once, as a notification to an operator's browser."""
    if p.role == VIEWER:
        return
    _, failures = d.sources.recording_status()
    for message in failures[p.failures_told :]:
        p.client.add_notification("Recording stopped", message, color="red", with_close_button=True)
    p.failures_told = len(failures)


def _cdf_series(prob: np.ndarray, cdf: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    """uPlot needs one shared x: the error axis, with both CDFs interpolated onto it."""
    x = np.unique(np.concatenate([cdf["before"], cdf["after"]]))
    x = x[np.isfinite(x)]
    if x.size < 2:
        return (np.zeros(2),) * 3
    grid = np.linspace(0.0, float(x.max()), 200)
    return (
        grid,
        np.interp(grid, cdf["before"], prob, left=0.0, right=1.0),
        np.interp(grid, cdf["after"], prob, left=0.0, right=1.0),
    )
