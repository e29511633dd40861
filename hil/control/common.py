"""What the strategies share: the plant constants they use, the load observer, the error filter and the
quasi-stationary feedforward. Plain Python floats (the hot path runs at 1 kHz).

Load observer (used by energy shaping and predictive): a momentum-based disturbance observer on the
whole drive. The total angular momentum L = J_m w_m + J_f w_f + J_o w_o obeys, from model.md's
equations of motion (the clutch and the gear reaction are internal and cancel in the sum),

    dL/dt = Q_m + Q_f + Q_o = tau_e(tau_m) - F(w) - D,   D = T_L + whatever the model misses,

with tau_e the torque after mesh losses and F the modelled friction of all three bodies, both taken from
``hil.model.equations`` (``effective_torque``, ``generalized_forces``). A two-state Luenberger observer on
(L, D), D modelled constant, runs on the measured speeds and the torque applied in the last period
(the demand limited to the motor's torque limit); both its poles sit at exp(-bandwidth dt), so D_hat
follows a load step like a critically damped second-order filter of that bandwidth. It needs no clutch
model at all, so it serves every clutch type (viscous, MR, friction in stick or slip) unchanged.
D_hat is reported as T_hat.

Quasi-stationary feedforward (model.md, steady state: at constant speeds the drive is a 1:1 torque
balance, tau_m = T_L; in a steady acceleration alpha with constant slip all three bodies accelerate
together, so the motor supplies J_total alpha more): tau_ff is the motor torque whose mesh-loss-reduced
value is D_hat + F(w) + J_total dw_ref, the rate term limited to torque_max.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hil.config import Config
from hil.errors import ConfigError
from hil.model import Params, equations as eq

FLOAT = eq.FLOAT
_tanh = math.tanh
_torque_limit, _effective_torque, _generalized_forces = eq.torque_limit, eq.effective_torque, eq.generalized_forces


@dataclass(frozen=True)
class Plant:
    """The numbers of the drive the strategies use (from the config)."""

    p: Params
    dt: float  # s, control period
    J_total: float  # kg m^2, J_m + J_f + J_o: the drive as one rigid body (clutch stuck or steady slip)
    c_min: float  # N m s/rad
    c_max: float
    c_fixed: float  # the coupling of baseline and of exchange: off
    exchange: bool
    tau_max: float  # N m
    speed_limit: float  # rad/s, the motor speed the predictive strategy keeps below (soft)
    config_range: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the config's (c_min, c_max, c_fixed)


def adapted_plant(plant: Plant, p: Params) -> Plant:
    """The plant on the adapted Params ``p`` (the service's adaptation): a viscous clutch's coupling range
    kept within what p's table reaches (its first value .. its value at current_max: a clutch at 0.7 of its
    law reaches 0.7 of the config's coupling), never wider than the config's; c_fixed within it. An MR or
    friction clutch emulates a coupling at the slip, so its range stays the config's (the inverse uses p)."""
    from dataclasses import replace

    c_min, c_max, c_fixed = plant.config_range
    if p.clutch == "viscous":
        y_hi = float(eq.table_value(FLOAT, p.table_x, p.table_y, p.i_max))
        c_max = max(min(c_max, y_hi), 1e-9)
        c_min = min(max(c_min, float(p.table_y[0])), c_max)
        c_fixed = clamp(c_fixed, c_min, c_max)
    return replace(plant, p=p, c_min=c_min, c_max=c_max, c_fixed=c_fixed)


def resolve_plant(cfg: Config, dt: float, *, p: Params) -> Plant:
    """Plant constants (``p``: the model parameters of ``cfg``, built once by the caller); raises
    ConfigError naming the key when control settings contradict the clutch."""
    cc = cfg.control
    c_min, c_max = cfg.clutch.coupling_min, cfg.clutch.coupling_max
    c_fixed = c_max if cc.fixed_coupling is None else cc.fixed_coupling
    if not c_min <= c_fixed <= c_max:
        raise ConfigError([f"{cfg.source}: control.fixed_coupling = {c_fixed:g}: must be within "
                           f"clutch.coupling_min .. clutch.coupling_max ({c_min:g} .. {c_max:g})"])
    if not dt > 0:
        raise ConfigError([f"{cfg.source}: control period = {dt!r}: must be > 0"])
    pc = cc.predictive
    speed_limit = pc.speed_fraction * cfg.motor.speed_max
    return Plant(p=p, dt=float(dt), J_total=p.J_m + p.J_f + p.J_o, c_min=c_min, c_max=c_max, c_fixed=c_fixed,
                 exchange=cc.exchange, tau_max=p.tau_max, speed_limit=speed_limit,
                 config_range=(c_min, c_max, c_fixed))


def motor_torque_for(p: Params, tau_e: float, w_m: float) -> float:
    """Inverse of equations.effective_torque: the tau_m whose torque after mesh losses is tau_e.
    tau_e(tau) = tau (1 - k) for tau >= 0 and tau (1 + k) for tau < 0, k = (1 - eta) sg(w_m), |k| < 1:
    monotone, so the inverse is exact."""
    k = (1.0 - p.eta) * _tanh(w_m / p.w_eps)
    return tau_e / (1.0 - k) if tau_e >= 0.0 else tau_e / (1.0 + k)


class Estimator:
    """Load observer, filtered tracking-error rate and reference rate (see the module docstring).

    Per cycle: ``measure(fb, w_ref, dw_ref)`` then, once the command is decided, ``applied(tau_demand,
    w_m)`` so the observer knows the torque that acts over the coming period.
    """

    def __init__(self, plant: Plant, bandwidth: float, derivative_tau: float):
        self.plant = plant
        p = plant.p
        self.p = p
        dt = plant.dt
        self.dt = dt
        pole = math.exp(-bandwidth * dt)
        self.l1 = 1.0 - pole * pole  # momentum correction gain
        self.l2 = (1.0 - pole) ** 2 / dt  # disturbance correction gain (per N m s of innovation)
        self.alpha = dt / (derivative_tau + dt)  # derivative filter weight
        self.J_m, self.J_f, self.J_o = p.J_m, p.J_f, p.J_o
        self.reset()

    def reset(self) -> None:
        self.ready = False
        self.bad = 0  # measurements not taken (non-finite)
        self.gap = 0  # periods since the last good measurement
        self.w_m = self.w_f = self.w_o = 0.0  # the last good measured speeds
        self.L_hat = 0.0
        self.T_hat = 0.0
        self.F = 0.0
        self.tau_e = 0.0  # torque after mesh losses applied over the current period
        self.e = 0.0
        self.de = 0.0
        self.w_ref = 0.0
        self.dw_ref = 0.0

    def measure(self, w_m: float, w_f: float, w_o: float, w_ref: float, dw_ref: float | None) -> None:
        """Take this cycle's measurement. A non-finite value (a speed not yet valid, a NaN reference) is
        not taken: the estimates and the speeds the laws use (self.w_m, w_f, w_o) stay at the last good
        ones and ``bad`` counts it, so one bad sample never poisons the observer."""
        L = self.J_m * w_m + self.J_f * w_f + self.J_o * w_o
        if not (L - L == 0.0 and w_ref - w_ref == 0.0 and (dw_ref is None or dw_ref - dw_ref == 0.0)):
            self.bad += 1
            if self.ready:  # the model alone carries the momentum over the missing sample
                self.L_hat += self.dt * (self.tau_e - self.F - self.T_hat)
                self.gap += 1
            return
        self.w_m, self.w_f, self.w_o = w_m, w_f, w_o
        # F(w) = -(Q_m + Q_f + Q_o) with no motor, clutch or load torque: the modelled friction of the drive
        # referred to its total momentum
        q_m, q_f, q_o = _generalized_forces(self.p, FLOAT, w_m, w_f, 0.0, 0.0, 0.0)
        F = -(q_m + q_f + q_o)
        e = w_ref - w_o
        if not self.ready:
            self.ready = True
            self.L_hat, self.T_hat, self.F = L, 0.0, F
            self.e, self.de = e, 0.0
            self.w_ref, self.dw_ref = w_ref, (0.0 if dw_ref is None else dw_ref)
            return
        dt, a = self.dt, self.alpha
        L_pred = self.L_hat + dt * (self.tau_e - 0.5 * (self.F + F) - self.T_hat)
        nu = L - L_pred
        self.L_hat = L_pred + self.l1 * nu
        self.T_hat -= self.l2 * nu
        self.F = F
        gap = self.gap
        if gap:
            span = dt * (1 + gap)  # time since the last good sample
            self.gap = 0
        else:
            span = dt  # dt * 1: the same number
        self.de += a * ((e - self.e) / span - self.de)
        self.e = e
        if dw_ref is None:
            self.dw_ref += a * ((w_ref - self.w_ref) / span - self.dw_ref)
        else:
            self.dw_ref = dw_ref
        self.w_ref = w_ref

    def applied(self, tau_demand: float, w_m: float, lim: float | None = None) -> None:
        """``lim``: eq.torque_limit at ``w_m`` when the caller has it already."""
        if lim is None:
            lim = _torque_limit(self.p, FLOAT, w_m)
        tau = lim if tau_demand > lim else (-lim if tau_demand < -lim else tau_demand)
        self.tau_e = _effective_torque(self.p, FLOAT, tau, w_m)

    def feedforward(self, w_m: float, accel: bool) -> float:
        """Quasi-stationary motor torque: load estimate + friction + J_total dw_ref (limited to torque_max)."""
        tau_e = self.T_hat + self.F
        if accel:
            acc = self.plant.J_total * self.dw_ref
            lim = self.plant.tau_max
            tau_e += lim if acc > lim else (-lim if acc < -lim else acc)
        return motor_torque_for(self.p, tau_e, w_m)


def refresh_params(obj, p: Params, _seen: set | None = None) -> None:
    """Rebind the model parameters ``p`` in ``obj`` and in the parts it holds (Strategy.set_params): each
    attribute that is a Params is replaced by ``p``; a Plant by ``adapted_plant``; the load observer
    (Estimator), a ClutchMap, the predictive solver (anything with ``set_params``) and a strategy inside
    (a fallback) are refreshed the same way, each once. Only the clutch table and the friction may differ
    from the Params the strategy was built on (the adaptation's factors): the inertias, gear, limits and
    lags are what the strategies' gains were derived from."""
    seen = set() if _seen is None else _seen
    if id(obj) in seen:
        return
    seen.add(id(obj))
    for name, v in list(vars(obj).items()):
        if isinstance(v, Params):
            setattr(obj, name, p)
        elif isinstance(v, Plant):
            setattr(obj, name, adapted_plant(v, p))
        elif isinstance(v, Estimator):
            refresh_params(v, p, seen)
        elif hasattr(v, "set_params") and not isinstance(v, type) and id(v) not in seen:
            seen.add(id(v))
            v.set_params(p)


def reference_parts(ref) -> tuple[float, float | None, object]:
    """(w, dw or None, preview or None) of a Reference or a plain number."""
    if isinstance(ref, (int, float)):
        return float(ref), None, None
    return ref.w, ref.dw, ref.preview


def clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)
