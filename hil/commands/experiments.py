"""`hil experiments`: the paper's experiments, the robustness sweep, the report (report.md, metrics.json,
plots/). Offline by default; --backend can needs firmware_sim and says so in one line where it is absent."""

from __future__ import annotations

import os

from hil.errors import HilError

REQUIRES = ("hil.bench",)


def _experiments(args) -> int:
    from hil.bench.experiments import run_experiments
    from hil.bench.paper_report import summary_text

    if args.jobs is not None and args.jobs < 1:
        raise HilError(f"--jobs {args.jobs}: must be >= 1")
    res = run_experiments(args.config, args.out, quick=args.quick, backend=args.backend, jobs=args.jobs,
                          keys=args.only or None, sweep=not args.no_sweep, telemetry=args.telemetry,
                          progress=not args.no_progress, duration_scale=args.duration_scale)
    print(summary_text(res))
    print(f"written: {res.report_path}, {res.metrics_path}" + (f" (plots skipped: {res.plot_error})" if res.plot_error else
                                                                f", plots in {os.path.join(args.out, 'plots')}"))
    print(f"wall time {res.wall:.1f} s ({res.jobs} process(es))")
    return 0


def register(sub) -> None:
    from hil.bench.runner import BACKENDS

    p = sub.add_parser("experiments", help="the paper's six experiments and the robustness sweep -> report.md")
    p.add_argument("--config", help="YAML config of a motor/clutch pair (default: the embedded "
                                    "configs/paper-viscous.yaml)")
    p.add_argument("--out", required=True, help="output folder: report.md, metrics.json, plots/")
    p.add_argument("--quick", action="store_true", help="the representative subset: each run cut to half its "
                                                        "duration, the sweep on the grid's corners only")
    p.add_argument("--backend", choices=BACKENDS, default="offline",
                   help="offline: the model alone (default); can: the service and the virtual hardware over CAN")
    p.add_argument("--jobs", type=int, help="worker processes (default: the CPUs available; 1: in this process)")
    p.add_argument("--only", action="append", metavar="EXP", help="run only this experiment (exp1 .. exp6; repeat)")
    p.add_argument("--no-sweep", action="store_true", help="skip the robustness sweep")
    p.add_argument("--telemetry", action="store_true", help="also write each run's telemetry as CSV under runs/")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--duration-scale", type=float, default=None, help="cut every run to this fraction of its "
                                                                      "duration (0 < x <= 1)")
    p.set_defaults(func=_experiments)
