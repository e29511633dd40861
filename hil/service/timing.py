"""Cycle timing statistics: read / update / write execution time and wake-up lateness per cycle.

Samples go into preallocated arrays (no allocation in the loop); summaries (median, p99, max) are
computed outside the hot path, for the periodic log line, the telemetry and the exit report.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PHASES = ("read", "update", "write", "late")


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
        self.data = np.zeros((len(PHASES), capacity))
        self._rows = tuple(memoryview(r) for r in self.data)  # each phase's row, written per cycle (no numpy call)
        self.count = 0  # total cycles recorded (the arrays keep the last `capacity`)

    def record(self, read: float, update: float, write: float, late: float) -> None:
        k = self.count % self.capacity
        r0, r1, r2, r3 = self._rows
        r0[k] = read
        r1[k] = update
        r2[k] = write
        r3[k] = late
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
