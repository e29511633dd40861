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
from hil.errors import HilError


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
        try:
            module = importlib.import_module(name)
            if available(module):
                module.register(sub)
        except Exception as exc:  # one broken command (say an optional dependency missing) never takes the rest
            _unavailable(sub, name.rsplit(".", 1)[-1].replace("_", "-"), exc)
    return parser


def _unavailable(sub, command: str, exc: Exception) -> None:
    """``command`` in place of a module whose import or register() failed: asking for it is one line naming
    the command and what is missing, exit 2 (hil.cli_common.run_reporting); the other commands work."""
    if isinstance(exc, ModuleNotFoundError) and exc.name:
        why = f"needs the module {exc.name!r}, which is not installed here (pip install it, or the extra that has it)"
    else:
        why = f"its module failed to load ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
    # a register() that failed half-way may have added its parser: the placeholder replaces it
    sub._name_parser_map.pop(command, None)
    sub._choices_actions[:] = [a for a in sub._choices_actions if a.dest != command]
    p = sub.add_parser(command, help=f"(unavailable: {why})", add_help=False)
    p.set_defaults(unavailable=True)  # main() lets its arguments through unparsed

    def refuse(args) -> int:
        raise HilError(f"unavailable: {why}")

    p.set_defaults(func=refuse)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and not getattr(args, "unavailable", False):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")  # what parse_args says
    return run_reporting(f"hil {args.command}", lambda: args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
