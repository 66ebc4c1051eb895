"""The command line's options: `build_parser()`.

One function per command adds its subparser; the options several commands share come from the
parent parsers in `_Parents`. The commands are added in the order `legcap --help` lists them.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn, TypeAlias

from legcap import __version__
from legcap.bundled import RECORDINGS
from legcap.cli.analysis import (
    cmd_calibrate,
    cmd_evaluate,
    cmd_export,
    cmd_pedalling,
    cmd_progress,
    cmd_report,
    cmd_tune,
)
from legcap.cli.common import number, whole
from legcap.cli.files import cmd_import, cmd_inspect, cmd_simulate
from legcap.cli.serving import cmd_demo, cmd_live, cmd_replay, cmd_scan
from legcap.errors import UserError
from legcap.sources.motions import MOTIONS

#: SESSION's help (legcap.cli.common.session_folder).
SESSION_HELP = f"session folder, or a bundled recording: {', '.join(RECORDINGS)}"


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (its default prints the whole usage first)."""

    def error(self, message: str) -> NoReturn:
        # `legcap: error:` already names the program; a command's name says which one.
        where = "" if self.prog == "legcap" else f"{self.prog}: "
        raise UserError(f"{where}{message} (see {self.prog} --help)")


#: The numeric options' ranges (checked at parse time, so nan and inf never reach a command).
_DURATION = number(0, 7 * 86400, above=True, unit=" s")
_SPEED = number(0.25, 8, unit="×")
_TIMEOUT = number(0, 600, above=True, unit=" s")
_DEGREES = number(0, 180, unit="°")


if TYPE_CHECKING:  # argparse has no public name for what add_subparsers returns
    _Subparsers: TypeAlias = argparse._SubParsersAction[_Parser]


@dataclass(frozen=True)
class _Parents:
    common: _Parser  # --config, --quiet: every command
    web: _Parser  # the dashboard's address, --no-dashboard, --duration
    scored: _Parser  # SESSION, --G, --R, --json: a session with a chosen filter


def _parents() -> _Parents:
    common = _Parser(add_help=False)
    common.add_argument(
        "--config", metavar="FILE", help="configuration file (default: static_configs/default.yaml)"
    )
    common.add_argument("--quiet", action="store_true", help="no progress messages")
    # Also after the command name; SUPPRESS keeps the top-level value when it is not given here.
    common.add_argument(
        "--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks"
    )

    web = _Parser(add_help=False)
    web.add_argument(
        "--host",
        help="dashboard address (default loopback; 0.0.0.0: every interface)",
    )  # fmt: skip
    web.add_argument("--port", type=int, help="dashboard port (default 8080)")
    web.add_argument(
        "--token",
        help="operator access token, 16 characters or more (default: generated; also from "
        "LEGCAP_TOKEN or --token-file, which do not show in ps)",
    )
    web.add_argument("--token-file", metavar="FILE", help="read the token from FILE's first line")
    web.add_argument("--open", action="store_true", help="open the operator link in a browser")
    web.add_argument("--cert", metavar="FILE", help="serve HTTPS with this certificate (PEM)")
    web.add_argument("--key", metavar="FILE", help="the certificate's private key (PEM)")
    web.add_argument(
        "--allow-host", action="append", metavar="NAME",
        help="another name browsers use for this machine (repeatable; default: its own names)",
    )  # fmt: skip
    web.add_argument(
        "--no-dashboard", action="store_true", help="terminal output only, no dashboard"
    )
    web.add_argument(
        "--duration",
        type=_DURATION,
        metavar="S",
        help="stop after S seconds of wall-clock time (a replay at --speed X covers X·S s of the recording)",
    )
    web.add_argument(
        "--data-dir", metavar="DIR",
        help="data folder for recordings and saved configurations (a bare --record NAME goes "
        "into its sessions/; default: the config's data_dir, else ~/legcap)",
    )  # fmt: skip

    scored = _Parser(add_help=False)
    scored.add_argument("session", metavar="SESSION", help=SESSION_HELP)
    scored.add_argument("--G", metavar="g", help="process noise: a number or four comma-separated")
    scored.add_argument(
        "--R", metavar="r", help="measurement noise: a number or four comma-separated"
    )
    scored.add_argument("--json", action="store_true", help="print one JSON object")
    _causal(scored)
    return _Parents(common, web, scored)


def _subject_type(text: str) -> str:
    from legcap.session_summary import subject_id

    try:
        return subject_id(text, "pseudonym")
    except UserError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("pseudonym: ")) from None


