"""The `legcap` command line: `main` parses the options, runs one command and ends with its exit
status.

User errors (a bad option, file or value) print one line, `legcap: error: …`, and exit 2; any
other failure is a bug: one line too, and `--debug` (anywhere on the line) shows the traceback.

parser.py holds the options; the commands live by family: analysis.py (a recorded session:
evaluate, pedalling, calibrate, tune, report, export), files.py (simulate, import, inspect) and
serving.py (demo, replay, live, scan; the wiring itself is `legcap.runner`); common.py holds what
they share.
"""

from __future__ import annotations

import logging
import sys

from legcap.cli.parser import build_parser
from legcap.errors import UserError

__all__ = ["main"]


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
