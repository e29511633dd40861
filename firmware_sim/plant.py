"""The virtual plant (``VirtualPlant``; not the controllers' plant constants, hil.control.common.Plant): the
mechanics of hil.model and a scenario's load profile, stepped one control period at a time by the torque and
coil current setpoints the drivers deliver.

The integrator owns all the physics (motor current loop and its torque/power limits, coil lag, slew and
[0, i_max], the clutch law of the configured type, stick-slip); the plant only holds the state, the
time and the load, and what the model does not know: a disconnected (open) coil, and the scenario's drift
faults (clutch_drift, friction_drift: the clutch law's table and every shaft's friction scaled over time,
``Integrator.set_scales``), a hidden truth the controller's config does not have; and the clutch's own heat
(the config's clutch_heat: section, hil.model.thermal): its temperature ``T_clutch`` from the slip heat the
integrator books each period (W_clutch), the clutch law scaled by it from the next period on.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from hil.clock import exact_time_divisor
from hil.config import Config
from hil.model import Integrator, Params
from hil.model import equations as eq
from hil.model.integrator import IX, MAX_STATE_SPEED, check_state, substeps_for
from hil.model.thermal import ClutchHeat
from hil.scenario import DRIFT_KINDS, FaultInjection

TWO_PI = 2.0 * math.pi
_W, _F, _TM, _TF, _TAU, _I = IX["w_m"], IX["w_f"], IX["th_m"], IX["th_f"], IX["tau_m"], IX["i_clutch"]
_WC = IX["W_clutch"]


@dataclass(frozen=True)
class Truth:
    """The plant's true values at one period boundary (for telemetry `_true` columns and tests)."""

    t: float
    w_m: float
    w_f: float
    w_o: float
    th_m: float
    th_f: float
    th_o: float
    tau_m: float  # delivered motor torque, N m
    i_clutch: float  # coil current, A
    T_c: float  # clutch torque, N m
    T_L: float  # load torque, N m
    E: float  # kinetic energy, J
    W_motor: float  # energy integrals of the power terms, J
    W_mesh: float
    W_load: float
    W_clutch: float
    W_visc: float
    W_dry: float
    T_clutch: float = math.nan  # deg C, the clutch's own temperature (clutch_heat:; nan when off)
    clutch_scale: float = 1.0  # the factor on the config's clutch table (drift x heat)


