"""The commands that analyse a recorded session: evaluate, pedalling, calibrate, tune, report,
export. Each reads the session, runs the batch data path and prints what its result says. And
`progress`: a subject's sessions in the data folder, through its index (legcap.session_index)."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from legcap.cli.common import (
    base_config,
    describe_noise,
    noise_overrides,
    progress,
    session_files,
    session_folder,
    show,
    warn,
)
from legcap.errors import UserError
from legcap.escaping import excerpt
from legcap.writing import check_target, reported

if TYPE_CHECKING:
    from legcap.config import Config
    from legcap.formats.session import Session
    from legcap.session_index import SessionIndex


def _estimator(cfg: Config, args: argparse.Namespace) -> Config:
    """`--causal` wins over the config's `filter.smoother`."""
    if not getattr(args, "causal", False):
        return cfg
    return replace(cfg, filter=replace(cfg.filter, smoother=False))


def cmd_evaluate(args: argparse.Namespace) -> int:
    from legcap.evaluation import evaluate
    from legcap.formats.session import read_session

    session = read_session(session_folder(args.session), base_config(args))
    cfg = _estimator(noise_overrides(session.config, args), args)
    result = evaluate(session, cfg, progress=progress(args.quiet or args.json), warn=warn)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        show(
            f"Session {session.path}: {result.samples} ticks; {describe_noise(cfg)}; "
            f"{result.estimate}\n"
        )
        show(result.table())
    return 0


def cmd_pedalling(args: argparse.Namespace) -> int:
    from legcap.formats.session import read_session
    from legcap.kinematics import joint_angles
    from legcap.pedalling import pedalling_metrics
    from legcap.processing import process_session, read_recordings

    session = read_session(session_folder(args.session), base_config(args))
    cfg = _estimator(noise_overrides(session.config, args), args)
    say = progress(args.quiet or args.json)
    run = process_session(read_recordings(session, say, warn), cfg, say)
    check, revs = pedalling_metrics(joint_angles(run.q_filtered), cfg.rate_hz)
    if args.json:
        out: dict[str, Any] = {
            "estimate": run.estimate,
            "cycling": check.cycling,
            "reason": check.reason,
        }
        if revs is not None:
            out["summary"] = revs.summary()
            out["revolutions"] = revs.per_revolution(cfg.rate_hz)
        print(json.dumps(out))
    elif revs is None:
        show(f"{session.path}: not cycling ({check.reason}); no pedalling metrics")
    else:
        show(
            f"{session.path}: {check.reason}, {revs.cadence_rpm.size} revolutions ({run.estimate})"
        )
        show(revs.table())
    return 0


def _window(text: str, option: str) -> tuple[float, float]:
    """START,END in seconds: finite, 0 ≤ START < END."""
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"{option}: expected START,END in seconds, got {excerpt(text)}") from None
    return _checked_window(a, b, option, text)


def _checked_window(a: float, b: float, option: str, given: object) -> tuple[float, float]:
    if not (math.isfinite(a) and math.isfinite(b)):
        raise UserError(f"{option}: expected finite seconds, got {excerpt(given)}")
    if not 0 <= a < b:
        raise UserError(f"{option}: expected 0 ≤ START < END, got {excerpt(given)}")
    return a, b


def _ticks(window: tuple[float, float], option: str, rate_hz: float, n: int) -> slice:
    """A window of seconds as ticks of the session (`n` ticks at `rate_hz`): inside it, ≥ 1 s."""
    length = n / rate_hz
    if window[1] > length + 1 / rate_hz:
        raise UserError(
            f"{option}: {window[0]:g}–{window[1]:g} s is not inside the session "
            f"(0–{length:.1f} s long)"
        )
    a, b = round(window[0] * rate_hz), min(n, round(window[1] * rate_hz))
    if b - a < rate_hz:
        raise UserError(f"{option}: the window must hold at least 1 s of the session")
    return slice(a, b)


