"""The `legcap` command line.

User errors (a bad option, file or value) print one line, `legcap: error: …`, and exit 2; any
other failure is a bug: one line too, and `--debug` shows the traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import NoReturn

from legcap import __version__
from legcap.bundled import DEMO_SESSION
from legcap.config import SEGMENTS, Config, load_config, parse_mounting_option, parse_noise_option
from legcap.errors import UserError
from legcap.qkf import steady_gain


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (its default prints the whole usage first)."""

    def error(self, message: str) -> NoReturn:
        raise UserError(f"{self.prog}: {message} (see {self.prog} --help)")


def _progress(quiet: bool):  # type: ignore[no-untyped-def]
    start = time.perf_counter()

    def say(message: str) -> None:
        if not quiet:
            print(f"[{time.perf_counter() - start:6.2f} s] {message}", file=sys.stderr, flush=True)

    return say


def _warn(message: str) -> None:
    """Shown even with --quiet or --json: the user must know when data was skipped."""
    print(f"legcap: warning: {message}", file=sys.stderr, flush=True)


def _base_config(args: argparse.Namespace) -> Config:
    return load_config(Path(args.config)) if args.config else load_config()


def _noise_overrides(cfg: Config, args: argparse.Namespace) -> Config:
    """Command-line G/R win over the session's and the config file's."""
    flt = cfg.filter
    if args.G is not None:
        flt = replace(flt, G=parse_noise_option(args.G, "--G"))
    if args.R is not None:
        flt = replace(flt, R=parse_noise_option(args.R, "--R"))
    return replace(cfg, filter=flt)


def _describe_noise(cfg: Config) -> str:
    g, r = cfg.filter.G, cfg.filter.R
    if isinstance(g, tuple) or isinstance(r, tuple):
        return f"G = {g}, R = {r} (diagonal)"
    k = steady_gain(g / r)
    return (
        f"G = {g:g}, R = {r:g}: g/r = {g / r:.3g}, steady gain k ≈ {k:.3f}, "
        f"time constant ≈ {1 / (cfg.rate_hz * k):.2f} s"
    )


# -- commands -------------------------------------------------------------------------------------


def cmd_simulate(args: argparse.Namespace) -> int:
    from legcap.sources.simulator import SimulationSettings, simulate, write_simulation

    if not 0 < args.seconds <= 24 * 3600:
        raise UserError(f"--seconds: expected a duration in (0, 86400] s, got {args.seconds:g}")
    if not 0 <= args.loss < 1:
        raise UserError(f"--loss: expected a fraction in [0, 1), got {args.loss:g}")
    if args.seed < 0:
        raise UserError(f"--seed: expected a whole number ≥ 0, got {args.seed}")
    out = Path(args.out_dir)
    if out.exists():
        raise UserError(
            f"{out}: already exists; choose a new folder (sessions are never overwritten)"
        )
    cfg = _base_config(args)
    say = _progress(args.quiet)
    if not 0 <= args.standing < args.seconds or not 0 <= args.mounting_error <= 180:
        raise UserError("--standing: expected 0 ≤ S < --seconds; --mounting-error: 0–180°")
    make = SimulationSettings.white_noise if args.white_noise else SimulationSettings
    settings = make(
        seconds=args.seconds, seed=args.seed, loss=args.loss, rate_hz=cfg.rate_hz, body=cfg.body,
        standing_s=args.standing, mounting_error_deg=args.mounting_error,
        heading_offset_deg=args.heading_offset,
    )  # fmt: skip
    sim = simulate(settings)
    say(f"simulated {args.seconds:g} s of pedalling ({sim.time_us.size} ticks, seed {args.seed})")
    write_simulation(out, sim, cfg)
    say(f"wrote {out}")
    print(out)
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from legcap.evaluation import evaluate
    from legcap.formats.session import read_session

    session = read_session(Path(args.session), _base_config(args))
    cfg = _noise_overrides(session.config, args)
    result = evaluate(session, cfg, progress=_progress(args.quiet or args.json), warn=_warn)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        print(f"Session {session.path}: {result.samples} ticks; {_describe_noise(cfg)}\n")
        print(result.table())
    return 0


