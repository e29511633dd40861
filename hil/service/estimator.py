"""What the strategies get from the frames: the monitor's estimator (``FeedbackMonitor.estimator``).

    est = make_estimator(cfg, p, period)          # service.estimator.kind
    fb = est.feedback(mon, cycle)                 # once per cycle, the cycle's frames taken (monitor.observe)
    est.commanded(motor_mode, clutch_mode, tau, i)   # the DriveCmd just sent: it acts over the coming period

Kinds (``service.estimator.kind``):

* ``kalman`` (default): an extended Kalman filter on hil.model fuses the three encoder speeds, predicting
  with the commands sent; its estimates are of now (ages 0), a missing frame is bridged by its prediction;
* ``measured``: the frames' values as they come; a MotorFb or EncoderFb missing this cycle is bridged by the
  filter's prediction (the filter runs underneath); the coil current as ClutchFb reports it, with its age;
* ``held``: the frames' values held until the next (no model: a missing frame is only older).

``bridged`` (the telemetry's column): which feedback the cycle's values carried forward by the model
because its frame was missing: 1 MotorFb, 2 EncoderFb, 3 both (always 0 with ``held``).

The filter. State x = (w_m, w_f, T_L): the motor and flywheel speeds (the drive's two degrees of freedom;
w_o = a w_m + b w_f by Willis) and the load torque on the output, which the controller does not know,
modelled as a random walk. Beside it, as the plant integrator carries them (no covariance): the
delivered motor torque, the coil current and a friction clutch's stick/slip mode; the torque and the
current are reset to the drivers' reports when a fresh MotorFb / ClutchFb comes (between ClutchFb frames,
every 10 ms, the current is carried forward through the coil model by the setpoints sent).

* Prediction: one control period of the plant's own integrator (``hil.model.integrator.period_expr``:
  RK4 substeps, the current loop and coil lags, the torque limit, the clutch law of the configured type,
  the friction clutch's event-located stick-slip) with the DriveCmd sent (torque demand, coil current
  setpoint; 0 with the motor OFF or the clutch RELEASEd, the present current when HELD) and the load
  estimate; the covariance through its Jacobian (CasADi AD) plus process noise ``model_noise^2 dt`` on
  each speed and ``load_noise^2 dt`` on T_L. A friction clutch enters each period stuck when the estimated
  slip is under ``control.slip_floor`` and the torque that keeps it stuck is within its capacity (then
  from the momentum-conserving projection onto zero slip), else slipping.
* Correction: each of the three speeds as its drive reports it (``drivers:``): the M-method speed is the
  mean over its window of W periods, so its model is w - (W dt / 2) dw/dt at the sample (dw/dt by the
  model); a PLL's speed (type 2: no lag at a constant acceleration) is w. Noise: the count's
  quantisation, uniform over one count, variance (2 pi / cpr)^2 / 12 of the angle, through the drive's
  estimator (the sum of squares of its speed response to one count: 2 / (W dt)^2 for the M-method, q^2 / 6
  with q = 2 pi / (cpr W dt) its speed quantum; the PLL's from its loop), plus the DBC's resolution^2 / 12;
  treated as white (the M-method's is not: consecutive errors cancel, which only makes the filter
  conservative). One scalar update per measurement present this cycle (a good frame since the last
  cycle, a finite value); a missing one is not applied, and the prediction alone carries it.
* Guard: an innovation beyond ``RESET_SIGMA`` standard deviations (the model lost the drive: a wrong
  config, a driver that stopped obeying) starts the filter again from the measurements (counted).

Adaptation (``service.adaptation`` monitor or on): a second filter, the learner (hil.service.learner), runs
the step with ``_build``'s adapt: its state carries ADAPTED, factors on the config's clutch table and on the
motor's and the flywheel's friction, after T_L; random walks only while a period excites them (otherwise
held: gain, process noise and Jacobian column zero, Joseph's form; no gain after an innovation beyond
CALM_SIGMA), within BOUNDS; ``adapted()`` gives them with their sd. This filter carries none: it predicts
with the config's model times the factors handed over (``use``), the config's own until then.

One compiled CasADi call per cycle (``hil.codegen``, cached; evaluated in process without a compiler),
structure keyed by the clutch type, table length and substeps: ``benchmarks/bench_control.py`` times it.
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.config import Config
from hil.control.types import Feedback
from hil.model import Params, equations as eq
from hil.model.encoder import Pll
from hil.model.integrator import IX, NX, choose_substeps, compile_function, period_expr
from hil.codegen import BUILD_LOCK
from hil.protocol.messages import ClutchMode, MotorMode
from hil.service.learner import (ADAPTED, BOUNDS, CALM_SIGMA, NADAPT, NTHETA_ADAPT, PRIOR_SD, SLIP_SIGMA,  # noqa: F401
                                 TURN_NOISE, Learner, start_state)

log = logging.getLogger("hil.service")

NAN = math.nan
KINDS = ("kalman", "measured", "held")
RESET_SIGMA = 60.0  # an innovation this many standard deviations off: the filter starts again
TORQUE, CURRENT, HOLD = MotorMode.TORQUE, ClutchMode.CURRENT, ClutchMode.HOLD  # the modes, looked up once
MAX_GAP = 1000  # periods predicted at most between two cycles (a longer gap: the filter starts again)
TWO_PI = 2.0 * math.pi
CHANNELS = ("w_m", "w_f", "w_o")  # MotorFb w_m, EncoderFb w_f and w_o
# theta: model_noise, load_noise, slip floor, period; then per channel: variance, lag, PLL kp, ki, detector noise
NTHETA = 4 + 5 * 3


@dataclass(frozen=True)
class Channel:
    """One reported speed as the drive computes it: ``kind`` m_method or pll (hil.model.encoder)."""

    kind: str
    var: float  # (rad/s)^2: the reported value's noise (M-method: the count's through the window; PLL: the DBC's)
    lag: float  # s: the M-method's window mean behind the sample (PLL: 0, its states are the filter's)
    kp: float = 0.0  # the PLL's gains (1/s, 1/s^2) and the variance of its detector's quantisation (rad^2)
    ki: float = 0.0
    detector_var: float = 0.0


def channels(cfg: Config, period: float) -> tuple[Channel, Channel, Channel]:
    """The three reported speeds (w_m, w_f, w_o) as the drives compute them (``drivers:``): each one's noise:
    the count's quantisation, uniform over one count, variance (2 pi / cpr)^2 / 12 of the angle, through
    the M-method's difference (2 / (W dt)^2: q^2 / 6, q the speed quantum), or, for a PLL, entering its
    detector (twice that: the count's and the position estimate's own rounding); plus the DBC's
    resolution^2 / 12 of each signal."""
    from hil.protocol.codec import get_codec

    codec = get_codec(cfg.can.dbc or None)
    d = cfg.drivers
    res = (codec.spec("MotorFb").signal("w_m").resolution, codec.spec("EncoderFb").signal("w_f").resolution,
           codec.spec("EncoderFb").signal("w_o").resolution)
    out = []
    for (cpr, drv), r in zip(((cfg.motor.encoder_cpr, d.motor), (d.encoder.cpr, d.encoder), (d.encoder.cpr, d.encoder)),
                             res):
        q_var = (TWO_PI / cpr) ** 2 / 12.0
        if drv.speed_estimator == "pll":
            pll = Pll(period, drv.pll_bandwidth)
            out.append(Channel("pll", r * r / 12.0, 0.0, pll.kp, pll.ki, 2.0 * q_var))
        else:
            W = drv.speed_window
            out.append(Channel("m_method", q_var * 2.0 / (W * period) ** 2 + r * r / 12.0, 0.5 * W * period))
    return out[0], out[1], out[2]


_FUNCTIONS: dict[tuple, Any] = {}


def ekf_function(p: Params, substeps: int, pll: tuple[bool, bool, bool] = (False, False, False),
                 compile: bool | None = None, adapt: bool = False):
    """The filter's step as one CasADi function (compiled when possible), built once per structure (the
    clutch type and table length, the substeps, which channels are a PLL):

    step(x[n], P[n*n], act[2], u[2], z[3], m[3], p, theta) -> (x+[n], P+[n*n], act+[2], nu[3])

    x = (w_m, w_f, T_L, then the position error and speed of each PLL channel) at the last cycle, P its
    covariance (row-major); act = (delivered torque, coil current) then; u = (torque demand, coil setpoint)
    sent; z = (w_m, w_f, w_o) as reported now and m their masks (1: present); p = Params.vector(); theta
    (NTHETA). Out: the posterior at this cycle, the actuators now, each innovation in standard deviations
    (0 where absent).

    adapt: x carries the ADAPTED factors after T_L (random walks, ``clutch_drift`` / ``friction_drift``
    per sqrt(s)) and theta NTHETA_ADAPT more numbers; see ``_build``."""
    key = (p.clutch, p.n_table, substeps, tuple(pll), compile, adapt)
    found = _FUNCTIONS.get(key)
    if found is not None:
        return found
    with BUILD_LOCK:
        if key not in _FUNCTIONS:
            _FUNCTIONS[key] = compile_function(_build(p, substeps, tuple(pll), adapt), compile)
        return _FUNCTIONS[key]


def _build(p: Params, substeps: int, pll: tuple[bool, bool, bool], adapt: bool = False):
    """The step (ekf_function). With ``adapt`` the state carries the factors k = (k_c, k_m, k_f) of ADAPTED
    after T_L: the prediction runs on the config's law and friction times them; each is a random walk whose
    noise, and whose share of every correction, is switched on only while the period excites it (the
    clutch: |T_c| of the config's law at the period's current and slip above a threshold, i.e. a current and
    a slip, a friction plate slipping; a shaft's friction: the shaft turning faster than a threshold), so an
    unexcited factor holds, and its covariance with it; the covariance then follows the gain used (Joseph's
    form), and each factor is kept within its bounds."""
    import casadi as ca
    from types import SimpleNamespace

    view0, pv = Params.symbolic(p.n_table, p.clutch)
    ops = eq.casadi_ops()
    na = NADAPT if adapt else 0
    n = 3 + na + 2 * sum(pll)
    x = ca.SX.sym("x", n)
    Pm = ca.reshape(ca.SX.sym("P", n * n), n, n).T
    act, u, z, m = (ca.SX.sym(name, size) for name, size in (("act", 2), ("u", 2), ("z", 3), ("m", 3)))
    th = ca.SX.sym("theta", NTHETA + (NTHETA_ADAPT if adapt else 0))
    q_w, q_L, floor, dt = th[0], th[1], th[2], th[3]
    var, lag, kp, ki, qn = ([th[4 + 5 * j + f] for j in range(3)] for f in range(5))
    tau0, i0 = act[0], act[1]
    if adapt:  # the model the filter predicts with: the config's clutch table and friction times the factors,
        # held over the period as symbols of their own (ks: x[3:6] substituted at the end), so the integrator is
        # differentiated with respect to the speeds and the load only; the factors' columns of the Jacobian are
        # the sensitivity over one period at its start (dt d(dw/dt)/dk: the factors move slowly, their
        # covariance with the speeds is carried through the speeds' exact Jacobian period after period)
        ks = ca.SX.sym("k", na)
        k_c, k_m, k_f = ks[0], ks[1], ks[2]
        view = SimpleNamespace(**view0.__dict__)
        view.table_y = tuple(k_c * y for y in view0.table_y)
        view.b_m, view.T_dm = k_m * view0.b_m, k_m * view0.T_dm
        view.b_f, view.T_df = k_f * view0.b_f, k_f * view0.T_df
    else:
        view = view0

    def full(w_m, w_f, mode):
        """The integrator's state at these speeds, the angles from 0 (their increments come out)."""
        xs = [0.0] * NX
        xs[IX["w_m"]], xs[IX["w_f"]], xs[IX["tau_m"]], xs[IX["i_clutch"]], xs[IX["mode"]] = w_m, w_f, tau0, i0, mode
        return ca.vertcat(*xs)

    w_m, w_f, T_L = x[0], x[1], x[2]
    if p.clutch == "friction":  # the mode this period starts in (see the module docstring)
        s = eq.slip(view, w_m, w_f)
        _, T_stick = eq.locked(view, ops, w_m, w_f, tau0, T_L)
        cap = eq.clutch_capacity(view, ops, i0)
        stuck = ca.logic_and(ops.fabs(s) < floor, ops.fabs(T_stick) <= cap)
        mode = ops.if_else(stuck, 0.0, ops.if_else(ops.fabs(s) >= floor, ops.sign(s), ops.sign(T_stick)))
        J_tot = view.J_m + view.J_f + view.J_o
        w_lock = ((view.J_m + view.a * view.J_o) * w_m + (view.J_f + view.b * view.J_o) * w_f) / J_tot
        w_m, w_f = ops.if_else(stuck, w_lock, w_m), ops.if_else(stuck, w_lock, w_f)
    else:
        mode = 0.0
    x1 = period_expr(view, full(w_m, w_f, mode), u[0], u[1], T_L, dt / substeps, substeps)
    gates = []
    if adapt:  # what this period excites (at its start): the clutch's torque by the config's law, the shafts
        s0 = eq.slip(view0, w_m, w_f)
        if p.clutch == "viscous":
            T_unit = eq.clutch_capacity(view0, ops, i0) * s0
        elif p.clutch == "mr":
            T_unit = eq.clutch_capacity(view0, ops, i0) * ops.tanh(s0 / view0.s_eps)
        else:  # a friction plate shows its capacity only while slipping; it tells it in a direction known for sure
            cap0 = eq.clutch_capacity(view0, ops, i0)
            T_unit = cap0 * ops.fabs(mode)
            var_s = view0.a ** 2 * (Pm[0, 0] + Pm[1, 1] - 2 * Pm[0, 1])
            sure = ops.if_else(s0 * s0 > th[NTHETA + 9] ** 2 * var_s, 1.0, 0.0)
        T_gate, w_gate = th[NTHETA + 2], th[NTHETA + 3]
        # a shaft's friction is told from the other's and the load's only while the clutch slips (a stiff clutch
        # makes one body) and carries no torque to speak of: in the one balance the load leaves,
        # b Q_m - a Q_f = b tau_e - b F_m + a F_f + a T_c (docs/estimator.md), the clutch factor's random walk
        # takes up any slow residual while T_c is not ~0, and its uncertainty a sd(k_c) |T_c| must be below
        unsure2 = (view0.a * T_unit) ** 2 * Pm[3, 3]  # (a sd(k_c) T_c)^2, N^2 m^2
        F_m0 = view0.b * (view0.b_m * ops.fabs(w_m) + view0.T_dm)  # the shafts' shares by the config, N m
        F_f0 = view0.a * (view0.b_f * ops.fabs(w_f) + view0.T_df)
        free = ca.logic_and(ops.fabs(s0) > w_gate, ops.fabs(T_unit) <= T_gate)  # slipping, the clutch released
        gates = [ops.if_else(ops.fabs(T_unit) > T_gate, 1.0, 0.0) * (sure if p.clutch == "friction" else 1.0),
                 ops.if_else(ca.logic_and(ca.logic_and(ops.fabs(w_m) > w_gate, free), unsure2 < F_m0 ** 2), 1.0, 0.0),
                 ops.if_else(ca.logic_and(ca.logic_and(ops.fabs(w_f) > w_gate, free), unsure2 < F_f0 ** 2), 1.0, 0.0)]
    # each drive's PLL over the period, sampling the count at its end (hil.model.encoder.Pll, linear):
    # d = e + dtheta - dt v; e' = (1 - dt kp) d; v' = v + dt ki d; its detector's rounding enters d
    dth = (x1[IX["th_m"]], x1[IX["th_f"]], eq.output_speed(view, x1[IX["th_m"]], x1[IX["th_f"]]))
    rows = [x1[IX["w_m"]], x1[IX["w_f"]], T_L]  # the load: a random walk
    q_ws = q_w * q_w * dt
    if adapt and p.clutch == "friction":  # where the plate carries torque and its slip's sign is unsure, it sticks and
        # slips by turns a period off the model's: that error is the learner's speeds' (x TURN_NOISE^2), not its factor's
        q_ws = q_ws * ops.if_else(ca.logic_and(cap0 > T_gate, sure == 0.0), th[NTHETA + 10] ** 2, 1.0)
    qdiag = [q_ws, q_ws, q_L * q_L * dt]
    if adapt:  # the factors: random walks while excited, held otherwise
        q_c, q_f = th[NTHETA], th[NTHETA + 1]
        rows += [x[3], x[4], x[5]]
        qdiag += [gates[0] * q_c * q_c * dt, gates[1] * q_f * q_f * dt, gates[2] * q_f * q_f * dt]
    where: list[int | None] = []
    k = 3 + na
    for j in range(3):
        if not pll[j]:
            where.append(None)
            continue
        e, v = x[k], x[k + 1]
        d = e + dth[j] - dt * v
        rows += [(1 - dt * kp[j]) * d, v + dt * ki[j] * d]
        qdiag += [0.0, 0.0]
        where.append(k)
        k += 2
    xp = ca.vertcat(*rows)
    F = ca.jacobian(xp, x)
    if adapt:  # the factors' columns: one period's sensitivity at its start
        dws = _aux(view, ops, ca.vertcat(w_m, w_f, tau0, i0, mode), T_L)[3:5]
        # an unexcited factor is held as known over the period (column 0: no widening of the speeds' covariance)
        F[0:2, 3:3 + na] = dt * ca.jacobian(ca.vertcat(*dws), ks) * ca.repmat(ca.horzcat(*gates), 2, 1)
    Q = ca.diag(ca.vertcat(*qdiag))
    for j, k in enumerate(where):
        if k is not None:  # the detector's noise: G = (-dt kp, dt ki)
            g = ca.vertcat(-dt * kp[j], dt * ki[j])
            Q[k:k + 2, k:k + 2] = Q[k:k + 2, k:k + 2] + qn[j] * ca.mtimes(g, g.T)
    Pp = ca.mtimes([F, Pm, F.T]) + Q
    act1 = ca.vertcat(x1[IX["tau_m"]], x1[IX["i_clutch"]])

    # measurements: an M-method speed is the mean over its window (w - lag dw/dt by the model at the sample),
    # linearised at the prediction; a PLL's is its speed state
    y = ca.SX.sym("y", 3)
    xy = ca.vertcat(y[0], y[1], x1[IX["tau_m"]], x1[IX["i_clutch"]], x1[IX["mode"]])
    _, _, _, dw_m, dw_f = _aux(view, ops, xy, y[2])
    w_o = eq.output_speed(view, y[0], y[1])
    hy = ca.vertcat(y[0] - lag[0] * dw_m, y[1] - lag[1] * dw_f, w_o - lag[2] * eq.output_speed(view, dw_m, dw_f))
    Hy = ca.substitute(ca.jacobian(hy, y), y, xp[:3])
    h0 = ca.substitute(hy, y, xp[:3])
    xk, Pk = xp, Pp
    nus = []
    calm = 1.0  # adapt: no innovation of this period beyond calm_sigma standard deviations so far
    calm_sigma2 = th[NTHETA + 8] ** 2 if adapt else 0.0
    for j in range(3):
        if where[j] is None:
            # (the factors reach a reported speed through the state; their direct share, through the M-method's
            # lag term, W dt / 2 times their effect on the acceleration, is left out: it is half a period's
            # worth of what one period's prediction carries, and its derivative would double the step's cost)
            Hj = ca.horzcat(Hy[j, :], ca.SX(1, n - 3))
            hj = h0[j] + ca.mtimes(Hj, xk - xp)
        else:
            Hj = ca.SX(1, n)
            Hj[0, where[j] + 1] = 1.0
            hj = xk[where[j] + 1]
        PH = ca.mtimes(Pk, Hj.T)
        S = ca.mtimes([Hj, PH]) + var[j]
        nu = z[j] - hj
        K = PH / S * m[j]
        if adapt:  # an unexcited factor takes no share of the correction (a suboptimal gain: Joseph's form), nor
            # any after an innovation beyond CALM_SIGMA this period (a load step: no evidence on the factors)
            calm = calm * ops.if_else(m[j] * nu * nu < calm_sigma2 * S, 1.0, 0.0)  # (an absent one: 0)
            K = ca.vertcat(K[:3], *[K[3 + a] * gates[a] * calm for a in range(na)], K[3 + na:])
            Pk = Pk - ca.mtimes(K, PH.T) - ca.mtimes(PH, K.T) + ca.mtimes(K, K.T) * S
        else:
            Pk = Pk - ca.mtimes(K, K.T) * S
        xk = xk + K * nu
        nus.append(nu / ca.sqrt(S) * m[j])
    Pk = 0.5 * (Pk + Pk.T)
    if adapt:  # never outside the physical bounds
        lo_c, hi_c, lo_f, hi_f = (th[NTHETA + 4 + k] for k in range(4))
        xk = ca.vertcat(xk[:3], ops.fmin(ops.fmax(xk[3], lo_c), hi_c), ops.fmin(ops.fmax(xk[4], lo_f), hi_f),
                        ops.fmin(ops.fmax(xk[5], lo_f), hi_f), xk[6:])
    outs = [xk, ca.reshape(Pk.T, n * n, 1), act1, ca.vertcat(*nus)]
    if adapt:  # the factors held over the period are the state's
        outs = ca.substitute(outs, [ks], [x[3:3 + na]])
    tag = f"{p.clutch}{p.n_table}s{substeps}" + "".join("p" if f else "m" for f in pll) + ("a" if adapt else "")
    return ca.Function(f"hil_ekf_{tag}", [x, ca.reshape(Pm.T, n * n, 1), act, u, z, m, pv, th], outs, {"cse": True})


def _aux(p, ops, xy, T_L):
    """(tau, i, T_c, dw_m, dw_f) at (w_m, w_f, tau, i, mode) (hil.model.integrator.sample_aux's order)."""
    from hil.model.integrator import sample_aux

    xs = [xy[0], xy[1], 0.0, 0.0, xy[2], xy[3], xy[4]]
    return sample_aux(p, ops, xs, T_L)


class Held:
    """The latest good frames' values as they are: each value held until its next frame, with its age (s
    since the frame of its cycle). No model: a missing frame is only older, never bridged."""

    kind = "held"
    bridged = 0
    T_L = NAN
    adapting = False
    adapt_row = (NAN,) * 6  # the telemetry's adaptation columns (none here)

    def __init__(self, period: float):
        self.period = period
        self.meas: Feedback | None = None  # the latest frames' values (the Feedback itself here)
        self.tau_m = NAN  # the latest torque report (a MotorFb with tau_m nan carries none: ODrive, drives.md)

    def commanded(self, motor_mode: MotorMode, clutch_mode: ClutchMode, tau: float, i: float) -> None:
        pass

    def feedback(self, mon: Any, cycle: int) -> Feedback:
        m, e, c = mon.mfb, mon.efb, mon.cfb
        per = self.period
        age_e = (cycle - mon.w_encoder.fresh_cycle) * per
        if m is not None and m.tau_m == m.tau_m:
            self.tau_m = m.tau_m
        fb = self.meas = Feedback(m.w_m if m is not None else NAN, e.w_f if e is not None else NAN,
                                  e.w_o if e is not None else NAN, c.i_clutch if c is not None else NAN,
                                  (cycle - mon.w_motor.fresh_cycle) * per, age_e, age_e,
                                  (cycle - mon.w_clutch.fresh_cycle) * per, self.tau_m)
        return fb

    def stats(self) -> dict[str, int]:
        return {}


class Kalman:
    """The filter (module docstring); ``kind`` kalman (its estimates) or measured (the frames, bridged)."""

    def __init__(self, cfg: Config, p: Params, period: float, kind: str = "kalman", compile: bool | None = None,
                 adapt: bool | None = None):
        if kind not in ("kalman", "measured"):
            raise ValueError(f"estimator kind {kind!r}")
        # the slow parameters too (service.adaptation on or monitor; ``adapt`` overrides): the learner's
        self.adapting = adapt if adapt is not None else cfg.service.adaptation != "off"
        self.kind = kind
        self.estimates = kind == "kalman"
        self.p = p
        self.a, self.b = p.a, p.b
        self.period = period
        self.held = Held(period)
        ec = cfg.service.estimator
        self.channels = chans = channels(cfg, period)
        self.pll = tuple(c.kind == "pll" for c in chans)
        self.n = n = 3 + 2 * sum(self.pll)
        self.substeps = choose_substeps(p, period)
        fun = ekf_function(p, self.substeps, self.pll, compile)
        # two sets of (x, P, act): each call reads one and writes the other (no copies)
        self._sets = [(np.zeros(n), np.zeros(n * n), np.zeros(2)) for _ in range(2)]
        self.inp = np.zeros(8)  # u (2), z (3), m (3): written per cycle
        self.pvec = p.vector()  # the model predicted with: the config's, times the factors handed over (use)
        self.theta = np.array([ec.model_noise, ec.load_noise, cfg.control.slip_floor, period]
                              + [v for c in chans for v in (c.var, c.lag, c.kp, c.ki, c.detector_var)])
        self.learner: Learner | None = None
        if self.adapting:  # drift rates, excitation thresholds (2 % of the motor's torque, 2 speed quanta), bounds
            gate_w = 2.0 * TWO_PI / (cfg.motor.encoder_cpr * period)
            extra = [ec.clutch_drift, ec.friction_drift, 0.02 * p.tau_max, gate_w, *BOUNDS[0], *BOUNDS[1], CALM_SIGMA,
                     SLIP_SIGMA, TURN_NOISE]
            self.learner = Learner(ekf_function(p, self.substeps, self.pll, compile, True), self.inp, self.pvec,
                                   np.concatenate((self.theta, extra)), n + NADAPT, NADAPT, PRIOR_SD)
        self.adapt_row = (NAN,) * 6  # (k, sd) of each factor as the service last read them (its telemetry columns)
        self.nu = np.zeros(3)
        # the inputs written in place by one struct call (exact doubles: the same bits as inp[:] = ...)
        self._put_inp = struct.Struct("8d").pack_into
        self._inp_mv = memoryview(self.inp)
        # per set: its speeds and load, its (torque, current): views fixed for the filter's life
        self._heads = [(x[:3], act) for x, _, act in self._sets]
        self._calls = []
        for k in (0, 1):
            buf, trig = fun.buffer()
            src, dst = self._sets[k], self._sets[1 - k]
            ins = (src[0], src[1], src[2], self.inp[0:2], self.inp[2:5], self.inp[5:8], self.pvec, self.theta)
            for n, a in enumerate(ins):
                buf.set_arg(n, memoryview(a))
            for n, a in enumerate((dst[0], dst[1], dst[2], self.nu)):
                buf.set_res(n, memoryview(a))
            self._calls.append((buf, trig))
        self._k = 0  # the set holding the present state
        self.load0_var = (2.0 * p.tau_max) ** 2  # the load before the first correction: anything the motor holds
        self.i_max = p.i_max
        self.resets = 0
        self.steps = 0
        self.reset()

    @property
    def x(self) -> np.ndarray:
        """(w_m, w_f, T_L, the PLL channels' position errors and speeds) now."""
        return self._sets[self._k][0]

    @property
    def P(self) -> np.ndarray:
        return self._sets[self._k][1]

    @property
    def act(self) -> np.ndarray:
        """(delivered motor torque, coil current) now."""
        return self._sets[self._k][2]

    def reset(self) -> None:
        self.ready = False
        self.cycle = -1
        self.motor_mode, self.clutch_mode, self.tau_cmd, self.i_cmd = MotorMode.OFF, ClutchMode.RELEASE, 0.0, 0.0
        self.bridged = 0
        self.T_L = NAN
        self.fb: Feedback | None = None
        self.meas: Feedback | None = None  # the latest frames' values (the telemetry's measured columns)

    def stats(self) -> dict[str, int]:
        lr = {} if self.learner is None else {"learner_resets": self.learner.resets}
        return {"estimator_steps": self.steps, "estimator_resets": self.resets, **lr}

    def adapted(self) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """(the ADAPTED factors now, their standard deviations: the learner's), None without adaptation or
        before the first frames."""
        return None if self.learner is None or not self.ready else self.learner.adapted()

    def use(self, p: Params) -> None:
        """Predict with ``p`` (the config's times the factors handed over) from the next period on."""
        self.pvec[:] = p.vector()

    def commanded(self, motor_mode: MotorMode, clutch_mode: ClutchMode, tau: float, i: float) -> None:
        """The DriveCmd just sent (its modes and setpoints): what acts over the coming period."""
        self.motor_mode, self.clutch_mode, self.tau_cmd, self.i_cmd = motor_mode, clutch_mode, tau, i

    def _start(self, mfb: Any, efb: Any, cfb: Any, learner: bool = True) -> bool:
        """The filter's first state from the frames (False while a speed is missing); the learner's too."""
        if mfb is None or efb is None:
            return False
        w_m, w_f = mfb.w_m, efb.w_f
        if not (w_m - w_m == 0.0 and w_f - w_f == 0.0):
            return False
        x, P, act = self._sets[self._k]
        w = (w_m, w_f, self.a * w_m + self.b * w_f)
        start_state(x, P, self.n, (), (), self.channels, self.pll, self.load0_var, w, (w_m, w_f, efb.w_o))
        tau = self.held.tau_m  # the latest torque report (mfb's own, unless mfb carries none)
        i = cfb.i_clutch if cfb is not None else 0.0
        act[:] = (tau if tau == tau else 0.0, i if i == i else 0.0)
        self.ready = True
        if learner:
            self._start_learner(efb)
        return True

    def _start_learner(self, efb: Any) -> None:
        if self.learner is not None:  # from the same frames (and the control filter's actuators)
            x, _, act = self._sets[self._k]
            w = (float(x[0]), float(x[1]), self.a * float(x[0]) + self.b * float(x[1]))
            self.learner.start(self.channels, self.pll, self.load0_var, w, (w[0], w[1], efb.w_o), act)

    def _one(self) -> None:
        """One period: prediction with u, correction with z where m; the posterior into the other set."""
        self._calls[self._k][1]()
        self._k ^= 1
        self.steps += 1
        if self.learner is not None:
            self.learner.step()

    def feedback(self, mon: Any, cycle: int) -> Feedback:
        if cycle == self.cycle and self.fb is not None:
            return self.fb  # asked again within the cycle (no new frames taken)
        mfb, efb, cfb = mon.mfb, mon.efb, mon.cfb
        wm, we, wc = mon.w_motor, mon.w_encoder, mon.w_clutch
        fresh_m = wm.fresh_cycle == cycle and wm.heard and mfb is not None
        fresh_e = we.fresh_cycle == cycle and we.heard and efb is not None
        gap = cycle - self.cycle
        self.cycle = cycle
        self.meas = self.held.feedback(mon, cycle)
        if not self.ready or gap > MAX_GAP or gap < 1:
            self.ready = False
            if not self._start(mfb, efb, cfb):
                self.fb = self.meas
                self.bridged = 0
                return self.fb
        else:  # gap periods since the last cycle: predictions, the last corrected by the fresh frames' values
            fresh_c = wc.fresh_cycle == cycle and wc.heard and cfb is not None
            # the setpoints the drivers act on over these periods (as the drivers read the DriveCmd)
            tau = self.tau_cmd
            u0 = tau if self.motor_mode == TORQUE and tau == tau else 0.0
            cm = self.clutch_mode
            if cm == CURRENT:
                i = self.i_cmd
                u1 = 0.0 if not i > 0.0 else (self.i_max if i > self.i_max else i)
            else:
                u1 = float(self._sets[self._k][2][1]) if cm == HOLD else 0.0
            put, mv = self._put_inp, self._inp_mv
            if gap > 1:  # cycles without a run (skipped Syncs, overruns): prediction only
                put(mv, 0, u0, u1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                for _ in range(gap - 1):
                    self._one()
            z0 = z1 = z2 = m0 = m1 = m2 = 0.0
            if fresh_m:
                w = mfb.w_m
                if w - w == 0.0:
                    z0, m0 = w, 1.0
            if fresh_e:
                w, v = efb.w_f, efb.w_o
                if w - w == 0.0:
                    z1, m1 = w, 1.0
                if v - v == 0.0:
                    z2, m2 = v, 1.0
            put(mv, 0, u0, u1, z0, z1, z2, m0, m1, m2)
            k = self._k  # one period (as _one): prediction with u, correction with z where m
            self._calls[k][1]()
            self._k = k ^ 1
            self.steps += 1
            lr = self.learner
            lost = lr is not None and lr.step(RESET_SIGMA)
            n0, n1, n2 = self.nu.tolist()  # the innovations in standard deviations
            if abs(n0) > RESET_SIGMA or abs(n1) > RESET_SIGMA or abs(n2) > RESET_SIGMA:  # nan: no reset
                self.resets += 1
                if self.resets == 1 or self.resets % 100 == 0:
                    log.warning("estimator: innovation of %.0f standard deviations: started again from the frames "
                                "(%d so far)", max(abs(n0), abs(n1), abs(n2)), self.resets)
                self._start(mfb, efb, cfb, False)
            if lost:  # each filter starts again on its own innovations only
                lr.resets += 1
                self._start_learner(efb)
            act = self._heads[self._k][1]
            acts = (act,) if lr is None else (act, lr.act)
            if fresh_m:
                tau = mfb.tau_m
                if tau == tau:
                    for a in acts:
                        a[0] = tau  # the delivered torque as the driver reports it
            if fresh_c:
                i = cfb.i_clutch
                if i == i:
                    for a in acts:
                        a[1] = i
        # the cycle's Feedback: the estimates of now (kalman), or the frames' values bridged by them (measured)
        x3, act = self._heads[self._k]
        w_m, w_f, T_L = x3.tolist()
        tau, i = act.tolist()
        self.T_L = T_L
        self.bridged = (0 if fresh_m else 1) | (0 if fresh_e else 2)
        if self.estimates:
            fb = Feedback(w_m, w_f, self.a * w_m + self.b * w_f, i, 0.0, 0.0, 0.0, 0.0, tau)
        else:
            fb = Feedback(mfb.w_m if fresh_m else w_m, efb.w_f if fresh_e else w_f,
                          efb.w_o if fresh_e else self.a * w_m + self.b * w_f,
                          cfb.i_clutch if cfb is not None else NAN, 0.0, 0.0, 0.0,
                          (cycle - wc.fresh_cycle) * self.period, tau)
        self.fb = fb
        return fb


def make_estimator(cfg: Config, p: Params, period: float, kind: str | None = None, compile: bool | None = None):
    """The estimator of ``service.estimator.kind`` (or ``kind``)."""
    kind = kind or cfg.service.estimator.kind
    if kind == "held":
        return Held(period)
    return Kalman(cfg, p, period, kind, compile)


def build_ahead(cfg: Config) -> tuple:
    """Build (or load from the compile cache) the filter's compiled step for ``cfg`` at the service's
    period, as the service will ask for it (``hil build``, ``hil run`` before the bus): the hil.codegen.Built
    records of what was loaded (none with service.estimator.kind held)."""
    from hil import codegen

    seen = len(codegen.builds())
    make_estimator(cfg, Params.from_config(cfg), cfg.service.period)
    return tuple(codegen.builds()[seen:])