def cmd_calibrate(args: argparse.Namespace) -> int:
    import numpy as np

    from legcap.alignment import align
    from legcap.calibration import calibrate
    from legcap.formats.session import append_calibration, read_session
    from legcap.processing import read_recordings

    standing = _window(args.standing, "--standing")
    functional = None if args.functional is None else _window(args.functional, "--functional")
    session = read_session(Path(args.session), base_config(args))
    aligned = align(read_recordings(session, progress(args.quiet), warn), session.config)
    rate, n = session.config.rate_hz, aligned.n_ticks
    st = _ticks(standing, "--standing", rate, n)
    fn = None if functional is None else _ticks(functional, "--functional", rate, n)
    has_gyro = bool(np.isfinite(aligned.omega).any())
    if fn is not None and not has_gyro:
        raise UserError("--functional: the session has no gyroscope data, which the step needs")
    result = calibrate(
        aligned.Z[st], aligned.omega[st] if has_gyro else None,
        q_functional=None if fn is None else aligned.Z[fn],
        omega_functional=None if fn is None else aligned.omega[fn], rate_hz=rate,
    )  # fmt: skip
    with reported(session.path / "session.yaml"):
        index = append_calibration(session.path, result.to_mapping(standing, functional))
    show(
        f"{session.path}: calibration {index} appended (earlier ones kept; replays use the latest)"
    )
    show(result.summary())
    if result.warning:
        warn(result.warning)
    truth = session.recording.get("true_mounting")
    show(result.table(truth, session.recording.get("true_heading_offset_deg")))
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    from legcap.alignment import align
    from legcap.config import isotropic
    from legcap.formats.session import read_session
    from legcap.processing import read_recordings
    from legcap.tuning import tune

    session = read_session(session_folder(args.session), base_config(args))
    cfg = session.config
    say = progress(args.quiet or args.json)
    aligned = align(read_recordings(session, say, warn), cfg)
    say(f"tuning G and R on {aligned.n_ticks} ticks")
    result = tune(
        aligned, isotropic(cfg.filter.G), isotropic(cfg.filter.R), cfg.filter.max_gap_s,
        mountings=cfg.mountings(), progress=say,
    )  # fmt: skip
    if args.json:
        print(json.dumps(result.to_json()))
        return 0
    tuned = replace(cfg, filter=replace(cfg.filter, G=result.g, R=result.r))
    show(f"{session.path}: {result.updates} updates, {result.evaluations} filter runs")
    show(result.summary(describe_noise(tuned), cfg.rate_hz))
    show(f"use it: legcap evaluate {session.path} --G {result.g:.3g} --R {result.r:.3g}")
    return 0


def _out(given: str | None, default: Path) -> Path:
    """--out, else `default`; an empty --out is a mistake, not a request for the default."""
    if given is None:
        return default
    if not given.strip():
        raise UserError("--out: expected a file name, got an empty one")
    return Path(given)


def cmd_report(args: argparse.Namespace) -> int:
    from legcap.evaluation import evaluate
    from legcap.formats.session import read_session
    from legcap.kinematics import joint_angles
    from legcap.pedalling import pedalling_metrics
    from legcap.processing import process_session, read_recordings
    from legcap.report import build_report
    from legcap.session_scores import score_session
    from legcap.writing import write_text

    session = read_session(session_folder(args.session), base_config(args))
    keep = session_files(session)
    out = _out(args.out, session.path / "exports" / "report.html")
    check_target(out, force=args.force, keep=keep)  # before the work, not only after it
    cfg = _estimator(session.config, args)
    say = progress(args.quiet)
    run = process_session(read_recordings(session, say, warn), cfg, say)  # the files go after it
    reference = session.read_reference()
    evaluation = cdf = None
    if reference is not None:
        evaluation = evaluate(session, cfg, run=run, reference=reference)
        cdf = score_session(None, reference, cfg, run=run).cdf
        say("scored against the reference")
    cycling = pedalling_metrics(joint_angles(run.q_filtered), cfg.rate_hz)
    section = _progress_section(session, args)
    say("building the report")
    page = build_report(
        session, run, evaluation, cycling, cdf, extra_sections=[section] if section else []
    )
    show(write_text(out, page, force=args.force, keep=keep))
    return 0


def _progress_section(session: Session, args: argparse.Namespace) -> str:
    """The report's progress section: the sessions of the session's subject in its data folder
    (--data-dir, else the folder SESSION lies in when that is a data folder's sessions/), up to
    this one; "" without a subject or a data folder. The index never fails the report."""
    from legcap.progress import progress_html, subject_progress
    from legcap.session_index import SessionIndex

    subject = session.recording.get("subject")
    who = subject.get("id", "").strip() if isinstance(subject, dict) else ""
    parent = session.path.resolve().parent
    if args.data_dir:
        root = Path(args.data_dir).expanduser()
    elif parent.name == "sessions":
        root = parent.parent
    else:
        return ""
    if not who or not (root / "sessions").is_dir():
        return ""
    try:
        points = subject_progress(SessionIndex(root), who)
    except Exception as exc:  # a cache: the report is whole without it
        warn(f"session index of {root}: {exc}; the report has no progress section")
        return ""
    current = next((e for e in points if e.path.resolve() == session.path.resolve()), None)
    if current is not None and current.started:
        points = [e for e in points if e.started <= current.started]
    return progress_html(points, current=current.name if current else None)


