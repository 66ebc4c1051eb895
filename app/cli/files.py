"""The commands that make or describe session folders and DOT files: simulate, import, inspect."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from legcap.cli.common import base_config, new_folder, progress
from legcap.config import parse_mounting_option
from legcap.errors import UserError


def cmd_simulate(args: argparse.Namespace) -> int:
    from legcap.sources.simulator import SimulationSettings, simulate, write_simulation

    if not 0 < args.seconds <= 24 * 3600:
        raise UserError(f"--seconds: expected a duration in (0, 86400] s, got {args.seconds:g}")
    if not 0 <= args.loss < 1:
        raise UserError(f"--loss: expected a fraction in [0, 1), got {args.loss:g}")
    if args.seed < 0:
        raise UserError(f"--seed: expected a whole number ≥ 0, got {args.seed}")
    out = new_folder(args.out_dir)
    cfg = base_config(args)
    say = progress(args.quiet)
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


def _pairs(items: list[str] | None, option: str) -> dict[str, str]:
    """Repeated NAME=VALUE options as a dict."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key or not value:
            raise UserError(f"{option} {item}: expected NAME=VALUE")
        out[key] = value
    return out


def cmd_import(args: argparse.Namespace) -> int:
    out = new_folder(args.out_dir)
    say = progress(args.quiet)
    if args.qmt:
        from legcap.importers.qmt import import_qmt

        if args.files:
            raise UserError("import: give either DOT CSV files or --qmt FILE, not both")
        path, _fits = import_qmt(Path(args.qmt), out, progress=say)  # reports each fit
        print(path)
        return 0
    from legcap.importers.dot_files import describe_mapping, import_dot_files, resolve_mapping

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
    print(describe_mapping(mapping))
    if not args.yes:
        if not sys.stdin.isatty():
            raise UserError("import: confirm the mapping above with --yes (or fix it with --map)")
        if input("Import with this mapping? [y/N] ").strip().lower() not in ("y", "yes"):
            raise UserError("import: cancelled; nothing written")
    path = import_dot_files(mapping, out, base_config(args), mountings=mountings, progress=say)
    print(path)
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from legcap.formats.dotcsv import read_dot_csv, summarize, summary_table
    from legcap.formats.session import read_session

    path = Path(args.path)
    if path.is_dir():
        folder = read_session(path, base_config(args)).summary()
        if args.json:
            print(json.dumps(folder))
            return 0
        print(f"{path}: {folder['format']}, recording {folder['recording']}")
        sensors: dict[str, dict[str, Any]] = folder["sensors"]
        print(summary_table(sensors.items()))
    elif path.is_file():
        report = summarize(read_dot_csv(path))
        print(json.dumps(report) if args.json else summary_table([(path.name, report)]))
    else:
        raise UserError(f"{path}: no such file or folder")
    return 0
