"""The integrator's own substep (hil.model.integrator) with forward parameter sensitivities, compiled.

The fit simulates the record in segments (multiple shooting) and needs, at every period boundary, the
state and its derivatives with respect to the fitted parameters and to the segment's initial speeds.
The substep is the plant's (``_build_substep``, and for the friction clutch the event-located crossing
``_build_crossing``, taken only when the slip crosses zero: a short-circuit branch as in the plant's
kernel), so the fitted model is exactly the one the controller and the virtual hardware use. CasADi
differentiates it symbolically; the sensitivities are propagated alongside the state:

    z_{k+1} = F(z_k, p, u_k),   S_{k+1} = dF/dz S_k + dF/dtheta,   S = dz/d(theta, w_m0, w_f0)

Reduced state z = (w_m, w_f, th_m, th_f, tau_m, i_clutch, mode): the energy integrals are not needed;
sensitivities are carried for (w_m, w_f, th_m, th_f) only (tau_m and i_clutch do not depend on the
fitted parameters: the torque is given, the coil is fitted on its own, hil.identify.coil). A reset flag
per period restarts a segment from a given state with S = [0 | I] (the initial-speed columns).

One compiled function runs a chunk of periods (mapaccum); it is compiled with -O1 (seconds, cached by
hil.codegen like the plant's kernels).
"""

from __future__ import annotations

import threading

import numpy as np

from hil.model import Params, equations as eq
from hil.model.integrator import NX, _build_crossing, _build_substep

NZ = 7  # reduced state: w_m, w_f, th_m, th_f, tau_m, i_clutch, mode
NS = 4  # states carrying sensitivities: w_m, w_f, th_m, th_f
CHUNK = 500  # periods per call of the compiled kernel
CFLAGS = ("-O1", "-fPIC", "-shared")

_CACHE: dict[tuple, object] = {}
_LOCK = threading.Lock()


def _full(z):
    """The integrator's state vector from the reduced one (the energy integrals at zero: unused)."""
    import casadi as ca

    return ca.vertcat(z, ca.SX.zeros(NX - NZ))


def _substep_functions(clutch: str, n_table: int, fit_index: tuple[int, ...]):
    """(main, cross) SX functions of one substep with sensitivities (cross is None unless friction)."""
    import casadi as ca

    view, pv = Params.symbolic(n_table, clutch)
    ops = eq.casadi_ops()
    nd = len(fit_index) + 2
    z = ca.SX.sym("z", NZ)
    S = ca.SX.sym("S", NS, nd)
    u9 = ca.SX.sym("u", 9)
    h = ca.SX.sym("h")
    theta = ca.vertcat(*[pv[i] for i in fit_index])
    x1, crossed = _build_substep(view, ops, _full(z), u9, h)
    z1 = x1[:NZ]

    def propagate(out, inputs):
        """S_out = sum over (state input, its S) of d out / d input S + d out / d theta."""
        acc = ca.jacobian(out[:NS], theta)
        acc = ca.horzcat(acc, ca.SX(NS, 2))
        for zin, Sin in inputs:
            acc = acc + ca.mtimes(ca.jacobian(out[:NS], zin[:NS]), Sin)
        return acc

    S1 = propagate(z1, [(z, S)])
    main = ca.Function(f"idm_{clutch}{n_table}", [z, ca.vec(S), pv, u9, h], [z1, ca.vec(S1), crossed], {"cse": True})
    if clutch != "friction":
        return main, None, nd
    z1s = ca.SX.sym("z1", NZ)
    S1s = ca.SX.sym("S1", NS, nd)
    x2 = _build_crossing(view, ops, _full(z), _full(z1s), u9, h)
    z2 = x2[:NZ]
    S2 = propagate(z2, [(z, S), (z1s, S1s)])
    cross = ca.Function(f"idc_{clutch}{n_table}", [z, ca.vec(S), z1s, ca.vec(S1s), pv, u9, h],
                        [z2, ca.vec(S2)], {"cse": True})
    return main, cross, nd


