"""Output-error fit of the mechanics and the clutch map on a recorded run (multiple shooting).

What is fitted (the gear's teeth, the smooth-sign speeds, the motor's limits and current loop stay as in
BASE; the coil comes from hil.identify.coil first):

    J_m, J_f, J_o                        all three inertias (M = [[J_m + a^2 J_o, a b J_o], [.., J_f + b^2 J_o]]
                                         is one-to-one with them; the torque input fixes the scale)
    b_m, b_f, b_o, T_dm, T_df, T_do      viscous and Coulomb friction per shaft
    eta                                  mesh efficiency (from the motoring/braking asymmetry)
    the clutch table's values            c(i), T_y(i) or T_cap(i) at BASE's currents, as the first value
                                         and non-negative increments (the table stays monotone)
    c_v                                  MR post-yield viscosity

The model is the integrator's own substep (hil.identify.kernel), driven by the measured inputs: the
motor torque the driver reports (the command is recovered from it through BASE's current-loop lag) and
the coil current setpoint through the fitted coil. Its outputs are compared with the measured speeds as
window means (W periods: the encoder count difference over the window, exact up to one count), so the
quantised speeds are never differentiated. The record is cut into segments (``segment`` seconds); each
restarts from its own initial speeds (w_m0, w_f0: nuisance parameters, one w0 where a friction clutch
starts stuck), so a long record cannot diverge and a model error in one segment stays there.

Solver: Levenberg-Marquardt on the Gauss-Newton normal equations, the segments' initial speeds
eliminated per segment (Schur complement, 2 x 2 blocks), Marquardt scaling by the diagonal, bounds by
projection (inertias > 0, friction >= 0, 0.5 <= eta <= 1, table increments >= 0). Parameters the record
does not excite (relative standard deviation above ``max_rel_sigma`` at BASE) are held at BASE and
reported. Intervals: 95 % = 1.96 sigma from the cluster-robust (per segment) covariance, which allows for
the correlation of the residuals within a segment (quantisation, unmodelled dynamics).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil.identify.kernel import NS, NZ, SensitivityRun
from hil.identify.parameters import Mapping, Theta, hold, parameter_set
from hil.identify.record import Record, RecordError
from hil.identify.solver import inverse, levenberg_marquardt, reduced_information, screen
from hil.model import Params

__all__ = ["FitResult", "Mapping", "Problem", "Segment", "Theta", "fit", "parameter_set", "torque_commands",
           "validate"]

START_CAPACITY = 0.7  # the friction clutch's capacity table starts at this fraction of BASE's


@dataclass
class Segment:
    k0: int  # first row (state given at t_k0)
    k1: int  # last row (windows up to t_k1)
    stuck: bool  # a friction clutch starting stuck: w_m0 = w_f0
    mode: float  # the friction clutch's mode at k0 (0 stuck, +-1 slipping); 0 otherwise
    x: np.ndarray  # initial speeds (w_m0, w_f0)


@dataclass
class FitResult:
    thetas: list[Theta]
    theta: np.ndarray
    sigma: np.ndarray  # per theta (nan where fixed)
    corr: np.ndarray  # correlation matrix of the free thetas (order of `free`)
    free: list[int]
    params: Params  # the fitted model
    segments: list[Segment]
    cost0: float
    cost: float
    iterations: int
    evaluations: int
    rms: dict[str, float]  # residual rms per channel, rad/s
    residuals: dict[str, np.ndarray] = field(default_factory=dict)  # per channel, over the windows
    window_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    table_sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))  # of the table's values
    substeps: int = 0
    wall: float = 0.0
    messages: list[str] = field(default_factory=list)



def torque_commands(rec: Record, tau_i: float) -> np.ndarray:
    """The per-period torque command that makes BASE's current loop deliver the reported torques:
    tau(t_k+1) = c_k + (tau(t_k) - c_k) exp(-dt / tau_i), solved for c_k (c_k = tau(t_k+1) when ideal)."""
    tau = rec.tau_m
    if tau_i <= 0:
        return tau[1:].copy()
    w = math.exp(-rec.dt / tau_i)
    return (tau[1:] - w * tau[:-1]) / (1.0 - w)


class Problem:
    """The record, the segments and the kernel: residuals and Jacobians at a theta."""

    def __init__(self, rec: Record, p: Params, thetas: list[Theta], i_coil: np.ndarray, *, substeps: int,
                 window: int = 5, segment: float = 0.5, cpr: int = 4096, compile: bool | None = None):
        self.rec = rec
        self.quantum = 2 * math.pi / cpr / rec.dt  # rad/s: one count per period
        # a priori noise of a window-mean speed: two count quantisations (uniform, independent) over W periods
        self.sigma0 = self.quantum * math.sqrt(2.0 / 12.0) / window
        self.p = p
        self.map = Mapping(p, thetas)
        self.W = window
        self.dt = rec.dt
        self.substeps = substeps
        self.run = SensitivityRun(p, rec.dt, substeps, tuple(self.map.index), compile)
        self.nd = self.run.nd
        N = rec.n - 1  # periods
        self.U = np.column_stack([torque_commands(rec, p.tau_i), rec.i_cmd[:-1], rec.T_L[:-1], rec.T_L[1:]])
        self.i_coil = i_coil
        self.all_segments = self._segments(int(round(segment / rec.dt)))
        if not self.all_segments:
            raise RecordError(f"{rec.source}: {rec.n * rec.dt:.2f} s of valid rows: too short for one segment of "
                              f"{segment:g} s")
        self.N = N
        self.use(range(len(self.all_segments)))

    def use(self, which) -> None:
        """Fit on these segments only (indices into all_segments); the kernel simulates just their periods."""
        self.segments = [self.all_segments[k] for k in which]
        self._windows()

    # --- segments -----------------------------------------------------------------------------------
    def _mean_speeds(self, k: int) -> tuple[float, float]:
        """Speeds at t_k from the window means on either side (the counts over 2W periods)."""
        W, rec = self.W, self.rec
        lo, hi = max(1, k - W + 1), min(rec.n, k + W + 1)
        wm = float(np.mean(rec.w_m[lo:hi]))
        wf = float(np.mean(rec.w_f[lo:hi]))
        wo = float(np.mean(rec.w_o[lo:hi]))
        a, b = self.p.a, self.p.b
        # w_f from both encoders of the node (w_o = a w_m + b w_f), weighted alike
        wf = 0.5 * (wf + (wo - a * wm) / b)
        return wm, wf

    def _segments(self, L: int) -> list[Segment]:
        W = self.W
        L = max(W, (L // W) * W)
        n = self.rec.n
        friction = self.p.clutch == "friction"
        quantum = self.quantum
        segs = []
        k = W
        while k + L <= n - 1:
            k0 = k
            if friction:  # start where the clutch is clearly stuck or clearly slipping
                for shift in range(0, L // 2, W):
                    wm, wf = self._mean_speeds(k + shift)
                    d = abs(wf - wm)
                    if d < 0.4 * quantum or d > 1.2 * quantum:
                        k0 = k + shift
                        break
            wm, wf = self._mean_speeds(k0)
            stuck = friction and abs(wf - wm) < 0.8 * quantum
            mode = 0.0 if (stuck or not friction) else math.copysign(1.0, self.p.a * (wf - wm))
            k1 = k0 + ((k + L - k0) // W) * W
            if k1 - k0 >= W:
                x = np.array([0.5 * (wm + wf)] * 2) if stuck else np.array([wm, wf])
                segs.append(Segment(k0, k1, stuck, mode, x))
            k = k + L
        return segs

    def _windows(self) -> None:
        """The periods the kernel runs (the active segments one after the other) and, for every window, its
        segment and the kernel output rows at its end and start (-1: the segment's own start, angle 0)."""
        W = self.W
        sel, seg_id, start, end, o_end, o_start = [], [], [], [], [], []
        offset = 0
        self.seg_offset = []
        fresh = self.rec.fresh
        for s, sg in enumerate(self.segments):
            self.seg_offset.append(offset)
            sel.append(np.arange(sg.k0, sg.k1))
            for kb in range(sg.k0, sg.k1, W):
                if not fresh[kb + 1:kb + W + 1].all():
                    continue  # a held (stale) speed inside the window: its mean is not the count's
                seg_id.append(s)
                start.append(kb)
                end.append(kb + W)
                o_start.append(offset + kb - sg.k0 - 1 if kb > sg.k0 else -1)
                o_end.append(offset + kb + W - sg.k0 - 1)
            offset += sg.k1 - sg.k0
        self.periods = np.concatenate(sel)
        self.win_seg = np.array(seg_id)
        self.win_start = np.array(start)
        self.win_end = np.array(end)
        self.out_end = np.array(o_end)
        self.out_start = np.array(o_start)
        rec = self.rec
        # measured window means: rows start+1 .. end (each row is the mean over the period before it)
        cs = {c: np.concatenate([[0.0], np.cumsum(getattr(rec, c))]) for c in ("w_m", "w_f", "w_o")}
        self.meas = {c: (cs[c][self.win_end + 1] - cs[c][self.win_start + 1]) / W for c in cs}
        self.rows_of = [np.flatnonzero(self.win_seg == s) for s in range(len(self.segments))]

    def reset_inputs(self) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.periods)
        R = np.zeros(n)
        Z0 = np.zeros((n, NZ))
        rec = self.rec
        for sg, o in zip(self.segments, self.seg_offset):
            R[o] = 1.0
            Z0[o] = (sg.x[0], sg.x[1], 0.0, 0.0, rec.tau_m[sg.k0], self.i_coil[sg.k0], sg.mode)
        return R, Z0

    # --- residuals -----------------------------------------------------------------------------------
    def evaluate(self, theta: np.ndarray, jac: bool = True):
        """(r, A, B): residuals over the windows (3 channels per window, rad/s), d r / d theta and per window
        the two initial-speed columns (d r / d (w_m0, w_f0); summed where a segment starts stuck)."""
        pvec = self.map.vector(theta)
        R, Z0 = self.reset_inputs()
        out = self.run.run(pvec, self.U[self.periods], R, Z0)
        W, dt = self.W, self.dt
        a, b = self.p.a, self.p.b
        e_idx = self.out_end
        s_idx = self.out_start
        first = s_idx < 0

        def at(col_values):
            """column values at the window ends and starts (0 at a segment's first row)."""
            ve = col_values[e_idx]
            vs = np.where(first[:, None] if col_values.ndim > 1 else first, 0.0, col_values[np.maximum(s_idx, 0)])
            return ve - vs

        d_m = at(out[:, 2]) / (W * dt)
        d_f = at(out[:, 3]) / (W * dt)
        r = np.column_stack([d_m - self.meas["w_m"], d_f - self.meas["w_f"], a * d_m + b * d_f - self.meas["w_o"]])
        if not jac:
            return r.reshape(-1), None, None
        nd = self.nd
        Sm = out[:, NZ + 2::NS][:, :nd]  # rows of th_m over the nd columns (column-major NS x nd)
        Sf = out[:, NZ + 3::NS][:, :nd]
        Dm = at(Sm) / (W * dt)
        Df = at(Sf) / (W * dt)
        Do = a * Dm + b * Df
        nw = len(e_idx)
        J = np.empty((nw, 3, nd))
        J[:, 0], J[:, 1], J[:, 2] = Dm, Df, Do
        npar = len(self.map.index)
        A = (J[:, :, :npar] @ self.map.T).reshape(nw * 3, -1)
        B = J[:, :, npar:].reshape(nw * 3, 2)
        return r.reshape(-1), A, B


