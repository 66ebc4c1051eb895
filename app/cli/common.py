"""What the commands share: progress and warning lines on stderr, printing text from a session
safely, the configuration with the command line's overrides, the argparse types of numeric
options, and the checks of targets and options that several commands take."""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from legcap.bundled import RECORDINGS, recording
from legcap.config import Config, load_config, parse_noise_option
from legcap.errors import UserError
from legcap.escaping import excerpt, terminal
from legcap.writing import check_parent

if TYPE_CHECKING:
    from legcap.formats.session import Session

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
    print(f"legcap: warning: {terminal(message)}", file=sys.stderr, flush=True)


def show(text: object) -> None:
    """Print lines that hold text from a session or a file name on stdout, each line's control
    characters made visible (legcap.escaping.terminal), so a name cannot steer the terminal."""
    print("\n".join(terminal(line) for line in str(text).split("\n")))


def number(
    low: float, high: float, *, above: bool = False, unit: str = ""
) -> Callable[[str], float]:
    """An argparse `type=`: a finite number in [low, high] (in (low, high] when `above`); nan,
    inf and anything outside are refused at parse time in one line."""
    span = f"> {low:g} and ≤ {high:g}{unit}" if above else f"from {low:g} to {high:g}{unit}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if math.isfinite(value) and (value > low if above else value >= low) and value <= high:
            return value
        raise argparse.ArgumentTypeError(f"expected a number {span}, got {excerpt(text)}")

    return parse


def whole(low: int, high: int) -> Callable[[str], int]:
    """An argparse `type=`: a whole number in [low, high]."""

    def parse(text: str) -> int:
        try:
            value = int(text) if len(text) < 40 else None  # int() of a huge text is slow
        except ValueError:
            value = None
        if value is not None and low <= value <= high:
            return value
        raise argparse.ArgumentTypeError(
            f"expected a whole number from {low} to {high}, got {excerpt(text)}"
        )

    return parse


def session_files(session: Session) -> list[tuple[Path, str]]:
    """What `session` itself uses, never to be written over: its folder, session.yaml, each
    sensor file and the reference, each with what it is (for the refusal's message)."""
    own = [
        (session.path, "the session folder"),
        (session.path / "session.yaml", "the session's session.yaml"),
    ]
    own += [
        (session.sensor_file(seg), f"the session's {seg} sensor file")
        for seg in session.config.sensors
    ]
    if session.reference_file:
        own.append((session.path / session.reference_file, "the session's reference file"))
    return own


def subject_of(args: argparse.Namespace) -> dict[str, str] | None:
    """--subject and --affected-side as session.yaml's `recording.subject` (None without)."""
    subject = getattr(args, "subject", None)
    if subject is None:
        return None
    side = getattr(args, "affected_side", None)
    return {"id": subject} | ({"affected_side": side} if side else {})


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


def session_folder(text: str) -> Path:
    """SESSION of a command: a folder, or the name of a bundled recording (`legcap.bundled`,
    also as `recordings/<name>`, the README's spelling) when no such folder is here — after
    `pip install` the bundled ones live inside the package. Not for a command that writes into
    the session (calibrate): a bundled recording is never changed."""
    path = Path(text)
    name = path.name if path.parent in (Path("."), Path("recordings")) else ""
    if name in RECORDINGS and not path.exists():
        return recording(name)
    return path


def new_folder(text: str) -> Path:
    """OUT_DIR of a command that creates a session: it must not exist yet."""
    out = Path(text)
    if not text.strip():
        raise UserError("OUT_DIR: expected a folder name, got an empty one")
    if out.exists() or out.is_symlink():
        raise UserError(
            f"{out}: already exists; choose a new folder (sessions are never overwritten)"
        )
    return check_parent(out)