def cmd_progress(args: argparse.Namespace) -> int:
    """`legcap progress SUBJECT`: the subject's sessions in the data folder, oldest first."""
    from legcap.datafolder import DataFolder
    from legcap.progress import progress_json, progress_page, progress_table, subject_progress
    from legcap.session_index import SessionIndex
    from legcap.writing import write_text

    data = DataFolder.choose(args.data_dir, base_config(args).data_dir)
    if not data.sessions.is_dir():
        raise UserError(
            f"data folder {data.root}: no sessions/ folder, nothing recorded there; "
            "choose the data folder with --data-dir"
        )
    if args.out is not None and not args.out.strip():
        raise UserError("--out: expected a file name, got an empty one")
    say = progress(args.quiet)
    index = SessionIndex(data.root)
    index.refresh(
        lambda done, total: say(f"summarised {done} of {total} new or changed session(s)")
    )
    points = subject_progress(index, args.subject)
    if not points:
        raise UserError(_no_progress(index, args.subject, data.root))
    if args.json:
        print(json.dumps(progress_json(args.subject, points)))
    elif args.out:
        show(write_text(Path(args.out), progress_page(points), force=args.force))
    else:
        show(f"subject {args.subject}: {len(points)} session(s) in {data.root}")
        show(progress_table(points))
    return 0


def _no_progress(index: SessionIndex, subject: str, root: Path) -> str:
    """Why there is nothing to show: the subject's sessions are all unusable, or the subject is
    unknown (then the subjects that are known, the data folder being the user's own)."""
    if index.entries(subject):
        return f"subject {excerpt(subject)}: no usable session in {root} (all broken or recording)"
    known = index.subjects()
    if not known:
        return f"subject {excerpt(subject)}: no session in {root} has a subject"
    shown = ", ".join(excerpt(s) for s in known[:20]) + (" …" if len(known) > 20 else "")
    return (
        f"subject {excerpt(subject)}: no session in {root}; {len(known)} subject(s) there: {shown}"
    )


def _calibrated_standing(session: Session, n: int) -> slice | None:
    """The latest calibration's standing window as ticks of the `n`-tick session, if it has one;
    one line when session.yaml holds something else there."""
    latest = session.calibrations[-1] if session.calibrations else None
    window = latest.get("standing_s") if isinstance(latest, dict) else None
    if not window:
        return None
    where = f"{session.path / 'session.yaml'}: the latest calibration's standing_s"
    ok = isinstance(window, list) and len(window) == 2
    ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) for v in window)
    ok = ok and all(abs(v) < 1e15 for v in window)  # float() of a huge int overflows
    if not ok:
        raise UserError(f"{where}: expected [START, END] in seconds, got {excerpt(window)}")
    seconds = _checked_window(float(window[0]), float(window[1]), where, window)
    return _ticks(seconds, where, session.config.rate_hz, n)


def cmd_export(args: argparse.Namespace) -> int:
    from legcap.export import export
    from legcap.formats.session import read_session
    from legcap.processing import process_session, read_recordings

    session = read_session(session_folder(args.session), base_config(args))
    keep = session_files(session)
    default = "joints.csv" if args.to == "csv" else "orientations.sto"
    out = _out(args.out, session.path / "exports" / default)
    check_target(out, force=args.force, keep=keep)  # before the work, not only after it
    say = progress(args.quiet)
    run = process_session(
        read_recordings(session, say, warn), _estimator(session.config, args), say
    )
    standing = _calibrated_standing(session, run.aligned.n_ticks)
    written = export(run, args.to, out, force=args.force, standing_ticks=standing, keep=keep)
    if args.to == "sto" and standing is None:
        warn(
            f"{session.path}: no calibration, so the first row is the first sample; OpenSense's "
            "IMU placer expects the subject standing there (run legcap calibrate first)"
        )
    say(f"exported the {run.estimate} estimate")  # stdout stays the path alone
    show(written)
    return 0
