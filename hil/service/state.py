"""The service's state machine: INIT -> READY -> RUNNING -> FAULT -> SAFE_STOP, faults latched.

    INIT       bus up, config valid, waiting to hear from every driver
    READY      every driver heard from and healthy; torque off, clutch in its safe state
    RUNNING    the strategy drives the motor and the clutch
    FAULT      a fault latched: the torque command ramps to zero, the clutch goes to its safe state
    SAFE_STOP  the ramp is done: torque off, clutch safe, drives disabled; stays until an explicit reset

A reset (CLI signal or CAN request) is accepted only in FAULT / SAFE_STOP and only once the cause is
gone; it returns to INIT, which re-checks the drivers. Every transition is one log line with its
reason. Pure: the runtime feeds it events and reads `state` / `fault`.
"""

from __future__ import annotations

import logging
from collections import deque
from typing import Callable

from hil.protocol.messages import ControllerFault, ControllerState

log = logging.getLogger("hil.service")


# The heartbeat carries these very values (dbc/drive.dbc CtrlHeartbeat): one definition.
State = ControllerState
Fault = ControllerFault


class StateMachine:
    def __init__(self, on_transition: Callable[[State, State, str], None] | None = None):
        self.state = State.INIT
        self.fault = Fault.NONE
        self.reason = "start"  # of the last transition
        self.fault_reason = ""  # of the latched fault
        # the last transitions (bounded: a long run never grows without limit)
        self.transitions: deque[tuple[State, State, str]] = deque(maxlen=1000)
        self._hook = on_transition

    def _go(self, new: State, reason: str) -> None:
        old = self.state
        if new == old:
            return
        self.state = new
        self.reason = reason
        self.transitions.append((old, new, reason))
        log.info("state %s -> %s: %s", old.name, new.name, reason)
        if self._hook:
            self._hook(old, new, reason)

    def drivers_ready(self, reason: str = "every driver heard from") -> None:
        if self.state == State.INIT:
            self._go(State.READY, reason)

    def run(self, reason: str = "run requested") -> bool:
        if self.state == State.READY:
            self._go(State.RUNNING, reason)
            return True
        return False

    def stop(self, reason: str = "stop requested") -> None:
        if self.state == State.RUNNING:
            self._go(State.READY, reason)

    def trip(self, fault: Fault, reason: str) -> bool:
        """Latch a fault (the first one wins until reset). Returns True if this call latched it."""
        if self.state in (State.FAULT, State.SAFE_STOP):
            return False
        self.fault = fault
        self.fault_reason = reason
        self._go(State.FAULT, f"{fault.name}: {reason}")
        return True

    def stopped_safely(self, reason: str = "torque at zero, clutch in its safe state") -> None:
        if self.state == State.FAULT:
            self._go(State.SAFE_STOP, reason)

    def reset(self, cause_present: str | None) -> bool:
        """Explicit reset: accepted only once the cause is gone (cause_present None)."""
        if self.state not in (State.FAULT, State.SAFE_STOP):
            return False
        if cause_present:
            log.info("reset refused in %s: %s still present", self.state.name, cause_present)
            return False
        self.fault = Fault.NONE
        self.fault_reason = ""
        self._go(State.INIT, "reset: cause gone")
        return True
