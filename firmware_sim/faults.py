"""Fault injection: the scenario's `faults:` (``hil.scenario.FaultInjection``, validated when the scenario
is read; the kinds are documented there), indexed and asked per frame and per period.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from hil.scenario import FaultInjection

class FaultSchedule:
    """The parsed faults, indexed for the hot path: per message, per channel, per node."""

    def __init__(self, faults: Iterable[FaultInjection] = (), period: float = 1e-3):
        self.faults = tuple(faults)
        self.period = period
        self.by_message: dict[str, tuple[FaultInjection, ...]] = {}
        for f in self.faults:
            if f.message:
                self.by_message[f.message] = self.by_message.get(f.message, ()) + (f,)
        self._counts = {f.index: 0 for f in self.faults}  # frames of the message seen in the window
        self._rng = {f.index: np.random.default_rng(f.seed) for f in self.faults if f.kind == "drop"}
        self.frozen: dict[int, int] = {}  # freeze_counter: the counter held

    def __bool__(self) -> bool:
        return bool(self.faults)

    def for_message(self, name: str) -> tuple[FaultInjection, ...]:
        return self.by_message.get(name, ())

    def count(self, f: FaultInjection) -> int:
        """Number this frame as the n-th of the fault's window (1-based)."""
        self._counts[f.index] += 1
        return self._counts[f.index]

    def hit(self, f: FaultInjection) -> bool:
        """Whether this frame (counted) is one the fault acts on (every n-th, with probability)."""
        n = self.count(f)
        if n % f.every:
            return False
        if f.kind == "drop" and f.probability < 1.0:
            return bool(self._rng[f.index].random() < f.probability)
        return True

    def delay_cycles(self, f: FaultInjection) -> int:
        return max(1, round(f.delay / self.period))

    def active(self, kind: str, t: float, *, channel: str = "", node: str = "") -> FaultInjection | None:
        for f in self.faults:
            if f.kind == kind and f.active(t) and (not channel or f.channel == channel) and (
                not node or f.node == node
            ):
                return f
        return None

    def active_codes(self, node: str, t: float) -> tuple[int, ...]:
        return tuple(f.code for f in self.faults if f.kind == "driver_fault" and f.node == node and f.active(t))