class VirtualPlant:
    """Mechanics + load profile; ``step(tau_sp, i_sp)`` advances one period with the setpoints held."""

    def __init__(self, cfg: Config, period: float, load: Callable[[float], float] | None = None,
                 initial: tuple[float, float] = (0.0, 0.0), compile: bool | None = None,
                 drifts: Iterable[FaultInjection] = ()):
        self.cfg = cfg
        self.p = Params.from_config(cfg)
        self.period = float(period)
        substeps = cfg.simulation.substeps if abs(cfg.simulation.dt - self.period) < 1e-15 else 0
        # the scenario's clutch_drift / friction_drift faults: the plant's law scaled, the controller's not
        self.drifts = tuple(f for f in drifts if f.kind in DRIFT_KINDS)
        what = "service.rate_hz: the virtual plant's period"
        # the clutch's own heat (clutch_heat:, hil.model.thermal): its temperature from the slip power, the law
        # scaled by it; None when the config has it off
        self.heat = ClutchHeat.from_config(cfg)
        self.T_clutch = self.heat.ambient if self.heat is not None else math.nan  # deg C
        self._heat_step = self.heat.stepper(self.period) if self.heat is not None else None
        self._applied = (1.0, 1.0)  # the (clutch, friction) scales the integrator has
        top = self._largest_scales()
        if top != (1.0, 1.0):  # a law scaled above 1 is stiffer: the substeps for its largest scale
            substeps = max(substeps, substeps_for(self.p.scaled(*top), self.period, 0, what + " (drifted)"))
        self.integ = Integrator(self.p, self.period, substeps, compile, what=what)
        self.load = load if load is not None else (lambda t: 0.0)
        self.cycle = 0
        self._t = 0.0
        # the time of a period boundary is round(cycle * period, 12) (the form of a scenario's times), for the
        # periods 1 / rate (rate dividing 10^12) by one division (hil.clock.exact_time_divisor: round() with
        # digits costs about 1 us a period, a decimal conversion); otherwise round() as it is
        self._rate, self._exact_end = exact_time_divisor(self.period)
        self.coil_open = False
        self._first = -(10**9)  # the first period of the block of load samples held (none yet)
        self._l0: list = []
        self._l1: list = []
        self._a, self._b = self.p.a, self.p.b
        self.x = self.integ.initial_state(initial[0], initial[1], tau_m=0.0, i_clutch=0.0, T_L=self.load(0.0))
        self._xl = self.x.tolist()

    BLOCK = 1024  # periods of load samples evaluated at once (signals are pure functions of time)

    def _loads(self, cycle: int) -> tuple[float, float]:
        """(load at the period start, load just before its end) of period ``cycle``."""
        k = cycle - self._first
        if not 0 <= k < self.BLOCK:
            b = cycle // self.BLOCK
            cycles = np.arange(b * self.BLOCK, (b + 1) * self.BLOCK)
            t0 = np.round(cycles * self.period, 12)
            t1 = np.round((cycles + 1) * self.period, 12) - 1e-9 * self.period
            self._l0, self._l1 = self._sample(t0), self._sample(t1)
            self._first = b * self.BLOCK
            k = cycle - self._first
        return self._l0[k], self._l1[k]  # floats: _sample's lists hold Python floats

    def _sample(self, t: np.ndarray) -> list:
        try:
            v = np.asarray(self.load(t), dtype=float)
            if v.shape == t.shape:
                return v.tolist()
        except (TypeError, ValueError):
            pass
        return [float(self.load(float(tk))) for tk in t]

    @property
    def t(self) -> float:
        return self._t

    def drift_scales(self, t: float) -> tuple[float, float]:
        """(clutch law, friction) scales of the drift faults at time t (1, 1 without any)."""
        c = f = 1.0
        for d in self.drifts:
            if d.kind == "clutch_drift":
                c *= d.drift(t)
            else:
                f *= d.drift(t)
        return c, f

    @property
    def clutch_scale(self) -> float:
        """The factor on the config's clutch table the plant integrates with now (drift x heat)."""
        return self._applied[0]

    @property
    def friction_scale(self) -> float:
        """The factor on the config's friction the plant integrates with now (drift)."""
        return self._applied[1]

    def _largest_scales(self) -> tuple[float, float]:
        c = f = 1.0
        if self.heat is not None:  # the coldest law (the plant never cools below ambient)
            c = max(self.heat.law_scale(self.heat.ambient), 1.0)
        for d in self.drifts:
            if d.kind == "clutch_drift":
                c *= max(d.factor, 1.0)
            else:
                f *= max(d.factor, 1.0)
        return c, f

    def step(self, tau_sp: float, i_sp: float) -> None:
        """One period: motor torque and coil current setpoints held (zero-order hold, as a driver's
        command register), the load linear between the period's start and (just before) its end, so a
        load step on a period boundary acts from that boundary on (as hil simulate samples it)."""
        cycle = self.cycle
        k = cycle - self._first
        if 0 <= k < self.BLOCK:  # (_loads' held block, inline: every period)
            T_L0, T_L1 = self._l0[k], self._l1[k]
        else:
            T_L0, T_L1 = self._loads(cycle)
        heat = self.heat
        if self.drifts or heat is not None:  # the law at the period's start, held over it
            if not self.drifts:
                c, f = heat.law_scale(self.T_clutch), 1.0  # (the heat alone: 1.0 * k is k)
            else:
                c, f = self.drift_scales(self._t)
                if heat is not None:
                    c *= heat.law_scale(self.T_clutch)
            a = self._applied
            if abs(c - a[0]) > 1e-6 * a[0] or f != a[1]:  # (a law moved by < 1e-6 by the heat: kept)
                self.integ.set_scales(c, f)
                self._applied = (c, f)
        W0 = self._xl[_WC]
        x = self.x
        if self.coil_open:  # an open coil carries no current, whatever the driver commands
            x[_I] = 0.0
            i_sp = 0.0
        x = self.integ.step(x, tau_sp, i_sp, T_L0, T_L1)
        if self.coil_open:
            x[_I] = 0.0
        xl = x.tolist()
        total = sum(xl)
        if total - total != 0.0 or not -MAX_STATE_SPEED <= xl[_W] <= MAX_STATE_SPEED \
                or not -MAX_STATE_SPEED <= xl[_F] <= MAX_STATE_SPEED:
            check_state(x, round((self.cycle + 1) * self.period, 12))  # a diverged plant stops the simulator
        self.x = x
        self._xl = xl
        if heat is not None:  # the period's slip heat, booked by the integrator, warms the clutch
            self.T_clutch = self._heat_step(self.T_clutch, (xl[_WC] - W0) / self.period)
        self.cycle = cycle = self.cycle + 1
        self._t = cycle / self._rate if cycle < self._exact_end else round(cycle * self.period, 12)

    # --- what the sensors see ---------------------------------------------------------------------
    @property
    def w_m(self) -> float:
        return self._xl[_W]

    @property
    def w_f(self) -> float:
        return self._xl[_F]

    @property
    def w_o(self) -> float:
        xl = self._xl
        return self._a * xl[_W] + self._b * xl[_F]

    @property
    def th_m(self) -> float:
        return self._xl[_TM]

    @property
    def th_f(self) -> float:
        return self._xl[_TF]

    @property
    def th_o(self) -> float:
        """Carrier angle from the Willis relation (th_o = a th_m + b th_f, zero at t = 0)."""
        xl = self._xl
        return self._a * xl[_TM] + self._b * xl[_TF]

    @property
    def tau_m(self) -> float:
        return self._xl[_TAU]

    @property
    def i_clutch(self) -> float:
        return self._xl[_I]

    def sensors(self) -> tuple[float, float, float, float, float]:
        """(th_m, tau_m, i_clutch, th_f, th_o) now: what the drivers and the encoder node read after a period,
        in one call (the properties above, five calls a period otherwise)."""
        xl = self._xl
        th_f = xl[_TF]
        return xl[_TM], xl[_TAU], xl[_I], th_f, self._a * xl[_TM] + self._b * th_f

    def truth(self) -> Truth:
        x = self.x
        T_L = self.load(self.t)
        _, _, T_c, _, _ = self.integ.aux(x, T_L)
        w_m, w_f = float(x[_W]), float(x[_F])
        return Truth(
            t=self.t, w_m=w_m, w_f=w_f, w_o=self.w_o, th_m=self.th_m, th_f=self.th_f, th_o=self.th_o,
            tau_m=self.tau_m, i_clutch=self.i_clutch, T_c=float(T_c), T_L=float(T_L),
            E=float(eq.kinetic_energy(self.p, w_m, w_f)),
            **{n: float(x[IX[n]]) for n in ("W_motor", "W_mesh", "W_load", "W_clutch", "W_visc", "W_dry")},
            T_clutch=self.T_clutch, clutch_scale=self._applied[0],
        )

