"""The clutch driver's coil: lag tau_coil and slew limit from the commanded and the measured current.

The coil current does not depend on the mechanics (model.md: a first-order lag toward the setpoint, a
slew limit, 0 <= i <= i_max), so it is fitted on its own, first, by output error: the integrator's own
actuator step (``hil.model.integrator._Stepper.actuators``, the same substeps) run over the whole record
from the setpoints i_cmd, compared with the measured current at the clutch driver's feedback instants
(every 10 ms). The mechanics fit then takes the fitted coil as known. A log whose current never changes
has nothing to say about the coil: one line, and BASE's values stay.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from hil.identify.record import Record, RecordError
from hil.model import Params, equations as eq
from hil.model.integrator import _Stepper

CHUNK = 2000
_CACHE: dict[tuple, object] = {}
_LOCK = threading.Lock()


def _kernel(n_table: int, clutch: str, substeps: int):
    """Compiled (when possible) chunk of coil periods: (i0, isp, p, h) -> i after each period."""
    import casadi as ca

    key = (n_table, clutch, substeps)
    with _LOCK:
        if key not in _CACHE:
            view, pv = Params.symbolic(n_table, clutch)
            ops = eq.casadi_ops()
            i0 = ca.SX.sym("i0")
            isp = ca.SX.sym("isp")
            h = ca.SX.sym("h")
            u9 = ca.vertcat(*([0.0, isp, 0.0] * 3))
            st = _Stepper(view, ops, u9, h)
            i = i0
            for _ in range(substeps):
                _, i, _ = st.actuators(0.0, i, 0.0, 0.0, 0.0, 1.0, h)
            fun = ca.Function(f"idcoil{substeps}_{clutch}{n_table}", [i0, isp, pv, h], [i])
            chunk = fun.mapaccum(f"idcoilrun{substeps}_{clutch}{n_table}", CHUNK)
            from hil.identify.kernel import CFLAGS
            from hil.codegen import CompileError, build_external, compile_disabled

            out = chunk
            if not compile_disabled():
                try:
                    out = build_external(chunk, CFLAGS)
                except CompileError:
                    pass
            _CACHE[key] = out
        return _CACHE[key]


def simulate(p: Params, dt: float, substeps: int, i_cmd: np.ndarray, i0: float) -> np.ndarray:
    """Coil current at every row time t_k (k = 0..N-1) from i(t_0) = i0 and the setpoints i_cmd[k]
    (held over [t_k, t_k+1))."""
    fun = _kernel(p.n_table, p.clutch, substeps)
    N = len(i_cmd)
    pad = (-(N - 1)) % CHUNK
    sp = np.concatenate([i_cmd[:-1], np.zeros(pad)]) if N > 1 else np.zeros(CHUNK)
    out = np.empty(len(sp))
    pbuf = np.ascontiguousarray(np.tile(p.vector(), (CHUNK, 1)))
    hbuf = np.full(CHUNK, dt / substeps)
    buf, trig = fun.buffer()
    buf.set_arg(2, memoryview(pbuf))
    buf.set_arg(3, memoryview(hbuf))
    acc = np.array([float(i0)])
    for s in range(0, len(sp), CHUNK):
        seg = np.ascontiguousarray(sp[s:s + CHUNK])
        res = out[s:s + CHUNK]
        buf.set_arg(0, memoryview(acc))
        buf.set_arg(1, memoryview(seg))
        buf.set_res(0, memoryview(res))
        trig()
        acc = np.array([res[-1]])
    return np.concatenate([[float(i0)], out[:N - 1]])


@dataclass
class CoilFit:
    tau: float  # s
    slew: float  # A/s (0: unlimited, as in the config)
    tau_sigma: float  # s, standard deviation
    slew_sigma: float  # A/s (nan when not fitted: BASE's slew limit was never reached, or BASE has none)
    rms: float  # A, residual rms
    samples: int
    fitted_slew: bool
    i_sim: np.ndarray  # the fitted coil current at every row, A


def fit_coil(rec: Record, p: Params, substeps: int) -> CoilFit:
    """Least squares on log tau (and log slew when BASE has a slew limit) from BASE's values."""
    from scipy.optimize import least_squares

    meas = np.flatnonzero(np.isfinite(rec.i_meas))
    if len(meas) < 10 or np.ptp(rec.i_cmd) < 0.05 * p.i_max:
        raise RecordError(f"{rec.source}: the coil current setpoint i_cmd never changes by 5 % of clutch.current_max "
                          "(or no measured coil current): nothing shows the coil lag or the clutch map (run "
                          "configs/scenarios/identify.yaml)")
    i0 = float(rec.i_meas[meas[0]])
    k_first = int(meas[0])
    cmd = rec.i_cmd[k_first:]
    idx = meas - k_first
    y = rec.i_meas[meas]
    fit_slew = p.slew > 0
    scale = max(float(np.std(y)), 1e-3)

    def model(x):
        q = p.replace(tau_coil=math.exp(x[0]), slew=math.exp(x[1]) if fit_slew else p.slew)
        return simulate(q, rec.dt, substeps, cmd, i0)

    def resid(x):
        return (model(x)[idx] - y) / scale

    x0 = [math.log(max(p.tau_coil, 1e-4))] + ([math.log(p.slew)] if fit_slew else [])
    lo = [math.log(1e-5)] + ([math.log(1e-3)] if fit_slew else [])
    hi = [math.log(10.0)] + ([math.log(1e7)] if fit_slew else [])
    res = least_squares(resid, np.array(x0, dtype=float), x_scale=0.1, diff_step=1e-4, xtol=1e-10, ftol=1e-12,
                        bounds=(lo, hi))
    J = res.jac * scale
    r = res.fun * scale
    if fit_slew and not np.linalg.norm(J[:, 1]) > 1e-6 * np.linalg.norm(J[:, 0]):
        # the slew limit never bound (every change slower than it): not identifiable, BASE's value stays
        fit_slew = False
        x0, lo, hi = x0[:1], lo[:1], hi[:1]
        res = least_squares(resid, res.x[:1], x_scale=0.1, diff_step=1e-4, xtol=1e-10, ftol=1e-12, bounds=(lo, hi))
        J = res.jac * scale
        r = res.fun * scale
    dof = max(1, len(r) - len(x0))
    s2 = float(r @ r) / dof
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((len(x0), len(x0)), np.inf)
    tau = math.exp(res.x[0])
    slew = math.exp(res.x[1]) if fit_slew else p.slew
    return CoilFit(tau=tau, slew=slew, tau_sigma=tau * math.sqrt(max(cov[0, 0], 0.0)),
                   slew_sigma=slew * math.sqrt(max(cov[1, 1], 0.0)) if fit_slew else math.nan,
                   rms=math.sqrt(float(r @ r) / len(r)), samples=len(r), fitted_slew=fit_slew,
                   i_sim=np.concatenate([np.full(k_first, i0), model(res.x)]))
