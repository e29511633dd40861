"""The optimal-control bound as one NLP on the project's own equations (CasADi + IPOPT).

Multiple shooting on a grid of ``dt``: per interval the motor torque command and the clutch coil current
setpoint are held (zero-order hold, as a controller's period), the load goes linearly between its values at
the grid points (as ``hil.sim.closed_loop`` and ``Integrator.step`` take it), and the state after the
interval is the integrator's own RK4 substep (``hil.model.integrator._build_substep``: the same
expressions the plant and the bench integrate, the current loop's and the coil's lags, the torque and power
clip inside), repeated ``substeps_for(p, dt)`` times as ``period_kernel`` repeats it. The load and the
reference are known in advance (the whole profile is in the NLP).

With an ideal coil the NLP's clutch command is the table value c, the current its inverse
(``coupling_control``): the same clutch torque, without the table's kinks in the command.

Shooting state per node: (w_m, w_f, tau_m, i_clutch) (rad/s, rad/s, N m, A); the angles, the friction
clutch's mode (0: the rigid drive is a friction clutch that never slips) and the energy integrals start at
zero each interval, so the interval's energy integrals are its increments (J).

Objectives (``objective``):

* ``peak``: the least peak motor torque command T (N m) with |w_o - w_ref| <= band at every node;
* ``error``: the least max |w_o - w_ref| (rad/s) with |tau_cmd| <= torque_cap;
* ``energy``: the least motor input energy (sum over intervals of max(0, the interval's integral of
  tau_m w_m), J) with |tau_cmd| <= torque_cap and the band.

Each with a small regularisation (a fraction ``REG`` of the motor energy, and the command's changes) so
the optimum's trajectory is a definite one and its energy meaningful. Always enforced: |tau_cmd| <=
torque_max, |tau_cmd w_m| <= POWER_MARGIN P_max at both ends of an interval, |w_m| <= speed_max, the coil
current in [0, current_max]. The start: ``periodic`` (the state at the end equals the state at the start,
which is free) or fixed (the scenario's initial speeds, zero torque and current; at the end the flywheel no
slower and the kinetic energy no less than at the start: with a positive load the flywheel's momentum is
the reserve, so both are kept): either way no energy or momentum comes free from the initial state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.model import equations as eq
from hil.model.integrator import IX, NX, _build_substep
from hil.model.params import Params

OBJECTIVES = ("peak", "error", "energy")
DRIVES = ("full", "rigid", "held")
POWER_MARGIN = 0.995  # the power constraint sits just inside the clip, so the clip stays inactive at RK4 stages
REG = 1e-3  # weight of the motor energy (per kJ) against the objective's own unit (N m or rad/s)
REG_RATE = 1e-4  # weight of the squared command changes (per (N m)^2 and A^2, summed)
RIGID_CAPACITY = 1.0e4  # N m: the solid coupling of the rigid drive, as hil.bench.runner.RIGID_CAPACITY


def rigid_params(p: Params) -> Params:
    """The rigid drive of the same total inertia on Params: the clutch a friction clutch of capacity far
    beyond any torque here at any current, so it never slips (model.md's stuck clutch), no coil lag: the same
    drive hil.bench.runner.rigid_drive makes of a Config (a test holds them equal)."""
    return p.replace(clutch="friction", table_x=(0.0, p.i_max), table_y=(RIGID_CAPACITY, RIGID_CAPACITY),
                     tau_coil=0.0, slew=0.0, c_v=0.0)


@dataclass(frozen=True)
class Grid:
    """The profile the NLP sees: node times, the reference and the load at the nodes."""

    t: np.ndarray  # s, N+1 nodes
    w_ref: np.ndarray  # rad/s
    T_L: np.ndarray  # N m

    @property
    def N(self) -> int:
        return len(self.t) - 1

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])


def coupling_control(p: Params) -> bool:
    """Whether the NLP's second command is the clutch's table value c (e.g. N m s/rad) instead of the coil
    current: with an ideal coil (no lag, no slew) the interval's clutch law sees c(i_sp) only, and the table's
    piecewise-linear kinks (0.5 A, 1 A, ... on paper-viscous) make Newton's steps cycle where the optimum's
    current sits at one (measured: the one-period full-drive solve stalls at inf_pr 0.1-0.2 with the worst
    defect at i_sp 0.49-0.51 A). With c as the command the current is its inverse table value and
    c(i(c)) = c: smooth. Needs a strictly increasing table (the inverse); a rigid drive has no clutch law."""
    return (p.clutch != "friction" and p.tau_coil == 0.0 and p.slew == 0.0
            and all(b > a for a, b in zip(p.table_y, p.table_y[1:])))


def current_of(p: Params, ops, c):
    """The coil current whose table value is c (the inverse table: the same piecewise-linear table with its
    columns swapped), A."""
    return eq.table_value(ops, p.table_y, p.table_x, c)


def interval_function(p: Params, substeps: int, h: float):
    """F(x4, u2, l2) -> (x4 at the interval's end, the six energy integrals over it): ``substeps`` of the
    integrator's RK4 substep of length h, commands held, the load linear from l0 to l1 (the samples
    period_kernel gives). u2 = (tau_cmd, i_sp), or (tau_cmd, c_sp) with coupling_control(p): i_sp =
    current_of(c_sp). The drive's numbers are folded in as constants (about twice as fast to
    differentiate as a parameter vector)."""
    import casadi as ca

    ops = eq.casadi_ops()
    xr, u, load = ca.SX.sym("x", 4), ca.SX.sym("u", 2), ca.SX.sym("l", 2)
    x = ca.SX.zeros(NX)
    x[IX["w_m"]], x[IX["w_f"]], x[IX["tau_m"]], x[IX["i_clutch"]] = xr[0], xr[1], xr[2], xr[3]
    tau, l0, l1 = u[0], load[0], load[1]
    isp = current_of(p, ops, u[1]) if coupling_control(p) else u[1]
    for j in range(substeps):
        f0, fm, f1 = j / substeps, (j + 0.5) / substeps, (j + 1) / substeps
        u9 = ca.vertcat(tau, isp, l0 + (l1 - l0) * f0, tau, isp, l0 + (l1 - l0) * fm, tau, isp, l0 + (l1 - l0) * f1)
        x, _ = _build_substep(p, ops, x, u9, h)  # a friction clutch starts stuck (mode 0) and stays so here
    out = ca.vertcat(x[IX["w_m"]], x[IX["w_f"]], x[IX["tau_m"]], x[IX["i_clutch"]])
    W = ca.vertcat(*[x[IX[n]] for n in ("W_motor", "W_mesh", "W_load", "W_clutch", "W_visc", "W_dry")])
    return ca.Function("bound_interval", [xr, u, load], [out, W], {"cse": True})


@dataclass(frozen=True)
class Shape:
    """What the NLP's code depends on (the numbers are its parameters): one generated code per shape."""

    clutch: str
    n_table: int
    substeps: int
    N: int
    objective: str
    periodic: bool
    rigid: bool
    held: bool  # the coil current held at a parameter (the clutch at a fixed coupling)
    speed_limit: bool