def _subject(p: argparse.ArgumentParser, what: str) -> None:
    """`--subject ID [--affected-side SIDE]`: who `what` is of, written into session.yaml's
    `recording.subject` (a pseudonym, never a name)."""
    p.add_argument(
        "--subject", metavar="ID", type=_subject_type,
        help=f"the subject's pseudonym for {what} (printable, at most 64 characters)",
    )  # fmt: skip
    p.add_argument(
        "--affected-side", choices=["left", "right", "both"], help="the subject's affected side"
    )


def _causal(p: argparse.ArgumentParser) -> None:
    """`--causal`: a recorded session through the paper's causal filter, not the smoother."""
    p.add_argument(
        "--causal", action="store_true",
        help="the paper's causal filter instead of the forward–backward smoother (the config's "
        "filter.smoother: false)",
    )  # fmt: skip


# -- streaming: demo, replay, live, scan -----------------------------------------------------------


def _demo(sub: _Subparsers, parents: _Parents) -> None:
    d = sub.add_parser(
        "demo", parents=[parents.common, parents.web],
        help="replay the bundled recording in the dashboard (--no-dashboard: print its Table 1)",
    )  # fmt: skip
    d.add_argument("--speed", type=_SPEED, help="playback speed, 0.25–8 (default 1)")
    d.add_argument("--record", metavar="DIR", help="record the stream into a new session folder")
    d.set_defaults(func=cmd_demo)


def _replay(sub: _Subparsers, parents: _Parents) -> None:
    r = sub.add_parser(
        "replay", parents=[parents.common, parents.web],
        help="play a session through the live pipeline",
    )  # fmt: skip
    r.add_argument("session", metavar="SESSION", help=SESSION_HELP)
    r.add_argument("--speed", type=_SPEED, help="playback speed, 0.25–8 (default 1)")
    r.add_argument("--loop", action="store_true", help="start again at the end")
    r.add_argument("--record", metavar="DIR", help="record the stream into a new session folder")
    _subject(r, "--record")
    r.set_defaults(func=cmd_replay)


def _scan(sub: _Subparsers, parents: _Parents) -> None:
    sc = sub.add_parser("scan", parents=[parents.common], help="list nearby DOTs")
    sc.add_argument("--timeout", type=_TIMEOUT, default=5.0, help="scan time, s (default 5)")
    sc.add_argument("--details", action="store_true", help="connect one at a time to read tags")
    sc.set_defaults(func=cmd_scan)


def _live(sub: _Subparsers, parents: _Parents) -> None:
    lv = sub.add_parser(
        "live", parents=[parents.common, parents.web],
        help="stream the configured DOTs through the pipeline",
    )  # fmt: skip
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
    _subject(lv, "--record")
    lv.set_defaults(func=cmd_live)


# -- session files: simulate, inspect, import -----------------------------------------------------


def _simulate(sub: _Subparsers, parents: _Parents) -> None:
    s = sub.add_parser(
        "simulate",
        parents=[parents.common],
        help="write a simulated session (pedalling, walking, …)",
    )
    s.add_argument("out_dir", metavar="OUT_DIR", help="session folder to create (must not exist)")
    s.add_argument(
        "--seconds", type=number(1, 86400, unit=" s"), default=60.0,
        help="duration, 1–86400 s (default 60)",
    )  # fmt: skip
    s.add_argument("--seed", type=whole(0, 2**32 - 1), default=0, help="random seed (default 0)")
    s.add_argument(
        "--loss", type=number(0, 0.9), default=0.0,
        help="fraction of samples lost, 0–0.9 (default 0)",
    )  # fmt: skip
    s.add_argument(
        "--standing", type=number(0, 86400, unit=" s"), default=0.0, metavar="S",
        help="stand still S s first (less than --seconds)",
    )  # fmt: skip
    s.add_argument(
        "--mounting-error", type=_DEGREES, default=0.0, metavar="DEG",
        help="strap each sensor rotated by DEG° (random axes; the truth goes into session.yaml)",
    )  # fmt: skip
    s.add_argument(
        "--heading-offset", type=_DEGREES, default=0.0, metavar="DEG",
        help="each sensor's own heading off by up to ±DEG° (DOTs without a heading reset)",
    )  # fmt: skip
    s.add_argument(
        "--motion", choices=MOTIONS, default="pedalling",
        help="what the subject does after --standing (default pedalling)",
    )  # fmt: skip
    s.add_argument(
        "--cadence", type=number(20, 150, unit=" rpm"), default=None, metavar="RPM",
        help="pedalling cadence, 20–150 rpm (default 60)",
    )  # fmt: skip
    s.add_argument(
        "--cycle", type=number(0.3, 60, unit=" s"), default=None, metavar="S",
        help="another motion's cycle (a stride, a repetition), 0.3–60 s (default: the motion's)",
    )  # fmt: skip
    s.add_argument(
        "--turn", type=number(-360, 360, unit="°"), default=None, metavar="DEG",
        help="walking: turn by DEG° halfway (left > 0), −360–360",
    )  # fmt: skip
    noise = s.add_mutually_exclusive_group()
    noise.add_argument("--white-noise", action="store_true", help="white noise only (known g, r)")
    noise.add_argument(
        "--dot-like", action="store_true",
        help="orientation output as a DOT's own fusion gives it (tenths of a degree, ~20 ms lag)",
    )  # fmt: skip
    s.set_defaults(func=cmd_simulate)


