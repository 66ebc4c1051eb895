"""What the commands share: progress and warning lines on stderr, the configuration with the
command line's overrides, and the checks of options that several commands take."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from legcap.config import Config, load_config, parse_noise_option
from legcap.errors import UserError

#: Prints one progress message (nothing with --quiet).
Say = Callable[[str], None]


def progress(quiet: bool) -> Say:
    """Progress messages on stderr, each with the seconds since the command started."""
    start = time.perf_counter()

    def say(message: str) -> None:
        if not quiet:
            print(f"[{time.perf_counter() - start:6.2f} s] {message}", file=sys.stderr, flush=True)

    return say


def warn(message: str) -> None:
    """Shown even with --quiet or --json: the user must know when data was skipped."""
    print(f"legcap: warning: {message}", file=sys.stderr, flush=True)


def base_config(args: argparse.Namespace) -> Config:
    """--config, else the bundled default configuration."""
    return load_config(Path(args.config)) if args.config else load_config()


def noise_overrides(cfg: Config, args: argparse.Namespace) -> Config:
    """Command-line G/R win over the session's and the config file's."""
    flt = cfg.filter
    if args.G is not None:
        flt = replace(flt, G=parse_noise_option(args.G, "--G"))
    if args.R is not None:
        flt = replace(flt, R=parse_noise_option(args.R, "--R"))
    return replace(cfg, filter=flt)


def describe_noise(cfg: Config) -> str:
    """G and R, and for isotropic noise what they mean: g/r, the steady gain, the time constant."""
    from legcap.qkf import steady_gain  # numba: not for `legcap --help`

    g, r = cfg.filter.G, cfg.filter.R
    if isinstance(g, tuple) or isinstance(r, tuple):
        return f"G = {g}, R = {r} (diagonal)"
    k = steady_gain(g / r)
    return (
        f"G = {g:g}, R = {r:g}: g/r = {g / r:.3g}, steady gain k ≈ {k:.3f}, "
        f"time constant ≈ {1 / (cfg.rate_hz * k):.2f} s"
    )


def new_folder(text: str) -> Path:
    """OUT_DIR of a command that creates a session: it must not exist yet."""
    out = Path(text)
    if out.exists():
        raise UserError(
            f"{out}: already exists; choose a new folder (sessions are never overwritten)"
        )
    return out


def check_duration(duration: float | None) -> None:
    """--duration, when given, is a positive number of seconds."""
    if duration is not None and duration <= 0:
        raise UserError(f"--duration: expected seconds > 0, got {duration:g}")
