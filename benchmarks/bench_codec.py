"""Codec time per control cycle: every command encoded + every feedback frame checked and decoded.

    python benchmarks/bench_codec.py [--cycles 20000] [--repeat 3]

Three views of one cycle, each timed per cycle with perf_counter_ns (gc disabled while timing):

  controller 1 kHz : encode DriveCmd; check Sync, MotorFb, EncoderFb (the frames of every cycle)
  controller worst : + ClutchFb, SupervisorRef checked and CtrlHeartbeat, StateRequest encoded
                     (the cycle in which every 10 ms / 100 ms frame falls due at once)
  drivers 1 kHz    : the virtual hardware: encode Sync, MotorFb, EncoderFb; check DriveCmd

The frames checked are made beforehand by the opposite side (valid counters and CRCs, values that
change every cycle), so the check path runs in full: length, CRC, counter, ranges, typed payload.
Goal (issue 4): controller 1 kHz median <= 30 us. No timed test in the suite uses these numbers.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import platform
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hil.protocol.codec import get_codec  # noqa: E402
from hil.protocol.messages import (  # noqa: E402
    ClutchFault, ClutchFb, ClutchMode, ControllerFault, ControllerState, CtrlHeartbeat, DriveCmd, DriverRequest,
    DriverState, EncoderFb, EncoderStatus, MotorFault, MotorFb, MotorMode, StateRequest, SupervisorRef,
    SupervisorRequest, Sync,
)


def feedback(k: int) -> list:
    t = k * 1e-3
    return [
        Sync(k % (1 << 20)),
        MotorFb(DriverState.ENABLED, 300.0 * math.sin(t), 5.0 * math.cos(t), MotorFault.NONE),
        EncoderFb(EncoderStatus.OK, 200.0 * math.cos(t), 250.0 * math.sin(t)),
    ]


def slow_feedback(k: int) -> list:
    return [ClutchFb(DriverState.ENABLED, 1.5 + math.sin(k * 1e-3), ClutchFault.NONE),
            SupervisorRef(SupervisorRequest.RUN, 100.0 * math.sin(k * 1e-3))]


def command(k: int) -> DriveCmd:
    return DriveCmd(MotorMode.TORQUE, ClutchMode.CURRENT, 6.0 * math.sin(k * 1e-3), 1.5 + math.cos(k * 1e-3))


def timed(cycles: int, step) -> list[float]:
    out = []
    clock = time.perf_counter_ns
    gc.collect()
    gc.disable()
    try:
        for k in range(cycles):
            t0 = clock()
            step(k)
            out.append((clock() - t0) / 1000.0)
    finally:
        gc.enable()
    return out


def run(cycles: int) -> dict[str, list[float]]:
    codec = get_codec()
    results = {}

    # controller, 1 kHz cycle
    plant = codec.sender("TimeMaster", "MotorDriver", "Encoder", "ClutchDriver", "Supervisor")
    frames = [[plant.encode(p) for p in feedback(k)] for k in range(cycles)]
    ctrl = codec.endpoint("Controller")
    cmds = [command(k) for k in range(cycles)]
    enc, chk = ctrl.encode, ctrl.check

    def controller(k: int) -> None:
        for f in frames[k]:
            if chk(f) is None:
                raise SystemExit(f"bad frame in the benchmark: {ctrl.receiver.last_failure}")
        enc(cmds[k])

    results["controller 1 kHz"] = timed(cycles, controller)

    # controller, worst cycle
    frames = [[plant.encode(p) for p in feedback(k) + slow_feedback(k)] for k in range(cycles)]
    ctrl = codec.endpoint("Controller")
    enc, chk = ctrl.encode, ctrl.check
    hb = CtrlHeartbeat(ControllerState.RUNNING, ControllerFault.NONE)
    req = StateRequest(DriverRequest.ENABLE, DriverRequest.ENABLE)

    def controller_worst(k: int) -> None:
        for f in frames[k]:
            if chk(f) is None:
                raise SystemExit(f"bad frame in the benchmark: {ctrl.receiver.last_failure}")
        enc(cmds[k])
        enc(hb)
        enc(req)

    results["controller worst"] = timed(cycles, controller_worst)

    # drivers, 1 kHz cycle
    ctrl_tx = codec.sender("Controller")
    cmd_frames = [ctrl_tx.encode(c) for c in cmds]
    drivers = codec.endpoint("TimeMaster", "MotorDriver", "Encoder", "ClutchDriver")
    fbs = [feedback(k) for k in range(cycles)]
    denc, dchk = drivers.encode, drivers.check

    def driver(k: int) -> None:
        if dchk(cmd_frames[k]) is None:
            raise SystemExit(f"bad frame in the benchmark: {drivers.receiver.last_failure}")
        for p in fbs[k]:
            denc(p)

    results["drivers 1 kHz"] = timed(cycles, driver)
    return results


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=3, help="runs; the figures are of the best run's median")
    args = ap.parse_args()
    runs = [run(args.cycles) for _ in range(args.repeat)]
    print(f"codec time per control cycle, {args.cycles} cycles x {args.repeat} runs (us)")
    print(f"{'view':18s} {'median':>8s} {'p99':>8s} {'max':>8s} {'mean':>8s}   (run with the lowest median)")
    for view in runs[0]:
        best = min((r[view] for r in runs), key=statistics.median)
        q = statistics.quantiles(best, n=100)
        print(f"{view:18s} {statistics.median(best):8.1f} {q[98]:8.1f} {max(best):8.1f} {statistics.fmean(best):8.1f}")
    print()
    print(f"machine: {platform.python_implementation()} {platform.python_version()}, {platform.machine()}, "
          f"{os.cpu_count()} CPUs, {platform.platform()}")
    print("caveat: one process on a possibly shared VM, no CPU isolation or real-time priority; absolute")
    print("times vary between runs and machines by tens of percent, the max by much more (preemption).")
    print("Compare views within one run. Goal: controller 1 kHz median <= 30 us.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
