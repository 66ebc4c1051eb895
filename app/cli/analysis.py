"""The commands that analyse a recorded session: evaluate, pedalling, calibrate, tune, report,
export. Each reads the session, runs the batch data path and prints what its result says."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from legcap.cli.common import base_config, describe_noise, noise_overrides, progress, warn
from legcap.errors import UserError


def cmd_evaluate(args: argparse.Namespace) -> int:
    from legcap.evaluation import evaluate
    from legcap.formats.session import read_session

    session = read_session(Path(args.session), base_config(args))
    cfg = noise_overrides(session.config, args)
    result = evaluate(session, cfg, progress=progress(args.quiet or args.json), warn=warn)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        print(f"Session {session.path}: {result.samples} ticks; {describe_noise(cfg)}\n")
        print(result.table())
    return 0


def cmd_pedalling(args: argparse.Namespace) -> int:
    from legcap.formats.session import read_session
    from legcap.kinematics import joint_angles
    from legcap.pedalling import pedalling_metrics
    from legcap.processing import process_session, read_recordings

    session = read_session(Path(args.session), base_config(args))
    cfg = noise_overrides(session.config, args)
    say = progress(args.quiet or args.json)
    run = process_session(read_recordings(session, say, warn), cfg, say)
    check, revs = pedalling_metrics(joint_angles(run.q_filtered), cfg.rate_hz)
    if args.json:
        out: dict[str, Any] = {"cycling": check.cycling, "reason": check.reason}
        if revs is not None:
            out["summary"] = revs.summary()
            out["revolutions"] = revs.per_revolution(cfg.rate_hz)
        print(json.dumps(out))
    elif revs is None:
        print(f"{session.path}: not cycling ({check.reason}); no pedalling metrics")
    else:
        print(f"{session.path}: {check.reason}, {revs.cadence_rpm.size} revolutions")
        print(revs.table())
    return 0


def _window(text: str, option: str) -> tuple[float, float]:
    """START,END in seconds."""
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"{option}: expected START,END in seconds, got {text!r}") from None
    if not 0 <= a < b:
        raise UserError(f"{option}: expected 0 ≤ START < END, got {text!r}")
    return a, b


def cmd_calibrate(args: argparse.Namespace) -> int:
    import numpy as np

    from legcap.alignment import align
    from legcap.calibration import calibrate
    from legcap.formats.session import append_calibration, read_session
    from legcap.processing import read_recordings

    standing = _window(args.standing, "--standing")
    pedalling = None if args.pedalling is None else _window(args.pedalling, "--pedalling")
    session = read_session(Path(args.session), base_config(args))
    aligned = align(read_recordings(session, progress(args.quiet), warn), session.config)
    rate, n = session.config.rate_hz, aligned.n_ticks

    def ticks(window: tuple[float, float], option: str) -> slice:
        a, b = round(window[0] * rate), min(n, round(window[1] * rate))
        if b - a < rate:
            raise UserError(
                f"{option}: the window must hold at least 1 s of the session ({n / rate:.1f} s long)"
            )
        return slice(a, b)

    st = ticks(standing, "--standing")
    pd = None if pedalling is None else ticks(pedalling, "--pedalling")
    has_gyro = bool(np.isfinite(aligned.omega).any())
    result = calibrate(
        aligned.Z[st], aligned.omega[st] if has_gyro else None,
        q_pedalling=None if pd is None else aligned.Z[pd],
        omega_pedalling=None if pd is None or not has_gyro else aligned.omega[pd],
    )  # fmt: skip
    index = append_calibration(session.path, result.to_mapping(standing, pedalling))
    print(
        f"{session.path}: calibration {index} appended (earlier ones kept; replays use the latest)"
    )
    print(result.summary())
    if result.warning:
        warn(result.warning)
    truth = session.recording.get("true_mounting")
    print(result.table(truth, session.recording.get("true_heading_offset_deg")))
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    from legcap.alignment import align
    from legcap.config import isotropic
    from legcap.formats.session import read_session
    from legcap.processing import read_recordings
    from legcap.tuning import tune

    session = read_session(Path(args.session), base_config(args))
    cfg = session.config
    say = progress(args.quiet or args.json)
    aligned = align(read_recordings(session, say, warn), cfg)
    say(f"tuning G and R on {aligned.n_ticks} ticks")
    result = tune(
        aligned, isotropic(cfg.filter.G), isotropic(cfg.filter.R), cfg.filter.max_gap_s,
        mountings=cfg.mountings(),
    )  # fmt: skip
    if args.json:
        print(json.dumps(result.to_json()))
        return 0
    tuned = replace(cfg, filter=replace(cfg.filter, G=result.g, R=result.r))
    print(f"{session.path}: {result.updates} updates, {result.evaluations} filter runs")
    print(result.summary(describe_noise(tuned)))
    print(f"use it: legcap evaluate {session.path} --G {result.g:.3g} --R {result.r:.3g}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from legcap.evaluation import evaluate
    from legcap.export import write_new
    from legcap.formats.session import read_session
    from legcap.kinematics import joint_angles
    from legcap.pedalling import pedalling_metrics
    from legcap.processing import process_session, read_recordings
    from legcap.report import build_report
    from legcap.session_scores import score_session

    session = read_session(Path(args.session), base_config(args))
    cfg = session.config
    say = progress(args.quiet)
    recordings = read_recordings(session, say, warn)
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

    session = read_session(Path(args.session), base_config(args))
    say = progress(args.quiet)
    run = process_session(read_recordings(session, say, warn), session.config, say)
    default = "joints.csv" if args.to == "csv" else "orientations.sto"
    out = Path(args.out) if args.out else session.path / "exports" / default
    standing = None
    if session.calibrations and session.calibrations[-1].get("standing_s"):
        a, b = session.calibrations[-1]["standing_s"]
        standing = slice(round(a * session.config.rate_hz), round(b * session.config.rate_hz))
    written = export(run, args.to, out, force=args.force, standing_ticks=standing)
    if args.to == "sto" and standing is None:
        warn(
            f"{session.path}: no calibration, so the first row is the first sample; OpenSense's "
            "IMU placer expects the subject standing there (run legcap calibrate first)"
        )
    print(written)
    return 0
