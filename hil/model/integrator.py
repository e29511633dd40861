"""Fixed-step integrator of the drive model, built as one CasADi function from ``equations.py``.

One *substep* of length h advances the state

    x = (w_m, w_f, th_m, th_f, tau_m, i, mode, W_motor, W_mesh, W_load, W_clutch, W_visc, W_dry)

(speeds rad/s, angles rad, delivered motor torque N m, coil current A, friction-clutch mode, and the
integrals of the six power terms of model.md in J). Inputs are sampled at the substep's start, middle
and end: the motor torque command, the clutch current setpoint and the load torque.

How it stays stable and accurate:

* Mechanics and energy integrals: classical RK4, the power terms integrated at the same stages as the
  speeds, so ``E(t) - E(0) - integral of the power terms`` measures the integrator alone.
* Stiffness: the viscous clutch's slip mode, the MR smoothing (T_y / s_eps acts as a coupling), the
  smooth-sign Coulomb and mesh terms near zero speed (T_d / w_eps) are bounded together:
  ``stiffness_rate`` is the largest eigenvalue of M^-1 K over their worst-case damping matrix K, and
  the substep is chosen so that rate * h <= 1 for the always-active modes (clutch coupling, viscous
  friction: RK4 is accurate to about 1 % per step on a mode that fast, which has decayed by then) and
  rate * h <= 2.5 with the smooth-sign terms included (RK4 is stable to 2.78 on the real axis; those
  modes exist only while a speed is inside the smoothing band, where their exact shape is a modelling
  device of its own).
* Actuators: the current loop (tau_i) and the coil (tau_coil, slew limit, [0, i_max]) are first-order
  lags solved exactly for a command held over the stage (exponential weight), so a fast actuator adds
  no stiffness and tau = 0 gives the ideal actuator with the command taken at every RK4 stage.
* Friction clutch stick-slip (Karnopp-style, event-located): in mode 0 (stuck) the gear moves as one
  rigid body (w_m = w_f = w_o exactly, the clutch carries T_stick, zero slip so zero heat); at the end of
  each substep it breaks away when |T_stick| exceeds the capacity T_cap(i), in the direction of
  T_stick. In a slipping mode (+1/-1) T_c = mode * T_cap(i); when the slip reaches zero inside a
  substep, the crossing time is located by linear interpolation, the step is redone up to it, the
  state is projected onto s = 0 with the inertia-weighted (momentum-conserving) projection, whose small
  energy loss is booked as clutch heat, the mode is decided there, and the rest of the substep is
  integrated in the new mode. The clutch therefore never produces energy.

The substep is generated as C and compiled with the system compiler when one is present (cached under
``$XDG_CACHE_HOME/flywheel-hil``, keyed by the generated code); otherwise CasADi evaluates it in process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.codegen import BUILD_LOCK, CompileError, build_external, compile_disabled
from hil.model import equations as eq
from hil.model.params import FRICTION_NAMES, Params

STATE = ("w_m", "w_f", "th_m", "th_f", "tau_m", "i_clutch", "mode",
         "W_motor", "W_mesh", "W_load", "W_clutch", "W_visc", "W_dry")
IX = {n: k for k, n in enumerate(STATE)}
NX = len(STATE)
AUX = ("tau_m", "i_clutch", "T_c", "dw_m", "dw_f")
RATE_CLUTCH = 1.0  # bound on rate * h for the always-active modes (clutch coupling, viscous friction)
RATE_ALL = 2.5  # bound on rate * h with the near-zero-speed smooth-sign terms (RK4 is stable to 2.78)
CHUNK = 1000  # substeps per call of the compiled run kernel


def stiffness_rate(p: Params, smooth_sign: bool = True) -> float:
    """Largest eigenvalue (1/s) of M^-1 K, K the worst-case damping of every smooth term
    (without the smooth-sign Coulomb and mesh terms when smooth_sign is False)."""
    a, b = p.a, p.b
    S = np.array([[a, b]])
    G = np.array([[a], [-a]])
    k = 1.0 / p.w_eps if smooth_sign else 0.0
    K = np.diag([p.b_m + (p.T_dm + (1 - p.eta) * p.tau_max) * k, p.b_f + p.T_df * k])
    K = K + (p.b_o + p.T_do * k) * (S.T @ S)
    y_max = max(p.table_y)
    if p.clutch == "viscous":
        K = K + y_max * (G @ G.T)  # T_c = c s enters Q as G T_c with s = -G^T x
    elif p.clutch == "mr":
        K = K + (y_max / p.s_eps + p.c_v) * (G @ G.T)
    M = p.mass_matrix()
    return float(max(abs(np.linalg.eigvals(np.linalg.solve(M, K)))))


def choose_substeps(p: Params, dt: float) -> int:
    n_clutch = dt * stiffness_rate(p, smooth_sign=False) / RATE_CLUTCH
    n_all = dt * stiffness_rate(p) / RATE_ALL
    n = max(n_clutch, n_all)
    if not math.isfinite(n) or n > 1e15:  # a stiffness bound that overflowed: refused by substeps_for
        return 10 ** 15
    return max(1, int(math.ceil(n - 1e-9)))


# The most RK4 substeps a period may take: the period kernel unrolls them into one compiled function and
# the shipped pairs need 3 at 1 kHz; a drive that needs more is stiffer than the model is meant for here
# (a smooth-sign speed near zero, a huge viscous term or torque on a tiny inertia).
MAX_SUBSTEPS = 200


def substeps_for(p: Params, dt: float, substeps: int = 0, what: str = "simulation.dt") -> int:
    """The substeps per period of ``dt`` (``substeps`` if given, else from the stiffness bound), or
    WorkLimitError naming what was asked and why when more than MAX_SUBSTEPS."""
    from hil.errors import WorkLimitError

    try:
        with np.errstate(all="ignore"):
            n = int(substeps) if substeps else choose_substeps(p, dt)
    except (np.linalg.LinAlgError, ValueError, OverflowError, ZeroDivisionError):
        n = 10 ** 15
    if n > MAX_SUBSTEPS:
        shown = "more than 1e15" if n >= 10 ** 15 else f"{n}"
        raise WorkLimitError(f"the model needs {shown} RK4 substeps per period of {dt * 1e3:g} ms ({what}): more "
                             f"than {MAX_SUBSTEPS}, the bounded work of one period. Its stiffness (friction.smooth_speed, "
                             "friction.viscous, clutch coupling, motor.torque_max against the inertias) is beyond "
                             "what this model integrates: raise friction.smooth_speed or the inertias, or lower the "
                             "damping terms")
    return n


# A state the model may reach: finite, and its speeds within 10x the largest config speed (hil.config.MAX_SPEED):
# beyond, a run has diverged (an absurd load or initial speed, a limit far beyond the drive's), and it is
# stopped with the first such state named instead of writing NaN telemetry and exiting 0
MAX_STATE_SPEED = 1e6  # rad/s


def divergence(x: np.ndarray, t: float) -> str:
    """"" for a state the model may reach, else the line naming its first bad value and the time."""
    for k, v in enumerate(x[:2]):  # w_m, w_f
        if not abs(v) <= MAX_STATE_SPEED:
            return _diverged(STATE[k], float(v), t)
    for k in range(2, len(x)):
        if not math.isfinite(x[k]):
            return _diverged(STATE[k], float(x[k]), t)
    return ""


def _diverged(name: str, v: float, t: float) -> str:
    what = "not finite" if not math.isfinite(v) else f"beyond {MAX_STATE_SPEED:g} rad/s"
    return (f"the run diverged at t = {t:.6g} s: {name} = {v:.6g} ({what}; the first such state). The inputs drive the "
            "model beyond any physical value: check the load, the initial speeds and the config's limits")


def check_run(x: np.ndarray, t: np.ndarray) -> None:
    """DivergedError at the first period of a run (states x (N+1, NX) at times t) that left the model's range."""
    from hil.errors import DivergedError

    ok = np.isfinite(x).all(axis=1) & (np.abs(x[:, :2]) <= MAX_STATE_SPEED).all(axis=1)
    if not ok.all():
        k = int(np.argmin(ok))
        raise DivergedError(divergence(x[k], float(t[k])))


