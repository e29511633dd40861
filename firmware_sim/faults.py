"""Fault injection: the scenario's `faults:` (``hil.scenario.FaultInjection``, validated when the scenario
is read; the kinds are documented there), indexed and asked per frame and per period (``FaultSchedule``),
and the faults on messages acting on the frames both ways (``FrameFaults``: drop, corrupt_crc,
freeze_counter, delay, the delayed frames queued in order).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import can
import numpy as np

from hil.protocol import e2e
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


class FrameFaults:
    """The faults on messages, acting on the frames the virtual hardware receives (the controller's
    commands) and sends (its feedback, the Sync). A delayed frame waits in its direction's queue; a frame
    of the same id behind it waits too (FIFO: no overtaking)."""

    def __init__(self, schedule: FaultSchedule, messages: Iterable[str], data_ids: Mapping[str, Any]):
        self.schedule = schedule
        self.by_message = {n: f for n in messages if (f := schedule.for_message(n))}
        self.data_ids = data_ids
        self.pending_rx: list[tuple[int, can.Message]] = []
        self.pending_tx: list[tuple[int, can.Message]] = []
        self.dropped = 0  # frames dropped, both ways

    def received(self, name: str, msg: can.Message, t: float, cycle: int) -> can.Message | None:
        """A received frame of message ``name`` at simulated time ``t``: as the faults leave it, or None
        (dropped, or queued for a later cycle)."""
        sch = self.schedule
        for f in self.by_message.get(name, ()):
            if not f.active(t):
                continue
            kind = f.kind
            if kind == "drop":
                if sch.hit(f):
                    self.dropped += 1
                    return None
            elif kind == "corrupt_crc":
                if sch.hit(f):
                    msg = _with_data(msg, _corrupt(msg.data))
            elif kind == "freeze_counter" and len(msg.data) >= 2:
                if f.index not in sch.frozen:
                    sch.frozen[f.index] = msg.data[1] & 0x0F  # the window's first frame passes as sent
                else:
                    data = bytearray(msg.data)
                    e2e.protect(data, sch.frozen[f.index], self.data_ids[name])
                    msg = _with_data(msg, data)
            elif kind == "delay":
                self._queue(self.pending_rx, cycle + sch.delay_cycles(f), msg)
                return None
        if self.pending_rx and self._queued(self.pending_rx, msg.arbitration_id):
            self._queue(self.pending_rx, cycle, msg)  # FIFO behind the delayed ones
            return None
        return msg

    def due_received(self, cycle: int) -> list[can.Message]:
        """The delayed received frames due by ``cycle``, taken from the queue in order."""
        due = [m for c, m in self.pending_rx if c <= cycle]
        self.pending_rx = [(c, m) for c, m in self.pending_rx if c > cycle]
        return due

    def due_sent(self, cycle: int) -> list[can.Message]:
        """The delayed frames to send by ``cycle``, taken from the queue in order."""
        if not self.pending_tx:
            return []
        due = [m for k, m in self.pending_tx if k <= cycle]
        self.pending_tx = [(k, m) for k, m in self.pending_tx if k > cycle]
        return due

    def sent(self, tx: Any, name: str, payload: Any, faults: Iterable[FaultInjection], t: float,
             cycle: int) -> can.Message | None:
        """The frame of ``payload`` encoded by the sender ``tx`` as ``faults`` (this message's) leave it, or
        None (dropped, or queued for a later cycle)."""
        sch = self.schedule
        counter = None
        for f in faults:
            if f.kind == "freeze_counter" and f.active(t):
                if f.index in sch.frozen:
                    counter = sch.frozen[f.index]  # repeated; the sender's own counter does not move
                else:
                    sch.frozen[f.index] = tx.counter(name)  # the window's first frame, sent as usual
        msg = tx.encode(payload, counter=counter)
        for f in faults:
            if not f.active(t) or f.kind == "freeze_counter":
                continue
            if f.kind == "drop":
                if sch.hit(f):
                    self.dropped += 1
                    return None
            elif f.kind == "corrupt_crc":
                if sch.hit(f):
                    msg = _with_data(msg, _corrupt(msg.data))
            elif f.kind == "delay":
                self._queue(self.pending_tx, cycle + sch.delay_cycles(f), msg)
                return None
        if self.pending_tx and self._queued(self.pending_tx, msg.arbitration_id):
            self._queue(self.pending_tx, cycle, msg)  # FIFO: no overtaking of delayed frames
            return None
        return msg

    @staticmethod
    def _queued(queue: list[tuple[int, can.Message]], frame_id: int) -> bool:
        return any(m.arbitration_id == frame_id for _, m in queue)

    @staticmethod
    def _queue(queue: list[tuple[int, can.Message]], due: int, msg: can.Message) -> None:
        """Queue a frame for cycle ``due``, behind every queued frame of the same id (order kept)."""
        last = max((c for c, m in queue if m.arbitration_id == msg.arbitration_id), default=due)
        queue.append((max(due, last), msg))


def _corrupt(data: Any) -> bytearray:
    d = bytearray(data)
    if d:
        d[0] ^= 0xFF  # any non-zero xor makes the CRC byte wrong
    return d


def _with_data(msg: can.Message, data: Any) -> can.Message:
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       dlc=len(data), data=bytes(data), check=False)