def cmd_pedalling(args: argparse.Namespace) -> int:
    import numpy as np

    from legcap.formats.session import read_session
    from legcap.kinematics import joint_angles
    from legcap.pedalling import pedalling_metrics
    from legcap.processing import process_session, read_recordings

    session = read_session(Path(args.session), _base_config(args))
    cfg = _noise_overrides(session.config, args)
    say = _progress(args.quiet or args.json)
    run = process_session(read_recordings(session, say, _warn), cfg, say)
    check, revs = pedalling_metrics(joint_angles(run.q_filtered), cfg.rate_hz)
    if args.json:
        out: dict = {"cycling": check.cycling, "reason": check.reason}
        if revs is not None:
            out["summary"] = revs.summary()
            out["revolutions"] = [
                {"start_s": float(a / cfg.rate_hz), "cadence_rpm": float(c)}
                | {f"{n}_rom_deg": float(np.degrees(revs.rom[n][i])) for n in revs.rom}
                for i, (a, c) in enumerate(zip(revs.start, revs.cadence_rpm, strict=True))
            ]
        print(json.dumps(out))
        return 0
    if revs is None:
        print(f"{session.path}: not cycling ({check.reason}); no pedalling metrics")
        return 0
    m = revs.summary()
    print(f"{session.path}: {check.reason}, {int(m['revolutions'])} revolutions")
    print(f"cadence {m['cadence_rpm']:.1f} rpm (mean of the revolutions)")
    print(f"{'angle (°)':<20} {'min':>7} {'max':>7} {'ROM':>7}   (means per revolution)")
    for n in ("knee_flexion_left", "knee_flexion_right", "hip_flexion_left", "hip_flexion_right"):
        print(
            f"{n:<20} {m[n + '_min_deg']:>7.1f} {m[n + '_max_deg']:>7.1f} {m[n + '_rom_deg']:>7.1f}"
        )
    print(
        f"symmetry index (R − L)/mean: knee ROM {m['knee_symmetry_index_percent']:+.1f} %, "
        f"hip ROM {m['hip_symmetry_index_percent']:+.1f} %"
    )
    return 0


def _window(text: str | None, option: str) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"{option}: expected START,END in seconds, got {text!r}") from None
    if not 0 <= a < b:
        raise UserError(f"{option}: expected 0 ≤ START < END, got {text!r}")
    return a, b


