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
import math
import os
import sys
from typing import Any, Callable

# One BLAS thread in every process these command lines start (set before numpy is imported; a value the
# user set wins). The loops are single-threaded Python whose linear algebra is a few 2 x 2 and 3 x 3 set-up
# solves; numpy's OpenBLAS otherwise keeps a worker thread per core that busy-waits after each call, on the
# cores the other process of a pair (or the bench's other worker) needs: 4 % of all samples of a lockstep
# bench process, and the predictive strategy's lockstep loop 9.9-10.0x -> 10.2-10.3x real time with it off
# (benchmarks/bench_bench.py --can-only, idle 2-core VM).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from hil.errors import HilError  # noqa: E402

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
    ``prefix: ``, and EXIT_USER_ERROR; so does a third-party module missing on this PC (one line naming it);
    Ctrl-C EXIT_INTERRUPTED (no traceback either way)."""
    try:
        return int(body() or EXIT_OK)
    except HilError as exc:
        for line in error_lines(exc):
            sys.stderr.write(f"{prefix}: {line}\n")
        return EXIT_USER_ERROR
    except ModuleNotFoundError as exc:
        if not exc.name or exc.name.split(".")[0] in ("hil", "firmware_sim"):
            raise  # a module of this project missing is a bug, not the PC's set-up
        sys.stderr.write(f"{prefix}: needs the module {exc.name!r}, which is not installed here (pip install it, "
                         f"or the extra that has it)\n")
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


def number_arg(value: float | int | None, flag: str, *, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False, unit: str = "") -> float | int | None:
    """A command-line number inside its stated range, or HilError naming the flag and the rule (None passes:
    the flag was not given). Every number must be finite: inf, nan and 1e308 s are no durations."""
    if value is None:
        return None
    rule = _range_text(lo, hi, lo_open, unit)
    if isinstance(value, float) and not math.isfinite(value):
        raise HilError(f"{flag} {value}: must be a finite number ({rule})")
    if (lo is not None and (value <= lo if lo_open else value < lo)) or (hi is not None and value > hi):
        digits = str(value)
        shown = f"{value:g}" if isinstance(value, float) or abs(value) < 10 ** 15 else f"{digits[:12]}... " \
                                                                                       f"({len(digits)} digits)"
        raise HilError(f"{flag} {shown}: must be {rule}")
    return value


def _range_text(lo: float | None, hi: float | None, lo_open: bool, unit: str) -> str:
    u = f" {unit}" if unit else ""
    if lo is not None and hi is not None:
        return f"{'>' if lo_open else '>='} {lo:g} and <= {hi:g}{u}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo:g}{u}"
    return f"<= {hi:g}{u}" if hi is not None else "finite"


# the longest run a command line may ask for (116 days); a daemon that runs longer is given no --duration
MAX_DURATION = 1e7  # s

# what a recording may ask for: a part of at least 1 MB / 1 s, at most 1 TB / a year
ROTATE_MB_MAX = 1e6
ROTATE_S_MAX = 366 * 86400.0


def add_recording_options(p: argparse.ArgumentParser) -> None:
    """--overwrite, --rotate-mb, --rotate-s: a recording (--telemetry, --can-log) never overwrites an earlier
    one unless asked, and a daemon's recordings are cut into parts."""
    p.add_argument("--overwrite", action="store_true",
                   help="write --telemetry / --can-log at the given path even if a recording is there (default: "
                        "the next free run.N.csv, so a restart never destroys the faulted run's recording)")
    p.add_argument("--rotate-mb", type=float, metavar="MB",
                   help="start the recording's next part (run.N.csv) after this many MB")
    p.add_argument("--rotate-s", type=float, metavar="S", help="start the recording's next part after S seconds")


def rotation_args(args: Any) -> tuple[int, float]:
    """(max bytes, max seconds) of each recording part from --rotate-mb / --rotate-s (0: no limit)."""
    mb = number_arg(getattr(args, "rotate_mb", None), "--rotate-mb", lo=1.0, hi=ROTATE_MB_MAX, unit="MB")
    s = number_arg(getattr(args, "rotate_s", None), "--rotate-s", lo=1.0, hi=ROTATE_S_MAX, unit="s")
    return int((mb or 0) * 1e6), float(s or 0.0)