def check_state(x: np.ndarray, t: float) -> None:
    """DivergedError if one state left the model's range (the per-period check of a closed loop)."""
    s = float(x.sum())
    if s - s != 0.0 or abs(x[0]) > MAX_STATE_SPEED or abs(x[1]) > MAX_STATE_SPEED:  # nan or inf anywhere
        why = divergence(x, t)
        if why:
            from hil.errors import DivergedError

            raise DivergedError(why)


# The most periods one run held in memory may have (hil simulate, the bench): about 400 bytes of telemetry
# and states per period, so 2e6 periods are about 0.8 GB (2000 s at 1 kHz; the longest shipped scenario is 60 s).
MAX_PERIODS = 2_000_000
BYTES_PER_PERIOD = 400


def periods_for(duration: float, dt: float, what: str = "duration") -> int:
    """The periods of a run of ``duration`` s at ``dt`` s, or WorkLimitError (what was asked, the limit,
    the memory it would take) when more than MAX_PERIODS."""
    from hil.errors import WorkLimitError

    n = duration / dt if dt > 0 else math.inf
    if not n <= MAX_PERIODS:
        gb = n * BYTES_PER_PERIOD / 1e9
        cap_gb = MAX_PERIODS * BYTES_PER_PERIOD / 1e9
        raise WorkLimitError(f"{what} {duration:g} s at {dt * 1e3:g} ms per period is {n:.3g} periods, about {gb:.3g} "
                             f"GB held in memory: more than {MAX_PERIODS:.0e} periods ({cap_gb:g} GB). Shorten the run "
                             "or lengthen simulation.dt")
    return int(round(n))


