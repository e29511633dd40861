"""Fault injection: the scenario's `faults:` list, validated, and asked per frame and per period.

Every fault has a kind and a time window [start, end) in simulated seconds (start default 0, end
default: the end of the run). The kinds and their own keys:

    {kind: drop,           message: M, every: 1, probability: 1.0, seed: 0}
        frames of M are lost on the bus: every n-th frame of the window, each of those with the given
        probability (seeded, reproducible). Sent frames still advance the sender's alive counter.
    {kind: delay,          message: M, delay: S}
        frames of M arrive S seconds late (rounded to whole control periods, at least one); order kept.
    {kind: corrupt_crc,    message: M, every: 1}
        the E2E CRC byte of every n-th frame of M is wrong (receivers count a crc failure).
    {kind: freeze_counter, message: M}
        the alive counter of M stays at its value at the window start (CRC valid): receivers see
        repeated counters.
    {kind: stick_encoder,  channel: w_m | w_f | w_o}
        the encoder's count stops (the speed estimate goes to 0), status stays OK: a silent failure;
        counting resumes from the frozen count after the window (an incremental encoder: counts lost).
    {kind: lose_encoder,   channel: w_m | w_f | w_o}
        the encoder signal is lost: the channel's speed is SNA; w_f/w_o: EncoderFb.encoder_status FAULT;
        w_m: the motor driver latches ENCODER.
    {kind: silence,        node: MotorDriver | ClutchDriver | Encoder | TimeMaster, restart: false}
        the node sends nothing. restart: true = the node loses power for the window (no torque / no coil
        current, ignores frames) and boots again at its end (DISABLED, counters from 0, encoder INIT).
    {kind: driver_fault,   node: MotorDriver | ClutchDriver, fault: CODE}
        the driver detects fault CODE (a name of MotorFault / ClutchFault, not NONE) while the window
        lasts: it latches it, and a reset clears it only after the window.
    {kind: open_coil}
        the clutch coil is disconnected: its current collapses to 0; the clutch driver latches OPEN_COIL
        once it has commanded current without seeing it for drivers.clutch.open_coil_time.

M is a message the virtual hardware sends (MotorFb, EncoderFb, ClutchFb, Sync) or receives
(DriveCmd, StateRequest): on a received message the fault acts as if on the bus before the drivers.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.errors import ScenarioError
from hil.protocol.messages import ClutchFault, MotorFault
from hil.schema import _MISSING, Problems, Section

SENT_MESSAGES = ("MotorFb", "EncoderFb", "ClutchFb", "Sync")
RECEIVED_MESSAGES = ("DriveCmd", "StateRequest")
MESSAGES = SENT_MESSAGES + RECEIVED_MESSAGES
CHANNELS = ("w_m", "w_f", "w_o")
NODES = ("MotorDriver", "ClutchDriver", "Encoder", "TimeMaster")
DRIVER_NODES = ("MotorDriver", "ClutchDriver")
MESSAGE_KINDS = ("drop", "delay", "corrupt_crc", "freeze_counter")
KINDS = MESSAGE_KINDS + ("stick_encoder", "lose_encoder", "silence", "driver_fault", "open_coil")
NODE_FAULTS = {"MotorDriver": MotorFault, "ClutchDriver": ClutchFault}


@dataclass(frozen=True)
class Fault:
    kind: str
    start: float  # s
    end: float  # s (inf: to the end of the run)
    message: str = ""  # message kinds
    channel: str = ""  # encoder kinds
    node: str = ""  # silence, driver_fault
    code: int = 0  # driver_fault: the fault code (MotorFault / ClutchFault value)
    every: int = 1  # drop, corrupt_crc
    probability: float = 1.0  # drop
    seed: int = 0  # drop
    delay: float = 0.0  # delay, s
    restart: bool = False  # silence
    index: int = 0  # position in the scenario's list (for messages)

    def active(self, t: float) -> bool:
        return self.start <= t < self.end

    def describe(self) -> str:
        what = self.message or self.channel or self.node or ""
        if self.kind == "driver_fault":
            what = f"{self.node} {NODE_FAULTS[self.node](self.code).name}"
        end = "end" if math.isinf(self.end) else f"{self.end:g} s"
        return f"faults[{self.index}] {self.kind} {what} [{self.start:g} s, {end})".replace("  ", " ")


def parse_faults(raw: Iterable[Any], source: str = "") -> tuple[Fault, ...]:
    """Validate the scenario's raw `faults:` list; ScenarioError with one line per problem, naming the key."""
    problems = Problems(source, ScenarioError)
    out = []
    for k, item in enumerate(raw or ()):
        if not isinstance(item, dict):
            problems.add(f"faults[{k}]", item, "must be a mapping with a kind: " + ", ".join(KINDS))
            continue
        f = _parse_one(Section(item, f"faults[{k}]", problems), k)
        if f is not None:
            out.append(f)
    problems.raise_if_any()
    return tuple(out)


