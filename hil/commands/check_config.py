"""`hil check-config FILE...`: validate configs, one line per problem (key, value, rule), exit 1 if any."""

from __future__ import annotations

import sys

from hil.cli_common import EXIT_OK, EXIT_PROBLEMS


def _problems(path: str) -> list[str]:
    """The config reader's problems, then the names the file uses that its DBC lacks (hil.protocol.fit), then
    the controller's time limits not inside the drives' command timeouts (hil.service.limits)."""
    from hil.config import load_config
    from hil.errors import ConfigError
    from hil.protocol.fit import reference_problems

    try:
        cfg = load_config(path)
    except ConfigError as exc:
        return exc.problems
    problems = reference_problems(cfg.can, cfg.source)
    if problems:
        return problems
    from hil.protocol.codec import get_codec
    from hil.service.limits import nesting_problems

    return nesting_problems(cfg, get_codec(cfg.can.dbc or None))


def _check_config(args) -> int:
    bad = 0
    for path in args.files:
        problems = _problems(path)
        if problems:
            bad += 1
            for line in problems:
                print(line, file=sys.stderr)
        else:
            print(f"{path}: ok")
    return EXIT_PROBLEMS if bad else EXIT_OK


def register(sub) -> None:
    c = sub.add_parser("check-config", help="validate config files: one line per problem")
    c.add_argument("files", nargs="+", metavar="FILE")
    c.set_defaults(func=_check_config)
