"""Benchmark: wall time of `hil identify` on a 60 s identification run (configs/scenarios/identify.yaml),
per clutch type. Goal: <= 30 s on 2 cores.

    python benchmarks/bench_identify.py [--runs 3] [--pairs paper-viscous,mr-servo,friction-plate] [--quick]

Each pair's run is made once, through the controller service and the virtual hardware over CAN in
lockstep, with a hidden truth on the virtual hardware (hil.identify.truth) and the unperturbed config in
the service, as a user's rig would give it; the telemetry CSV is written. Then the identification is timed
as `hil identify --telemetry` runs it: reading the CSV, the coil fit, the mechanics fit, the held-out
validation (hil.identify.pipeline.identify; the FITTED.yaml write is ~10 ms, the optional report is not
counted). The first identification of a pair also builds and compiles its sensitivity kernel (cached
afterwards, seconds): shown on its own line, not in the median. --quick: paper-viscous only, 2 runs.
Figures from a shared, noisy 2-core VM: compare within one run rather than across machines.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from hil.analysis.telemetry import write_csv  # noqa: E402
from hil.bench.can_backend import run_can  # noqa: E402
from hil.config import load_config  # noqa: E402
from hil.identify.pipeline import identify  # noqa: E402
from hil.identify.record import from_csv  # noqa: E402
from hil.identify.truth import perturbed  # noqa: E402
from hil.scenario import load_scenario  # noqa: E402

PAIRS = ("paper-viscous", "mr-servo", "friction-plate")
GOAL = 30.0  # s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="timed identifications per pair (after the first)")
    ap.add_argument("--pairs", default=",".join(PAIRS))
    ap.add_argument("--quick", action="store_true", help="paper-viscous only, 2 runs")
    args = ap.parse_args()
    pairs = ("paper-viscous",) if args.quick else tuple(p for p in args.pairs.split(",") if p)
    runs = 2 if args.quick else max(1, args.runs)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; "
          "shared VM, figures are noisy: compare within one run; goal <= 30 s per 60 s log on 2 cores")
    scn = load_scenario(os.path.join(ROOT, "configs", "scenarios", "identify.yaml"))
    print(f"{'pair':<16}{'log s':>6}{'first s':>9}{'median s':>10}{'p99 s':>8}{'  coil / fit / validate (median)':<36}"
          f"{'goal':>6}")
    worst = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for name in pairs:
            base = load_config(os.path.join(ROOT, "configs", f"{name}.yaml"))
            tel, _ = run_can(base, scn, "baseline", plant_cfg=perturbed(base))
            csv = os.path.join(tmp, f"{name}.csv")
            write_csv(csv, tel)
            dt = 1.0 / base.service.rate_hz
            walls, parts = [], []
            for k in range(runs + 1):
                t0 = time.perf_counter()
                ident = identify(base, from_csv(csv, dt))
                wall = time.perf_counter() - t0
                if k == 0:
                    first = wall
                    continue
                walls.append(wall)
                parts.append((ident.wall["coil"], ident.wall["fit"], ident.wall.get("validate", 0.0)))
            med = statistics.median(walls)
            p99 = float(np.percentile(walls, 99))
            worst = max(worst, p99)
            c, f, v = (statistics.median(x) for x in zip(*parts))
            split = f"  {c:.2f} / {f:.2f} / {v:.2f}"
            print(f"{name:<16}{scn.duration:>6.0f}{first:>9.2f}{med:>10.2f}{p99:>8.2f}{split:<36}"
                  f"{'ok' if p99 <= GOAL else 'SLOW':>6}")
    print(f"slowest p99 {worst:.2f} s (goal {GOAL:g} s); the first run of a pair includes building its kernels")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
