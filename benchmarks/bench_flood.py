"""A junk-frame flood against firmware-sim's bridge while a lockstep `hil run` drives (issue 13 item 6).

    python benchmarks/bench_flood.py [--flooders 2] [--flood 5] [--quick]

firmware-sim (lockstep, --serve-remote) and `hil run --clock lockstep --speed 20` run; after 4 s, each
flooder (its own process, a python-can-remote client that also reads what it is sent) sends junk frames
(id 0x7F0, not in the DBC) as fast as it can for --flood seconds, then stays connected (what it sent is
drained, not dropped with its connection). A listener client counts the time
master's Syncs per second (the lockstep rate: before, during and after the flood) and the junk frames that
reach the channel, with the time the last one arrived. Printed: the flooders' rate, how many frames the
bridge let through (its share rule: what the bus carries per second of the bus's own, simulated, time),
the lockstep rate before / during / after, the backlog drain (last junk frame after the flood's end, goal
under 1 s), firmware-sim's resident memory before and after (goal: bounded), and hil run's end state.
Machine caveat: all processes share this machine's cores; the flood's rate and the lockstep rate depend on
them and on other load.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import textwrap
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import can  # noqa: E402

from hil.bench.firmware_process import start_firmware_sim  # noqa: E402

CONFIG = os.path.join(ROOT, "configs", "paper-viscous.yaml")
JUNK = 0x7F0
SYNC = 0x080

FLOODER = textwrap.dedent("""
    import sys, threading, time, can
    bus = can.Bus(interface="remote", channel=sys.argv[1])
    def drain():
        while True:
            try:
                bus.recv(1)
            except Exception:
                return
    threading.Thread(target=drain, daemon=True).start()
    msg = can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False)
    n, t0, dur = 0, time.time(), float(sys.argv[2])
    while time.time() - t0 < dur:
        bus.send(msg)
        n += 1
    print(n, time.time(), flush=True)
    time.sleep(3600)  # stays connected: what it sent is drained, not dropped with the connection
""")


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flooders", type=int, default=2)
    ap.add_argument("--flood", type=float, default=5.0, help="seconds of flood")
    ap.add_argument("--nice", type=int, default=0, help="the flooders' nice value (19: they take only idle CPU, as a "
                                                        "flood from another machine would; 0: they compete)")
    ap.add_argument("--quick", action="store_true", help="one flooder, 2 s")
    args = ap.parse_args()
    flooders, flood = (1, 2.0) if args.quick else (args.flooders, args.flood)
    sim = start_firmware_sim(CONFIG, "--serve-remote", "0", "--clock", "lockstep", "--forever", "-q", cwd=ROOT)
    syncs: list[float] = []
    junk: list[float] = []
    listener = can.Bus(interface="remote", channel=sim.url)
    stop = threading.Event()

    def listen() -> None:
        while not stop.is_set():
            try:
                m = listener.recv(0.2)
            except Exception:
                return
            if m is None:
                continue
            if m.arbitration_id == SYNC:
                syncs.append(time.time())
            elif m.arbitration_id == JUNK:
                junk.append(time.time())

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    run = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", "--config", CONFIG, "--speed", "20", "--clock",
                            "lockstep", "--interface", "remote", "--channel", sim.url, "-q"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        time.sleep(4.0)
        rss0 = rss_mb(sim.proc.pid)
        t_start = time.time()
        procs = [subprocess.Popen(["nice", "-n", str(args.nice), sys.executable, "-c", FLOODER, sim.url, str(flood)],
                                  stdout=subprocess.PIPE,
                                  text=True) for _ in range(flooders)]
        results = [p.stdout.readline().split() for p in procs]
        sent = sum(int(r[0]) for r in results)
        t_end = max(float(r[1]) for r in results)
        time.sleep(3.0)
        rss1 = rss_mb(sim.proc.pid)
        for p in procs:
            p.kill()
            p.wait(10)
    finally:
        run.terminate()
        out, err = run.communicate(timeout=30)
        stop.set()
        th.join(2)
        listener.shutdown()
        sim.stop()

    def rate(t0: float, t1: float) -> float:
        return sum(1 for t in syncs if t0 <= t < t1) / max(t1 - t0, 1e-9)

    passed = sum(1 for t in junk if t >= t_start)
    drain = (max(junk) - t_end) if junk else float("nan")
    summary = next((ln for ln in out.splitlines() if ln.startswith("lockstep:")), out.strip()[-200:])
    print(f"bench_flood: {flooders} flooders x {flood:g} s (nice {args.nice}); {platform.python_implementation()} "
          f"{platform.python_version()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    print(f"  flood: {sent} junk frames sent, {sent / flood:.0f} frames/s in all; {passed} reached the channel "
          f"({100 * passed / max(sent, 1):.1f} %: each client's share of what the bus carries per simulated second)")
    print(f"  lockstep rate (Syncs/s): before {rate(t_start - 3, t_start):.0f}, during {rate(t_start, t_end):.0f}, "
          f"after {rate(t_end + 1, t_end + 3):.0f}")
    print(f"  backlog: the last junk frame arrived {drain:+.2f} s after the flood's end (goal < 1 s)")
    print(f"  firmware-sim RSS: {rss0:.1f} MB before, {rss1:.1f} MB after ({rss1 - rss0:+.1f} MB)")
    print(f"  hil run: {summary}")
    print("machine caveat: all processes share this machine's cores; rates depend on them and on other load")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
