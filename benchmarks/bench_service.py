"""The controller service on the wall clock at 1 kHz against the virtual hardware in another process.

    python benchmarks/bench_service.py [--seconds 60] [--strategies energy_shaping,predictive] [--fifo both|on|off]
                                  [--priority 80] [--cpu -1] [--spin-us 0] [--lock-memory] [--sim-fifo]
                                  [--sim-cpu -1]
                                  [--config C] [--out DIR]

For every strategy x scheduling combination: ``firmware-sim --serve-remote 0 --clock realtime`` (its own
process, python-can-remote on 127.0.0.1, frames at their DBC rates), then ``hil run`` (its own process,
the product's own entry point) with ``--interface remote``, ``--telemetry`` and, for the FIFO case,
``--priority N`` (SCHED_FIFO, set by the service's setup_realtime, as under systemd). The reference is a
0.5 Hz sine around 30 rad/s, the load a slow 0.2 N m sine, so both strategies really work every cycle.

Reported per run from the service's telemetry CSV (one row per cycle): wake-up lateness median / p99 /
max, overruns (ceil(late / period), skipped ahead), read / update / write and read+update+write execution
time median / p99 / max, the cycles run, the predictive solver's status counts, any fault the service
latched. The watchdogs are widened for the benchmark (service stale_timeout 0.2 s and lost_time 0.9 s inside
the virtual drivers' command timeouts 1 s, as docs/safety.md nests them) so a stall of this VM or of the
simulator process does not change the code path being timed; a latched fault is still reported.

Goals (issue 6) with SCHED_FIFO on this kind of machine: p99 lateness <= 50 us, 0 overruns in 60 000
cycles, read+update+write p99 <= 150 us (energy shaping) and <= 400 us (predictive, N = 20).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time

import numpy as np
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from hil.analysis.telemetry import read_csv  # noqa: E402
from hil.bench.firmware_process import FirmwareSimProcess, start_firmware_sim  # noqa: E402
from hil.control.types import STATUSES  # noqa: E402
from hil.errors import HilError  # noqa: E402

ENV = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
SCENARIO = {
    "name": "bench-service",
    "duration": 3600.0,
    "reference": {"sine": {"amplitude": 15.0, "frequency_hz": 0.5, "offset": 30.0}},
    "load": {"sine": {"amplitude": 0.2, "frequency_hz": 0.1, "offset": 0.3}},
}


def machine_caveat() -> str:
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            m = re.search(r"model name\s*:\s*(.+)", fh.read())
            cpu = m.group(1).strip() if m else cpu
    except OSError:
        pass
    rt = "PREEMPT_RT" in platform.version()
    return (f"machine: {os.cpu_count()} CPUs ({cpu}), kernel {platform.release()} "
            f"({'PREEMPT_RT' if rt else 'no PREEMPT_RT'}), Python {platform.python_version()}, load average "
            f"{load[0]:.2f}/{load[1]:.2f}/{load[2]:.2f} at start.\n"
            "caveat: a shared VM (other processes and other guests compete for the same cores; the hypervisor can "
            "stall a vCPU at any time), no isolated CPU, no PREEMPT_RT kernel: absolute figures are rough and a "
            "single stall shows in max and in the overruns; compare ratios within one run of this script.")


def stats(v: np.ndarray) -> tuple[float, float, float]:
    if v.size == 0:
        return (float("nan"),) * 3
    return float(np.median(v)), float(np.percentile(v, 99)), float(v.max())


def us(triple) -> str:
    return " / ".join(f"{x * 1e6:7.1f}" for x in triple)


def start_sim(cfg_file: str, scn_file: str, sim_fifo: int, sim_cpu: int = -1) -> FirmwareSimProcess:
    # real drivers are other devices: pinned to another CPU the simulator neither preempts the service nor
    # evicts its caches (the predictive solve is about 1.5x slower on a cache the other process used)
    pin = (lambda: os.sched_setaffinity(0, {sim_cpu})) if sim_cpu >= 0 else None
    try:
        return start_firmware_sim(cfg_file, "--scenario", scn_file, "--serve-remote", "0", "--clock", "realtime",
                                  "--forever", "-q", prefix=["chrt", "-f", str(sim_fifo)] if sim_fifo else (),
                                  env=ENV, cwd=ROOT, preexec_fn=pin)
    except HilError as exc:
        raise SystemExit(str(exc)) from None


def run_one(args, cfg_file: str, scn_file: str, strategy: str, fifo: bool, out_dir: str) -> dict:
    prio = args.priority if fifo else 0
    sim_prio = max(1, args.priority - 10) if (fifo and args.sim_fifo) else 0
    sim = start_sim(cfg_file, scn_file, sim_prio, args.sim_cpu)
    url = sim.url
    tag = f"{strategy}-{'fifo' if fifo else 'other'}"
    csv_path = os.path.join(out_dir, f"{tag}.csv")
    cmd = [sys.executable, "-m", "hil.cli", "run", "--config", cfg_file, "--scenario", scn_file, "--strategy", strategy,
           "--interface", "remote", "--channel", url, "--telemetry", csv_path, "--duration", f"{args.seconds:g}",
           "--priority", str(prio), "-q"]
    if args.cpu >= 0:
        cmd += ["--cpu", str(args.cpu)]
    if args.spin_us:
        cmd += ["--spin-us", str(args.spin_us)]
    if fifo and args.lock_memory:
        cmd += ["--lock-memory"]
    try:
        t0 = time.monotonic()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=args.seconds + 120)
        wall = time.monotonic() - t0
    finally:
        sim.stop(timeout=20)
    if proc.returncode not in (0, 3):
        raise SystemExit(f"hil run failed ({proc.returncode}): {proc.stderr[-2000:]}")
    tel = read_csv(csv_path)
    late, tr, tu, tw = tel["late"], tel["t_read"], tel["t_update"], tel["t_write"]
    running = tel["state"] == 2.0
    status = tel["status"][running]
    counts = {s: int((status == k).sum()) for k, s in enumerate(STATUSES) if (status == k).any()}
    fault_codes = sorted({int(f) for f in tel["fault"] if f})
    problems = [ln for ln in proc.stderr.splitlines() if "realtime:" in ln or "FAULT" in ln]
    res = {
        "strategy": strategy, "sched": (f"SCHED_FIFO {prio}" if prio else "SCHED_OTHER")
        + (" mlock" if fifo and args.lock_memory else "") + (f" spin {args.spin_us}" if args.spin_us else ""),
        "cpu": args.cpu,
        "sim_sched": f"SCHED_FIFO {sim_prio}" if sim_prio else "SCHED_OTHER", "sim_cpu": args.sim_cpu,
        "seconds": args.seconds, "cycles": int(len(tel["t"])), "cycles_running": int(running.sum()),
        "overruns": int(tel["overruns"][-1]) if len(tel["t"]) else 0,
        "late": stats(late), "read": stats(tr), "update": stats(tu), "write": stats(tw), "rw": stats(tr + tu + tw),
        "update_running": stats(tu[running]), "rw_running": stats((tr + tu + tw)[running]),
        "status": counts, "faults": fault_codes, "service_messages": problems[:5], "wall": wall,
        "exit": proc.returncode, "telemetry": csv_path,
    }
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="wall-clock seconds per run (default 60)")
    ap.add_argument("--strategies", default="energy_shaping,predictive")
    ap.add_argument("--fifo", choices=("both", "on", "off"), default="both")
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority of the service (default 80)")
    ap.add_argument("--cpu", type=int, default=-1, help="pin the service loop to this CPU (default: no pinning)")
    ap.add_argument("--spin-us", type=int, default=0, help="busy-wait tail before each deadline, us (default 0)")
    ap.add_argument("--lock-memory", action="store_true", help="FIFO runs: mlockall the service too")
    ap.add_argument("--sim-fifo", action="store_true", help="FIFO runs: the simulator at priority - 10 too")
    ap.add_argument("--sim-cpu", type=int, default=-1,
                    help="pin the simulator process to this CPU (default: no pinning; use another CPU than --cpu)")
    ap.add_argument("--config", default=os.path.join(ROOT, "configs", "paper-viscous.yaml"))
    ap.add_argument("--out", help="folder for the telemetry CSVs and results.json (default: a temp folder)")
    args = ap.parse_args()
    usable = sorted(os.sched_getaffinity(0))
    for flag, cpu in (("--cpu", args.cpu), ("--sim-cpu", args.sim_cpu)):
        if cpu >= 0 and cpu not in usable:
            ap.error(f"{flag} {cpu}: not a CPU this process may use ({', '.join(map(str, usable))})")
    out_dir = args.out or tempfile.mkdtemp(prefix="bench-service-")
    os.makedirs(out_dir, exist_ok=True)
    with open(args.config) as fh:
        cfg = yaml.safe_load(fh)
    svc = cfg.setdefault("service", {})
    wd = svc.setdefault("watchdog", {})
    wd.update({"stale_timeout": 0.2, "lost_time": 0.9})
    # the virtual drivers' command watchdogs too: a stall of this VM must not end the drive's RUNNING state,
    # or the rest of the run would time a cycle without the strategy
    drv = cfg.setdefault("drivers", {})
    for node in ("motor", "clutch"):
        drv.setdefault(node, {})["watchdog_timeout"] = 1.0
    cfg_file = os.path.join(out_dir, "config.yaml")
    scn_file = os.path.join(out_dir, "scenario.yaml")
    with open(cfg_file, "w") as fh:
        yaml.safe_dump(cfg, fh)
    with open(scn_file, "w") as fh:
        yaml.safe_dump(SCENARIO, fh)
    print(machine_caveat())
    fifo_modes = {"both": (True, False), "on": (True,), "off": (False,)}[args.fifo]
    results = []
    for strategy in [s.strip() for s in args.strategies.split(",") if s.strip()]:
        for fifo in fifo_modes:
            print(f"running {strategy} {'SCHED_FIFO' if fifo else 'SCHED_OTHER'} for {args.seconds:g} s ...",
                  flush=True)
            results.append(run_one(args, cfg_file, scn_file, strategy, fifo, out_dir))
    print()
    print(f"{'strategy':15s} {'scheduling':20s} {'cycles':>7s} {'overruns':>8s}   lateness med/p99/max us    "
          f"read med/p99/max us       update med/p99/max us     write med/p99/max us      r+u+w med/p99/max us")
    for r in results:
        print(f"{r['strategy']:15s} {r['sched']:20s} {r['cycles']:7d} {r['overruns']:8d}   {us(r['late'])}   "
              f"{us(r['read'])}   {us(r['update'])}   {us(r['write'])}   {us(r['rw'])}")
    for r in results:
        extra = f"; solver status {r['status']}" if r["strategy"] == "predictive" else ""
        faults = f"; FAULT codes latched {r['faults']}" if r["faults"] else ""
        print(f"{r['strategy']} {r['sched']}: {r['cycles_running']} cycles RUNNING, update while running "
              f"{us(r['update_running'])} us, r+u+w while running {us(r['rw_running'])} us{extra}{faults}"
              + (f"; service: {r['service_messages']}" if r["service_messages"] else ""))
    with open(os.path.join(out_dir, "results.json"), "w") as fh:
        json.dump({"machine": machine_caveat(), "results": results}, fh, indent=2)
    print(f"\ntelemetry and results.json in {out_dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
