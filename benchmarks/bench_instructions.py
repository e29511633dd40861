"""The lockstep cycle's cost in machine instructions (valgrind's callgrind), a count a noisy VM does not move.

    python benchmarks/bench_instructions.py                                   # predictive, the shipped pair
    python benchmarks/bench_instructions.py --strategies predictive,baseline --configs paper-viscous,paper-viscous-odrive
    python benchmarks/bench_instructions.py --adaptation off,on               # the learner's share

Why: the wall and CPU times of benchmarks/bench_bench.py move by 30-50 % on the shared 2-core VM from one
minute to the next (the same commit, the same run, load 0.6: predictive 11.0x, then 6.9x), so a change of a
few per cent cannot be told from them. The instructions one cycle executes are the same from run to run
(PYTHONHASHSEED fixed): an A/B of two commits or two settings is then exact to about 0.1 %.

What is counted: the bench's own path (benchmarks/bench_bench.py's ``can_speed``: the service and the virtual
hardware in one process, lockstep on the direct transport, exp6), started and run 200 cycles to be past the
start; then N and 2N more cycles in two processes under ``valgrind --tool=callgrind``; their difference over N
is one cycle's instructions, the start, imports and compile-cache loads cancelled. Instructions are not time
(cache misses and mispredictions are not in them; the x real time of bench_bench.py is still the goal's
measure): this is the A/B measure, not the goal's.

Needs valgrind (apt install valgrind); about a minute per case on this VM (the two processes run side by side).
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

CHILD = r"""
import logging, os, sys
sys.path.insert(0, {root!r})
import hil.cli_common  # noqa: F401  (one BLAS thread, as `hil experiments`)
from dataclasses import replace
from firmware_sim.hardware import VirtualHardware
from hil.config import load_config
from hil.protocol.codec import get_codec
from hil.protocol.direct import direct_pair
from hil.scenario import load_scenario
from hil.service.reference import ScenarioReference
from hil.service.service import Service
from hil.service.telemetry import MemoryTelemetry

logging.getLogger("hil.service").setLevel(logging.ERROR)
logging.getLogger("firmware_sim").setLevel(logging.ERROR)
cfg = load_config({config!r})
if {adaptation!r}:
    cfg = replace(cfg, service=replace(cfg.service, adaptation={adaptation!r}))
scn = load_scenario(os.path.join({root!r}, "configs", "scenarios", "exp6.yaml"))
sb, hb = direct_pair(get_codec(cfg.can.dbc or None))
hw = VirtualHardware(cfg, hb, scn, lockstep=True)
svc = Service(cfg, sb, ScenarioReference(scn), strategy={strategy!r}, clock="lockstep",
              telemetry=MemoryTelemetry(block=4096))
svc.peer = hw.poll
svc.start()
hw.start()
for _ in range(200 + {cycles}):
    svc.cycle()
    hw.poll()
    hw.advance()
"""


def instructions(config: str, strategy: str, adaptation: str, cycles: int) -> int:
    """The instructions of one process running 200 + ``cycles`` cycles (callgrind's total)."""
    src = CHILD.format(root=ROOT, config=config, strategy=strategy, adaptation=adaptation, cycles=cycles)
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as fh:
        fh.write(src)
    try:
        env = {**os.environ, "PYTHONHASHSEED": "0"}
        res = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable,
                              fh.name], capture_output=True, text=True, env=env, timeout=3600)
    finally:
        os.unlink(fh.name)
    m = re.search(r"Collected\s*:\s*(\d+)", res.stderr)
    if res.returncode != 0 or m is None:
        raise SystemExit(f"bench_instructions: valgrind run failed ({config}, {strategy}): "
                         + (res.stderr.strip().splitlines() or ["no output"])[-1])
    return int(m.group(1))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", default="paper-viscous", help="comma-separated config names or paths")
    ap.add_argument("--strategies", default="predictive", help="comma-separated (default predictive)")
    ap.add_argument("--adaptation", default="", help="comma-separated service.adaptation values to compare "
                                                     "(default: the config's)")
    ap.add_argument("--cycles", type=int, default=500, help="N: the difference of N and 2N cycles (default 500)")
    args = ap.parse_args()
    if shutil.which("valgrind") is None:
        print("bench_instructions: valgrind is not installed (apt install valgrind)", file=sys.stderr)
        return 2
    if not 10 <= args.cycles <= 2500:
        print(f"bench_instructions: --cycles {args.cycles}: must be within 10 .. 2500 (exp6 is 3000 cycles)",
              file=sys.stderr)
        return 2
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; "
          f"instructions per lockstep cycle (callgrind, exp6, direct transport; PYTHONHASHSEED=0): load-independent")
    n = args.cycles
    for config in args.configs.split(","):
        for strategy in args.strategies.split(","):
            for adaptation in (args.adaptation.split(",") if args.adaptation else [""]):
                with ThreadPoolExecutor(2) as ex:
                    a, b = ex.map(lambda c: instructions(config, strategy, adaptation, c), (n, 2 * n))
                per = (b - a) / n
                print(f"  {config:24s} {strategy:15s} adaptation {adaptation or '(config)':9s} "
                      f"{per / 1e3:8.1f} k instructions / cycle", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
