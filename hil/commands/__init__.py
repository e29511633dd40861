"""The subcommands of `hil`, one module each, found by hil.cli in this folder (cantools-style).

Adding a command is adding one file here, ``hil/commands/<name>.py``, with

    REQUIRES = ("hil.bench",)      # optional: subsystems it needs; absent on this PC -> not registered
    def register(sub) -> None:     # sub: the argparse subparsers of `hil`
        p = sub.add_parser("name", help="...")
        p.add_argument(...)
        p.set_defaults(func=_run)  # _run(args) -> exit status; raise HilError for a user error

Keep the module's top-level imports to the ground floor (hil.errors, hil.cli_common, the standard
library): the subsystem itself is imported inside register() and the command's function, so `hil --help`
stays cheap and a command whose REQUIRES are absent costs nothing. Exit codes, the one-line error
report and the logging set-up are hil.cli_common's (shared with `firmware-sim`).
"""
