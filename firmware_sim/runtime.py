"""Loops that run a VirtualHardware on its bus: lockstep against a controller in another process or
thread, and real time on the wall clock. Both stop at the next cycle once a StopFlag is set (by the
SIGINT/SIGTERM handlers of ``install_signal_handlers``, or by the caller).

* ``run_lockstep``: the hardware is the time master. After each Sync it waits (blocking recv, waking
  every 50 ms to look at the stop flag) until the controller's DriveCmd for that cycle has arrived, then
  steps. The controller should send its other frames (StateRequest, heartbeat) before the DriveCmd: the
  DriveCmd closes its answer. ``command_timeout`` > 0: step without a DriveCmd after that many wall
  seconds (the drivers' watchdogs then see the gap in simulated time); 0: wait forever.
* ``run_realtime``: one period per control period of wall time, absolute deadlines
  (``time.sleep`` to the deadline, timer slack 1 ns where prctl exists), frames at their DBC cycle
  times, no Sync unless asked (in real time the controller is the time master). A late wake-up is not a
  fault of the drives: the loop integrates the lost time in substeps of one period (physical time does
  not wait; ``VirtualHardware.catch_up``), hands the drivers the frames that queued meanwhile one
  DriveCmd per period (their command watchdogs judge the controller's silence, not this loop's), sends
  only the newest frames, and counts the wake-up (``late_wakeups``) and the periods (``overruns``). One
  catch-up integrates at most ``max_catch_up`` seconds (bounded work: about 10 us of CPU per period on this VM);
  beyond that the simulated time falls behind the wall clock by the excess (``lost``, one warning line
  each time): the drives and the plant pause for it, as a suspended machine would. A wake-up 20 ms or more
  late is one info line (the drives' feedback paused that long). What is alive when the loop starts is
  frozen out of the garbage collector (``gc.freeze``): a full collection would pause the drives.

For a single-process bench, skip these loops and alternate ``hw.poll()``/``hw.advance()`` with the
controller's cycle yourself.
"""

from __future__ import annotations

import gc
import logging
import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from firmware_sim.hardware import VirtualHardware
from hil.clock import StopFlag, set_timer_slack  # the service's loops share both

__all__ = ["RunStats", "StopFlag", "install_signal_handlers", "run_lockstep", "run_realtime", "set_timer_slack"]

log = logging.getLogger("firmware_sim")
WAKE = 0.05  # s: the longest a blocking receive waits before looking at the stop flag again
MAX_CATCH_UP = 1.0  # s of lost wall time one real-time catch-up integrates (beyond: the simulated time pauses)
LOG_LATE = 0.02  # s: a real-time wake-up this late is one log line (the drives' feedback paused that long)


def install_signal_handlers(stop: StopFlag) -> Callable[[], None]:
    """SIGINT and SIGTERM set ``stop`` (the loop ends at its next cycle); returns a function that puts
    the previous handlers back. Only from the main thread."""
    previous = {}

    def handler(signum: int, frame: Any) -> None:
        stop.set(signal.Signals(signum).name)

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, handler)

    def restore() -> None:
        for sig, h in previous.items():
            signal.signal(sig, h)

    return restore