def _slips_near(prob: Problem, th: Theta) -> bool:
    """A friction plate's table increment k: does the record show the plate slipping (beyond two speed
    quanta) at coil currents between the breakpoints k - 1 and k + 1?"""
    if prob.p.clutch != "friction" or not th.name.startswith("table_y["):
        return False
    k = int(th.name[len("table_y["):-1])
    xs = prob.p.table_x
    lo, hi = xs[max(k - 1, 0)], xs[min(k + 1, len(xs) - 1)]
    rec = prob.rec
    i = prob.i_coil[:rec.n]
    slip = np.abs(rec.w_f - rec.w_m) > 2 * prob.quantum
    return bool(np.sum(slip & (i > lo) & (i <= hi)) >= 20)


def fit(prob: Problem, *, max_iter: int = 30, max_rel_sigma: float = 2.0, coarse: int = 3,
        log=None) -> FitResult:
    """Levenberg-Marquardt from BASE; see the module docstring. coarse: the first iterations run on every
    coarse-th segment (a third of the simulation), the last ones on all."""
    import time

    t_start = time.perf_counter()
    thetas = prob.map.thetas
    n = len(thetas)
    theta = np.array([th.base for th in thetas], dtype=float)
    if prob.p.clutch == "friction":
        # start the plate's capacities low: a model clutch stronger than the real one never slips where the
        # real one does, and a stuck clutch says nothing about its capacity (no gradient); one that slips
        # too readily is pulled up by the data
        tab = [j for j, th in enumerate(thetas) if th.name.startswith("table_y[") and not th.fixed]
        theta[tab] *= START_CAPACITY
    lo = np.array([th.lo for th in thetas])
    hi = np.array([th.hi for th in thetas])
    scale = np.array([th.scale for th in thetas])
    n_all = len(prob.all_segments)
    stages = [range(0, n_all, coarse), range(n_all)] if coarse > 1 and n_all >= 6 * coarse else [range(n_all)]
    free = [j for j in range(n) if not thetas[j].fixed]
    messages = []
    prob.use(stages[0])
    r, _, _ = prob.evaluate(theta, jac=False)
    cost0 = 0.5 * float(r @ r) * n_all / len(prob.segments)
    evals = 1
    iterations = 0
    if len(stages) > 1:  # a coarse first stage on every coarse-th segment
        theta, r, A, B, cost, it, ev = levenberg_marquardt(prob, theta, free, lo, hi, scale, tol=1e-3, max_iter=max_iter,
                                                           log=log)
        iterations += it
        evals += ev
    prob.use(stages[-1])
    state = None
    for attempt in range(2):
        # identifiability screening on all segments, at the current optimum and the a-priori noise: what the
        # record cannot determine is held at BASE (the operating point matters: a friction plate's capacity
        # is seen only where the model lets it slip)
        r, A, B = prob.evaluate(theta)
        evals += 1
        held = screen(prob, A, B, r, free, scale, max_rel_sigma)
        # a friction plate's capacity the model never lets slip where the record shows slip: the model is too
        # strong there (a stuck plate has no gradient); start it lower and fit again
        weak = [j for j in held if attempt == 0 and _slips_near(prob, thetas[j])]
        for j in held:
            if j not in weak:
                hold(thetas[j], "not excited by this record: held at BASE")
                messages.append(f"{thetas[j].name}: not identifiable from this record: held at BASE")
                theta[j] = thetas[j].base
        if weak:
            free = sorted(free + weak)
            theta[weak] *= 0.5
            if log:
                log("capacities started lower where the record slips: " + ", ".join(thetas[j].name for j in weak))
        if held:
            state = None
        else:
            state = (r, A, B)
        theta, r, A, B, cost, it, ev = levenberg_marquardt(prob, theta, free, lo, hi, scale, tol=1e-5,
                                                           max_iter=max_iter, log=log, start=state)
        iterations += it
        evals += ev
        if not weak:
            break
    # covariance: cluster-robust over the segments, sandwiched by the reduced information
    H, scores = reduced_information(prob, A, B, r, free)
    Hinv = inverse(H)
    meat = scores.T @ scores * len(scores) / max(1, len(scores) - 1)
    cov = Hinv @ meat @ Hinv
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    sigma = np.full(n, np.nan)
    sigma[free] = sd
    corr = cov / np.outer(sd, sd) if len(free) else np.zeros((0, 0))
    # the table values' own sigma (y = T theta over the table rows)
    T = prob.map.T[prob.map.n_scalar:, :][:, free]
    cov_y = T @ cov @ T.T
    table_sigma = np.sqrt(np.maximum(np.diag(cov_y), 0.0))
    fixed_tab = [j for j in range(n) if thetas[j].fixed and thetas[j].name.startswith("table_y[")]
    if fixed_tab:
        table_sigma = np.where(table_sigma > 0, table_sigma, np.nan)
    rr = r.reshape(-1, 3)
    rms = {c: float(np.sqrt(np.mean(rr[:, k] ** 2))) for k, c in enumerate(("w_m", "w_f", "w_o"))}
    params = prob.map.params(theta)
    wt = prob.rec.t[prob.win_end]
    return FitResult(thetas, theta, sigma, corr, free, params, prob.segments, cost0, cost, iterations, evals, rms,
                     {c: rr[:, k] for k, c in enumerate(("w_m", "w_f", "w_o"))}, wt, table_sigma, prob.substeps,
                     time.perf_counter() - t_start, messages)


