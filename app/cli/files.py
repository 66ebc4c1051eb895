"""The commands that make or describe session folders and DOT files: simulate, import, inspect."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from legcap.cli.common import base_config, new_folder, progress, show, subject_of
from legcap.config import SEGMENTS, parse_mounting_option
from legcap.errors import UserError
from legcap.escaping import excerpt
from legcap.writing import reported


def cmd_simulate(args: argparse.Namespace) -> int:
    from legcap.sources.simulator import SimulationSettings, simulate, write_simulation

    # The ranges of single options are the parser's (legcap.cli.parser); this one joins two.
    if args.standing > args.seconds - 1:
        raise UserError(
            f"--standing: expected at least 1 s less than --seconds ({args.seconds:g} s), "
            f"got {args.standing:g}"
        )
    out = new_folder(args.out_dir)
    cfg = base_config(args)
    say = progress(args.quiet)
    make: Callable[..., SimulationSettings] = SimulationSettings
    if args.white_noise:
        make = SimulationSettings.white_noise
    elif args.dot_like:
        make = SimulationSettings.dot_like
    # Each given only for its own motion (legcap.cli.parser.refuse_unused).
    rates = {"cadence_rpm": args.cadence, "cycle_s": args.cycle, "turn_deg": args.turn}
    settings = make(
        seconds=args.seconds, seed=args.seed, loss=args.loss, rate_hz=cfg.rate_hz, body=cfg.body,
        standing_s=args.standing, mounting_error_deg=args.mounting_error,
        heading_offset_deg=args.heading_offset, motion=args.motion,
        **{k: v for k, v in rates.items() if v is not None},
    )  # fmt: skip
    sim = simulate(settings)
    output = " (DOT-like output)" if args.dot_like else ""
    say(
        f"simulated {args.seconds:g} s of {args.motion}{output} ({sim.time_us.size} ticks, "
        f"seed {args.seed})"
    )
    with reported(out):
        write_simulation(out, sim, cfg)
    say(f"wrote {out}")
    show(out)
    return 0


def _pairs(items: list[str] | None, option: str) -> dict[str, str]:
    """Repeated NAME=VALUE options as a dict."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key or not value:
            raise UserError(f"{option} {item}: expected NAME=VALUE")
        out[key] = value
    return out


def _explicit_mapping(files: list[Path], items: list[str] | None) -> dict[str, str]:
    """--map FILE=SEGMENT pairs, each FILE one of `files` (by name or as given) and each SEGMENT
    a segment: one that matched nothing would be ignored."""
    pairs = _pairs(items, "--map")
    names = {f.name for f in files} | {str(f) for f in files}
    for key, seg in pairs.items():
        if key not in names:
            raise UserError(
                f"--map {excerpt(key)}={excerpt(seg)}: {excerpt(key)} is not one of the files given"
            )
        if seg not in SEGMENTS:
            raise UserError(
                f"--map {excerpt(key)}={excerpt(seg)}: expected a segment, one of {', '.join(SEGMENTS)}"
            )
    return pairs


def cmd_import(args: argparse.Namespace) -> int:
    out = new_folder(args.out_dir)
    say = progress(args.quiet)
    if args.qmt:
        from legcap.importers.qmt import import_qmt

        if args.files:
            raise UserError("import: give either DOT CSV files or --qmt FILE, not both")
        with reported(out):
            path, _fits = import_qmt(
                Path(args.qmt), out, progress=say, subject=subject_of(args)
            )  # reports each fit
        show(path)
        return 0
    from legcap.importers.dot_files import describe_mapping, import_dot_files, resolve_mapping

    if len(args.files) != 5:
        raise UserError(
            f"import: expected five DOT CSV files (one per segment), got {len(args.files)}"
        )
    files = [Path(f) for f in args.files]
    for f in files:
        if not f.is_file():
            raise UserError(f"{f}: {'not a file' if f.exists() else 'file not found'}")
    mapping = resolve_mapping(files, _explicit_mapping(files, args.map))
    mountings = {
        seg: parse_mounting_option(seg, text)
        for seg, text in _pairs(args.mounting, "--mounting").items()
    }
    show(describe_mapping(mapping))
    if not args.yes:
        if not sys.stdin.isatty():
            raise UserError("import: confirm the mapping above with --yes (or fix it with --map)")
        if input("Import with this mapping? [y/N] ").strip().lower() not in ("y", "yes"):
            raise UserError("import: cancelled; nothing written")
    with reported(out):
        path = import_dot_files(
            mapping, out, base_config(args), mountings=mountings, progress=say,
            subject=subject_of(args),
        )  # fmt: skip
    show(path)
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from legcap.formats.dotcsv import read_dot_csv, summarize, summary_table
    from legcap.formats.session import read_session

    if not args.path.strip():
        raise UserError("PATH: expected a CSV file or a session folder, got an empty name")
    path = Path(args.path)
    if path.is_dir():
        folder = read_session(path, base_config(args)).summary()
        if args.json:
            print(json.dumps(folder))
            return 0
        show(f"{path}: {folder['format']}, recording {folder['recording']}")
        sensors: dict[str, dict[str, Any]] = folder["sensors"]
        show(summary_table(sensors.items()))
    elif path.is_file():
        report = summarize(read_dot_csv(path))
        show(json.dumps(report) if args.json else summary_table([(path.name, report)]))
    else:
        raise UserError(f"{path}: no such file or folder")
    return 0
