"""The `hil` command. Each subcommand lives with its subsystem and registers itself here.

User errors (HilError: a bad config, scenario, frame or argument) end as one line on stderr and a
non-zero exit, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from hil.errors import HilError

# Modules that define `register(subparsers)`; a subsystem not installed on this PC is skipped.
COMMAND_MODULES = (
    "hil.sim_cli",  # simulate, check-config
    "hil.protocol.cli",  # dbc
    "hil.service.cli",  # run
    "hil.bench_cli",  # experiments, bench
)

EXIT_USER_ERROR = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse's own convention)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USER_ERROR)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="hil", description=__doc__.splitlines()[0])
    from hil import __version__

    parser.add_argument("--version", action="version", version=f"hil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMAND_MODULES:
        if importlib.util.find_spec(name) is None:
            continue
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except HilError as exc:
        for line in str(exc).split("; ") if not hasattr(exc, "problems") else exc.problems:
            sys.stderr.write(f"hil {args.command}: {line}\n")
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