def validate(train: Problem, rec: Record, theta: np.ndarray, i_coil: np.ndarray,
             init_time: float = 0.2) -> dict[str, np.ndarray | float]:
    """Simulate a held-out record at theta (the training problem's parameters, the same kernel): initial
    speeds fitted to its first ``init_time`` seconds, then one free run over all of it. Returns the
    window-mean speeds, measured and simulated, and the NRMSE per speed (rms error over the measured
    signal's standard deviation)."""
    W = train.W
    L = (rec.n - 1 - W) // W * W
    if L < W:
        raise RecordError(f"{rec.source}: the held-out part is too short to validate on")
    prob = Problem(rec, train.p, train.map.thetas, i_coil, substeps=train.substeps, window=W, segment=L * rec.dt,
                   cpr=int(round(2 * math.pi / train.quantum / rec.dt)))
    prob.use([0])
    k_init = max(2, int(round(init_time / rec.dt)) // W)
    sg = prob.segments[0]
    for _ in range(10):  # Gauss-Newton on the initial speeds over the first windows
        r, _, B = prob.evaluate(theta)
        rows = slice(0, 3 * k_init)
        Bs = B[rows].sum(axis=1, keepdims=True) if sg.stuck else B[rows]
        dx = -np.linalg.lstsq(Bs, r[rows], rcond=None)[0]
        sg.x = sg.x + (dx[0] if sg.stuck else dx)
        if np.max(np.abs(dx)) < 1e-6:
            break
    r, _, _ = prob.evaluate(theta, jac=False)
    rr = r.reshape(-1, 3)
    out: dict[str, np.ndarray | float] = {"t": rec.t[prob.win_end]}
    for k, c in enumerate(("w_m", "w_f", "w_o")):
        meas = prob.meas[c]
        out[c] = meas
        out[c + "_sim"] = meas + rr[:, k]
        out["nrmse_" + c] = float(np.sqrt(np.mean(rr[:, k] ** 2)) / max(float(np.std(meas)), 1e-9))
    return out