def _inspect(sub: _Subparsers, parents: _Parents) -> None:
    i = sub.add_parser(
        "inspect", parents=[parents.common], help="describe a DOT CSV file or a session folder"
    )
    i.add_argument("path", metavar="PATH", help="a CSV file or a session folder")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(func=cmd_inspect)


def _import(sub: _Subparsers, parents: _Parents) -> None:
    m = sub.add_parser(
        "import", parents=[parents.common], help="build a session from DOT CSV files or a qmt .mat"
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
    _subject(m, "the imported session")
    m.set_defaults(func=cmd_import)


# -- session analysis: evaluate, pedalling, calibrate, report, export, tune -----------------------


def _evaluate(sub: _Subparsers, parents: _Parents) -> None:
    e = sub.add_parser(
        "evaluate", parents=[parents.common, parents.scored],
        help="Table-1 errors of a session with a reference",
    )  # fmt: skip
    e.set_defaults(func=cmd_evaluate)


def _pedalling(sub: _Subparsers, parents: _Parents) -> None:
    pd = sub.add_parser(
        "pedalling", parents=[parents.common, parents.scored],
        help="cadence, range of motion and symmetry per revolution",
    )  # fmt: skip
    pd.set_defaults(func=cmd_pedalling)


def _calibrate(sub: _Subparsers, parents: _Parents) -> None:
    cb = sub.add_parser(
        "calibrate", parents=[parents.common],
        help="sensor mountings from a standing pose (and a functional motion)",
    )  # fmt: skip
    cb.add_argument("session", metavar="SESSION", help="session folder (its calibrations grow)")
    cb.add_argument("--standing", required=True, metavar="START,END", help="still standing, s")
    cb.add_argument(
        "--functional", "--pedalling", dest="functional", metavar="START,END",
        help="a bout of hinge-like knee motion (pedalling, walking, knee extensions), s: the "
        "forward direction and the DOTs' headings (--pedalling: the older name)",
    )  # fmt: skip
    cb.set_defaults(func=cmd_calibrate)


def _report(sub: _Subparsers, parents: _Parents) -> None:
    rp = sub.add_parser("report", parents=[parents.common], help="one self-contained HTML report")
    rp.add_argument("session", metavar="SESSION", help=SESSION_HELP)
    rp.add_argument(
        "--out", metavar="FILE", help="file to write (default SESSION/exports/report.html)"
    )
    rp.add_argument("--force", action="store_true", help="replace an existing file")
    rp.add_argument(
        "--data-dir", metavar="DIR",
        help="the data folder whose sessions of the same subject make the progress section "
        "(default: the one SESSION lies in, if any)",
    )  # fmt: skip
    _causal(rp)
    rp.set_defaults(func=cmd_report)


def _progress(sub: _Subparsers, parents: _Parents) -> None:
    pg = sub.add_parser(
        "progress", parents=[parents.common],
        help="a subject's sessions in the data folder: knee flexion, symmetry, cadence by date",
    )  # fmt: skip
    pg.add_argument("subject", metavar="SUBJECT", type=_subject_type, help="the pseudonym")
    pg.add_argument(
        "--data-dir", metavar="DIR",
        help="data folder (default: the config's data_dir, else ~/legcap)",
    )  # fmt: skip
    out = pg.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="print one JSON object")
    out.add_argument("--out", metavar="FILE", help="write the progress as an HTML page")
    pg.add_argument("--force", action="store_true", help="replace an existing --out file")
    pg.set_defaults(func=cmd_progress)