@dataclass
class RunStats:
    mode: str
    cycles: int = 0  # periods stepped
    wall: float = 0.0  # s
    waited_out: int = 0  # lockstep: periods stepped without a DriveCmd (command_timeout)
    overruns: int = 0  # real time: periods stepped late without sending their frames
    late_wakeups: int = 0  # real time: wake-ups at least one period late (each one catch-up)
    lost: float = 0.0  # real time: s of wall time beyond max_catch_up, not simulated
    lateness: list[float] = field(default_factory=list, repr=False)  # real time: wake-up lateness, s

    def summary(self, period: float) -> str:
        speed = self.cycles * period / self.wall if self.wall > 0 else math.nan
        text = (f"{self.mode}: {self.cycles} cycles ({self.cycles * period:.3f} s simulated) in {self.wall:.3f} s "
                f"wall ({speed:.2f}x real time)")
        if self.mode == "lockstep":
            text += f", {self.waited_out} stepped without a command"
        else:
            late = sorted(self.lateness)
            if late:
                med = late[len(late) // 2]
                p99 = late[min(len(late) - 1, int(math.ceil(0.99 * len(late))) - 1)]
                text += f", lateness median {med * 1e6:.0f} us p99 {p99 * 1e6:.0f} us max {late[-1] * 1e6:.0f} us"
            text += f", {self.overruns} overruns in {self.late_wakeups} late wake-ups"
            if self.lost:
                text += f", {self.lost:.3f} s not simulated (beyond max_catch_up)"
        return text


def _done(hw: VirtualHardware, cycles: int | None, stop: StopFlag | None) -> bool:
    return bool(stop) or (cycles is not None and hw.cycle >= cycles)


def run_lockstep(hw: VirtualHardware, *, cycles: int | None = None, stop: StopFlag | None = None,
                 command_timeout: float | None = None) -> RunStats:
    """Lockstep against a controller elsewhere on the bus (another process or thread)."""
    if hw.bus is None:
        raise ValueError("run_lockstep needs a bus")
    timeout = hw.drivers.lockstep.command_timeout if command_timeout is None else command_timeout
    stats = RunStats("lockstep")
    bus = hw.bus
    hw.lockstep = True
    start = time.perf_counter()
    hw.start()
    while not _done(hw, cycles, stop):
        deadline = time.perf_counter() + timeout if timeout > 0 else math.inf
        while hw.commands_since_sync == 0 and not stop:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                stats.waited_out += 1
                break
            msg = bus.recv(min(remaining, WAKE))
            if msg is not None:
                hw.receive(msg)
        if stop:
            break
        hw.poll()
        hw.advance()
        stats.cycles += 1
    stats.wall = time.perf_counter() - start
    return stats


def run_realtime(hw: VirtualHardware, *, cycles: int | None = None, stop: StopFlag | None = None,
                 send_sync: bool = False, keep_lateness: bool = True,
                 max_catch_up: float = MAX_CATCH_UP) -> RunStats:
    """Real time: one plant period per control period of wall time (absolute deadlines, skip-ahead of
    the frames, catch-up of the physics in substeps, at most ``max_catch_up`` s at once)."""
    hw.lockstep = send_sync
    set_timer_slack(1)
    stats = RunStats("realtime")
    cap = max(0, int(max_catch_up / hw.period))  # periods one catch-up may integrate
    hw.start()
    # everything alive now out of the collector's reach: a full collection of the process (about 11 ms here, more
    # under load) would be a pause of the drives; what the loop allocates per period is no cycle and stays cheap
    gc.collect()
    gc.freeze()
    try:
        return _realtime_loop(hw, stats, cycles, stop, cap, max_catch_up, keep_lateness)
    finally:
        gc.unfreeze()


def _realtime_loop(hw: VirtualHardware, stats: RunStats, cycles: int | None, stop: StopFlag | None, cap: int,
                   max_catch_up: float, keep_lateness: bool) -> RunStats:
    period = hw.period
    clock = time.perf_counter
    t0 = start = clock()
    while not _done(hw, cycles, stop):
        deadline = t0 + (hw.cycle + 1) * period
        now = clock()
        if deadline > now:
            time.sleep(deadline - now)
            now = clock()
        if keep_lateness:
            stats.lateness.append(now - deadline)
        behind = int((now - t0) / period) - hw.cycle - 1  # periods of wall time missed before this one
        if behind > cap:
            skipped = behind - cap
            t0 += skipped * period  # the excess is not simulated: the simulated time falls behind the wall
            stats.lost += skipped * period
            log.warning("woke %.3f s late: %.3f s integrated, %.3f s not simulated (max_catch_up %g s)",
                        now - deadline, cap * period, skipped * period, max_catch_up)
            behind = cap
        if cycles is not None:
            behind = min(behind, cycles - hw.cycle - 1)  # not beyond the run's end
        if behind > 0:
            if behind * period >= LOG_LATE:
                log.info("woke %.1f ms late: %d periods integrated, their frames not sent", (now - deadline) * 1e3,
                         behind)
            stats.late_wakeups += 1
            stats.overruns += behind
            hw.catch_up(behind + 1)
        else:
            hw.poll()
            hw.advance()
        stats.cycles += behind + 1
    stats.wall = clock() - start
    return stats
