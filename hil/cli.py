"""The `hil` command. Each subcommand is one module of hil/commands/, found there (see hil.commands).

User errors (HilError: a bad config, scenario, frame or argument) end as one line on stderr and a
non-zero exit, never a traceback (hil.cli_common).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import pkgutil

from hil.cli_common import Parser, run_reporting


def command_modules() -> list[str]:
    """The modules of hil/commands/ (sorted: the order of `hil --help`)."""
    import hil.commands

    return sorted(f"hil.commands.{m.name}" for m in pkgutil.iter_modules(hil.commands.__path__)
                  if not m.name.startswith("_"))


def available(module) -> bool:
    """Whether every subsystem a command module needs (its REQUIRES) is installed on this PC."""
    return all(importlib.util.find_spec(name) is not None for name in getattr(module, "REQUIRES", ()))


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="hil", description=__doc__.splitlines()[0])
    from hil import __version__

    parser.add_argument("--version", action="version", version=f"hil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for name in command_modules():
        module = importlib.import_module(name)
        if available(module):
            module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting(f"hil {args.command}", lambda: args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