# --- the symbolic substep --------------------------------------------------------------------------
def _lag_weight(ops, tau_s, t):  # noqa: D401
    """exp(-t / tau) of a first-order lag; 0 for an ideal actuator (tau = 0)."""
    return ops.if_else(tau_s > 0, ops.exp(-t / ops.fmax(tau_s, 1e-12)), 0.0)


class _Stepper:
    """The pieces of one symbolic substep. u = 9 samples: (tau_cmd, i_sp, T_L) at substep start, middle
    and end; h the substep length."""

    def __init__(self, p, ops, u, h):
        self.p, self.ops, self.u, self.h = p, ops, u, h

    def inputs(self, frac):
        # piecewise linear through the start, middle and end samples; frac in [0, 1]
        u, ops = self.u, self.ops
        if isinstance(frac, float):
            j = int(round(2 * frac))
            if abs(2 * frac - j) < 1e-12:
                return [u[3 * j + k] for k in range(3)]
        lo = [u[k] + (u[3 + k] - u[k]) * 2 * frac for k in range(3)]
        hi = [u[3 + k] + (u[6 + k] - u[3 + k]) * (2 * frac - 1) for k in range(3)]
        return [ops.if_else(frac <= 0.5, lo[k], hi[k]) for k in range(3)]

    def actuators(self, tau0, i0, w_m0, w_m, f0, frac, dtime):
        p, ops = self.p, self.ops
        cmd0, isp0, _ = self.inputs(f0)
        cmd, isp, T_L = self.inputs(frac)
        c0 = eq.limit_torque(p, ops, cmd0, w_m0)
        c = eq.limit_torque(p, ops, cmd, w_m)
        tau = eq.limit_torque(p, ops, c + (tau0 - c0) * _lag_weight(ops, p.tau_i, dtime), w_m)
        s0 = ops.fmin(ops.fmax(isp0, 0.0), p.i_max)
        s1 = ops.fmin(ops.fmax(isp, 0.0), p.i_max)
        i = s1 + (i0 - s0) * _lag_weight(ops, p.tau_coil, dtime)
        slew_band = p.slew * dtime
        i = ops.if_else(p.slew > 0, i0 + ops.fmin(ops.fmax(i - i0, -slew_band), slew_band), i)
        i = ops.fmin(ops.fmax(i, 0.0), p.i_max)
        return tau, i, T_L

    def clutch_and_accel(self, w_m, w_f, tau, i, T_L, mode):
        p, ops = self.p, self.ops
        if p.clutch != "friction":
            T_c = eq.clutch_torque_smooth(p, ops, i, eq.slip(p, w_m, w_f))
            dw_m, dw_f = eq.derivatives(p, ops, w_m, w_f, tau, T_c, T_L)
            return T_c, dw_m, dw_f
        alpha, T_stick = eq.locked(p, ops, w_m, w_f, tau, T_L)
        T_slip = mode * eq.clutch_capacity(p, ops, i)
        dm, df = eq.derivatives(p, ops, w_m, w_f, tau, T_slip, T_L)
        stuck = mode == 0
        return ops.if_else(stuck, T_stick, T_slip), ops.if_else(stuck, alpha, dm), ops.if_else(stuck, alpha, df)

    def f(self, y, tau0, i0, w_m0, mode, f0, frac, dtime):
        import casadi as ca

        w_m, w_f = y[0], y[1]
        tau, i, T_L = self.actuators(tau0, i0, w_m0, w_m, f0, frac, dtime)
        T_c, dw_m, dw_f = self.clutch_and_accel(w_m, w_f, tau, i, T_L, mode)
        pw = eq.powers(self.p, self.ops, w_m, w_f, tau, T_c, T_L)
        return ca.vertcat(dw_m, dw_f, w_m, w_f, *[pw[n] for n in eq.POWER_TERMS])

    def segment(self, xs, mode, f0, length):
        """RK4 over [f0 h, f0 h + length] in a fixed clutch mode; returns the full state."""
        import casadi as ca

        h = self.h
        y = ca.vertcat(xs[0], xs[1], xs[2], xs[3], *[xs[k] for k in range(7, NX)])
        tau0, i0, w_m0 = xs[4], xs[5], xs[0]
        fm, fe = f0 + 0.5 * length / h, f0 + length / h
        k1 = self.f(y, tau0, i0, w_m0, mode, f0, f0, 0.0)
        k2 = self.f(y + 0.5 * length * k1, tau0, i0, w_m0, mode, f0, fm, 0.5 * length)
        k3 = self.f(y + 0.5 * length * k2, tau0, i0, w_m0, mode, f0, fm, 0.5 * length)
        k4 = self.f(y + length * k3, tau0, i0, w_m0, mode, f0, fe, length)
        y1 = y + length / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        tau1, i1, _ = self.actuators(tau0, i0, w_m0, y1[0], f0, fe, length)
        return ca.vertcat(y1[0], y1[1], y1[2], y1[3], tau1, i1, mode, y1[4:])

    def settle(self, xs, mode, frac):
        """Mode after a stuck stretch: break away when the needed torque exceeds the capacity."""
        p, ops = self.p, self.ops
        _, _, T_L = self.inputs(frac)
        _, T_stick = eq.locked(p, ops, xs[0], xs[1], xs[4], T_L)
        cap = eq.clutch_capacity(p, ops, xs[5])
        return ops.if_else(mode == 0, ops.if_else(ops.fabs(T_stick) > cap, ops.sign(T_stick), 0.0), mode)


