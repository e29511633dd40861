"""Strategy "predictive": receding-horizon optimal control of (tau_m, c) on the reduced two-state model,
one warm-started real-time iteration per cycle (hil.control.rti), with the energy-shaping law as the
fallback.

Per cycle:

1. the shared estimator (hil.control.common) takes the measurement: load estimate T_hat, friction;
2. the energy-shaping law is the fallback command (evaluated only when it is needed: it changes no state);
3. the QP parameters are filled in place: measured (w_m, w_f) and, with the coil lag, the coupling the
   measured coil current realises at the measured slip (ClutchMap.coupling_of); T_hat; the
   quasi-stationary torque; the applied (tau_m, c) of the last cycle; the coupling bounds; and the
   reference at the N stage ends: the source's preview when it gives one (and ``preview`` is on), else
   the reference extrapolated at its given rate (held when the source gives no rate), plus the integral
   correction (integral action on the reference: e integrated while |e| < integral_band and the torque
   is not at its limit, bounded by integral_limit; it removes the steady error a model mismatch would
   leave, e.g. a stuck friction clutch, which the viscous prediction model cannot represent);
4. one real-time iteration (one QP); its result is checked before use: the KKT residual must be
   finite and <= kkt_tol ("failed" otherwise), the trajectory finite and the first input inside its
   bounds |tau| <= torque_limit(w_m), c within the coupling bounds ("rejected" otherwise), and, when a
   clock is injected (the real-time service), the solve time within time_budget ("late"). A failed,
   rejected or late solve applies the fallback command for this cycle and is counted; the next solve
   is warm-started from the fallback command (a late but valid solution is kept as the warm start);
5. the applied command goes to the estimator (the observer needs the torque that acts).

Without an injected clock (simulation) no time is measured, so runs are bit-identical.

Feedback ages: the coil current's is used, the speeds' are not (they come every cycle, 0-1 period old).
ClutchFb comes every 10 ms while the coil follows its setpoint within 5-30 ms, so the current measured
``age_i`` s ago is carried forward to now through the coil model (first-order lag clutch.coil_tau, slew
limit clutch.coil_slew, [0, current_max], as hil.model's actuator) driven by the current setpoints this
strategy's couplings asked for since (ClutchMap.for_coupling at the slip of their cycle, as the service
sends them; at most MAX_AGE_CYCLES of them; each computed when a carry-forward first needs it: with the
service's estimator the current comes with age 0 and none is). Taking the stale current as the present one made the
predictive strategy chatter between its coupling bounds at twice the ClutchFb period through the CAN path
(exp6 overload, paper-viscous: max |e| 9.3 rad/s against 1.0 offline). The service decides what is too old.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from typing import Callable

import numpy as np

from hil.config import Config
from hil.control.clutch_inverse import ClutchMap
from hil.control.common import reference_parts
from hil.control.energy_shaping import EnergyShaping
from hil.control.rti import RtiSolver
from hil.control.types import FAILED, LATE, OK, REJECTED, Command, Feedback, Reference, Strategy
from hil.model import Params, equations as eq

NAN = math.nan
BOUND_TOL = 1e-5  # tolerance of the bound check (daqp accepts bound violations up to 1e-6)
_TOL_SCALE = 1 + BOUND_TOL
_add = np.add
_torque_limit = eq.torque_limit
FLOAT = eq.FLOAT
MAX_AGE_CYCLES = 64  # the longest coil-current age carried forward (ClutchFb's 10 ms period: 10 at 1 kHz)


class Predictive(Strategy):
    name = "predictive"

    def __init__(self, cfg: Config, dt: float, clock: Callable[[], float] | None = None,
                 solver: RtiSolver | None = None, *, p: Params):
        cc = cfg.control
        self.fallback = EnergyShaping(cfg, dt, p=p)
        self.plant = plant = self.fallback.plant
        self.p = plant.p
        self.pc = pc = cc.predictive
        self.solver = solver if solver is not None else RtiSolver(plant, pc, cc.slip_floor)
        lay = self.solver.layout
        self.lag = lay.nx == 3
        self.cmap = ClutchMap(self.p, cc.slip_floor)
        self.N, self.m, self.stage = lay.N, pc.stage_periods, self.solver.stage
        self.use_preview = pc.preview
        self.kkt_tol = pc.kkt_tol
        self.budget = pc.time_budget
        self.clock = clock
        self.dt = plant.dt
        self.k_int, self.i_band, self.i_lim = pc.integral, pc.integral_band, pc.integral_limit
        self._bounds()
        p = self.p
        # the coil over one control period (hil.model's actuator): lag factor and slew band
        self.coil_decay = math.exp(-self.dt / p.tau_coil) if p.tau_coil > 0 else 0.0
        self.coil_band = p.slew * self.dt if p.slew > 0 else math.inf
        self._P_ref = self.solver.P[7:]  # the reference at the stage ends (a view, written in place)
        self._stage_ends = slice(self.m - 1, self.N * self.m, self.m)  # their samples in the preview
        self._n_preview = self.N * self.m
        # the solver's buffers (bound once to its function, never replaced) read and copied as memoryviews:
        # Python floats without numpy's scalar boxing
        self._U_new, self._U, self._kkt = (memoryview(v) for v in (self.solver.U_new, self.solver.U, self.solver.kkt))
        # the QP's fixed parameters P[0:7] and its state x0 each written by one struct call (exact doubles: the
        # bits numpy's item assignment stores, without a numpy call per item)
        self._put_P, self._P_mv = struct.Struct("7d").pack_into, memoryview(self.solver.P)
        self._put_x0, self._x0_mv = struct.Struct(f"{lay.nx}d").pack_into, memoryview(self.solver.x0)
        self.a, self.i_max = p.a, p.i_max
        self.reset()

    def _bounds(self) -> None:
        plant = self.plant
        if plant.exchange:
            self.c_lo, self.c_hi = plant.c_min, plant.c_max
        else:
            self.c_lo = self.c_hi = plant.c_fixed
        self.c_lo_tol, self.c_hi_tol = self.c_lo - BOUND_TOL, self.c_hi + BOUND_TOL  # the bound check's
        self.c_ref = self.fallback.c0 if plant.exchange else plant.c_fixed
        self.c_act_lo, self.c_act_hi = plant.c_min, plant.c_max

    def set_params(self, p: Params) -> None:
        super().set_params(p)  # the fallback, the solver's model, the clutch map, the plant
        self._bounds()  # the coupling range the adapted clutch reaches (common.adapted_plant)

    @property
    def preview_periods(self) -> int:
        return self.N * self.m if self.use_preview else 0

    def reset(self) -> None:
        self.fallback.reset()
        self.n_ok = 0  # solves applied
        self.counters = {FAILED: 0, REJECTED: 0, LATE: 0}  # solves not applied, by status
        self.tau_prev = 0.0
        self.lim_prev = self.plant.tau_max
        self.c_prev = self.c_ref
        self.r_int = 0.0
        self._warm = False
        self.i_asked: deque[float] = deque(maxlen=MAX_AGE_CYCLES)  # current setpoints since, newest last
        self._asked: deque[tuple[float, float]] = deque(maxlen=MAX_AGE_CYCLES)  # (coupling, slip) of the cycles
        # since whose setpoints i_asked does not hold yet (the newest; _coil_now computes them)

    def stats(self) -> dict[str, int]:
        n = self.counters
        fallbacks = n[FAILED] + n[REJECTED] + n[LATE]
        return {"solves": self.n_ok + fallbacks, "ok": self.n_ok, "failed": n[FAILED], "rejected": n[REJECTED],
                "late": n[LATE], "fallbacks": fallbacks, "bad_feedback": self.fallback.est.bad}

    def _warm_from(self, tau: float, c: float) -> None:
        U = self.solver.U
        U[0::2] = tau
        U[1::2] = c

    def _coil_now(self, i: float, age: float) -> float:
        """The coil current measured ``age`` s ago carried forward, period by period, through the coil
        model driven by the setpoints asked for since (NaN stays NaN: no measurement)."""
        n = int(age / self.dt + 0.5)  # the setpoints of the cycles since the sample acted on the coil
        if n <= 0 or i != i:
            return i
        hist, pending = self.i_asked, self._asked
        if pending:  # the setpoints not computed yet, oldest first (i_asked keeps the newest MAX_AGE_CYCLES)
            for_coupling = self.cmap.for_coupling
            hist.extend([for_coupling(c, s) for c, s in pending])
            pending.clear()
        if not hist:
            return i
        m = len(hist)
        if n > m:
            n = m
        a, band, i_max = self.coil_decay, self.coil_band, self.i_max
        nband = -band
        for k in range(m - n, m):
            sp = hist[k]
            d = sp + (i - sp) * a - i
            i = i + (band if d > band else (nband if d < nband else d))
            i = 0.0 if i < 0.0 else (i_max if i > i_max else i)
        return i

    def update(self, fb: Feedback, ref: Reference | float, t: float) -> Command:
        # the hot path (1 kHz): attributes read once into locals, the counters and the Command positional
        if type(ref) is Reference:
            w, dw, preview = ref.w, ref.dw, ref.preview
        else:
            w, dw, preview = reference_parts(ref)
        fbk = self.fallback
        est = fbk.est
        est.measure(fb.w_m, fb.w_f, fb.w_o, w, dw)
        w_m, w_f = est.w_m, est.w_f  # the last good measurement
        sol = self.solver
        if not self._warm:
            self._warm_from(*fbk.law(w_m))
            self._warm = True
        T_hat = est.T_hat  # applied() below changes only the torque acting: T_hat holds for the Command
        tau_prev = self.tau_prev
        c_lo, c_hi = self.c_lo, self.c_hi
        # T_hat, the quasi-stationary torque, the reference coupling, the applied command of the last cycle, the
        # coupling bounds (one struct write)
        self._put_P(self._P_mv, 0, T_hat, est.feedforward(w_m, False), self.c_ref, tau_prev, self.c_prev, c_lo, c_hi)
        # integral action on the reference (offset-free despite model mismatch, e.g. a stuck friction
        # clutch): integrate e only near the reference and while the torque is not at its limit
        e = est.e
        if abs(e) < self.i_band and abs(tau_prev) < self.lim_prev:
            i_lim = self.i_lim
            r = self.r_int + self.k_int * e * self.dt
            self.r_int = r_int = i_lim if r > i_lim else (-i_lim if r < -i_lim else r)
        else:
            r_int = self.r_int
        if preview is not None and self.use_preview and len(preview) >= self._n_preview:
            if r_int:
                _add(preview[self._stage_ends], r_int, self._P_ref)
            else:
                self._P_ref[:] = preview[self._stage_ends]
        elif dw is not None:
            P = sol.P
            for k in range(self.N):
                P[7 + k] = w + r_int + dw * self.stage * (k + 1)
        else:
            sol.P[7:] = w + r_int
        lag = self.lag
        if lag:  # the coupling acting now, kept in the model's range (a near-stuck friction clutch
            # realises a huge T_cap / |s|, far stiffer than the prediction's stage integration allows)
            slip = self.a * (w_f - w_m)
            i, age = fb.i_clutch, fb.age_i
            if age:  # a stale current (_coil_now takes age 0 as it is)
                i = self._coil_now(i, age)
            c_act = self.cmap.coupling_of(i, slip)
            if not c_act >= self.c_act_lo:  # also NaN (no valid current measurement): the applied one
                c_act = self.c_act_lo if c_act < self.c_act_lo else self.c_prev
            self._put_x0(self._x0_mv, 0, w_m, w_f, self.c_act_hi if c_act > self.c_act_hi else c_act)
        else:
            self._put_x0(self._x0_mv, 0, w_m, w_f)
        kkt = self._kkt
        kkt[0] = NAN
        clock = self.clock
        if clock is not None:
            t0 = clock()
            sol.solve()
            solve_time = clock() - t0
        else:
            sol.solve()
            solve_time = NAN
        U = self._U_new
        tau, c = U[0], U[1]
        total = sum(U)
        lim = _torque_limit(self.p, FLOAT, w_m)
        if not kkt[0] <= self.kkt_tol:  # NaN fails too
            status = FAILED
        elif not (total - total == 0.0 and abs(tau) <= lim * _TOL_SCALE + BOUND_TOL  # finite: no inf, no NaN
                  and self.c_lo_tol <= c <= self.c_hi_tol):
            status = REJECTED
        elif clock is not None and solve_time > self.budget:
            status = LATE
        else:
            status = OK
        if status == OK:
            self.n_ok += 1
            tau = lim if tau > lim else (-lim if tau < -lim else tau)
            c = c_hi if c > c_hi else (c_lo if c < c_lo else c)
            self._U[:] = U
        else:
            self.counters[status] += 1
            tau_fb, c_fb = fbk.law(w_m)  # the fallback command (the law changes no state: taken when needed)
            if status == LATE:
                self._U[:] = U  # valid, only late: still the best warm start
            else:
                self._warm_from(tau_fb, c_fb)
            tau, c = tau_fb, c_fb
        est.applied(tau, w_m, lim)
        self.tau_prev, self.c_prev, self.lim_prev = tau, c, lim
        if lag:
            self._asked.append((c, slip))  # this cycle's current setpoint: computed when needed (_coil_now)
        return Command(tau, c, NAN, e, T_hat, status, solve_time)
