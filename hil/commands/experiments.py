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
    if args.sweep_levels is not None and not 2 <= args.sweep_levels <= 9:
        raise HilError(f"--sweep-levels {args.sweep_levels}: must be from 2 (the corners) to 9")
    client = executor = None
    jobs = args.jobs
    if args.scheduler:
        client = _dask_client(args.scheduler)
        executor = client.get_executor()
        jobs = max(1, sum(client.nthreads().values()))
    try:
        res = run_experiments(args.config, args.out, quick=args.quick, backend=args.backend, jobs=jobs,
                              executor=executor, keys=args.only or None, sweep=not args.no_sweep,
                              sweep_levels=args.sweep_levels, telemetry=args.telemetry,
                              progress=not args.no_progress, duration_scale=args.duration_scale,
                              bounds=args.bound)
    finally:
        if client is not None:
            client.close()
    print(summary_text(res))
    print(f"written: {res.report_path}, {res.metrics_path}" + (f" (plots skipped: {res.plot_error})" if res.plot_error else
                                                                f", plots in {os.path.join(args.out, 'plots')}"))
    where = f"on the Dask cluster at {args.scheduler}, {res.jobs} worker thread(s)" if args.scheduler else \
        f"{res.jobs} process(es)"
    print(f"wall time {res.wall:.1f} s ({where})")
    return 0


def _dask_client(address: str):
    """A Dask distributed client of the scheduler at ``address`` (the optional extra ``dask``), or one line."""
    try:
        from distributed import Client
    except ImportError:
        raise HilError("--scheduler: Dask distributed is not installed: pip install -e '.[dask]'") from None
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError, ValueError) as exc:
        why = " ".join(str(exc).split()).replace("; ", ", ")  # one line: "; " would split it (error_lines)
        raise HilError(f"--scheduler {address}: cannot connect to a Dask scheduler there ({why})") from None
    if not client.nthreads():
        client.close()
        raise HilError(f"--scheduler {address}: the cluster has no workers")
    return client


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
    p.add_argument("--bound", action="store_true", help="also take the optimal-control bound of the load-pulse "
                   "experiment (docs/bound.md): the first solves take about a minute a drive here, cached after it")
    p.add_argument("--telemetry", action="store_true", help="also write each run's telemetry as CSV under runs/")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--duration-scale", type=float, default=None, help="cut every run to this fraction of its "
                                                                      "duration (0 < x <= 1)")
    p.add_argument("--sweep-levels", type=int, default=None, metavar="N",
                   help="levels per sweep axis (default 2: the corners and the nominal point; 3: -, 0, +; up to 9 "
                        "for a cluster: N^6 points in the mismatch view)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on a Dask distributed cluster (e.g. tcp://127.0.0.1:8786; "
                                                          "the optional extra: pip install -e '.[dask]')")
    p.set_defaults(func=_experiments)
