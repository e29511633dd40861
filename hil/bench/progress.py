"""A plain-text progress bar on stderr (no dependency): redrawn in place on a terminal, one line per
10 % otherwise (CI logs stay short).

The time left weighs the steps by their expected cost (``step(cost=...)``, in any unit: the bench passes
simulated seconds x a strategy/backend factor, ``hil.bench.runner.expected_cost``), not by their count: the
first steps of the experiments are their longest runs and the sweep's hundreds of short runs come last, so
a count-based estimate started hundreds of times too high ("9092 s left" for a 30 s run). It is the work
time so far x cost left / cost done (``time_left``), with the work time counted from ``start_work()``
(after a warm-up such as compiling, which no step repeats), and shown once as many steps as there are
parallel workers are done: before that, the unfinished steps the other workers are part-way through
hide up to half of the work done.
"""

from __future__ import annotations

import sys
import time
from typing import Callable, TextIO


def time_left(cost_done: float, cost_total: float, work_seconds: float, steps_done: int = 1,
              workers: int = 1) -> float | None:
    """Seconds left at the pace so far: work_seconds x (cost_total - cost_done) / cost_done; None while no
    estimate is fair yet (fewer than ``workers`` steps done, or nothing of cost done)."""
    if steps_done < max(1, workers) or cost_done <= 0.0:
        return None
    return max(0.0, work_seconds * (cost_total - cost_done) / cost_done)


class Progress:
    """``total`` steps; ``cost`` their expected cost in all (default: one per step); ``workers`` running them
    in parallel; ``clock`` a monotonic clock in s (tests pass their own)."""

    def __init__(self, total: int, stream: TextIO | None = None, width: int = 30, enabled: bool = True, *,
                 cost: float | None = None, workers: int = 1, clock: Callable[[], float] = time.perf_counter):
        self.total = max(1, int(total))
        self.cost_total = float(cost) if cost is not None and cost > 0 else float(self.total)
        self.workers = max(1, int(workers))
        self.done = 0
        self.cost_done = 0.0
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.clock = clock
        self.start = self.work_start = clock()
        self.eta: float | None = None  # the latest estimate of the seconds left (None: none yet)
        self._last_decile = -1
        self._last_len = 0

    def start_work(self) -> None:
        """The steps start now: what came before (a warm-up) does not count into the pace."""
        self.work_start = self.clock()

    def step(self, what: str = "", n: int = 1, cost: float | None = None) -> None:
        """n steps done, of expected cost ``cost`` together (default: n)."""
        self.done = min(self.total, self.done + n)
        self.cost_done = min(self.cost_total, self.cost_done + (float(n) if cost is None else float(cost)))
        now = self.clock()
        self.eta = 0.0 if self.done == self.total else time_left(
            self.cost_done, self.cost_total, now - self.work_start, self.done, self.workers)
        if not self.enabled:
            return
        frac = self.cost_done / self.cost_total
        elapsed = now - self.start
        filled = int(round(self.width * frac))
        bar = "#" * filled + "-" * (self.width - filled)
        left = "estimating the time left" if self.eta is None else f"about {self.eta:4.0f} s left"
        line = f"[{bar}] {self.done}/{self.total} {elapsed:5.1f} s ({left}) {what}"
        if self.tty:
            pad = max(0, self._last_len - len(line))
            self.stream.write("\r" + line + " " * pad)
            self._last_len = len(line)
            if self.done == self.total:
                self.stream.write("\n")
        else:
            decile = int(frac * 10)
            if decile != self._last_decile or self.done == self.total:
                self._last_decile = decile
                self.stream.write(line + "\n")
        self.stream.flush()

    def note(self, text: str) -> None:
        """A line of its own (a phase starting)."""
        if not self.enabled:
            return
        if self.tty and self._last_len:
            self.stream.write("\n")
            self._last_len = 0
        self.stream.write(text + "\n")
        self.stream.flush()