# the NLP's parameter vector: these, then w_ref and T_L at the nodes
SCALARS = ("band", "cap", "P_lim", "speed_max", "w_m0", "w_f0", "i_held", "w_f_end", "ke_end")


@dataclass
class Layout:
    """Where each block sits in the NLP's decision vector x."""

    N: int

    def X(self, x):  # (4, N+1)
        return x[:4 * (self.N + 1)].reshape((4, self.N + 1), order="F")

    def U(self, x):  # (2, N)
        k = 4 * (self.N + 1)
        return x[k:k + 2 * self.N].reshape((2, self.N), order="F")


def build_nlp(p: Params, shape: Shape, h: float):
    """(nlp dict for nlpsol, lbg, ubg): the NLP of the module docstring for one shape, substeps of length h."""
    import casadi as ca

    N = shape.N
    F = interval_function(p, shape.substeps, h).map(N)
    P = ca.MX.sym("P", len(SCALARS) + 2 * (N + 1))
    s = {n: P[k] for k, n in enumerate(SCALARS)}
    k0 = len(SCALARS)
    w_ref, T_L = P[k0:k0 + N + 1].T, P[k0 + N + 1:k0 + 2 * (N + 1)].T
    Xv = ca.MX.sym("X", 4 * (N + 1))
    Uv = ca.MX.sym("U", 2 * N)
    q = ca.MX.sym("q", N)  # max(0, the interval's motor energy), J
    z = ca.MX.sym("z")  # the objective's own variable: the peak T (N m) or the max error E (rad/s); unused: energy
    X, U = ca.reshape(Xv, 4, N + 1), ca.reshape(Uv, 2, N)
    tau, isp = U[0, :], U[1, :]
    Xn, W = F(X[:, :-1], U, ca.vertcat(T_L[:, :-1], T_L[:, 1:]))
    w_m, w_f = X[0, :], X[1, :]
    e = eq.output_speed(p, w_m, w_f) - w_ref
    g, lb, ub = [], [], []

    def add(expr, lo, hi):
        g.append(ca.vec(expr))
        n = expr.numel()
        lb.append(np.broadcast_to(lo, n).astype(float) if np.ndim(lo) else np.full(n, float(lo)))
        ub.append(np.broadcast_to(hi, n).astype(float) if np.ndim(hi) else np.full(n, float(hi)))

    inf = math.inf
    add(Xn - X[:, 1:], 0.0, 0.0)  # the dynamics: the integrator's substeps
    add(tau * w_m[:-1] - s["P_lim"], -inf, 0.0)  # power, both ends of each interval
    add(tau * w_m[:-1] + s["P_lim"], 0.0, inf)
    add(tau * w_m[1:] - s["P_lim"], -inf, 0.0)
    add(tau * w_m[1:] + s["P_lim"], 0.0, inf)
    if shape.speed_limit:
        add(w_m - s["speed_max"], -inf, 0.0)
        add(w_m + s["speed_max"], 0.0, inf)
    if shape.held:  # i_held is the held table value when the command is c (coupling_control)
        add(isp - s["i_held"], 0.0, 0.0)
    if shape.periodic:
        add(X[:, N] - X[:, 0], 0.0, 0.0)
    else:
        add(X[:, 0] - ca.vertcat(s["w_m0"], s["w_f0"], 0.0, 0.0), 0.0, 0.0)
        # the reserve not spent: the flywheel no slower and the kinetic energy no less at the end than w_f_end and
        # ke_end (the start's, or a compared run's end state: solve's end_state)
        add(X[1, N] - s["w_f_end"], 0.0, inf)
        add(eq.kinetic_energy(p, X[0, N], X[1, N]) - s["ke_end"], 0.0, inf)
    if shape.rigid:
        add(X[1, 0] - X[0, 0], 0.0, 0.0)
    add(q.T - W[0, :], 0.0, inf)
    energy = ca.sum1(q)
    smooth = REG_RATE * (ca.sumsqr(ca.diff(tau, 1, 1)) + ca.sumsqr(ca.diff(isp, 1, 1)))
    if shape.objective == "peak":
        add(tau - z, -inf, 0.0)
        add(tau + z, 0.0, inf)
        add(e - s["band"], -inf, 0.0)
        add(e + s["band"], 0.0, inf)
        f = z + REG * energy / 1e3 + smooth
    elif shape.objective == "error":
        add(tau - s["cap"], -inf, 0.0)
        add(tau + s["cap"], 0.0, inf)
        add(e - z, -inf, 0.0)
        add(e + z, 0.0, inf)
        f = z + REG * energy / 1e3 + smooth
    elif shape.objective == "energy":
        add(tau - s["cap"], -inf, 0.0)
        add(tau + s["cap"], 0.0, inf)
        add(e - s["band"], -inf, 0.0)
        add(e + s["band"], 0.0, inf)
        f = energy / 1e3 + smooth + 0.0 * z
    else:
        raise ValueError(f"objective {shape.objective!r}: one of {', '.join(OBJECTIVES)}")
    nlp = {"x": ca.vertcat(Xv, Uv, q, z), "p": P, "f": f, "g": ca.vertcat(*g)}
    return nlp, np.concatenate(lb), np.concatenate(ub)

