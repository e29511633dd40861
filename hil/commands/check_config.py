"""`hil check-config FILE...`: validate configs, one line per problem (key, value, rule), exit 1 if any."""

from __future__ import annotations

import sys

from hil.cli_common import EXIT_OK, EXIT_PROBLEMS


def _problems(path: str) -> list[str]:
    """Every check `hil run` (and `hil simulate`, firmware-sim) makes of a config short of opening the bus: the
    reader's (every section, drivers: too), then whether it fits its DBC (the names it uses, ranges,
    resolutions, the bus load at service.rate_hz: hil.protocol.fit), the controller's time limits inside the
    drives' command timeouts (hil.service.limits), then the work the model would do (substeps per period at
    simulation.dt and at the service's period, where the virtual plant runs)."""
    from hil.config import load_config
    from hil.errors import ConfigError, HilError
    from hil.protocol.fit import config_problems, reference_problems

    try:
        cfg = load_config(path)
    except ConfigError as exc:
        return exc.problems
    out = reference_problems(cfg.can, cfg.source)
    if out:
        return out
    try:
        from hil.protocol.codec import get_codec

        codec = get_codec(cfg.can.dbc or None)
    except Exception as exc:  # the DBC does not load: one line
        return [f"{cfg.source}: can.dbc = {cfg.can.dbc or '(shipped)'}: {exc}"]
    from hil.service.limits import nesting_problems

    out = [f"{cfg.source}: {line}" for line in config_problems(cfg, codec)] + nesting_problems(cfg, codec)
    from hil.model import Params
    from hil.model.integrator import substeps_for

    p = Params.from_config(cfg)
    for dt, what in ((cfg.simulation.dt, "simulation.dt"), (cfg.service.period, "service.rate_hz")):
        try:
            substeps_for(p, dt, cfg.simulation.substeps if what == "simulation.dt" else 0, what)
        except HilError as exc:
            out.append(f"{cfg.source}: {exc}")
    return out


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