def _build(clutch: str, n_table: int, substeps: int, fit_index: tuple[int, ...], compile: bool | None):
    import casadi as ca

    from hil.model.integrator import compile_function

    main, cross, nd = _substep_functions(clutch, n_table, fit_index)
    npv = len(Params.scalar_names()) + 2 * n_table
    nacc = NZ + NS * nd
    acc = ca.MX.sym("acc", nacc)
    r = ca.MX.sym("r")
    z0 = ca.MX.sym("z0", NZ)
    P = ca.MX.sym("p", npv)
    U = ca.MX.sym("u", 4)  # tau_cmd, i_sp, T_L at the period start, T_L just before its end
    H = ca.MX.sym("h")
    S0 = np.zeros((NS, nd))
    S0[0, nd - 2] = 1.0  # d w_m / d w_m0
    S0[1, nd - 1] = 1.0  # d w_f / d w_f0
    z = ca.if_else(r > 0, z0, acc[:NZ])
    S = ca.if_else(r > 0, ca.DM(S0.reshape(-1, order="F")), acc[NZ:])
    if cross is None:
        sub = main
    else:  # the crossing branch is rare and costs three times the plain substep: evaluated only when taken
        zs, Ss, Ps = ca.MX.sym("z", NZ), ca.MX.sym("S", NS * nd), ca.MX.sym("p", npv)
        us, hs = ca.MX.sym("u", 9), ca.MX.sym("h")
        z1, S1, crossed = main(zs, Ss, Ps, us, hs)
        both = ca.if_else(crossed, ca.vertcat(*cross(zs, Ss, z1, S1, Ps, us, hs)), ca.vertcat(z1, S1), True)
        sub = ca.Function(f"idsub_{clutch}{n_table}", [zs, Ss, Ps, us, hs], [both[:NZ], both[NZ:], crossed])
    tau, isp, l0, l1 = U[0], U[1], U[2], U[3]
    n = substeps
    for j in range(n):
        f0, fm, f1 = j / n, (j + 0.5) / n, (j + 1) / n
        u9 = ca.vertcat(tau, isp, l0 + (l1 - l0) * f0, tau, isp, l0 + (l1 - l0) * fm, tau, isp, l0 + (l1 - l0) * f1)
        z, S, _ = sub(z, S, P, u9, H)
    step = ca.Function(f"idstep{n}_{clutch}{n_table}_{len(fit_index)}", [acc, r, z0, P, U, H], [ca.vertcat(z, S)])
    chunk = step.mapaccum(f"idrun{n}_{clutch}{n_table}_{'_'.join(map(str, fit_index))}", CHUNK)
    if compile is not False:
        from hil.codegen import CompileError, build_external, compile_disabled

        if compile or not compile_disabled():
            try:
                return build_external(chunk, CFLAGS), nd
            except CompileError:
                if compile:
                    raise
    return compile_function(chunk, False), nd


def kernel(clutch: str, n_table: int, substeps: int, fit_index: tuple[int, ...], compile: bool | None = None):
    """(compiled chunk function, number of sensitivity columns), built once per process and structure."""
    key = (clutch, n_table, substeps, tuple(fit_index), compile)
    with _LOCK:
        if key not in _CACHE:
            _CACHE[key] = _build(clutch, n_table, substeps, tuple(fit_index), compile)
        return _CACHE[key]


class SensitivityRun:
    """Runs the record's inputs through the kernel with segment resets. Not for concurrent use (one
    buffer set per instance); each fit owns its instance."""

    def __init__(self, p: Params, dt: float, substeps: int, fit_index: tuple[int, ...], compile: bool | None = None):
        self.p = p
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.h = self.dt / self.substeps
        self.fun, self.nd = kernel(p.clutch, p.n_table, self.substeps, tuple(fit_index), compile)
        self.nacc = NZ + NS * self.nd
        self._hbuf = np.full(CHUNK, self.h)

    def run(self, pvec: np.ndarray, U: np.ndarray, reset: np.ndarray, Z0: np.ndarray) -> np.ndarray:
        """Out (N, nacc): after period k (state at t_{k+1}), z then S column-major (NS x nd).
        U (N, 4): tau_cmd, i_sp, T_L0, T_L1 per period; reset (N,): 1 where period k starts from Z0[k]."""
        N = U.shape[0]
        pad = (-N) % CHUNK
        Uc = np.ascontiguousarray(np.vstack([U, np.repeat(U[-1:], pad, axis=0)]) if pad else U)
        Rc = np.ascontiguousarray(np.concatenate([reset, np.zeros(pad)]) if pad else reset, dtype=float)
        Zc = np.ascontiguousarray(np.vstack([Z0, np.repeat(Z0[-1:], pad, axis=0)]) if pad else Z0)
        out = np.empty((N + pad, self.nacc))
        pbuf = np.ascontiguousarray(np.tile(np.asarray(pvec, dtype=float), (CHUNK, 1)))
        buf, trigger = self.fun.buffer()
        buf.set_arg(3, memoryview(pbuf))
        buf.set_arg(5, memoryview(self._hbuf))
        acc = np.zeros(self.nacc)
        acc[:NZ] = Z0[0]
        for s in range(0, N + pad, CHUNK):
            r = Rc[s:s + CHUNK]
            zz = Zc[s:s + CHUNK]
            uu = Uc[s:s + CHUNK]
            oo = out[s:s + CHUNK]
            buf.set_arg(0, memoryview(acc))
            buf.set_arg(1, memoryview(r))
            buf.set_arg(2, memoryview(zz))
            buf.set_arg(4, memoryview(uu))
            buf.set_res(0, memoryview(oo))
            trigger()
            acc = out[s + CHUNK - 1].copy()
        return out[:N]
