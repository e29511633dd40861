"""Benchmark: simulated seconds per wall second of `hil simulate` on the Figure 3-5 scenario (1 kHz
telemetry), per clutch type, with the compiled kernel and with CasADi's in-process evaluation.

    python benchmarks/bench_sim.py [--runs 15]

Goal: >= 200x real time on one core. Times one process's simulate() call (model + telemetry + metrics,
not the CSV write), after a warm-up run that also builds/compiles the kernel. Figures from a shared,
noisy 2-core VM: compare ratios within one run rather than absolute numbers across machines.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from hil.config import load_config  # noqa: E402
from hil.model import Integrator, Params  # noqa: E402
from hil.scenario import load_scenario  # noqa: E402
from hil.sim import simulate  # noqa: E402

PAIRS = (("paper-viscous", "fig3-5"), ("mr-servo", "fig3-5-current"), ("friction-plate", "fig3-5-current"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=15)
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; "
          "shared VM, figures are noisy: compare within one run")
    print(f"{'pair':<16}{'mode':<12}{'substeps':>9}{'median x':>11}{'p99 x':>9}{'median ms':>11}")
    for name, scn_name in PAIRS:
        cfg = load_config(os.path.join(ROOT, "configs", f"{name}.yaml"))
        scn = load_scenario(os.path.join(ROOT, "configs", "scenarios", f"{scn_name}.yaml"))
        n = Integrator(Params.from_config(cfg), cfg.simulation.dt).substeps
        for mode, compile_ in (("compiled", True), ("in-process", False)):
            simulate(cfg, scn, compile=compile_)  # warm-up: builds (and compiles) the kernel
            runs = args.runs if compile_ else max(3, args.runs // 5)
            walls = []
            for _ in range(runs):
                t0 = time.perf_counter()
                simulate(cfg, scn, compile=compile_)
                walls.append(time.perf_counter() - t0)
            speed = scn.duration / np.array(walls)
            # p99 of the speed = the slow tail (1st percentile of speed)
            print(f"{name:<16}{mode:<12}{n:>9}{statistics.median(speed):>10.0f}x{np.percentile(speed, 1):>8.0f}x"
                  f"{statistics.median(walls) * 1e3:>11.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
