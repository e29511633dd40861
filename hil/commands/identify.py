"""`hil identify`: a motor/clutch pair's config from a recorded run (docs/identification.md).

    hil identify --config base.yaml --telemetry run.csv --out fitted.yaml [--report DIR]
    hil identify --config base.yaml --can-log run.blf --out fitted.yaml     # a log recorded by another tool

The run is configs/scenarios/identify.yaml (`hil run --scenario identify --telemetry run.csv`). The fit
uses the measured signals only (encoder speeds, reported motor torque, coil current); FITTED.yaml is BASE
with the fitted values, its comments kept, a provenance comment above each value. Exit 2 with one line
for a log that lacks a needed column or excitation.
"""

from __future__ import annotations

import datetime
import os

from hil.errors import HilError


def _identify(args) -> int:
    from hil.commands.check_config import _problems as check_config  # exactly what `hil check-config` checks
    from hil.config import load_config
    from hil.identify.output import write_fitted
    from hil.identify.pipeline import identify
    from hil.identify.record import from_can_log, from_csv
    from hil.shipped import resolve

    base_path = resolve("config", args.config)
    base = load_config(base_path)
    for name in ("hold_out", "segment"):
        v = getattr(args, name)
        if not (v == v and 0 <= v <= 600):
            raise HilError(f"--{name.replace('_', '-')} {v:g}: must be within 0 .. 600 s")
    if not 0.05 <= args.segment:
        raise HilError(f"--segment {args.segment:g}: must be at least 0.05 s")
    out_dir = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(out_dir):
        raise HilError(f"--out {args.out}: folder {out_dir} does not exist")
    dt = 1.0 / base.service.rate_hz
    rec = from_csv(args.telemetry, dt) if args.telemetry else from_can_log(args.can_log, dt, cfg=base)
    log = (lambda line: print(line, flush=True)) if args.verbose else None
    ident = identify(base, rec, hold_out=args.hold_out, segment=args.segment, log=log)
    source = os.path.basename(args.telemetry or args.can_log)
    date = args.date or datetime.date.today().isoformat()
    write_fitted(base_path, args.out, ident.values, source, date)
    print(f"{base.name}: identified from {source} ({rec.n * rec.dt:.1f} s) in {ident.wall['total']:.1f} s")
    w = max(len(v.dotted()) for v in ident.values)
    for v in ident.values:
        iv = f"+- {0.5 * (v.hi - v.lo):.2g}" if v.identified else "(held)"
        print(f"  {v.dotted():{w}s} {v.value:12.6g} {iv:12s} BASE {v.base:.6g}")
    if ident.validation is not None:
        val, vb = ident.validation, ident.validation_base
        print("held-out NRMSE fitted / BASE: " + ", ".join(
            f"{c} {val['nrmse_' + c]:.3g} / {vb['nrmse_' + c]:.3g}" for c in ("w_m", "w_f", "w_o")))
    for note in ident.notes:
        print(f"note: {note}")
    problems = check_config(args.out)
    if problems:  # write_fitted checked it already: this would be a bug
        raise HilError(f"{args.out}: check-config: {problems[0]}")
    print(f"written: {args.out} (check-config: ok)")
    if args.report:
        from hil.identify.report import write_report

        files = write_report(ident, args.report, base_path)
        print(f"report: {files[0]}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("identify", help="identify a motor/clutch pair's config from a recorded run",
                       description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, help="BASE: the pair's config the run was made with (YAML)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--telemetry", metavar="CSV", help="the service's telemetry of the run (hil run --telemetry)")
    src.add_argument("--can-log", metavar="LOG", help="a CAN log of the run (.blf .asc .log ...), decoded through the DBC")
    p.add_argument("--out", required=True, metavar="FITTED.yaml", help="where to write BASE with the fitted values")
    p.add_argument("--report", metavar="DIR", help="write report.md and plots (validation, residuals, coil) here")
    p.add_argument("--hold-out", type=float, default=9.0, metavar="S",
                   help="seconds at the end kept back for validation (default 9: identify.yaml's segment E; 0: none)")
    p.add_argument("--segment", type=float, default=0.5, metavar="S",
                   help="length of the fit's segments, each restarted from its own initial speeds (default 0.5 s)")
    p.add_argument("--date", help="the date in the provenance comments (default: today)")
    p.add_argument("-v", "--verbose", action="store_true", help="print the fit's iterations")
    p.set_defaults(func=_identify)
