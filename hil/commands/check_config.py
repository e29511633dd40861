"""`hil check-config FILE...`: validate configs, one line per problem (key, value, rule), exit 1 if any."""

from __future__ import annotations

import sys

from hil.cli_common import EXIT_OK, EXIT_PROBLEMS


def _check_config(args) -> int:
    from hil.config import check_config

    bad = 0
    for path in args.files:
        problems = check_config(path)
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