def _build_substep(p, ops, x, u, h):
    """Symbolic substep -> (next state, crossed). crossed (friction only, else 0): a slipping clutch's
    slip reached zero inside the substep, and `_build_crossing` must redo the substep."""
    import casadi as ca

    st = _Stepper(p, ops, u, h)
    mode = x[6]
    x1 = st.segment(x, mode, 0.0, h)
    if p.clutch != "friction":
        return x1, ca.SX(0)
    x1[6] = st.settle(x1, mode, 1.0)
    crossed = ca.logic_and(mode != 0, mode * eq.slip(p, x1[0], x1[1]) <= 0)
    return x1, crossed


def _build_crossing(p, ops, x, x1, u, h):
    """The substep of a friction clutch whose slip reached zero: locate the crossing by linear
    interpolation, integrate up to it, project onto s = 0 (inertia-weighted, the loss booked as clutch
    heat), decide the mode there and integrate the rest of the substep in it."""
    import casadi as ca

    st = _Stepper(p, ops, u, h)
    mode = x[6]
    s0 = eq.slip(p, x[0], x[1])
    s1 = eq.slip(p, x1[0], x1[1])
    denom = s0 - s1
    nonzero = ops.fabs(denom) > 0
    theta = ops.fmin(ops.fmax(ops.if_else(nonzero, s0 / ops.if_else(nonzero, denom, 1.0), 0.0), 0.0), 1.0)
    xc = st.segment(x, mode, 0.0, theta * h)
    J_tot = p.J_m + p.J_f + p.J_o
    w_lock = ((p.J_m + p.a * p.J_o) * xc[0] + (p.J_f + p.b * p.J_o) * xc[1]) / J_tot
    loss = eq.kinetic_energy(p, xc[0], xc[1]) - eq.kinetic_energy(p, w_lock, w_lock)
    xp = ca.vertcat(w_lock, w_lock, xc[2:IX["W_clutch"]], xc[IX["W_clutch"]] + loss, xc[IX["W_clutch"] + 1:])
    mode_p = st.settle(xp, 0.0, theta)
    x2 = st.segment(xp, mode_p, theta, (1.0 - theta) * h)
    x2[6] = st.settle(x2, mode_p, 1.0)
    return x2


