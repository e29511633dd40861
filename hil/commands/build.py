"""`hil build --config C`: compile ahead what `hil run` with that config needs, into the compile cache.

    hil build --config /etc/hil/drive.yaml                 # every strategy `hil run` may be asked for
    hil build --config C --strategy predictive

One line per compiled function (built now, or already in the cache) with its path, then the cache folder.
A cold build of the predictive solver takes 15-35 s on a 2-core shared VM, longer than the unit's
TimeoutStartSec: run this at install as the service's user with the unit's cache (README). `hil run`
builds whatever is missing itself too (telling systemd EXTEND_TIMEOUT_USEC meanwhile). Exit 2 at once
when the compile cache cannot be written (what was built would be lost with this process).
"""

from __future__ import annotations

from hil.errors import HilError

REQUIRES = ("hil.control", "hil.service")


def _build(args) -> int:
    from hil import codegen
    from hil.config import load_config
    from hil.control.factory import build_for_run
    from hil.settings.control import STRATEGIES

    cfg = load_config(args.config)
    why = codegen.cache_problem()
    if why is not None:  # before any work: what would be built here is lost with this process
        raise HilError(f"compile cache {codegen.cache_dir()} cannot be written ({why}): set XDG_CACHE_HOME to a "
                       "folder this user can write (the unit's: /var/cache/hil)")
    reports = build_for_run(cfg, args.strategy or list(STRATEGIES))
    for rep in reports:
        if not rep.built:
            print(f"{rep.strategy}: {rep.note or 'nothing to compile'}")
        for b in rep.built:
            how = f"built in {b.seconds:.1f} s" if b.compiled else "already built"
            print(f"{rep.strategy}: {b.name} {how}: {b.path}")
        if rep.built and rep.note:
            print(f"{rep.strategy}: {rep.note}")
    from hil.service.estimator import build_ahead

    for b in build_ahead(cfg):  # the feedback estimator's step (service.estimator), whatever the strategy
        how = f"built in {b.seconds:.1f} s" if b.compiled else "already built"
        print(f"estimator: {b.name} {how}: {b.path}")
    print(f"compile cache: {codegen.cache_dir()} (for {cfg.service.rate_hz:g} Hz, {cfg.source})")
    return 0


def register(sub) -> None:
    from hil.settings.control import STRATEGIES

    p = sub.add_parser("build", help="compile ahead what `hil run` needs (the predictive solver) into the cache",
                       description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, help="YAML config of the motor/clutch pair (a file or a shipped name)")
    p.add_argument("--strategy", action="append", choices=STRATEGIES,
                   help="only this strategy (repeat; default: every strategy)")
    p.set_defaults(func=_build)