def cmd_calibrate(args: argparse.Namespace) -> int:
    import numpy as np

    from legcap import quaternion as quat
    from legcap.alignment import align
    from legcap.calibration import calibrate, wrap_angle
    from legcap.formats.session import append_calibration, read_session
    from legcap.processing import read_recordings

    standing = _window(args.standing, "--standing")
    pedalling = _window(args.pedalling, "--pedalling")
    session = read_session(Path(args.session), _base_config(args))
    aligned = align(read_recordings(session, _progress(args.quiet), _warn), session.config)
    rate, n = session.config.rate_hz, aligned.n_ticks

    def ticks(window: tuple[float, float], option: str) -> slice:
        a, b = round(window[0] * rate), min(n, round(window[1] * rate))
        if b - a < rate:
            raise UserError(
                f"{option}: the window must hold at least 1 s of the session ({n / rate:.1f} s long)"
            )
        return slice(a, b)

    st = ticks(standing, "--standing")  # type: ignore[arg-type]
    pd = ticks(pedalling, "--pedalling") if pedalling else None
    has_gyro = bool(np.isfinite(aligned.omega).any())
    result = calibrate(
        aligned.Z[st], aligned.omega[st] if has_gyro else None,
        q_pedalling=None if pd is None else aligned.Z[pd],
        omega_pedalling=None if pd is None or not has_gyro else aligned.omega[pd],
    )  # fmt: skip
    index = append_calibration(session.path, result.to_mapping(standing, pedalling))  # type: ignore[arg-type]
    print(
        f"{session.path}: calibration {index} appended (earlier ones kept; replays use the latest)"
    )
    print(f"forward direction from {result.forward_from}")
    if result.heading_note:
        print(result.heading_note)
    if result.warning:
        _warn(result.warning)
    truth = session.recording.get("true_mounting")
    true_heading = session.recording.get("true_heading_offset_deg")
    for j, seg in enumerate(SEGMENTS):
        m = result.mounting[j]
        line = f"{seg:<12} mounting [{m[0]:+.4f}, {m[1]:+.4f}, {m[2]:+.4f}, {m[3]:+.4f}]"
        line += (
            f"  (strap {np.degrees(quat.angle_between(m, [1.0, 0, 0, 0])):.1f}° from the segment)"
        )
        if result.heading[j]:
            line += f", heading turned {np.degrees(result.heading[j]):+.1f}°"
        if truth is not None:
            err = np.degrees(quat.angle_between(m, np.asarray(truth[j], float)))
            line += f"; {err:.2f}° from the simulator's truth"
        if true_heading is not None and j != 1:  # only differences count: against thigh_left's
            want = np.radians(true_heading[1] - true_heading[j])
            got = result.heading[j] - result.heading[1]
            err = np.degrees(abs(wrap_angle(got - want)))
            line += f", heading {err:.2f}° off (relative to thigh_left)"
        print(line)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from legcap.dashboard.analysis import score_session
    from legcap.evaluation import evaluate
    from legcap.export import write_new
    from legcap.formats.session import read_session
    from legcap.kinematics import joint_angles
    from legcap.pedalling import pedalling_metrics
    from legcap.processing import process_session, read_recordings
    from legcap.report import build_report

    session = read_session(Path(args.session), _base_config(args))
    cfg = session.config
    say = _progress(args.quiet)
    recordings = read_recordings(session, say, _warn)
    run = process_session(recordings, cfg, say)
    reference = session.read_reference()
    evaluation = cdf = None
    if reference is not None:
        evaluation = evaluate(session, cfg, recordings=recordings)
        cdf = score_session(recordings, reference, cfg).error_cdf_cm()
        say("scored against the reference")
    cycling = pedalling_metrics(joint_angles(run.q_filtered), cfg.rate_hz)
    out = Path(args.out) if args.out else session.path / "exports" / "report.html"
    print(write_new(out, build_report(session, run, evaluation, cycling, cdf), args.force))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from legcap.export import export
    from legcap.formats.session import read_session
    from legcap.processing import process_session, read_recordings

    session = read_session(Path(args.session), _base_config(args))
    say = _progress(args.quiet)
    run = process_session(read_recordings(session, say, _warn), session.config, say)
    default = "joints.csv" if args.to == "csv" else "orientations.sto"
    out = Path(args.out) if args.out else session.path / "exports" / default
    standing = None
    if session.calibrations and session.calibrations[-1].get("standing_s"):
        a, b = session.calibrations[-1]["standing_s"]
        standing = slice(round(a * session.config.rate_hz), round(b * session.config.rate_hz))
    written = export(run, args.to, out, force=args.force, standing_ticks=standing)
    if args.to == "sto" and standing is None:
        _warn(
            f"{session.path}: no calibration, so the first row is the first sample; OpenSense's "
            "IMU placer expects the subject standing there (run legcap calibrate first)"
        )
    print(written)
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    from legcap.alignment import align
    from legcap.formats.session import read_session
    from legcap.processing import read_recordings
    from legcap.tuning import LOG10_G_RANGE, LOG10_R_RANGE, tune

    session = read_session(Path(args.session), _base_config(args))
    cfg = session.config
    say = _progress(args.quiet or args.json)
    aligned = align(read_recordings(session, say, _warn), cfg)
    say(f"tuning G and R on {aligned.n_ticks} ticks")
    from legcap.dashboard.controls import isotropic

    result = tune(
        aligned, isotropic(cfg.filter.G), isotropic(cfg.filter.R), cfg.filter.max_gap_s,
        mountings=cfg.mountings(),
    )  # fmt: skip
    tuned = replace(cfg, filter=replace(cfg.filter, G=result.g, R=result.r))
    if args.json:
        print(json.dumps({
            "G": result.g, "R": result.r, "log_likelihood": result.log_likelihood,
            "start_log_likelihood": result.start_log_likelihood,
            "evaluations": result.evaluations, "updates": result.updates,
            "criterion": result.criterion, "correlated_fraction": result.correlated_fraction,
            "correlation_time_s": result.correlation_time_s, "horizon_s": result.horizon_s,
        }))  # fmt: skip
        return 0
    print(f"{session.path}: {result.updates} updates, {result.evaluations} filter runs")
    if result.criterion == "likelihood":
        print("the measurement noise looks white: G and R maximise the innovation likelihood")
    else:
        print(
            f"the measurement noise is correlated ({100 * result.correlated_fraction:.0f} % of it, "
            f"time constant {result.correlation_time_s:.2f} s): G/R minimises the segment axes' "
            f"error predicted {result.horizon_s:.1f} s ahead, R maximises the likelihood there"
        )
    print(f"tuned: {_describe_noise(tuned)}")
    print(
        f"innovation log-likelihood {result.start_log_likelihood:.1f} → {result.log_likelihood:.1f}"
    )
    for name, value, (lo, hi) in (("G", result.g, LOG10_G_RANGE), ("R", result.r, LOG10_R_RANGE)):
        if min(abs(math.log10(value) - lo), abs(math.log10(value) - hi)) < 0.05:
            print(
                f"note: {name} is at the edge of the search range (1e{lo:g}–1e{hi:g}): not plausible"
            )
    print(f"use it: legcap evaluate {session.path} --G {result.g:.3g} --R {result.r:.3g}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from legcap.evaluation import evaluate
    from legcap.formats.session import read_session

    session = read_session(DEMO_SESSION, load_config())
    if args.no_dashboard:
        result = evaluate(session, progress=_progress(args.quiet), warn=_warn)
        print(
            f"legcap demo: the bundled simulated pedalling session ({DEMO_SESSION.name}, "
            f"{result.samples} ticks at {session.config.rate_hz:g} Hz)\n"
            f"filter: {_describe_noise(session.config)}\n"
        )
        print(result.table(with_paper=True))
        print(
            "\nThe paper's numbers come from a real subject on a rehabilitation bicycle; ours from the"
            "\nsimulator (recordings/README.md). Next: `legcap evaluate SESSION --G g --R r`."
        )
        return 0
    return _replay(
        args, session, loop=True, title=f"demo: {DEMO_SESSION.name} (simulated pedalling, looping)"
    )


def cmd_replay(args: argparse.Namespace) -> int:
    from legcap.formats.session import read_session

    session = read_session(Path(args.session), _base_config(args))
    return _replay(args, session, loop=args.loop, title=f"replay of {session.path}")


def _replay(args: argparse.Namespace, session, *, loop: bool, title: str) -> int:  # type: ignore[no-untyped-def]
    import asyncio

    from legcap.pipeline import Pipeline
    from legcap.processing import read_recordings
    from legcap.recorder import SessionRecorder
    from legcap.sources.replay import ReplaySource
    from legcap.status import TerminalStatus

    if args.duration is not None and args.duration <= 0:
        raise UserError(f"--duration: expected seconds > 0, got {args.duration:g}")
    say = _progress(args.quiet)
    status = TerminalStatus(quiet=args.quiet or not args.no_dashboard)

    def build(session, record: str | None, title: str):  # type: ignore[no-untyped-def]
        recordings = read_recordings(session, say, _warn)
        source = ReplaySource(recordings, session.config, speed=args.speed, loop=loop)
        recorder = None
        if record:
            recorder = SessionRecorder(
                Path(record), session.config, source=f"legcap replay {session.path}"
            ).open()
        pipeline = Pipeline(source, session.config, recorder=recorder, lateness_s=source.lateness_s)
        pipeline.add_sink(status)
        say(
            f"replaying {session.path} ({source.duration_s:.1f} s) at {args.speed:g}×"
            + (", looping" if loop else "")
            + (f", recording to {record}" if record else "")
            + " — Ctrl-C stops"
        )
        from legcap.dashboard.view import DashboardContext

        context = DashboardContext(
            title=title, replay=source, recordings=recordings,
            reference=session.read_reference(), session_path=session.path,
            recordings_dir=DEMO_SESSION.parent,
        )  # fmt: skip
        return pipeline, context

    pipeline, context = build(session, args.record, title)
    if args.no_dashboard:
        asyncio.run(_run_until_signal(pipeline, args.duration))
    else:
        from legcap.formats.session import read_session

        def reopen(path: Path):  # type: ignore[no-untyped-def]
            other = read_session(path, _base_config(args))
            return build(other, None, f"replay of {other.path}")

        pipeline = asyncio.run(
            _run_with_dashboard(pipeline, context, args, keep_open=not loop, reopen=reopen)
        )
    print(status.summary(pipeline))
    return 0


async def _run_with_dashboard(
    pipeline, context, args: argparse.Namespace, *, keep_open: bool, reopen=None
):  # type: ignore[no-untyped-def]
    """Serve the dashboard while the pipeline runs; with `keep_open` (a replay that ends) it
    stays up until Ctrl-C or --duration. A recording opened from the dashboard replaces the
    pipeline (`reopen(path)` builds the next one). Returns the last pipeline."""
    import asyncio
    import signal
    import time

    from legcap.dashboard.server import serve_dashboard

    loop = asyncio.get_running_loop()
    served = serve_dashboard(
        pipeline, context, loop, host=args.host, port=args.port, token=args.token
    )
    print(f"legcap dashboard: {served.url('operator')}", flush=True)
    print(f"legcap dashboard, view only: {served.url('viewer')}", flush=True)
    t0 = time.monotonic()
    stopped = asyncio.Event()
    current = [pipeline]

    def left() -> float | None:
        return None if args.duration is None else max(0.0, args.duration - (time.monotonic() - t0))

    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, lambda: (stopped.set(), current[0].stop()))
        while True:
            await current[0].run(left())
            dashboard = served.dashboard
            if keep_open and dashboard.open_request is None and not stopped.is_set():
                print(
                    "legcap: the replay ended; the dashboard stays open (Ctrl-C quits)", flush=True
                )
                while not stopped.is_set() and dashboard.open_request is None and left() != 0.0:
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(stopped.wait(), min(0.2, left() or 0.2))
            request = dashboard.open_request
            if request is None or reopen is None or stopped.is_set() or left() == 0.0:
                break
            current[0], context = reopen(request)
            dashboard.attach(current[0], context)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        await asyncio.to_thread(served.close)
    return current[0]


