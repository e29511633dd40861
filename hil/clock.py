"""The wall clock of a fixed-rate loop, the real-time set-up of its process and the stop flag its loop
looks at: what the controller service's loops (``hil.service.loops``) and the virtual hardware's
(``firmware_sim.runtime``) share. The standard library only, at the ground floor, so that the virtual
hardware takes them without importing the controller service.

WallClock: the service is the time master. Absolute deadlines on CLOCK_MONOTONIC (time.sleep to a
deadline is clock_nanosleep(TIMER_ABSTIME) on CPython >= 3.11); a wake-up at least one period late is a
late wake-up (counted), counts ceil(late / period) overruns (ros2_control's count) and skips that many
deadlines ahead to the next future deadline instead of bursting to catch up. Whether a late wake-up is a
fault is the policy's (``hil.service.safety.time_and_bus``: only beyond ``watchdog.lost_time``).

Lockstep is not a clock here: the cycle runs once per Sync frame of the time master (see runtime).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import os
import time
from dataclasses import dataclass, field
from typing import Callable

log = logging.getLogger("hil.service")

PR_SET_TIMERSLACK = 29
MCL_CURRENT, MCL_FUTURE = 1, 2
POLL = 0.005  # s: the step of StopFlag.wait


@dataclass
class Tick:
    """One wake-up: the cycle index, its scheduled time (s since start), lateness (s), overruns so far, late
    wake-ups (at least one period late) so far; with the clock's deadline and time source, ``lag()``."""

    cycle: int
    t: float
    late: float
    overruns: int
    late_wakeups: int = 0
    deadline_ns: int = 0
    now: Callable[[], int] | None = field(default=None, repr=False, compare=False)

    def lag(self) -> float:
        """s behind this tick's deadline now: the wake-up's lateness and the time the cycle has run since (a
        process stopped mid-cycle, SIGSTOP or a suspended VM, shows here, not only at the next wake-up)."""
        if self.now is None:
            return self.late
        return max(self.late, (self.now() - self.deadline_ns) / 1e9)


class WallClock:
    """``spin``: seconds before each deadline spent polling the clock instead of sleeping (a busy-wait tail:
    the wake-up latency of the sleep is paid before the deadline; costs that fraction of a CPU)."""

    def __init__(self, period: float, now=time.monotonic_ns, sleep=time.sleep, spin: float = 0.0):
        self.period_ns = int(round(period * 1e9))
        self.spin_ns = max(0, min(int(round(spin * 1e9)), self.period_ns))
        self._now = now
        self._sleep = sleep
        self.cycle = 0
        self.overruns = 0
        self.late_wakeups = 0
        self._t0 = None

    def start(self) -> None:
        self._t0 = self._now()
        self.cycle = 0

    def wait(self) -> Tick:
        """Sleep until the next deadline; return the tick (with its lateness)."""
        deadline = self._t0 + self.cycle * self.period_ns
        now = self._now()
        if deadline > now:
            wake = deadline - self.spin_ns
            if wake > now:
                self._sleep((wake - now) / 1e9)
                now = self._now()
            while now < deadline:  # the busy-wait tail (spin_ns > 0); sleep alone returns at/after it
                now = self._now()
        late = now - deadline
        tick = Tick(self.cycle, self.cycle * self.period_ns / 1e9, late / 1e9, self.overruns, self.late_wakeups,
                    deadline, self._now)
        if late >= self.period_ns:
            # ros2_control's count: ceil(late / period) overruns, and that many deadlines skipped
            missed = -(-late // self.period_ns)
            self.overruns += missed
            self.late_wakeups += 1
            self.cycle += missed  # skip ahead: the missed deadlines are not run in a burst
            tick.overruns = self.overruns
            tick.late_wakeups = self.late_wakeups
        self.cycle += 1
        return tick


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def set_timer_slack(ns: int = 1) -> str:
    """prctl(PR_SET_TIMERSLACK, ns) for the calling thread (Linux: sleeps to a deadline wake within ns, not
    the default 50 us); "" when applied, else one line saying why not (never raises)."""
    try:
        if _libc().prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) != 0:
            return f"timer slack {ns} ns: prctl failed (errno {ctypes.get_errno()})"
    except (OSError, AttributeError) as exc:
        return f"timer slack: {exc}"
    return ""


def setup_realtime(priority: int = 0, cpu: int = -1, lock_memory: bool = False, timer_slack_ns: int = 1) -> list[str]:
    """Apply what the process may: returns one line per setting that could not be applied (never raises:
    the service still runs, with a warning, as an unprivileged user)."""
    problems = []
    slack = set_timer_slack(timer_slack_ns)
    if slack:
        problems.append(slack)
    if cpu >= 0:
        try:
            os.sched_setaffinity(0, {cpu})
        except (OSError, ValueError, OverflowError) as exc:
            problems.append(f"realtime.cpu = {cpu}: {exc}")
    if lock_memory:
        try:
            if _libc().mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
                problems.append(f"realtime.lock_memory: mlockall failed (errno {ctypes.get_errno()}): "
                                "needs CAP_IPC_LOCK or LimitMEMLOCK=infinity")
        except (OSError, AttributeError) as exc:
            problems.append(f"realtime.lock_memory: {exc}")
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as exc:
            problems.append(f"realtime.priority = {priority}: SCHED_FIFO refused ({exc}): needs CAP_SYS_NICE "
                            "or LimitRTPRIO")
    return problems


class GcPause:
    """gc frozen and disabled inside the loop (no collector pauses mid-cycle); restored on exit."""

    def __enter__(self):
        gc.collect()
        gc.freeze()
        self._was = gc.isenabled()
        gc.disable()
        return self

    def __exit__(self, *exc):
        if self._was:
            gc.enable()
        gc.unfreeze()
        return False


class StopFlag:
    """Set once (by a signal handler, another thread or the caller), with the reason; ``bool(flag)``
    tells whether it is set. Setting takes no lock (two plain assignments under the GIL), so a signal
    handler may set it while the flag is being waited on."""

    def __init__(self) -> None:
        self.reason = ""
        self._set = False

    def set(self, reason: str = "stop requested") -> None:
        if not self._set:
            self.reason = reason
            self._set = True

    def __bool__(self) -> bool:
        return self._set

    def wait(self, timeout: float) -> bool:
        """Sleep until the flag is set or ``timeout`` s have passed (looking every POLL s); whether set."""
        end = time.monotonic() + timeout
        while not self._set:
            left = end - time.monotonic()
            if left <= 0:
                break
            time.sleep(min(left, POLL))
        return self._set


def exact_time_divisor(period: float) -> tuple[int, int]:
    """(R, end): for 0 <= cycle < end, ``cycle / R`` is ``round(cycle * period, 12)`` bit for bit, without
    round()'s decimal conversion (about 2 300 machine instructions a call); (0, 0) when no R does.

    Why: with period the double nearest 1/R and R dividing 10**12, cycle / R is a decimal of at most 12
    fraction digits, and cycle * period lies within half an ulp of the product plus cycle * ulp(period) / 2 of
    it: under 3.5e-13 while the time is below 2048 s, less than the 5e-13 that round(x, 12) snaps to that
    decimal; round() then returns the double nearest it, which the correctly rounded division gives too."""
    if not period > 0.0:
        return 0, 0
    R = round(1.0 / period)
    if R < 1 or 1.0 / R != period or 10 ** 12 % R:
        return 0, 0
    return R, 2048 * R
