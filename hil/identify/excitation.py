"""The scenario section ``excitation:`` (an identification run) and the loop that runs it.

An identification run must move every parameter's effect above the measurement noise while staying
safe on a drive whose numbers are not known yet. So no strategy runs (they stand on the config being
fitted); instead a low-bandwidth speed loop holds the motor speed on a slow setpoint and excitation is
added on the motor torque and the clutch current::

    excitation:
      speed: SIGNAL            # motor speed setpoint, fraction of motor.speed_max (clamped to speed_limit)
      motor_torque: SIGNAL     # torque added to the loop's, fraction of motor.torque_max
      clutch_current: SIGNAL   # coil current setpoint, fraction of clutch.current_max (clamped to 0..1)
      bandwidth: 3.0           # rad/s: the loop's bandwidth on the rigid drive (clutch stuck)
      speed_limit: 0.5         # fraction of motor.speed_max the setpoint never exceeds
      torque_limit: 0.95       # fraction of motor.torque_max the loop's own torque never exceeds

Everything is in fractions of the pair's limits, so one file excites every pair safely. The loop is a PI
on the measured motor speed w_m (the one speed the motor torque always reaches, whatever the clutch does):

    tau = sat(kp e + I) + motor_torque(t) torque_max,   e = w_sp - w_m,   I += ki e dt (conditional)

with kp = bandwidth J_rigid, ki = kp bandwidth / 4 (J_rigid = J_m + J_f + J_o of the config: a clutch
that sticks makes the drive one body; with the clutch released the motor side is lighter and the same
gains give a faster loop, J_rigid / J_light times, about 50 on the shipped pairs). The sum is limited to
torque_max (the service then applies the power limit). The clutch is dissipative (T_c s >= 0), so with
the motor speed bounded the flywheel and the output stay within the motor's speed range too.

The section is read by ``hil.scenario`` (``Excitation``). The service runs the loop in place of a
strategy (``hil run --scenario``), with every watchdog active; ``hil simulate`` runs it on the model alone
(``hil.sim``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hil.scenario import Excitation

BLOCK = 1000  # cycles of setpoints evaluated at once (signals are pure functions of time)
PRECOMPUTE = 600.0  # s: a run up to this long has all its setpoints evaluated before the loop starts


class ExcitationLoop:
    """The identification loop of one drive (pure, deterministic; floats on the hot path). p: the drive's
    Params (Params.from_config(cfg), built once by the owner); duration (s): the run's, when known, to
    evaluate every setpoint up front (up to PRECOMPUTE s; later cycles in blocks of BLOCK)."""

    def __init__(self, cfg: Any, period: float, exc: Excitation, *, p: Any, duration: float | None = None):
        self.exc = exc
        self.period = float(period)
        J_rigid = p.J_m + p.J_f + p.J_o
        self.kp = exc.bandwidth * J_rigid
        self.ki = self.kp * exc.bandwidth / 4.0
        self.w_scale = cfg.motor.speed_max
        self.w_lim = exc.speed_limit * cfg.motor.speed_max
        self.tau_max = p.tau_max
        self.tau_loop = exc.torque_limit * p.tau_max
        self.i_max = p.i_max
        self._k0 = self._k1 = -1
        if duration is not None and 0 < duration <= PRECOMPUTE:
            # the whole run's setpoints now, before the loop starts: no block evaluation inside the 1 kHz cycle
            self._fill(0, int(round(duration / self.period)) + BLOCK)
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0

    def _fill(self, cycle: int, n: int = BLOCK) -> None:
        k0 = max(0, cycle)
        t = np.round((k0 + np.arange(n)) * self.period, 12)
        self._w = np.clip(np.asarray(self.exc.speed(t), float) * self.w_scale, -self.w_lim, self.w_lim).tolist()
        self._tau = (np.asarray(self.exc.motor_torque(t), float) * self.tau_max).tolist()
        self._i = (np.clip(np.asarray(self.exc.clutch_current(t), float), 0.0, 1.0) * self.i_max).tolist()
        self._k0, self._k1 = k0, k0 + n

    def setpoints(self, cycle: int) -> tuple[float, float, float]:
        """(motor speed setpoint rad/s, added torque N m, coil current setpoint A) of a cycle."""
        if not self._k0 <= cycle < self._k1:
            self._fill(cycle)
        j = cycle - self._k0 if cycle >= 0 else 0
        return self._w[j], self._tau[j], self._i[j]

    def update(self, cycle: int, w_m: float) -> tuple[float, float, float]:
        """(motor torque demand N m, coil current setpoint A, motor speed setpoint rad/s) for one cycle."""
        w_sp, tau_add, i_sp = self.setpoints(cycle)
        e = w_sp - w_m
        if e != e:  # no speed: hold the integral, no proportional action (the service trips on it)
            e = 0.0
        lim = self.tau_loop
        u = self.kp * e + self.integral
        if not ((u >= lim and e > 0.0) or (u <= -lim and e < 0.0)):
            acc = self.integral + self.ki * e * self.period
            self.integral = lim if acc > lim else (-lim if acc < -lim else acc)
        u = lim if u > lim else (-lim if u < -lim else u)
        tau = u + tau_add
        tm = self.tau_max
        tau = tm if tau > tm else (-tm if tau < -tm else tau)
        return tau, i_sp, w_sp
