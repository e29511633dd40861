"""Cycle timing statistics: read / update / write execution time and wake-up lateness per cycle.

Samples go into preallocated arrays (no allocation in the loop); summaries (median, p99, max) are
computed outside the hot path, for the periodic log line, the telemetry and the exit report.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

PHASES = ("read", "update", "write", "late")
_STRIDE = 8 * len(PHASES)  # bytes of one cycle's samples


@dataclass(frozen=True)
class Summary:
    median: float
    p99: float
    max: float
    n: int

    def us(self) -> str:
        return f"median {self.median * 1e6:.1f} us, p99 {self.p99 * 1e6:.1f} us, max {self.max * 1e6:.1f} us"


class CycleTimes:
    def __init__(self, capacity: int = 1 << 16):
        self.capacity = capacity
        # a cycle's four samples side by side, written by one struct call (no numpy call); ``data`` is its
        # transposed view: a row per phase
        self._samples = np.zeros((capacity, len(PHASES)))
        self.data = self._samples.T
        self._put = struct.Struct(f"{len(PHASES)}d").pack_into
        self._buf = memoryview(self._samples).cast("B")
        self.count = 0  # total cycles recorded (the arrays keep the last `capacity`)

    def record(self, read: float, update: float, write: float, late: float) -> None:
        self._put(self._buf, (self.count % self.capacity) * _STRIDE, read, update, write, late)
        self.count += 1

    def _window(self, last: int | None) -> np.ndarray:
        n = min(self.count, self.capacity)
        if last is not None:
            n = min(n, last)
        if n == 0:
            return self.data[:, :0]
        end = self.count % self.capacity
        idx = (np.arange(end - n, end)) % self.capacity
        return self.data[:, idx]

    def summary(self, last: int | None = None) -> dict[str, Summary]:
        w = self._window(last)
        out = {}
        for k, name in enumerate(PHASES):
            v = w[k]
            if v.size == 0:
                out[name] = Summary(0.0, 0.0, 0.0, 0)
            else:
                out[name] = Summary(float(np.median(v)), float(np.percentile(v, 99)), float(v.max()), int(v.size))
        total = w[0] + w[1] + w[2]
        out["cycle"] = (Summary(float(np.median(total)), float(np.percentile(total, 99)), float(total.max()),
                                int(total.size)) if total.size else Summary(0.0, 0.0, 0.0, 0))
        return out

    def report(self, overruns: int, last: int | None = None, late_wakeups: int | None = None) -> str:
        s = self.summary(last)
        wakeups = f" in {late_wakeups} late wake-ups" if late_wakeups is not None else ""
        return "; ".join(f"{name} {s[name].us()}" for name in ("late", "read", "update", "write", "cycle")) + \
            f"; overruns {overruns}{wakeups}"


class RateWatch:
    """Whether the loop keeps its rate: the fraction of control periods skipped over tumbling windows of
    ``window`` periods (the wall clock's late wake-ups skip ahead; a lockstep time master's Syncs the service
    missed). A window whose fraction is above ``fraction`` is degraded: ``degraded`` holds the latest
    complete window's verdict (CtrlDiag.rate_degraded), the counts go into the run's summary, and ``close``
    says when a warning line may go out (at most once per ``log_every`` periods).

    Per cycle the service checks ``start <= cycle < next``; ``close`` runs once per window (and when the cycle
    numbers went back: a restarted time master, a new window without a verdict)."""

    def __init__(self, window: int, fraction: float, log_every: int):
        self.window = max(1, window)
        self.fraction = fraction
        self.log_every = max(1, log_every)
        self.start = 0  # the cycle number the present window began at
        self.next = -1  # the cycle number at which it closes (-1: none begun)
        self.degraded = False
        self.windows = 0  # complete windows judged
        self.degraded_windows = 0
        self.worst = 0.0  # the largest window fraction
        self.last = 0.0  # the latest window's fraction
        self.unreported = 0  # degraded windows since the last warning line
        self.periods = self.skipped = 0  # over the complete windows
        self._skipped0 = 0
        self._log_next = -1

    def close(self, cycle: int, skipped: int) -> bool:
        """At cycle number ``cycle`` with ``skipped`` periods skipped so far: the window closes (if one had
        begun) and the next begins; True when it was degraded and a warning line is due now."""
        due = False
        if 0 <= self.next <= cycle:
            periods = cycle - self.start
            n = max(0, skipped - self._skipped0)
            frac = n / periods
            self.windows += 1
            self.periods += periods
            self.skipped += n
            self.last = frac
            if frac > self.worst:
                self.worst = frac
            self.degraded = frac > self.fraction
            if self.degraded:
                self.degraded_windows += 1
                self.unreported += 1
                if cycle >= self._log_next:
                    due = True
                    self._log_next = cycle + self.log_every
        elif cycle < self.start:  # the cycle numbers went back (a restarted time master): no verdict, anew
            self._log_next = -1
        self.start, self._skipped0 = cycle, skipped
        self.next = cycle + self.window
        return due

    def reported(self) -> int:
        """The degraded windows since the previous line (the count starts again)."""
        n, self.unreported = self.unreported, 0
        return n

    def summary(self, period: float) -> str:
        """One line for the run's summary."""
        if not self.windows:
            return "rate: no complete window yet"
        return (f"rate: degraded (over {self.fraction * 100:g} % of the periods skipped) in {self.degraded_windows} "
                f"of {self.windows} windows of {self.window * period:g} s; worst window {self.worst * 100:.1f} % "
                f"skipped, all windows {self.skipped / self.periods * 100:.1f} %")
