"""The bench: scenarios through a backend (offline model or CAN with the service and the virtual
hardware), the paper's experiments, robustness sweeps and their reports.

    from hil.bench import run, run_experiments, sweep
    r = run(cfg, scn, variant, backend="offline")     # BenchRun: telemetry, metrics, wall
    res = run_experiments(out="runs/experiments")     # report.md, metrics.json, plots/
    sw = sweep(cfg, scn, scn.compare, grid(default_axes()), executor=any_executor)

The CAN backend is the composition root (hil.service + firmware_sim); it is imported only when asked for.
"""

from hil.bench.runner import BACKENDS, BenchRun, run, variant_config
from hil.bench.robustness import Axis, SweepResult, apply_point, default_axes, grid, sweep


def run_experiments(*args, **kwargs):
    from hil.bench.experiments import run_experiments as _run

    return _run(*args, **kwargs)


__all__ = ["BACKENDS", "BenchRun", "run", "variant_config", "Axis", "SweepResult", "apply_point", "default_axes",
           "grid", "sweep", "run_experiments"]
