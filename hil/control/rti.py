"""The predictive controller's step: one condensed Gauss-Newton real-time iteration as one CasADi Function.

Prediction model: the reduced two-state model of model.md, x = (w_m, w_f), inputs u = (tau_m, c), the
clutch as the paper's viscous law T_c = c s (the clutch map inverse makes the MR and friction clutches
act like it), the load held at the observer's estimate T_hat; written with ``hil.model.equations``
(``derivatives``, ``slip``, ``output_speed``, ``generalized_forces``) on CasADi symbols, no second copy
of the formulas. With ``coil_lag`` (default) the coil's first-order lag (clutch.coil_tau) is appended
as a third state, the coupling acting now, so the prediction knows that a coupling asked for arrives
late (15-30 ms for the MR and friction pairs: without it the predictive strategy overshoots). The smooth
sign of the friction and mesh terms uses max(friction.smooth_speed, sign_smoothing) so that the stage
integration (RK4, ``substeps`` per stage) stays inside its stability region.

Problem over N stages of length h = stage_periods dt, inputs piecewise constant per stage, hard bounds
|tau_k| <= min(torque_max, power_max / |w_m,k|) (the power limit at the predicted speed) and
c_lo <= c_k <= c_hi (the coupling range, or the fixed coupling with exchange: off), cost

    1/2 sum_k [ q_k (w_ref,k+1 - w_o,k+1)^2                        tracking (q_N = terminal weight)
              + r_tau (tau_k - tau_qs,k)^2 + r_c (c_k - c0)^2      inputs (tau_qs: quasi-stationary torque)
              + r_dtau (tau_k - tau_k-1)^2 + r_dc (c_k - c_k-1)^2    input rates (k = 0: from the applied)
              + w_heat h c_k s_k+1^2                                clutch heat (c s^2 over the stage)
              + w_over max(|w_m,k+1| - w_lim, 0)^2 ]                soft motor speed bound
    + w_V E(x_N - x*)                                               terminal: the energy function of
                                                                    energy shaping about the steady state

The soft speed bound w_lim = min(speed_limit, P_max / tau_need) follows the power limit: tau_need =
min(tau_max, (1 + load_margin) (|T_hat + friction at x*| + |L* - L_0| / (N h)) / eta), the torque the
steady state needs plus the torque that restores its momentum L* within the horizon (L = J_m w_m + J_f
w_f + J_o w_o changes only by tau_e - T_L - friction), or all of torque_max (the corner speed P_max /
tau_max) when that is more. The hard torque bound is the power limit at the linearisation's predicted
speeds, which the QP treats as fixed, and the horizon (100 ms) is far shorter than a recovery: without
this bound the optimizer released the coupling under an overload and let the motor race to where its
power limit leaves less than the load, and the drive then lost momentum for good (the exp6 sweep at
load amplitude +50 %).

The step linearises at the previous solution shifted by one control period (a fraction 1/stage_periods
of a stage: the warm start), condenses in O(N^2) (stage Jacobians A_k, B_k by CasADi AD of one RK4
stage, sensitivities dx_n/du_i by recursion, the Gauss-Newton Hessian from the backward recursion
W_n = Q_n + A_n^T W_n+1 A_n and the gradient from lambda_n = q_n + A_n^T lambda_n+1, plus the clutch-heat
cross terms when c enters directly), solves the box-constrained QP in the input increments with
``daqp`` and returns the new input trajectory and a KKT residual of that QP (stationarity +
complementarity, relative, plus primal infeasibility, written with sums so that a NaN propagates). The
residual is the solve's status (CasADi's generated daqp plugin does not report daqp's exit flag reliably).

The QP warm-started (compiled step): CasADi's daqp plugin starts every solve with every bound inactive,
and its generated code takes no starting working set, so the compiled step is the linearisation and the
residual generated as C plus rti_ws.c (package data), which calls daqp itself from the working set of the
previous solve (``RtiSolver.ws``: -1/+1 lower/upper bound active, 0 inactive; input and output) when the
warm start U is that solve's U_new (else cold: the first solve, after a fallback command or a reset, so a
run does not depend on what an earlier run left), and falls back to the cold start within the call when
that start does not end optimal. Before daqp it checks whether that working set is still the optimum (the
bounds held, the free inputs by one Cholesky of their block strictly inside their bounds, the held bounds'
multipliers of their sides' signs: the KKT conditions of the strictly convex QP) and then takes its solution
without daqp: the solve 33 -> 23 us on exp6's recorded QPs (the mean of per-solve minima over 9 replays,
loaded VM), the answers daqp's within 2.5e-12. Any working set is only a
start: the optimum is the cold start's up to rounding (exp6, the 2 990 solves replayed: max |dU| 1.2e-14
against the cold start, KKT residual <= 3.3e-13; after a warm start from elsewhere the result is the cold
step's bit for bit). The in-process step (no compiler, compile: off) is CasADi's, cold; it and the
compiled step differ by 5.6e-12 at most in U over exp6 (the -freciprocal-math of the compiled code), as
before the warm start.

Where the time goes (exp6 through CAN in lockstep, N = 20, 2 substeps, coil lag; shared 2-core VM, CPU
time): the linearisation was about 56 000 scalar operations, 44 000 of them the 20 stages' RK4 with its
Jacobians by forward AD (2 180 each), about 25 us; with the Jacobians by reverse-mode AD (nx adjoint
sweeps, 1 415 each) and -freciprocal-math (CFLAGS) the whole solve is about 8 us less (44 -> 36 us median
in the exp6 loop at load 3-4; the answer moves by rounding only); daqp about 17 us (its setup: Cholesky
and inverse factor of the dense 40 x 40 Hessian, about 11 us; 9-20 bounds active, added one daqp iteration
each from a cold start; from the last solve's working set about one, see below: the solve's median 1-2 us
and its p99 8-19 us less in the exp6 loop, the cycle 4-5 us less, load 2-3). The stage function is called
once per stage (one copy of its code in the generated C) rather than inlined 20 times, and the condensing
takes its Jacobians with their structural zeros: the compiled step is 284 kB instead of 669 kB.
Inlined, the stages shared some terms (52 000 operations, 21 us with warm caches); in the loop, where the
Python around it and other processes share the caches, the small step is faster: the solve 70-83 -> 56-60
us and the cycle 25-45 us less at load 5-6, about 5 us less on a quiet machine; the same results bit for
bit. docs/architecture.md has the whole cycle's cost.

Only the structure (N, substeps, coil-lag state) is fixed in the Function; the model's parameters and
all weights are its input ``theta``, so one compiled step serves every config of that structure (the
bench's robustness sweeps need no recompilation). It is generated as C and compiled with the system
compiler when present, linked with the daqp library of the CasADi wheel, and cached under
``hil.codegen.cache_dir()`` keyed by the generated source, the CasADi version and the flags;
otherwise CasADi evaluates the same Function in process. Called through ``Function.buffer()`` (about
1 us of call overhead): buffers bound once, parameters written in place.

Threads: each ``RtiSolver`` has its own buffer (arguments, results, work vectors) and working set; the
compiled step keeps no state between calls (daqp's workspace is allocated and freed within each call, as
CasADi's plugin does), and CasADi's in-process evaluation checks out a memory per buffer. So solvers of one
structure run in several threads at once (a sweep on a thread pool) with the serial results bit for bit.
One ``RtiSolver`` belongs to one thread at a time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.control.common import Plant
from hil.settings.control import PredictiveConfig
from hil.errors import HilError
from hil.model import Params, equations as eq
from hil.codegen import BUILD_LOCK, CompileError, build_external, compile_disabled
from hil.model.integrator import stiffness_rate

NPAR_FIXED = 7  # T_hat, tau_bias, c_ref, tau_prev, c_prev, c_lo, c_hi; then w_ref at the N stage ends
RK4_RATE = 2.5  # bound on rate * h of one RK4 substep (stability to 2.78 on the real axis)
# build flags of the step (hil.codegen): -freciprocal-math lets the compiler multiply by a reciprocal taken
# once instead of dividing again by the same model parameter (about 4 700 divisions a step, most by the
# inertias, w_eps and coil_tau): 3-4 us less; NaN and inf kept. hil.codegen adds the CPU's instruction set
# (x86-64-v3 without contraction: the same numbers as the baseline x86-64 build, bit for bit)
CFLAGS = ("-O2", "-freciprocal-math", "-fPIC", "-shared")
# the compiled step's tanh (the smooth sign of the friction and mesh terms: 480 calls a step with N = 20 and
# 2 substeps): tanh(x) = (1 - e) / (1 + e) with e = exp(-2|x|), the sign of x's, one exp() in place of libm's
# tanh, which goes through expm1 for relative accuracy near 0 (about 85 instructions a call; the step's
# solve 2-3 us less). Its absolute error is under 4.5e-16 (a few units in the last place of 1; the smooth
# sign itself is a modelling choice of width sign_smoothing); +-1 beyond |x| = 22, where tanh rounds to
# +-1; NaN stays NaN; the sign of -0.0 kept. A macro ahead of the generated C (hil.codegen's prelude):
# CasADi's generated code calls tanh() from math.h, which the prelude has included already.
FAST_TANH = b"""#include <math.h>
static inline double hil_tanh(double x) {
  double ax = fabs(x), e;
  if (ax > 22.0) return copysign(1.0, x);
  e = exp(-2.0 * ax);
  return copysign((1.0 - e) / (1.0 + e), x);
}
#define tanh(x) hil_tanh(x)
"""
# the options that enter the step as numbers (after the model's Params.scalar_names())
OPTION_NAMES = ("stage", "shift", "tracking", "terminal", "torque", "coupling", "torque_rate", "coupling_rate",
                "clutch_heat", "terminal_energy", "overspeed", "speed_limit", "load_margin", "regularization",
                "stick_floor")


@dataclass(frozen=True)
class Layout:
    N: int
    substeps: int
    nx: int  # 2 (w_m, w_f) or 3 with the coil lag (w_m, w_f, c acting)
    nu: int  # 2 N decision variables, (tau_k, c_k) interleaved
    npar: int
    ntheta: int


def prediction_params(plant: Plant, pc: PredictiveConfig):
    p = plant.p
    return p.replace(clutch="viscous", w_eps=max(p.w_eps, pc.sign_smoothing), table_x=(0.0, 1.0),
                     table_y=(plant.c_min, plant.c_max))


def stage_substeps(plant: Plant, pc: PredictiveConfig) -> int:
    if pc.substeps:
        return pc.substeps
    rate = stiffness_rate(prediction_params(plant, pc), smooth_sign=True)
    return max(1, int(math.ceil(rate * plant.dt * pc.stage_periods / RK4_RATE - 1e-9)))


def uses_coil_lag(plant: Plant, pc: PredictiveConfig) -> bool:
    return pc.coil_lag and plant.p.tau_coil > 0


def theta_vector(plant: Plant, pc: PredictiveConfig, slip_floor: float) -> np.ndarray:
    """The model and option numbers of the step (Params.scalar_names() then OPTION_NAMES)."""
    pm = prediction_params(plant, pc)
    w = pc.weights
    opts = {"stage": plant.dt * pc.stage_periods, "shift": 1.0 / pc.stage_periods,
            "regularization": pc.regularization,
            "stick_floor": slip_floor if plant.p.clutch == "friction" else 0.0,
            "speed_limit": plant.speed_limit, "load_margin": pc.load_margin}
    opts.update({k: getattr(w, k) for k in OPTION_NAMES if hasattr(w, k)})
    return np.array([float(getattr(pm, k)) for k in Params.scalar_names()] + [float(opts[k]) for k in OPTION_NAMES])


class _View:
    def __init__(self, values):
        self.__dict__.update(values)


def build_linearisation(N: int, nsub: int, lag: bool, name: str = "hil_rti"):
    """CasADi Function lin(U, x0, P, theta) -> (H, g, lb, ub, U_lin): the condensed Gauss-Newton QP in the
    input increments at the shifted warm start U_lin, and the Layout."""
    import casadi as ca

    names = Params.scalar_names()
    theta = ca.SX.sym("theta", len(names) + len(OPTION_NAMES))
    pm = _View({k: theta[i] for i, k in enumerate(names)})
    pm.clutch = "viscous"
    o = _View({k: theta[len(names) + i] for i, k in enumerate(OPTION_NAMES)})
    ops = eq.casadi_ops()
    n = 2 * N
    nx = 3 if lag else 2
    hs = o.stage

    # one stage: RK4 substeps of the model with (tau, c) held, and its Jacobians
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", 2)
    TL = ca.SX.sym("TL")

    def f(xx, uu):
        c_act = xx[2] if lag else uu[1]
        dm, df = eq.derivatives(pm, ops, xx[0], xx[1], uu[0], c_act * eq.slip(pm, xx[0], xx[1]), TL)
        return ca.vertcat(dm, df, (uu[1] - xx[2]) / pm.tau_coil) if lag else ca.vertcat(dm, df)

    h = hs / nsub
    xk = x
    for _ in range(nsub):
        k1 = f(xk, u)
        k2 = f(xk + h / 2 * k1, u)
        k3 = f(xk + h / 2 * k2, u)
        k4 = f(xk + h * k3, u)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    # its Jacobians by reverse-mode AD, nx adjoint sweeps: 1 415 operations with the coil lag against 2 180
    # by nx + 2 forward directions (the same derivatives; rounding differs in the last bits)
    J = ca.jtimes(xk, ca.vertcat(x, u), ca.DM.eye(nx), True).T
    F = ca.Function("stage", [x, u, TL, theta], [xk, J[:, :nx], J[:, nx:]], {"cse": True})

    U = ca.SX.sym("U", n)
    x0 = ca.SX.sym("x0", nx)
    P = ca.SX.sym("P", NPAR_FIXED + N)
    T_hat, tau_bias, c_ref, tau_prev, c_prev, c_lo, c_hi = (P[i] for i in range(NPAR_FIXED))
    wref = [P[NPAR_FIXED + k] for k in range(N)]

    # warm start: the previous trajectory shifted by one control period (a fraction `shift` of a stage)
    phi = o.shift
    Ul = []
    for k in range(N):
        k2_ = min(k + 1, N - 1)
        Ul.append((1 - phi) * U[2 * k:2 * k + 2] + phi * U[2 * k2_:2 * k2_ + 2])
    Ulin = ca.vertcat(*Ul)

    pad = [0] * (nx - 2)
    S = ca.horzcat(pm.a, pm.b, *pad)  # w_o = S x (output_speed)
    dS = ca.horzcat(-pm.a, pm.a, *pad)  # ds/dx (slip)
    e_c = ca.DM([[0.0, 0.0, 1.0]]) if lag else None
    J_total = pm.J_m + pm.J_f + pm.J_o
    acc_max = pm.tau_max / J_total
    # the steady state x* at the last reference value, the load estimate and the base coupling c0 (model.md's
    # steady state with friction: T_c = (Q_f + b Q_o)|_{T_c=0} / a, s* = T_c / c0,
    # x* = (w_ref - (b/a) s*, w_ref + s*)); a friction clutch emulating c0 sticks (s* = 0) while
    # c0 * slip_floor carries T_c. The terminal cost is about it.
    wN = wref[N - 1]
    q_m, q_f, q_o = eq.generalized_forces(pm, ops, wN, wN, 0.0, 0.0, T_hat)
    T_ss = (q_f + pm.b * q_o) / pm.a
    s_ss = T_ss / ops.fmax(c_ref, 1e-6)
    s_ss = ops.if_else(ops.fabs(T_ss) <= c_ref * o.stick_floor, 0.0, s_ss)
    x_ss = ca.vertcat(wN - pm.b / pm.a * s_ss, wN + s_ss)
    # the soft motor speed bound follows the power limit: at most the speed up to which the motor can still
    # deliver the torque the drive needs (after mesh losses, with a margin), or all of torque_max when it
    # needs more (the corner speed P_max / tau_max). Needed: the load estimate and friction at the steady
    # state (model.md: tau_m = T_L) plus the torque that restores the momentum x* has within the horizon
    # (L = J_m w_m + J_f w_f + J_o w_o; the drive's momentum changes only by tau_e - T_L - friction).
    # Beyond that speed each rad/s costs deliverable torque, so the drive loses momentum faster than the
    # load alone takes it; a coupling released to let the motor race is not taken back within the horizon
    # and the motor ends on its power limit below the load (the runaway of the robustness sweep).
    L0 = pm.J_m * x0[0] + pm.J_f * x0[1] + pm.J_o * eq.output_speed(pm, x0[0], x0[1])
    L_ss = pm.J_m * x_ss[0] + pm.J_f * x_ss[1] + pm.J_o * wN
    tau_need = ops.fabs(q_m + q_f + q_o) + ops.fabs(L_ss - L0) / (N * hs)
    tau_need = ops.fmin(pm.tau_max, (1 + o.load_margin) * tau_need / pm.eta)
    w_lim = ops.fmin(o.speed_limit, pm.P_max / ops.fmax(tau_need, 1e-9))

    # the stage ends, their Jacobians: inputs of the condensing (computed by the stage function F, called
    # once per stage in a loop, see the end of this function)
    # (with the Jacobians' structural zeros, so that the condensing skips them as the inlined stages did)
    X_s = ca.SX.sym("X", nx, N)
    As = [ca.SX.sym(f"A{k}", F.sparsity_out(1)) for k in range(N)]
    Bs = [ca.SX.sym(f"B{k}", F.sparsity_out(2)) for k in range(N)]
    A_s, B_s = ca.horzcat(*As), ca.horzcat(*Bs)
    xs, lbs, ubs = [x0], [], []
    for k in range(N):
        uk = Ulin[2 * k:2 * k + 2]
        lim = eq.torque_limit(pm, ops, xs[k][0])
        lbs += [-lim - uk[0], c_lo - uk[1]]
        ubs += [lim - uk[0], c_hi - uk[1]]
        xs.append(X_s[:, k])

    Hd: dict[tuple[int, int], object] = {}
    gv: list = [0] * n

    def addH(r, c, v):
        if r > c:
            r, c = c, r
        Hd[(r, c)] = Hd.get((r, c), 0) + v

    Qs, qs, vs = [None] * (N + 1), [None] * (N + 1), [None] * N
    s_t, s_T, s_h = ca.sqrt(o.tracking), ca.sqrt(o.terminal), ca.sqrt(o.clutch_heat * hs)
    for k in range(N):
        uk = Ulin[2 * k:2 * k + 2]
        xn = xs[k + 1]
        st = s_T if k == N - 1 else s_t
        r_t = st * (eq.output_speed(pm, xn[0], xn[1]) - wref[k])
        Jt = st * S
        sn = eq.slip(pm, xn[0], xn[1])
        it, ic = 2 * k, 2 * k + 1
        # clutch heat c s^2 over the stage: residual sqrt(w h c) s, c the acting coupling
        if lag:
            sq = ca.sqrt(ops.fmax(xn[2], 1e-6))
            r_h = s_h * sq * sn
            Jh = s_h * (sq * dS + sn / (2 * sq) * e_c)
        else:
            sq = ca.sqrt(ops.fmax(uk[1], 1e-6))
            r_h = s_h * sq * sn
            Jh = s_h * sq * dS
            Juh = s_h * sn / (2 * sq)  # the residual depends on the input c_k directly
            vs[k] = Jh.T * Juh
            addH(ic, ic, Juh * Juh)
            gv[ic] += Juh * r_h
        # overspeed: a soft bound |w_m| <= w_lim (hinge residual, zero inside)
        over = ops.fmax(xn[0] - w_lim, 0.0) + ops.fmin(xn[0] + w_lim, 0.0)
        active = ops.if_else(ops.fabs(xn[0]) > w_lim, 1.0, 0.0)
        s_o = ca.sqrt(o.overspeed)
        r_o = s_o * over
        Jo = ca.horzcat(s_o * active, 0, *pad)
        Qs[k + 1] = ca.mtimes(Jt.T, Jt) + ca.mtimes(Jh.T, Jh) + ca.mtimes(Jo.T, Jo)
        qs[k + 1] = Jt.T * r_t + Jh.T * r_h + Jo.T * r_o
        acc = (wref[k] - (wref[k - 1] if k > 0 else wref[0])) / hs
        tref = tau_bias + J_total * ops.fmin(ops.fmax(acc, -acc_max), acc_max)
        addH(it, it, o.torque)
        gv[it] += o.torque * (uk[0] - tref)
        addH(ic, ic, o.coupling)
        gv[ic] += o.coupling * (uk[1] - c_ref)
        if k == 0:
            addH(it, it, o.torque_rate)
            gv[it] += o.torque_rate * (uk[0] - tau_prev)
            addH(ic, ic, o.coupling_rate)
            gv[ic] += o.coupling_rate * (uk[1] - c_prev)
        else:
            up = Ulin[2 * k - 2:2 * k]
            for a_, b_, wt, d in ((it, it - 2, o.torque_rate, uk[0] - up[0]),
                                  (ic, ic - 2, o.coupling_rate, uk[1] - up[1])):
                addH(a_, a_, wt)
                addH(b_, b_, wt)
                addH(a_, b_, -wt)
                gv[a_] += wt * d
                gv[b_] -= wt * d

    # terminal cost: the energy function of energy shaping, w_V E(x_N - x*), about the steady state x*
    M = ca.SX(nx, nx)
    M[0, 0] = pm.J_m + pm.a * pm.a * pm.J_o
    M[0, 1] = M[1, 0] = pm.a * pm.b * pm.J_o
    M[1, 1] = pm.J_f + pm.b * pm.b * pm.J_o
    dx = ca.vertcat(x_ss, *([xs[N][2]] if lag else [])) - xs[N]
    Qs[N] = Qs[N] + o.terminal_energy * M
    qs[N] = qs[N] - o.terminal_energy * ca.mtimes(M, dx)

    # backward recursions of the condensing
    W, lam = [None] * (N + 1), [None] * (N + 1)
    W[N], lam[N] = Qs[N], qs[N]
    for m in range(N - 1, 0, -1):
        W[m] = Qs[m] + ca.mtimes([As[m].T, W[m + 1], As[m]])
        lam[m] = qs[m] + ca.mtimes(As[m].T, lam[m + 1])
    G = {}  # G[(m, i)] = dx_m / du_i, i < m
    for i in range(N):
        G[(i + 1, i)] = Bs[i]
        for m in range(i + 2, N + 1):
            G[(m, i)] = ca.mtimes(As[m - 1], G[(m - 1, i)])
    for j in range(N):
        V = ca.mtimes(W[j + 1], Bs[j])
        gj = ca.mtimes(Bs[j].T, lam[j + 1])
        gv[2 * j] += gj[0]
        gv[2 * j + 1] += gj[1]
        for i in range(j + 1):
            blk = ca.mtimes(G[(j + 1, i)].T, V)  # Hessian block (i, j), i <= j
            for a_ in range(2):
                for b_ in range(2):
                    if i == j and a_ > b_:
                        continue
                    addH(2 * i + a_, 2 * j + b_, blk[a_, b_])
            if vs[j] is not None:  # heat cross terms into column c_j
                col = ca.mtimes(G[(j + 1, i)].T, vs[j])
                for a_ in range(2):
                    r = 2 * i + a_
                    addH(r, 2 * j + 1, col[a_] * (2 if r == 2 * j + 1 else 1))
    H = ca.SX(n, n)
    for (r, c), v in Hd.items():
        H[r, c] = v + (o.regularization if r == c else 0)
        if r != c:
            H[c, r] = v
    g = ca.vertcat(*gv)
    lb = ca.vertcat(*lbs)
    ub = ca.vertcat(*ubs)
    cond = ca.Function(f"{name}_cond", [U, x0, P, theta, X_s, A_s, B_s], [H, g, lb, ub, Ulin], {"cse": True})
    shift = ca.Function(f"{name}_shift", [U, theta], [Ulin], {"cse": True})
    # the horizon's forward pass: F once per stage (one copy of its code, called N times, instead of N
    # inlined copies: the generated step stays small enough to keep the caches of the loop around it)
    Um, xm = ca.MX.sym("U", n), ca.MX.sym("x0", nx)
    Pm, Tm = ca.MX.sym("P", NPAR_FIXED + N), ca.MX.sym("theta", theta.numel())
    Ul_m = shift(Um, Tm)
    xk, Xm, Am, Bm = xm, [], [], []
    for k in range(N):
        xk, A, B = F(xk, Ul_m[2 * k:2 * k + 2], Pm[0], Tm)
        Xm.append(xk)
        Am.append(A)
        Bm.append(B)
    lin = ca.Function(f"{name}_lin", [Um, xm, Pm, Tm],
                      cond(Um, xm, Pm, Tm, ca.horzcat(*Xm), ca.horzcat(*Am), ca.horzcat(*Bm)))
    return lin, Layout(N=N, substeps=nsub, nx=nx, nu=n, npar=NPAR_FIXED + N, ntheta=theta.numel())


def kkt_residual(H, g, lb, ub, dU, lam):
    """The QP's KKT residual at (dU, lam): stationarity + complementarity relative to 1 + |g|_1, plus primal
    infeasibility; sums (not max) so that a NaN anywhere propagates into it."""
    import casadi as ca

    stat = ca.sum1(ca.fabs(ca.mtimes(H, dU) + g + lam))
    comp = ca.sum1(ca.fmax(lam, 0) * ca.fabs(ub - dU) + ca.fmax(-lam, 0) * ca.fabs(dU - lb))
    prim = ca.sum1(ca.fmax(lb - dU, 0) + ca.fmax(dU - ub, 0))
    return (stat + comp) / (1 + ca.sum1(ca.fabs(g))) + prim


def build_post(lay: Layout, name: str = "hil_rti"):
    """CasADi Function post(H, g, lb, ub, U_lin, dU, lam) -> (U_lin + dU, kkt): the end of the step after the
    QP, for the compiled step that calls daqp itself (rti_ws.c)."""
    import casadi as ca

    n = lay.nu
    H = ca.MX.sym("H", n, n)
    g, lb, ub, Ul, dU, lam = (ca.MX.sym(k, n) for k in ("g", "lb", "ub", "U_lin", "dU", "lam"))
    return ca.Function(f"{name}_post", [H, g, lb, ub, Ul, dU, lam], [Ul + dU, kkt_residual(H, g, lb, ub, dU, lam)])


def build_step(N: int, nsub: int, lag: bool, name: str = "hil_rti"):
    """CasADi Function step(U[2N], x0[nx], P[7+N], theta) -> (U_new[2N], kkt) and its Layout.

    Only the structure (horizon, substeps per stage, coil-lag state) is fixed here; the model's parameters
    and every weight are the input theta (``theta_vector``), so one compiled step serves every config of
    that structure (the robustness sweeps of the bench need no recompilation). This is the in-process step
    (CasADi's daqp plugin, every bound inactive at the start); compiled, the step is ``compile_step``'s."""
    import casadi as ca

    lin, lay = build_linearisation(N, nsub, lag, name)
    n, nx, npar = lay.nu, lay.nx, lay.npar
    H = lin.sparsity_out(0)
    qp = ca.conic(f"{name}_qp", "daqp", {"h": H}, {"error_on_fail": False})
    Um, xm = ca.MX.sym("U", n), ca.MX.sym("x0", nx)
    Pm, Tm = ca.MX.sym("P", npar), ca.MX.sym("theta", lay.ntheta)
    Hm, gm, lbm, ubm, Ulm = lin(Um, xm, Pm, Tm)
    sol = qp(h=Hm, g=gm, lbx=lbm, ubx=ubm)
    dU, lamx = sol["x"], sol["lam_x"]
    kkt = kkt_residual(Hm, gm, lbm, ubm, dU, lamx)
    step = ca.Function(name, [Um, xm, Pm, Tm], [Ulm + dU, kkt])
    return step, lay


# --- compilation --------------------------------------------------------------------------------------
def _casadi_paths():
    import casadi as ca

    root = Path(ca.__file__).parent
    return root / "include", root / "libdaqpstat.a", root


def _warm_glue(name: str, lay: Layout) -> bytes:
    """rti_ws.c (package data) with the structure's names and sizes defined ahead of it."""
    defs = "".join(f"#define {k} {v}\n" for k, v in (("HIL_RTI", name), ("HIL_NU", lay.nu), ("HIL_NX", lay.nx),
                                                       ("HIL_NPAR", lay.npar), ("HIL_NTHETA", lay.ntheta)))
    return b"\n" + defs.encode() + Path(__file__).with_name("rti_ws.c").read_bytes()


def compile_step(fun, mode: str = "auto", structure: tuple[int, int, bool] | None = None):
    """(function, compiled: bool, note). mode: auto (compile when gcc and the daqp library are there;
    env HIL_NO_COMPILE=1 disables), on (required: HilError otherwise), off (in-process evaluation: fun).

    Compiled, the step is the linearisation and the KKT residual generated as C with rti_ws.c, which calls
    daqp itself, warm-started from a working set (inputs U, x0, P, theta, ws, U_prev; outputs U_new, kkt,
    ws_new), when structure = (N, substeps, coil lag) of fun is given; without it, fun itself as C."""

    if mode == "off":
        return fun, False, "compile: off"
    if mode == "auto" and compile_disabled():
        return fun, False, "HIL_NO_COMPILE set"
    inc, lib, root = _casadi_paths()
    link = [str(lib)] if lib.exists() else [f"-L{root}", "-ldaqp", f"-Wl,-rpath,{root}"]
    name = fun.name()
    try:
        if structure is None:  # fun itself as C (CasADi's daqp plugin: cold starts)
            ext = build_external(fun, CFLAGS, [f"-I{inc}", *link])
        else:
            lin, lay = build_linearisation(*structure, name)
            ext = build_external((lin, build_post(lay, name)), CFLAGS, [f"-I{inc}", *link],
                                 glue=_warm_glue(name, lay), name=f"{name}_ws", prelude=FAST_TANH)
    except CompileError as exc:
        if mode == "on":
            raise HilError(f"control.predictive.compile = on: {exc}") from None
        return fun, False, str(exc)
    return ext, True, "compiled"


_CACHE: dict[tuple, tuple] = {}


def solver_function(N: int, nsub: int, lag: bool, compile: str = "auto"):
    """(function, layout, compiled, note), built (and compiled) once per process per structure (threads
    asking at once wait for the one build)."""
    key = (N, nsub, lag, compile)
    found = _CACHE.get(key)
    if found is not None:
        return found
    with BUILD_LOCK:
        if key not in _CACHE:
            step, layout = build_step(N, nsub, lag, name=f"hil_rti_n{N}s{nsub}{'l' if lag else ''}")
            fun, compiled, note = compile_step(step, compile, (N, nsub, lag))
            _CACHE[key] = (fun, layout, compiled, note)
        return _CACHE[key]


class RtiSolver:
    """Buffers bound once to the step function; ``solve()`` runs one real-time iteration in place.

    Inputs: ``U`` (warm start, 2N), ``x0`` (nx), ``P`` (per-cycle parameters, see NPAR_FIXED), ``theta``
    (model and weights, set once); outputs ``U_new`` and ``kkt`` (1).
    """

    def __init__(self, plant: Plant, pc: PredictiveConfig, slip_floor: float = 1.0):
        fun, layout, compiled, note = solver_function(pc.horizon, stage_substeps(plant, pc),
                                                      uses_coil_lag(plant, pc), pc.compile)
        self.fun, self.layout, self.compiled, self.note = fun, layout, compiled, note
        self.stage = plant.dt * pc.stage_periods
        self.U = np.zeros(layout.nu)
        self.x0 = np.zeros(layout.nx)
        self.P = np.zeros(layout.npar)
        self.theta = theta_vector(plant, pc, slip_floor)
        self._theta_of = (plant, pc, slip_floor)  # set_params forms theta again from these
        self.U_new = np.zeros(layout.nu)
        self.kkt = np.zeros(1)
        # the QP's working set (-1 lower, +1 upper bound active, 0 inactive): the compiled step starts daqp
        # from the last solve's when U is that solve's U_new (else cold) and writes the new one over it
        # (input and output are this one buffer, read before it is written); all 0 = a cold start. The
        # in-process step starts cold and leaves it 0.
        self.ws = np.zeros(layout.nu)
        buf, trigger = fun.buffer()
        buf.set_arg(0, memoryview(self.U))
        buf.set_arg(1, memoryview(self.x0))
        buf.set_arg(2, memoryview(self.P))
        buf.set_arg(3, memoryview(self.theta))
        buf.set_res(0, memoryview(self.U_new))
        buf.set_res(1, memoryview(self.kkt))
        if fun.n_in() == 6:  # the compiled step: the working set, and the U_new it came with (rti_ws.c)
            buf.set_arg(4, memoryview(self.ws))
            buf.set_res(2, memoryview(self.ws))
            buf.set_arg(5, memoryview(self.U_new))
        self._buf = buf  # keep alive
        self.solve = trigger

    def set_params(self, p) -> None:
        """The prediction model's friction from ``p`` from now on (the service's adaptation): theta rewritten
        in place (the buffer bound to the step reads it at the next solve); the coupling range, the
        weights and the structure stay."""
        from hil.control.common import adapted_plant

        plant, pc, floor = self._theta_of
        self.theta[:] = theta_vector(adapted_plant(plant, p), pc, floor)