async def _run_until_signal(pipeline, duration: float | None) -> None:  # type: ignore[no-untyped-def]
    """Run a pipeline; SIGINT/SIGTERM end it cleanly (the recording is finalised)."""
    import asyncio
    import signal

    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, pipeline.stop)
    try:
        await pipeline.run(duration)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


def _pairs(items: list[str] | None, option: str) -> dict[str, str]:
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key or not value:
            raise UserError(f"{option} {item}: expected NAME=VALUE")
        out[key] = value
    return out


def cmd_import(args: argparse.Namespace) -> int:
    out = Path(args.out_dir)
    if out.exists():
        raise UserError(
            f"{out}: already exists; choose a new folder (sessions are never overwritten)"
        )
    say = _progress(args.quiet)
    if args.qmt:
        from legcap.importers.qmt import import_qmt

        if args.files:
            raise UserError("import: give either DOT CSV files or --qmt FILE, not both")
        path, _fits = import_qmt(Path(args.qmt), out, progress=say)  # reports each fit
        print(path)
        return 0
    from legcap.importers.dot_files import import_dot_files, resolve_mapping

    if len(args.files) != 5:
        raise UserError(
            f"import: expected five DOT CSV files (one per segment), got {len(args.files)}"
        )
    files = [Path(f) for f in args.files]
    for f in files:
        if not f.is_file():
            raise UserError(f"{f}: file not found")
    mapping = resolve_mapping(files, _pairs(args.map, "--map"))
    mountings = {
        seg: parse_mounting_option(seg, text)
        for seg, text in _pairs(args.mounting, "--mounting").items()
    }
    print("file → segment:")
    for seg, f in mapping.items():
        print(f"  {f.name:<40} → {seg}")
    if not args.yes:
        if not sys.stdin.isatty():
            raise UserError("import: confirm the mapping above with --yes (or fix it with --map)")
        if input("Import with this mapping? [y/N] ").strip().lower() not in ("y", "yes"):
            raise UserError("import: cancelled; nothing written")
    path = import_dot_files(mapping, out, _base_config(args), mountings=mountings, progress=say)
    print(path)
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from legcap.formats.dotcsv import read_dot_csv, summarize
    from legcap.formats.session import read_session

    path = Path(args.path)
    if path.is_dir():
        session = read_session(path, _base_config(args))
        report = {
            "format": "legcap-session/1",
            "recording": session.recording.get("state"),
            "sensors": {seg: summarize(session.read_sensor(seg)) for seg in session.config.sensors},
        }
    elif path.is_file():
        report = summarize(read_dot_csv(path))
    else:
        raise UserError(f"{path}: no such file or folder")
    if args.json:
        print(json.dumps(report))
        return 0
    rows = report["sensors"].items() if "sensors" in report else [(path.name, report)]
    if "sensors" in report:
        print(f"{path}: {report['format']}, recording {report['recording']}")
    print(
        f"{'':<14} {'producer':<17} {'tag':<12} {'rate Hz':>7} {'rows':>7} {'missing':>7} "
        f"{'gaps':>5} {'bad':>4} {'duration s':>10}"
    )
    for name, r in rows:
        print(
            f"{name:<14} {r['producer']:<17} {str(r['device_tag'])[:12]:<12} {r['rate_hz']:>7.3g} "
            f"{r['rows']:>7} {r['missing_samples']:>7} {len(r['gaps']):>5} {r['bad_lines']:>4} "
            f"{r['duration_s']:>10.2f}"
        )
    return 0


