"""Restart soak: `hil run` killed with SIGKILL and started again, 20 times, against one `firmware-sim` that
stays up (a controller PC that crashes or reboots while the drives keep running), on the wall clock and in
lockstep.

    python benchmarks/bench_restart.py [--cycles 20] [--run 1.0] [--modes wall,lockstep] [--quick] [--out DIR]

Each cycle starts `hil run --speed 20 --telemetry DIR/<mode>/telemetry.csv` against the simulator's
python-can-remote bridge, waits for "drivers enabled" (RUNNING and the motor driver ENABLED: the restarted
controller resynchronised the drives' E2E counters and, on the wall clock, reset the CMD_TIMEOUT its absence
latched), lets it drive `--run` seconds, then kills it with SIGKILL. Printed per mode: how many restarts
reached RUNNING (goal: every one), the time from the process start to RUNNING (median, max), the faults the
controller logged, firmware-sim's resident memory after each cycle (goal: flat within 5 MB, the spread after
the first cycle), its bridge's lines of dropped clients, and the recordings: one telemetry file per start
(telemetry.csv, telemetry.1.csv, ...: never overwritten), each with its header and rows.

Machine caveat: start times include Python's imports and the strategy's build (shared 2-core VM: 1-3 s);
figures taken while other work runs are noisy.
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from hil.bench.firmware_process import start_firmware_sim  # noqa: E402
from hil.protocol.recording import numbered  # noqa: E402

CONFIG = os.path.join(ROOT, "configs", "paper-viscous.yaml")
ENABLED = "drivers enabled at t ="


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def one_life(url: str, mode: str, telemetry: str, run_s: float, limit: float) -> dict:
    """Start hil run, wait for ENABLED, let it drive run_s, SIGKILL it; what it logged."""
    cmd = [sys.executable, "-m", "hil.cli", "run", "--config", CONFIG, "--speed", "20", "--interface", "remote",
           "--channel", url, "--clock", mode, "--telemetry", telemetry]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    lines: list[str] = []
    enabled = threading.Event()

    def read() -> None:
        for line in proc.stderr:
            lines.append(line.rstrip())
            if ENABLED in line:
                enabled.set()

    th = threading.Thread(target=read, daemon=True)
    th.start()
    ok = enabled.wait(limit)
    t_run = time.monotonic() - t0 if ok else float("nan")
    if ok:
        time.sleep(run_s)
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    th.join(2)
    faults = [ln.split("hil: ", 1)[-1] for ln in lines if "-> FAULT" in ln]
    return {"running": ok, "t_running": t_run, "faults": faults, "exit": proc.returncode,
            "tail": lines[-3:] if not ok else []}


def csv_rows(path: str) -> tuple[bool, int]:
    with open(path, encoding="utf-8") as fh:
        header = fh.readline()
        return header.startswith("t,"), sum(1 for _ in fh)


def soak(mode: str, cycles: int, run_s: float, out: str) -> dict:
    os.makedirs(out, exist_ok=True)
    clock = "realtime" if mode == "wall" else "lockstep"
    sim = start_firmware_sim(CONFIG, "--serve-remote", "0", "--clock", clock, "--forever", "-q", cwd=ROOT)
    pid = sim.proc.pid
    telemetry = os.path.join(out, "telemetry.csv")
    lives, rss = [], []
    try:
        for k in range(cycles):
            life = one_life(sim.url, mode, telemetry, run_s, limit=60.0)
            lives.append(life)
            time.sleep(0.2)
            rss.append(rss_mb(pid))
            status = "RUNNING" if life["running"] else "NOT RUNNING"
            print(f"  {mode} {k + 1:2d}/{cycles}: {status} after {life['t_running']:.2f} s, firmware-sim RSS "
                  f"{rss[-1]:.1f} MB" + (f", faults {life['faults']}" if life["faults"] else "")
                  + (f", last lines {life['tail']}" if life["tail"] else ""), flush=True)
        time.sleep(1.5)  # the bridge notices the last killed client
    finally:
        out_s, err_s = sim.stop()
    # the bridge's own lines (dropped / disconnected clients) are on firmware-sim's stderr (-q: warnings)
    dropped = sum(1 for ln in err_s.splitlines() if "dropped" in ln)
    files = [numbered(telemetry, k) for k in range(cycles)]
    recorded = []
    for f in files:
        if os.path.isfile(f):
            good_header, rows = csv_rows(str(f))
            recorded.append((str(f), good_header, rows))
    return {"lives": lives, "rss": rss, "recorded": recorded, "dropped_lines": dropped, "sim_exit": sim.proc.returncode}


def report(mode: str, res: dict, cycles: int) -> list[str]:
    lives = res["lives"]
    ok = [x for x in lives if x["running"]]
    times = [x["t_running"] for x in ok]
    rss = res["rss"]
    spread = (max(rss[1:]) - min(rss[1:])) if len(rss) > 2 else float("nan")
    faults = [f for x in lives for f in x["faults"]]
    rec = res["recorded"]
    out = [f"{mode}: {len(ok)}/{cycles} restarts reached RUNNING (drivers ENABLED)"
           + (f"; time to RUNNING median {statistics.median(times):.2f} s, max {max(times):.2f} s" if times else ""),
           f"  firmware-sim RSS: after cycle 1 {rss[0]:.1f} MB, last {rss[-1]:.1f} MB, spread over cycles 2..{cycles} "
           f"{spread:.1f} MB (goal <= 5 MB), growth first->last {rss[-1] - rss[0]:+.1f} MB",
           f"  controller faults logged: {len(faults)}" + (f" ({faults[:3]})" if faults else ""),
           f"  recordings: {len(rec)}/{cycles} telemetry files (one per start, none overwritten), "
           f"{sum(1 for r in rec if r[1])} with their header, rows per file min {min((r[2] for r in rec), default=0)} "
           f"max {max((r[2] for r in rec), default=0)}",
           f"  firmware-sim: {res['dropped_lines']} bridge lines of dropped clients; exit {res['sim_exit']} (SIGTERM "
           "at the end: 0 = clean)"]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=20)
    ap.add_argument("--run", type=float, default=1.0, help="seconds each life drives before SIGKILL")
    ap.add_argument("--modes", default="wall,lockstep")
    ap.add_argument("--quick", action="store_true", help="3 cycles per mode")
    ap.add_argument("--out", help="folder for the recordings (default: a temporary one)")
    args = ap.parse_args()
    cycles = 3 if args.quick else args.cycles
    out = args.out or tempfile.mkdtemp(prefix="bench-restart-")
    print(f"bench_restart: {cycles} SIGKILL/restart cycles per mode, {args.run:g} s driving each, recordings in "
          f"{out}; {platform.python_implementation()} {platform.python_version()}, {os.cpu_count()} CPUs, load "
          f"{os.getloadavg()[0]:.1f}", flush=True)
    lines, worst = [], 0
    for mode in args.modes.split(","):
        res = soak(mode, cycles, args.run, os.path.join(out, mode))
        lines += report(mode, res, cycles)
        if sum(x["running"] for x in res["lives"]) < cycles or len(res["recorded"]) < cycles:
            worst = 1
    print("\n".join(lines))
    print("machine caveat: start times include imports and the strategy's build; a loaded shared VM is noisy")
    return worst


if __name__ == "__main__":
    raise SystemExit(main())