def period_expr(p, x, tau_cmd, i_sp, T_L, h, substeps: int):
    """The state after one control period of ``substeps`` substeps of length h, the commands and the load
    held, as CasADi SX expressions of the state x (SX, NX) and the inputs: the very substep the plant
    integrates (a friction clutch's crossing taken where the slip reaches zero), for a model-based
    estimator's prediction and its Jacobian."""
    import casadi as ca

    ops = eq.casadi_ops()
    u = ca.vertcat(tau_cmd, i_sp, T_L, tau_cmd, i_sp, T_L, tau_cmd, i_sp, T_L)
    for _ in range(substeps):
        x1, crossed = _build_substep(p, ops, x, u, h)
        if p.clutch == "friction":
            x1 = ops.if_else(crossed, _build_crossing(p, ops, x, x1, u, h), x1)
        x = x1
    return x


def sample_aux(p, ops, x, T_L):
    """(tau_m, i_clutch, T_c, dw_m, dw_f) at states x (columns of STATE; floats or numpy arrays)."""
    w_m, w_f, tau, i, mode = x[0], x[1], x[4], x[5], x[6]
    if p.clutch != "friction":
        T_c = eq.clutch_torque_smooth(p, ops, i, eq.slip(p, w_m, w_f))
        dw_m, dw_f = eq.derivatives(p, ops, w_m, w_f, tau, T_c, T_L)
    else:
        alpha, T_stick = eq.locked(p, ops, w_m, w_f, tau, T_L)
        T_slip = mode * eq.clutch_capacity(p, ops, i)
        dm, df = eq.derivatives(p, ops, w_m, w_f, tau, T_slip, T_L)
        stuck = mode == 0
        T_c = ops.if_else(stuck, T_stick, T_slip)
        dw_m, dw_f = ops.if_else(stuck, alpha, dm), ops.if_else(stuck, alpha, df)
    return tau, i, T_c, dw_m, dw_f