def cmd_scan(args: argparse.Namespace) -> int:
    import asyncio

    from legcap.ble.acquisition import read_tag, scan

    async def run() -> list[tuple]:
        found = await scan(args.timeout)
        rows = []
        for d in found:
            tag = ""
            if args.details:  # one connection at a time
                try:
                    tag = await read_tag(d.device)
                except Exception as exc:
                    tag = f"(no answer: {type(exc).__name__})"
            rows.append((d.address, d.name or "", d.rssi, tag))
        return rows

    rows = asyncio.run(run())  # acquisition.scan turns a missing Bluetooth into a UserError
    if not rows:
        print("no Xsens/Movella DOT found")
    for address, name, rssi, tag in rows:
        print(f"{address}  {name:<12} {rssi if rssi is not None else '':>4} dBm  {tag}")
    return 0


def cmd_live(args: argparse.Namespace) -> int:
    import asyncio

    from legcap.ble.acquisition import DotSource
    from legcap.pipeline import Pipeline
    from legcap.recorder import SessionRecorder
    from legcap.status import TerminalStatus

    if args.duration is not None and args.duration <= 0:
        raise UserError(f"--duration: expected seconds > 0, got {args.duration:g}")
    cfg = _base_config(args)
    say = _progress(args.quiet)
    scanner = client = None
    if args.emulate == "inprocess":
        from legcap.emulation.dots import EmulatedClient, EmulatedScanner, emulated_set

        dots = emulated_set(rate_hz=int(cfg.rate_hz))
        sensors = {seg: replace(cfg.sensors[seg], address=d.address) for seg, d in dots.items()}
        cfg = replace(cfg, sensors=sensors)
        scanner, client = EmulatedScanner, EmulatedClient
        say("five emulated DOTs (in process) streaming simulated pedalling")
    with contextlib.ExitStack() as stack:
        if args.emulate == "bluez":
            import os

            from legcap.emulation.bluez import EmulatorProcess
            from legcap.emulation.private_bus import private_bus

            bus = stack.enter_context(private_bus())
            emulator = stack.enter_context(EmulatorProcess(bus, 5))
            os.environ["DBUS_SYSTEM_BUS_ADDRESS"] = bus  # bleak's BlueZ backend talks to it
            sensors = {
                seg: replace(cfg.sensors[seg], address=emulator.addresses[j])
                for j, seg in enumerate(SEGMENTS)
            }
            cfg = replace(cfg, sensors=sensors)
            say(f"five emulated DOTs behind an emulated BlueZ on a private D-Bus ({bus})")
        source = DotSource(
            cfg, scanner=scanner, client_factory=client, sync=args.sync,
            start_notify=args.start_notify,
        )  # fmt: skip
        recorder = None
        if args.record:
            recorder = SessionRecorder(
                Path(args.record), cfg, source="legcap live", time_base=source.time_base
            ).open()
        pipeline = Pipeline(source, cfg, recorder=recorder)
        status = TerminalStatus(quiet=args.quiet or not args.no_dashboard)
        pipeline.add_sink(status)
        if args.no_dashboard:
            asyncio.run(_run_until_signal(pipeline, args.duration))
        else:
            from legcap.dashboard.view import DashboardContext

            title = "live: five DOTs" + (f" (emulated, {args.emulate})" if args.emulate else "")
            context = DashboardContext(title=title, live=source)
            asyncio.run(_run_with_dashboard(pipeline, context, args, keep_open=False))
    print(status.summary(pipeline))
    for h in source.health:
        battery = "?" if h.battery_percent is None else h.battery_percent
        print(
            f"{h.segment:<12} {h.address or 'not found':<18} connects {h.connects}, "
            f"rejected notifications {h.rejected}, battery {battery} %, clock {h.clock}, "
            f"notify {h.notify or '-'}"
        )
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="legcap", description="Lower-limb posture capture with five Xsens DOT sensors."
    )
    p.add_argument("--version", action="version", version=f"legcap {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    common = _Parser(add_help=False)
    common.add_argument(
        "--config", metavar="FILE", help="configuration file (default: static_configs/default.yaml)"
    )
    common.add_argument("--quiet", action="store_true", help="no progress messages")

    web = _Parser(add_help=False)
    web.add_argument(
        "--host",
        default="127.0.0.1",
        help="dashboard address (default loopback; any other needs a token)",
    )
    web.add_argument("--port", type=int, default=8080, help="dashboard port (default 8080)")
    web.add_argument(
        "--token", help="operator access token (default: generated when --host is not loopback)"
    )
    web.add_argument(
        "--no-dashboard", action="store_true", help="terminal output only, no dashboard"
    )
    web.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")

    d = sub.add_parser(
        "demo", parents=[common, web],
        help="replay the bundled recording in the dashboard (--no-dashboard: print its Table 1)",
    )  # fmt: skip
    d.add_argument("--speed", type=float, default=1.0, help="playback speed, 0.25–8 (default 1)")
    d.add_argument("--record", metavar="DIR", help="record the stream into a new session folder")
    d.set_defaults(func=cmd_demo)

    s = sub.add_parser("simulate", parents=[common], help="write a simulated pedalling session")
    s.add_argument("out_dir", metavar="OUT_DIR", help="session folder to create (must not exist)")
    s.add_argument("--seconds", type=float, default=60.0, help="duration, s (default 60)")
    s.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    s.add_argument("--loss", type=float, default=0.0, help="fraction of samples lost (default 0)")
    s.add_argument("--standing", type=float, default=0.0, metavar="S", help="stand still S s first")
    s.add_argument(
        "--mounting-error", type=float, default=0.0, metavar="DEG",
        help="strap each sensor rotated by DEG° (random axes; the truth goes into session.yaml)",
    )  # fmt: skip
    s.add_argument(
        "--heading-offset", type=float, default=0.0, metavar="DEG",
        help="each sensor's own heading off by up to ±DEG° (DOTs without a heading reset)",
    )  # fmt: skip
    s.add_argument("--white-noise", action="store_true", help="white noise only (known g, r)")
    s.set_defaults(func=cmd_simulate)

    # SESSION, --G, --R, --json: the commands that score a session with a chosen filter
    scored = _Parser(add_help=False)
    scored.add_argument("session", metavar="SESSION", help="session folder")
    scored.add_argument("--G", metavar="g", help="process noise: a number or four comma-separated")
    scored.add_argument(
        "--R", metavar="r", help="measurement noise: a number or four comma-separated"
    )
    scored.add_argument("--json", action="store_true", help="print one JSON object")

    e = sub.add_parser(
        "evaluate", parents=[common, scored], help="Table-1 errors of a session with a reference"
    )
    e.set_defaults(func=cmd_evaluate)

    pd = sub.add_parser(
        "pedalling", parents=[common, scored],
        help="cadence, range of motion and symmetry per revolution",
    )  # fmt: skip
    pd.set_defaults(func=cmd_pedalling)

    cb = sub.add_parser(
        "calibrate", parents=[common], help="sensor mountings from a standing pose (and pedalling)"
    )
    cb.add_argument("session", metavar="SESSION", help="session folder (its calibrations grow)")
    cb.add_argument("--standing", required=True, metavar="START,END", help="still standing, s")
    cb.add_argument(
        "--pedalling", metavar="START,END", help="a pedalling bout, s: the forward direction"
    )
    cb.set_defaults(func=cmd_calibrate)

    rp = sub.add_parser("report", parents=[common], help="one self-contained HTML report")
    rp.add_argument("session", metavar="SESSION", help="session folder")
    rp.add_argument(
        "--out", metavar="FILE", help="file to write (default SESSION/exports/report.html)"
    )
    rp.add_argument("--force", action="store_true", help="replace an existing file")
    rp.set_defaults(func=cmd_report)

    ex = sub.add_parser(
        "export",
        parents=[common],
        help="joint angles/positions (csv) or orientations (OpenSense sto)",
    )
    ex.add_argument("session", metavar="SESSION", help="session folder")
    ex.add_argument("--to", required=True, choices=["csv", "sto"], help="what to write")
    ex.add_argument("--out", metavar="PATH", help="file to write (default SESSION/exports/…)")
    ex.add_argument("--force", action="store_true", help="replace an existing file")
    ex.set_defaults(func=cmd_export)

    tu = sub.add_parser(
        "tune", parents=[common], help="G and R tuned from the session itself (no truth needed)"
    )
    tu.add_argument("session", metavar="SESSION", help="session folder")
    tu.add_argument("--json", action="store_true", help="print one JSON object")
    tu.set_defaults(func=cmd_tune)

    r = sub.add_parser(
        "replay", parents=[common, web], help="play a session through the live pipeline"
    )
    r.add_argument("session", metavar="SESSION", help="session folder")
    r.add_argument("--speed", type=float, default=1.0, help="playback speed, 0.25–8 (default 1)")
    r.add_argument("--loop", action="store_true", help="start again at the end")
    r.add_argument("--record", metavar="DIR", help="record the stream into a new session folder")
    r.set_defaults(func=cmd_replay)

    sc = sub.add_parser("scan", parents=[common], help="list nearby DOTs")
    sc.add_argument("--timeout", type=float, default=5.0, help="scan time, s (default 5)")
    sc.add_argument("--details", action="store_true", help="connect one at a time to read tags")
    sc.set_defaults(func=cmd_scan)

    lv = sub.add_parser(
        "live", parents=[common, web], help="stream the configured DOTs through the pipeline"
    )
    lv.add_argument(
        "--emulate", nargs="?", const="inprocess", choices=["inprocess", "bluez"],
        help="five emulated DOTs instead of real ones: in process, or (=bluez) behind an emulated "
        "BlueZ on a private D-Bus, through real bleak",
    )  # fmt: skip
    lv.add_argument("--sync", action="store_true", help="run the DOT sync procedure first (~15 s)")
    lv.add_argument(
        "--start-notify", action="store_true",
        help="measurement notifications through BlueZ's StartNotify (one D-Bus signal each) "
        "instead of AcquireNotify (a socket, less CPU): for DOTs or BlueZ versions that "
        "misbehave with AcquireNotify (legcap falls back by itself when it is refused or silent)",
    )  # fmt: skip
    lv.add_argument("--record", metavar="DIR", help="record into a new session folder")
    lv.set_defaults(func=cmd_live)

    i = sub.add_parser(
        "inspect", parents=[common], help="describe a DOT CSV file or a session folder"
    )
    i.add_argument("path", metavar="PATH", help="a CSV file or a session folder")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(func=cmd_inspect)

    m = sub.add_parser(
        "import", parents=[common], help="build a session from DOT CSV files or a qmt .mat"
    )
    m.add_argument("out_dir", metavar="OUT_DIR", help="session folder to create (must not exist)")
    m.add_argument("files", metavar="FILE", nargs="*", help="five DOT CSV exports, one per segment")
    m.add_argument(
        "--map", action="append", metavar="FILE=SEGMENT", help="file → segment (repeatable)"
    )
    m.add_argument(
        "--mounting",
        action="append",
        metavar="SEGMENT=w,x,y,z",
        help="sensor mounting (repeatable)",
    )
    m.add_argument("--qmt", metavar="FILE.mat", help="import the qmt full-body recording instead")
    m.add_argument("--yes", action="store_true", help="accept the guessed file → segment mapping")
    m.set_defaults(func=cmd_import)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    debug = "--debug" in argv
    # Sensor events (disconnects, rejected packets) as one line each; details with --debug.
    logging.basicConfig(
        level=logging.DEBUG if debug else logging.WARNING, format="legcap: %(message)s"
    )
    if not debug:
        logging.getLogger("bleak").setLevel(logging.ERROR)
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args))
    except UserError as exc:
        print(f"legcap: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("legcap: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if debug:
            raise
        print(
            f"legcap: internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)",
            file=sys.stderr,
        )
        return 1