def _parse_one(sec: Section, index: int) -> Fault | None:
    kind = sec.raw("kind")
    if kind is _MISSING:
        return None  # recorded as required
    if kind not in KINDS:
        sec.problems.add(sec.key("kind"), kind, "must be one of " + ", ".join(KINDS))
        return None
    start = sec.number("start", 0.0, nonneg=True)
    end_raw = sec.raw("end", None)
    end = math.inf
    if end_raw is not None:
        end = sec.number("end", positive=True)
        sec.check(end > start, "end", end_raw, f"must be after start ({start:g} s)")
    f: dict[str, Any] = {"kind": kind, "start": start, "end": end, "index": index}
    if kind in MESSAGE_KINDS:
        f["message"] = sec.choice("message", MESSAGES)
    if kind in ("drop", "corrupt_crc"):
        f["every"] = int(sec.number("every", 1, integer=True, positive=True, fallback=1))
    if kind == "drop":
        f["probability"] = sec.number("probability", 1.0, lo=0.0, lo_open=True, hi=1.0)
        f["seed"] = int(sec.number("seed", 0, integer=True, nonneg=True, fallback=0))
    if kind == "delay":
        f["delay"] = sec.number("delay", positive=True, hi=60.0, fallback=0.001)
    if kind in ("stick_encoder", "lose_encoder"):
        f["channel"] = sec.choice("channel", CHANNELS)
    if kind == "silence":
        f["node"] = sec.choice("node", NODES)
        f["restart"] = sec.boolean("restart", False)
    if kind == "driver_fault":
        node = sec.choice("node", DRIVER_NODES)
        f["node"] = node
        codes = [m.name for m in NODE_FAULTS[node] if m.name != "NONE"]
        name = sec.choice("fault", codes)
        f["code"] = int(NODE_FAULTS[node][name])
    sec.finish()
    return Fault(**f)


class FaultSchedule:
    """The parsed faults, indexed for the hot path: per message, per channel, per node."""

    def __init__(self, faults: Iterable[Fault] = (), period: float = 1e-3):
        self.faults = tuple(faults)
        self.period = period
        self.by_message: dict[str, tuple[Fault, ...]] = {}
        for f in self.faults:
            if f.message:
                self.by_message[f.message] = self.by_message.get(f.message, ()) + (f,)
        self._counts = {f.index: 0 for f in self.faults}  # frames of the message seen in the window
        self._rng = {f.index: np.random.default_rng(f.seed) for f in self.faults if f.kind == "drop"}
        self.frozen: dict[int, int] = {}  # freeze_counter: the counter held

    def __bool__(self) -> bool:
        return bool(self.faults)

    def for_message(self, name: str) -> tuple[Fault, ...]:
        return self.by_message.get(name, ())

    def count(self, f: Fault) -> int:
        """Number this frame as the n-th of the fault's window (1-based)."""
        self._counts[f.index] += 1
        return self._counts[f.index]

    def hit(self, f: Fault) -> bool:
        """Whether this frame (counted) is one the fault acts on (every n-th, with probability)."""
        n = self.count(f)
        if n % f.every:
            return False
        if f.kind == "drop" and f.probability < 1.0:
            return bool(self._rng[f.index].random() < f.probability)
        return True

    def delay_cycles(self, f: Fault) -> int:
        return max(1, round(f.delay / self.period))

    def active(self, kind: str, t: float, *, channel: str = "", node: str = "") -> Fault | None:
        for f in self.faults:
            if f.kind == kind and f.active(t) and (not channel or f.channel == channel) and (
                not node or f.node == node
            ):
                return f
        return None

    def active_codes(self, node: str, t: float) -> tuple[int, ...]:
        return tuple(f.code for f in self.faults if f.kind == "driver_fault" and f.node == node and f.active(t))