# --- compilation and caching -----------------------------------------------------------------------
def compile_function(fun, compile: bool | None = None):
    """fun as a compiled external when a C compiler is present (cached, see hil.codegen), else fun itself.

    compile: None = when possible (env HIL_NO_COMPILE=1 disables), True = required, False = never.
    """
    if compile is False or (compile is None and compile_disabled()):
        return fun
    try:
        return build_external(fun)
    except CompileError:
        if compile:
            raise
        return fun


_KERNELS: dict[tuple, tuple] = {}


def kernels(p: Params, compile: bool | None = None):
    """(substep, run chunk) CasADi functions for this clutch type and table length (built once per process;
    threads asking at once wait for the one build)."""
    key = (p.clutch, p.n_table, compile)
    found = _KERNELS.get(key)
    if found is not None:
        return found
    with BUILD_LOCK:
        if key not in _KERNELS:
            _KERNELS[key] = _build_kernels(p, compile)
        return _KERNELS[key]


def _build_kernels(p: Params, compile: bool | None):
    import casadi as ca

    view, pv = Params.symbolic(p.n_table, p.clutch)
    ops = eq.casadi_ops()
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", 9)
    h = ca.SX.sym("h")
    tag = f"{p.clutch}{p.n_table}"
    x1, crossed = _build_substep(view, ops, x, u, h)
    if p.clutch != "friction":
        sub = ca.Function(f"hil_substep_{tag}", [x, pv, u, h], [x1], {"cse": True})
    else:
        # the crossing branch is rare and costs twice the plain substep: evaluate it only when taken
        main = ca.Function(f"hil_main_{tag}", [x, pv, u, h], [x1, crossed], {"cse": True})
        x1s = ca.SX.sym("x1", NX)
        fix = ca.Function(f"hil_cross_{tag}", [x, x1s, pv, u, h], [_build_crossing(view, ops, x, x1s, u, h)],
                          {"cse": True})
        X, P, U_, H = ca.MX.sym("x", NX), ca.MX.sym("p", pv.numel()), ca.MX.sym("u", 9), ca.MX.sym("h")
        mx1, mcross = main(X, P, U_, H)
        out = ca.if_else(mcross, fix(X, mx1, P, U_, H), mx1, True)
        sub = ca.Function(f"hil_substep_{tag}", [X, P, U_, H], [out])
    chunk = sub.mapaccum(f"hil_run_{tag}", CHUNK)
    return sub, compile_function(chunk, compile)


def period_kernel(p: Params, substeps: int, compile: bool | None = None):
    """One control period of `substeps` substeps as one (compiled) function
    F(x, p, u, h) -> x_next, u = (tau_cmd, i_sp, T_L0, T_L1): commands held, load linear over the period."""
    import casadi as ca

    key = (p.clutch, p.n_table, compile, "period", substeps)
    found = _KERNELS.get(key)
    if found is not None:
        return found
    with BUILD_LOCK:
        if key not in _KERNELS:
            sub = kernels(p, compile)[0]
            n = substeps
            X, P, U, H = ca.MX.sym("x", NX), ca.MX.sym("p", len(p.vector())), ca.MX.sym("u", 4), ca.MX.sym("h")
            tau, isp, l0, l1 = U[0], U[1], U[2], U[3]
            x = X
            for j in range(n):
                f0, fm, f1 = j / n, (j + 0.5) / n, (j + 1) / n
                u9 = ca.vertcat(tau, isp, l0 + (l1 - l0) * f0, tau, isp, l0 + (l1 - l0) * fm,
                                tau, isp, l0 + (l1 - l0) * f1)
                x = sub(x, P, u9, H)
            fun = ca.Function(f"hil_period{n}_{p.clutch}{p.n_table}", [X, P, U, H], [x])
            _KERNELS[key] = compile_function(fun, compile)
        return _KERNELS[key]


