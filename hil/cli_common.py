"""What every command line of the project shares (``hil`` and ``firmware-sim``): the argument parser that
reports a bad argument in one line, the exit codes, the logging set-up and the one-line report of a user
error (HilError: a bad config, scenario, frame or argument), never a traceback.

    parser = Parser(prog="firmware-sim", description=...)
    args = parser.parse_args(argv)                       # a bad argument: one line, exit 2
    setup_logging("firmware_sim", "firmware-sim", verbose=args.verbose, quiet=args.quiet)
    return run_reporting("firmware-sim", lambda: _run(args))   # HilError -> one line per problem, exit 2
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Callable

from hil.errors import HilError

EXIT_OK = 0
EXIT_PROBLEMS = 1  # `hil check-config`: some file broke a rule (each problem printed)
EXIT_USER_ERROR = 2  # a bad config, scenario, bus or argument (argparse's own convention); systemd does not restart
EXIT_FAULT_LATCHED = 3  # `hil run`: stopped with a fault still latched
EXIT_INTERRUPTED = 130  # Ctrl-C before the program's own signal handling was in place (128 + SIGINT)


class Parser(argparse.ArgumentParser):
    """argparse, with a bad argument reported as one line and exit 2."""

    def error(self, message: str) -> None:
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USER_ERROR)


def setup_logging(logger: str, prog: str, verbose: bool = False, quiet: bool = False) -> None:
    """Log records of ``logger`` (and its children) to stderr, one line each, stamped and prefixed by
    ``prog``: DEBUG with verbose, WARNING with quiet, else INFO."""
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"%(asctime)s.%(msecs)03d {prog}: %(message)s", "%H:%M:%S"))
    lg = logging.getLogger(logger)
    lg.handlers[:] = [handler]
    lg.setLevel(level)
    lg.propagate = False


def error_lines(exc: HilError) -> list[str]:
    """The lines of a user error: one per problem (ConfigError), else its message split at '; '."""
    problems = getattr(exc, "problems", None)
    return list(problems) if problems else str(exc).split("; ")


def run_reporting(prefix: str, body: Callable[[], int | None]) -> int:
    """body()'s exit status; a HilError becomes one stderr line per problem, each starting with
    ``prefix: ``, and EXIT_USER_ERROR; Ctrl-C EXIT_INTERRUPTED (no traceback either way)."""
    try:
        return int(body() or EXIT_OK)
    except HilError as exc:
        for line in error_lines(exc):
            sys.stderr.write(f"{prefix}: {line}\n")
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