def _export(sub: _Subparsers, parents: _Parents) -> None:
    ex = sub.add_parser(
        "export", parents=[parents.common],
        help="joint angles/positions (csv) or orientations (OpenSense sto)",
    )  # fmt: skip
    ex.add_argument("session", metavar="SESSION", help=SESSION_HELP)
    ex.add_argument("--to", required=True, choices=["csv", "sto"], help="what to write")
    ex.add_argument("--out", metavar="PATH", help="file to write (default SESSION/exports/…)")
    ex.add_argument("--force", action="store_true", help="replace an existing file")
    _causal(ex)
    ex.set_defaults(func=cmd_export)


def _tune(sub: _Subparsers, parents: _Parents) -> None:
    tu = sub.add_parser(
        "tune", parents=[parents.common],
        help="G and R tuned from the session itself (no truth needed)",
    )  # fmt: skip
    tu.add_argument("session", metavar="SESSION", help=SESSION_HELP)
    tu.add_argument("--json", action="store_true", help="print one JSON object")
    tu.set_defaults(func=cmd_tune)


#: In the order of `legcap --help`.
_COMMANDS = (
    _demo,
    _simulate,
    _evaluate,
    _pedalling,
    _calibrate,
    _report,
    _progress,
    _export,
    _tune,
    _replay,
    _scan,
    _live,
    _inspect,
    _import,
)


def _unused(args: argparse.Namespace) -> tuple[str, str] | None:
    """The first option given that the command, as given, would ignore: (option, why)."""
    if args.command == "demo":
        if args.config:
            return "--config", "demo plays the bundled recording with its own configuration"
        if args.no_dashboard:
            for flag, value in (("--record", args.record), ("--speed", args.speed),
                                ("--duration", args.duration)):  # fmt: skip
                if value is not None:
                    return flag, "demo --no-dashboard prints the bundled recording's Table 1"
    if getattr(args, "no_dashboard", False):
        served = (("--host", args.host), ("--port", args.port is not None),
                  ("--token", args.token), ("--token-file", args.token_file),
                  ("--open", args.open), ("--cert", args.cert), ("--key", args.key),
                  ("--allow-host", args.allow_host))  # fmt: skip
        for flag, given in served:
            if given:
                return flag, "--no-dashboard serves no dashboard"
        if args.command == "demo" and args.data_dir:
            return "--data-dir", "demo --no-dashboard writes nothing"
    if args.command == "import" and args.qmt:
        for flag, value in (("--map", args.map), ("--mounting", args.mounting),
                            ("--yes", args.yes), ("--config", args.config)):  # fmt: skip
            if value:
                return flag, "--qmt imports the recording with the qmt file's own layout"
    if args.command == "simulate":
        paces = (
            ("--cadence", args.cadence is not None and args.motion != "pedalling",
             f"--motion {args.motion} has no cadence: its pace is --cycle"),
            ("--cycle", args.cycle is not None and args.motion == "pedalling",
             "pedalling's pace is --cadence"),
            ("--turn", args.turn is not None and args.motion != "walking", "only walking turns"),
        )  # fmt: skip
        for flag, given, why in paces:
            if given:
                return flag, why
    if args.command in ("replay", "live") and not args.record:
        for flag, value in (("--subject", args.subject), ("--affected-side", args.affected_side)):
            if value is not None:
                return flag, "the subject is written into a recording: add --record"
    if getattr(args, "affected_side", None) is not None and getattr(args, "subject", None) is None:
        return "--affected-side", "it describes the --subject: give that too"
    if args.command == "progress" and args.force and not args.out:
        return "--force", "it replaces an existing --out file"
    if args.command == "inspect" and args.config and Path(args.path).is_file():
        return "--config", "a single CSV file is described without a configuration"
    return None


def refuse_unused(args: argparse.Namespace) -> None:
    """After parsing: refuse an option that would be silently ignored (a user who gives one
    expects it to act), then fill the defaults that depended on knowing whether it was given."""
    unused = _unused(args)
    if unused is not None:
        flag, why = unused
        raise UserError(f"{flag}: does not apply here ({why}); leave it out")
    if getattr(args, "speed", 0) is None:
        args.speed = 1.0


def build_parser() -> argparse.ArgumentParser:
    """`legcap [--version] [--debug] COMMAND …`; each command's `func(args)` runs it."""
    p = _Parser(
        prog="legcap", description="Lower-limb posture capture with five Xsens DOT sensors."
    )
    p.add_argument("--version", action="version", version=f"legcap {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    parents = _parents()
    for add in _COMMANDS:
        add(sub, parents)
    return p
