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
import os
import sys

from legcap.cli.parser import build_parser, refuse_unused
from legcap.errors import UserError
from legcap.escaping import terminal
from legcap.writing import reason

__all__ = ["main"]

#: The exit status of a command whose output pipe closed (128 + SIGPIPE, as a shell reports it).
CLOSED_PIPE = 141


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # Before parsing, so that a failure while parsing shows its traceback too.
    debug = "--debug" in argv
    try:
        args = build_parser().parse_args(argv)
        debug = bool(args.debug)
        # Sensor events (disconnects, rejected packets) as one line each; details with --debug.
        logging.basicConfig(
            level=logging.DEBUG if debug else logging.WARNING, format="legcap: %(message)s"
        )
        if not debug:
            logging.getLogger("bleak").setLevel(logging.ERROR)
        refuse_unused(args)
        status = int(args.func(args))
        sys.stdout.flush()  # here, so that a closed pipe is seen while it can still be handled
        return status
    except BrokenPipeError:
        return _closed_pipe()
    except UserError as exc:
        # One line, whatever the message quotes (a file name with a newline or an escape).
        _error(f"legcap: error: {terminal(exc)}")
        return 2
    except KeyboardInterrupt:
        _error("legcap: interrupted")
        return 130
    except OSError as exc:
        if debug:
            raise
        if exc.filename is None:
            return _internal(exc)
        # A path the operating system refused (a name too long, a folder one may not enter) that
        # a check did not foresee: the user's to change, so one line naming it (issue 15 trial).
        _error(f"legcap: error: {terminal(str(exc.filename))}: {terminal(reason(exc))}")
        return 2
    except Exception as exc:
        if debug:
            raise
        return _internal(exc)


def _internal(exc: Exception) -> int:
    _error(
        f"legcap: internal error: {type(exc).__name__}: {terminal(exc)} "
        "(run with --debug for the traceback)"
    )
    return 1


def _error(line: str) -> None:
    try:
        print(line, file=sys.stderr, flush=True)
    except BrokenPipeError:  # stderr into the closed pipe too: nobody is left to tell
        pass


def _closed_pipe() -> int:
    """The reader of stdout went away (`legcap evaluate S | head -1`): end quietly. stdout now
    points at /dev/null, so the interpreter's own flush at exit finds nothing to complain about."""
    try:
        fileno = sys.stdout.fileno()
    except (OSError, ValueError):  # not a real file (a test's capture): nothing will flush it
        return CLOSED_PIPE
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fileno)
    os.close(devnull)
    return CLOSED_PIPE
