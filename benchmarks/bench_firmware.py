"""Benchmark of the virtual hardware (firmware_sim).

    python benchmarks/bench_firmware.py [--seconds 5] [--runs 3] [--latency-cycles 3000] [--no-latency]

1. Lockstep speed at 1 kHz, in simulated seconds per wall second (goal >= 20x), per motor/clutch pair:
   * core:      the hardware alone (drivers, encoders, plant, feedback encoded with E2E), no bus:
                DriveCmd frames fed with ``receive``.
   * virtual:   all frames on an in-process python-can ``virtual`` bus, the hardware alternating with a
                scripted responder that drains its queue and answers every Sync with a DriveCmd (encoded
                by the project's codec): the whole loop's speed, and the hardware's share of it.
   * virtual+fast: the same, the hardware's end of the channel a ``FastVirtualBus`` (Message
                constructor instead of deepcopy per receiver; the responder keeps the stock bus).
2. Command-to-feedback latency across processes: ``firmware-sim --serve-remote 0 --clock lockstep`` in
   its own process, this process a python-can-remote client; latency = from sending the DriveCmd that
   answers Sync k to receiving MotorFb of cycle k+1 (the feedback of the step that used it), median,
   p99, max. For scale, the bare transport: a frame echoed by a process that hosts the same bridge.

Figures from a shared, noisy 2-core VM (other jobs run beside it): compare the rows of one run rather
than absolute numbers across machines.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

import can  # noqa: E402

from hil.config import load_config  # noqa: E402
from hil.bench.firmware_process import start_firmware_sim  # noqa: E402
from hil.protocol.codec import get_codec  # noqa: E402
from hil.protocol.messages import ClutchMode, DriveCmd, DriverRequest, MotorMode, StateRequest, Sync  # noqa: E402

from firmware_sim.hardware import VirtualHardware  # noqa: E402
from firmware_sim.transport import FastVirtualBus  # noqa: E402

PAIRS = ("paper-viscous", "mr-servo", "friction-plate")


def _config(name):
    return load_config(os.path.join(ROOT, "configs", f"{name}.yaml"))


def bench_core(cfg, cycles: int) -> float:
    """Wall seconds of `cycles` lockstep periods of the hardware alone."""
    ctl = get_codec().endpoint("Controller")
    hw = VirtualHardware(cfg, None)
    hw.start()
    hw.receive(ctl.encode(StateRequest(DriverRequest.READY, DriverRequest.READY)))
    hw.receive(ctl.encode(StateRequest(DriverRequest.ENABLE, DriverRequest.ENABLE)))
    frames = [ctl.encode(DriveCmd(MotorMode.TORQUE, ClutchMode.CURRENT, 0.8 + 0.2 * np.sin(k / 100), 1.0))
              for k in range(cycles)]
    t0 = time.perf_counter()
    for m in frames:
        hw.receive(m)
        hw.advance()
    return time.perf_counter() - t0


def bench_virtual(cfg, cycles: int, fast: bool) -> tuple[float, float]:
    """(wall s of the whole loop, wall s inside the hardware's poll+advance) on a virtual bus."""
    ch = f"bench-fw-{os.getpid()}-{int(fast)}-{time.perf_counter_ns()}"
    hw_bus = FastVirtualBus(channel=ch) if fast else can.Bus(interface="virtual", channel=ch)
    c_bus = can.Bus(interface="virtual", channel=ch)
    ctl = get_codec().endpoint("Controller")
    sync_id = get_codec().spec("Sync").frame_id
    try:
        hw = VirtualHardware(cfg, hw_bus)
        clock = time.perf_counter
        t0 = clock()
        in_hw = 0.0
        hw.start()
        c_bus.send(ctl.encode(StateRequest(DriverRequest.READY, DriverRequest.READY)))
        c_bus.send(ctl.encode(StateRequest(DriverRequest.ENABLE, DriverRequest.ENABLE)))
        recv, send, encode, check = c_bus.recv, c_bus.send, ctl.encode, ctl.check
        for k in range(cycles):
            # the responder: read this cycle's frames (E2E-checked), answer the Sync
            while (m := recv(0)) is not None:
                p = check(m)
                if m.arbitration_id == sync_id and isinstance(p, Sync):
                    send(encode(DriveCmd(MotorMode.TORQUE, ClutchMode.CURRENT, 0.8 + 0.2 * np.sin(k / 100), 1.0)))
            h0 = clock()
            hw.poll()
            hw.advance()
            in_hw += clock() - h0
        return clock() - t0, in_hw
    finally:
        hw_bus.shutdown()
        c_bus.shutdown()


def lockstep_speed(seconds: float, runs: int) -> None:
    cycles = int(seconds * 1000)
    print(f"\n1. lockstep at 1 kHz, {seconds:g} s simulated per run, median of {runs} runs "
          "(simulated s per wall s; 'hw' = the hardware's own poll+advance)")
    print(f"{'pair':<16}{'core':>9}{'virtual':>10}{'(hw)':>8}{'us/cyc':>8}{'virtual+fast':>14}{'(hw)':>8}{'us/cyc':>8}")
    for name in PAIRS:
        cfg = _config(name)
        bench_core(cfg, 200)  # warm-up: kernels compiled and cached
        core = statistics.median(cycles * 1e-3 / bench_core(cfg, cycles) for _ in range(runs))
        row = [f"{name:<16}{core:>8.1f}x"]
        for fast in (False, True):
            res = [bench_virtual(cfg, cycles, fast) for _ in range(runs)]
            wall = statistics.median(r[0] for r in res)
            hw = statistics.median(r[1] for r in res)
            row.append(f"{cycles * 1e-3 / wall:>9.1f}x{cycles * 1e-3 / hw:>7.1f}x{wall / cycles * 1e6:>8.0f}"
                       + (" " * 4 if fast else ""))
        print("".join(row))


# --- cross-process latency ---------------------------------------------------------------------------

ECHO = r"""
import sys, can
from hil.protocol.bridge import RemoteBridge
bridge = RemoteBridge(channel="echo")
bus = can.Bus(interface="virtual", channel="echo")
print(bridge.url, flush=True)
while True:
    m = bus.recv(1.0)
    if m is not None:
        if m.arbitration_id == 0x7FF:
            break
        bus.send(can.Message(arbitration_id=m.arbitration_id + 1, data=m.data, is_extended_id=False))
bridge.close()
"""


def _percentiles(xs: list[float]) -> str:
    a = np.array(xs) * 1e6
    return f"median {np.median(a):6.0f} us   p99 {np.percentile(a, 99):6.0f} us   max {a.max():7.0f} us  (n={len(a)})"


def latency(n: int) -> None:
    print(f"\n2. command-to-feedback latency across processes (python-can-remote on 127.0.0.1), {n} cycles")
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    sim = start_firmware_sim(os.path.join(ROOT, "configs", "paper-viscous.yaml"), "--serve-remote", "0",
                             "--clock", "lockstep", "--quiet", env=env, cwd=ROOT)
    bus = can.Bus(interface="remote", channel=sim.url)
    ctl = get_codec().endpoint("Controller")
    sync_id, fb_id = get_codec().spec("Sync").frame_id, get_codec().spec("MotorFb").frame_id
    lat, t_cmd, syncs = [], None, 0
    try:
        while syncs < n + 50:
            m = bus.recv(5.0)
            if m is None:
                raise RuntimeError("firmware-sim stopped answering")
            now = time.perf_counter()
            if m.arbitration_id == fb_id and t_cmd is not None:
                if syncs > 50:  # after the warm-up
                    lat.append(now - t_cmd)
                t_cmd = None
            elif m.arbitration_id == sync_id:
                ctl.check(m)
                if syncs == 0:
                    bus.send(ctl.encode(StateRequest(DriverRequest.READY, DriverRequest.READY)))
                    bus.send(ctl.encode(StateRequest(DriverRequest.ENABLE, DriverRequest.ENABLE)))
                bus.send(ctl.encode(DriveCmd(MotorMode.TORQUE, ClutchMode.CURRENT, 0.5, 0.5)))
                t_cmd = time.perf_counter()
                syncs += 1
    finally:
        bus.shutdown()
        sim.stop(timeout=10)
    print(f"  DriveCmd -> MotorFb of the step that used it:  {_percentiles(lat)}")

    echo = subprocess.Popen([sys.executable, "-c", ECHO], stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    url = echo.stdout.readline().strip()
    bus = can.Bus(interface="remote", channel=url)
    rtt = []
    try:
        for k in range(n // 2 + 50):
            t0 = time.perf_counter()
            bus.send(can.Message(arbitration_id=0x100, data=bytes(6), is_extended_id=False))
            m = bus.recv(5.0)
            if m is None:
                raise RuntimeError("echo process stopped answering")
            if k >= 50:
                rtt.append(time.perf_counter() - t0)
        bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
    finally:
        bus.shutdown()
        echo.wait(timeout=10)
    print(f"  bare transport round trip (echo process):      {_percentiles(rtt)}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per lockstep run")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--latency-cycles", type=int, default=3000)
    ap.add_argument("--no-latency", action="store_true")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, "
          f"python-can {can.__version__}; shared VM, figures are noisy: compare within one run")
    lockstep_speed(args.seconds, args.runs)
    if not args.no_latency:
        latency(args.latency_cycles)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
