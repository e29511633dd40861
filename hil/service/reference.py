"""Where the service's speed reference comes from: a scenario file, a constant, or the supervisor's CAN frame.

Every source answers ``at(cycle, t) -> Reference`` once per control cycle (``cycle`` counts control
periods from the start, ``t = cycle * period``) and ``load(cycle)`` (N m, the load the run applies when
the source knows it, else nan). A scenario is evaluated in blocks of cycles (numpy, outside the
per-cycle path), so a cycle costs a list lookup; its future values are the predictive strategy's
preview. An open-loop scenario bypasses the strategy (``open_loop(cycle)`` gives the motor torque and
the coupling or the coil current). The supervisor source is fed by the service with every good
SupervisorRef frame (``on_frame``); it holds the last w_ref of a RUN request.
"""

from __future__ import annotations

import math

import numpy as np

from hil.control.types import Reference
from hil.protocol.messages import SupervisorRequest, SupervisorRef

NAN = math.nan
BLOCK = 1000  # cycles evaluated at once


class ReferenceSource:
    """Base: a constant 0 rad/s; subclasses override ``at`` (and ``load``, ``open_loop``)."""

    name = "reference"
    duration: float | None = None  # s: how long the source lasts (None: until stopped)
    is_open_loop = False
    excitation = None  # an identification run's excitation (hil.identify.excitation.Excitation), or None

    def prepare(self, period: float, preview: int) -> None:
        """Called once by the service: its control period and how many future samples the strategy uses."""
        self.period = period
        self.preview = preview

    def ready(self) -> bool:
        """False while the source has no reference yet (the service does not start running)."""
        return True

    def at(self, cycle: int, t: float) -> Reference:  # pragma: no cover - interface
        raise NotImplementedError

    def load(self, cycle: int) -> float:
        return NAN

    def open_loop(self, cycle: int) -> tuple[float, float, float]:  # pragma: no cover - interface
        raise NotImplementedError

    def describe(self) -> str:
        return self.name


class ConstantReference(ReferenceSource):
    """``hil run --speed W``: hold w_ref = W rad/s."""

    def __init__(self, w: float):
        if not math.isfinite(w):
            raise ValueError(f"--speed {w!r}: must be finite")
        self.w = float(w)
        self.name = f"constant {self.w:g} rad/s"
        self._ref = Reference(self.w, 0.0, None)

    def prepare(self, period: float, preview: int) -> None:
        super().prepare(period, preview)
        self._ref = Reference(self.w, 0.0, np.full(preview, self.w) if preview else None)

    def at(self, cycle: int, t: float) -> Reference:
        return self._ref


class ScenarioReference(ReferenceSource):
    """A scenario's reference (and load profile, and open-loop inputs), evaluated in blocks of cycles."""

    def __init__(self, scenario):
        self.scn = scenario
        self.name = f"scenario {scenario.name}"
        self.duration = float(scenario.duration)
        self.is_open_loop = scenario.open_loop is not None
        self.excitation = getattr(scenario, "excitation", None)
        self.period = 1e-3
        self.preview = 0
        self._k0 = -1
        self._k1 = -1

    def _fill(self, cycle: int) -> None:
        dt, H = self.period, self.preview
        k0 = max(0, cycle)
        n = BLOCK + H + 2
        t = np.round((k0 + np.arange(n)) * dt, 12)
        w = np.asarray(self.scn.reference(t), dtype=float)
        self._w_arr = w
        self._w = w.tolist()
        self._load = np.asarray(self.scn.load(t[:BLOCK]), dtype=float).tolist()
        ol = self.scn.open_loop
        if ol is not None:
            tb = t[:BLOCK]
            tau = np.asarray(ol.motor_torque(tb), dtype=float)
            c = np.asarray(ol.coupling(tb), dtype=float) if ol.coupling is not None else np.full(BLOCK, NAN)
            i = np.asarray(ol.clutch_current(tb), dtype=float) if ol.clutch_current is not None else np.full(BLOCK, NAN)
            self._ol = list(zip(tau.tolist(), c.tolist(), i.tolist()))
        self._k0, self._k1 = k0, k0 + BLOCK

    def _index(self, cycle: int) -> int:
        if not self._k0 <= cycle < self._k1:
            self._fill(cycle)
        return cycle - self._k0 if cycle >= 0 else 0

    def at(self, cycle: int, t: float) -> Reference:
        j = cycle - self._k0 if self._k0 <= cycle < self._k1 else self._index(cycle)  # _index, its hit inline
        w = self._w
        H = self.preview
        return Reference(w[j], (w[j + 1] - w[j]) / self.period, self._w_arr[j + 1:j + 1 + H] if H else None)

    def load(self, cycle: int) -> float:
        return self._load[cycle - self._k0 if self._k0 <= cycle < self._k1 else self._index(cycle)]

    def open_loop(self, cycle: int) -> tuple[float, float, float]:
        """(motor torque N m, coupling N m s/rad or nan, coil current A or nan) of an open-loop scenario."""
        return self._ol[self._index(cycle)]


class SupervisorReference(ReferenceSource):
    """The supervisor's SupervisorRef frame: w_ref of the last RUN request (held between frames).

    ``hold``: the service keeps running on the last reference when the supervisor goes silent (one-shot
    commands, `hil run --supervisor hold`); default: a supervisor silent while running stops the drive
    (docs/wire-contract.md, "SupervisorRef"). Ready to run only while its last request is RUN."""

    def __init__(self, hold: bool = False):
        self.w = NAN
        self.request = SupervisorRequest.NONE
        self.hold = bool(hold)
        self.name = f"supervisor (CAN SupervisorRef, {'hold' if self.hold else 'watched'})"

    @property
    def mode(self) -> str:
        """How the service treats a silent supervisor: "hold" or "watch"."""
        return "hold" if self.hold else "watch"

    def ready(self) -> bool:
        return self.w == self.w and self.request == SupervisorRequest.RUN

    def on_frame(self, frame: SupervisorRef) -> None:
        self.request = frame.supervisor_request
        w = frame.w_ref
        if frame.supervisor_request == SupervisorRequest.RUN and w == w:
            self.w = w

    def at(self, cycle: int, t: float) -> Reference:
        w = self.w if self.w == self.w else 0.0
        return Reference(w, None, None)