@dataclass
class RunResult:
    """States and aux values at every period boundary t_k = k dt, k = 0..N."""

    t: np.ndarray
    x: np.ndarray  # (N+1, NX)
    aux: np.ndarray  # (N+1, len(AUX))


class Integrator:
    """Advances the model by periods of dt, each made of ``substeps`` RK4 substeps."""

    def __init__(self, params: Params, dt: float, substeps: int = 0, compile: bool | None = None,
                 what: str = "simulation.dt"):
        self._base = self._p = params
        self.dt = float(dt)
        self.substeps = substeps_for(params, dt, substeps, what)
        self.h = self.dt / self.substeps
        self._pvec = params.vector()
        self._scales = (1.0, 1.0)  # (clutch, friction): set_scales
        self._p_stale = False
        self._sub, self._chunk = kernels(params, compile)
        self._compile = compile
        self._period = None

    @property
    def p(self) -> Params:
        """The parameters the kernels integrate with now (the base ones scaled by ``set_scales``)."""
        if self._p_stale:
            self._p = self._base.scaled(*self._scales)
            self._p_stale = False
        return self._p

    def set_scales(self, clutch: float = 1.0, friction: float = 1.0) -> None:
        """Scale the clutch law's table and every shaft's friction from here on (``Params.scaled``; a
        drifting or heated plant): the kernels' parameter vector is written in place, no rebuild. The
        substeps stay those chosen at construction: a caller that scales above 1 chooses them for the
        largest scale (``substeps_for(p.scaled(...))``)."""
        if (clutch, friction) == self._scales:
            return
        if not (0.0 < clutch < 1e3 and 0.0 < friction < 1e3):
            raise ValueError(f"set_scales({clutch!r}, {friction!r}): scales must be finite and in (0, 1000)")
        if self._index is None:  # (position, base value) of the table's values and of the six frictions
            base = self._base.vector().tolist()
            names = Params.scalar_names()
            k0, n = len(names), self._base.n_table
            self._index = ([(k, base[k]) for k in range(k0 + n, k0 + 2 * n)],
                           [(k, base[k]) for k in (names.index(m) for m in FRICTION_NAMES)])
            self._pview = memoryview(self._pvec)  # (a store through it: a third of numpy's item store)
        pv = self._pview  # in place: the period kernel's buffer holds this very array (a few scalar stores:
        if clutch != self._scales[0]:  # cheaper than numpy's small-array operations at 1 kHz)
            for k, y in self._index[0]:
                pv[k] = y * clutch
        if friction != self._scales[1]:
            for k, y in self._index[1]:
                pv[k] = y * friction
        self._scales = (clutch, friction)
        self._p_stale = True

    _index = None

    def initial_state(self, w_m: float = 0.0, w_f: float = 0.0, tau_m: float = 0.0, i_clutch: float = 0.0,
                      T_L: float = 0.0) -> np.ndarray:
        x = np.zeros(NX)
        x[IX["w_m"]], x[IX["w_f"]], x[IX["tau_m"]], x[IX["i_clutch"]] = w_m, w_f, tau_m, i_clutch
        if self.p.clutch == "friction":
            s = eq.slip(self.p, w_m, w_f)
            if s != 0.0:
                x[IX["mode"]] = math.copysign(1.0, s)
            else:
                _, T_stick = eq.locked(self.p, eq.FLOAT, w_m, w_f, tau_m, T_L)
                cap = eq.clutch_capacity(self.p, eq.FLOAT, i_clutch)
                x[IX["mode"]] = math.copysign(1.0, T_stick) if abs(T_stick) > cap else 0.0
        return x

    def substep_times(self, periods: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample times (start, middle, end) of every substep of `periods` periods. The end is taken just
        before the substep's end, so an input step at a period boundary acts from that boundary on and
        not already at the last stage of the substep before it (a first-order error otherwise)."""
        k = np.arange(periods * self.substeps)
        # rounded to 1e-12 s so that a boundary k*dt is the same float as a time written in a scenario
        start = np.round(k * self.h, 12)
        end = np.round((k + 1) * self.h, 12)
        return start, np.round((k + 0.5) * self.h, 12), end - 1e-9 * self.h

    @staticmethod
    def pack_inputs(start: tuple, mid: tuple, end: tuple) -> np.ndarray:
        """(9, K) substep input matrix from (tau_cmd, i_sp, T_L) sampled at the substep times."""
        return np.vstack([np.vstack(start), np.vstack(mid), np.vstack(end)])

    def run(self, x0: np.ndarray, U: np.ndarray) -> RunResult:
        """Open-loop run from x0 over U (9, K) substep inputs (pack_inputs); K a multiple of substeps.
        The returned aux uses the load at each period start (U's start samples)."""
        n = self.substeps
        k = U.shape[1]
        if k % n:
            raise ValueError("input samples must cover whole periods")
        N = k // n
        # column-major buffers passed straight to the kernel (no CasADi DM conversions)
        Ucols = np.zeros((k + CHUNK, 9))
        Ucols[:k] = U.T
        Ucols[k:] = U[:, -1]  # padding of the last chunk; its results are dropped
        Xcols = np.empty((k + CHUNK, NX))
        x = np.array(x0, dtype=float)
        # mapaccum maps every input but the state: parameters and substep length come per substep
        pbuf = np.ascontiguousarray(np.tile(self._pvec, (CHUNK, 1)))
        hbuf = np.full(CHUNK, self.h)
        buf, trigger = self._chunk.buffer()
        buf.set_arg(1, memoryview(pbuf))
        buf.set_arg(3, memoryview(hbuf))
        for start in range(0, k, CHUNK):
            uc = Ucols[start:start + CHUNK]
            xc = Xcols[start:start + CHUNK]
            buf.set_arg(0, memoryview(x))
            buf.set_arg(2, memoryview(uc))
            buf.set_res(0, memoryview(xc))
            trigger()
            x = Xcols[min(start + CHUNK, k) - 1].copy()
        X = Xcols[:k].T
        xs = np.vstack([x0, X[:, n - 1::n].T])
        load = np.concatenate([U[2, ::n], U[8, -1:]])
        aux = np.column_stack(sample_aux(self.p, eq.NUMPY, xs.T, load))
        return RunResult(t=np.round(np.arange(N + 1) * self.dt, 12), x=xs, aux=aux)

    def step(self, x: np.ndarray, tau_cmd: float, i_sp: float, T_L0: float, T_L1: float | None = None) -> np.ndarray:
        """One period of dt with commands held (zero-order hold); the load goes linearly T_L0 -> T_L1.
        Returns a new state array."""
        if self._period is None:
            fun = period_kernel(self.p, self.substeps, self._compile)
            self._xin = np.empty(NX)
            self._uin = np.empty(4)
            self._xout = np.empty(NX)
            self._hbuf = np.array([self.h])
            buf, trig = fun.buffer()
            buf.set_arg(0, memoryview(self._xin))
            buf.set_arg(1, memoryview(self._pvec))
            buf.set_arg(2, memoryview(self._uin))
            buf.set_arg(3, memoryview(self._hbuf))
            buf.set_res(0, memoryview(self._xout))
            self._period = (buf, trig)
            self._trigger = trig
        self._xin[:] = x
        u = self._uin
        u[0] = tau_cmd
        u[1] = i_sp
        u[2] = T_L0
        u[3] = T_L0 if T_L1 is None else T_L1
        self._trigger()
        return self._xout.copy()

    def aux(self, x: np.ndarray, T_L: float) -> np.ndarray:
        """(tau_m, i_clutch, T_c, dw_m, dw_f) at a state."""
        return np.array(sample_aux(self.p, eq.FLOAT, [float(v) for v in x], float(T_L)))
