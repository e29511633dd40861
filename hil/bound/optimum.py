"""`solve`: the optimal-control bound of one drive on one scenario, replayed on the project's integrator.

``solve(cfg, scenario, band=2.0)`` gives the least peak motor torque any controller could reach on that
plant and load profile with the output within +-band of the reference (the load known in advance);
``torque_cap=T, objective="error"`` the least max tracking error under a cap; ``objective="energy"`` the
least motor input energy under a cap and a band. ``drive``: ``full`` (the clutch free), ``rigid`` (the
rigid drive of the same total inertia) or ``held`` (the clutch held at ``coupling``, default
clutch.coupling_max: the bench's exchange off).

The optimal inputs are replayed on ``hil.model.Integrator`` (``step``: commands held, the load linear over
the period, as the bench's offline loop runs a strategy), and every figure of the result is the replay's,
not the NLP's: ``replay_error`` (max |w| difference at the nodes, rad/s) says they agree.
Units: rad/s, N m, W, J, A, s.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from hil.config import Config
from hil.errors import HilError, WorkLimitError
from hil.model import equations as eq
from hil.model.integrator import IX, Integrator, substeps_for
from hil.model.params import Params
from hil.scenario import Scenario
from hil.bound import nlp, warm
from hil.bound.nlp import DRIVES, OBJECTIVES, Grid, Layout, Shape
from hil.bound.result import BoundResult

DEFAULT_DT = 0.002  # s: the grid of the study (field notes); the integrator's substeps within each interval
# the work one solve may ask for: intervals x substeps (the NLP's size and each iteration's cost grow with it;
# load-pulses at 2 ms is 3250 x 7 = 22 750, the lifted torque limit's substeps)
MAX_WORK = 60_000
_SOLVE_LOCK = threading.Lock()
GUESS_BW = 30.0  # rad/s: the speed loop of a fixed start's initial guess
# IPOPT's options beside the usual ones when the solve starts from a tiled guess: a small first barrier and the
# guess kept (not pushed 1e-2 into the bounds' interior). Measured on load-pulses' whole 6.5 s full drive:
# with them 140 iterations, 191 s to 2.777 N m; with IPOPT's default mu_init 0.1 the first iterations left
# the guess (the objective above 100 after 150 iterations, stopped)
WARM_OPTIONS: dict = {"ipopt.mu_init": 1e-3, "ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-6,
                      "ipopt.warm_start_mult_bound_push": 1e-6, "ipopt.warm_start_slack_bound_push": 1e-6}
LIFT = 1.1  # the least-peak problem's torque limit: this times the load's peak (or the config's, if higher)


def drive_params(cfg: Config, drive: str, coil_lag: bool) -> Params:
    """The plant the bound is taken on: the config's, the coil ideal unless coil_lag, rigid if asked."""
    if drive not in DRIVES:
        raise HilError(f"drive {drive!r}: must be one of {', '.join(DRIVES)}")
    if cfg.clutch.type == "friction":
        raise HilError(f"{cfg.name}: clutch.type friction: the bound needs a clutch law smooth in the slip (viscous "
                       "or mr); a friction clutch's stick-slip switching is not a smooth NLP")
    p = Params.from_config(cfg)
    if not coil_lag:
        p = p.replace(tau_coil=0.0, slew=0.0)
    return nlp.rigid_params(p) if drive == "rigid" else p


def grid_for(scn: Scenario, dt: float, window: tuple[float, float] | None = None, load_scale: float = 1.0) -> Grid:
    """The nodes of [0, duration] (or of the window [t0, t1] inside it) every dt, the reference and the load
    (times load_scale) at them."""
    t0, t1 = (0.0, scn.duration) if window is None else (float(window[0]), float(window[1]))
    if not (0.0 <= t0 < t1 <= scn.duration + 1e-12):
        raise HilError(f"--window {t0:g},{t1:g}: must be 0 <= t0 < t1 <= the scenario's duration {scn.duration:g} s")
    span = t1 - t0
    N = int(round(span / dt))
    if N < 2 or abs(N * dt - span) > 1e-9 * max(1.0, span):
        raise HilError(f"--dt {dt:g}: must divide the {span:g} s the bound spans into at least 2 intervals")
    t = np.round(t0 + np.arange(N + 1) * dt, 12)
    w_ref = np.broadcast_to(np.asarray(scn.reference(t), float), t.shape).copy()
    T_L = load_scale * np.broadcast_to(np.asarray(scn.load(t), float), t.shape).copy()
    if not (np.isfinite(w_ref).all() and np.isfinite(T_L).all()):
        raise HilError(f"{scn.source or scn.name}: the reference or the load is not finite on the grid")
    return Grid(t, w_ref, T_L)


def lifted_torque(tau_max: float, grid: Grid, objective: str, torque_cap: float | None) -> float:
    """The motor torque limit the NLP and its replay take: for the least peak, the config's torque_max lifted
    to LIFT x the load's peak (the question is which torque is needed, not whether this motor has it: the
    rigid drive needs more than the load-pulse motor's 7.2 N m), for a cap, the cap when it is higher. The
    power and speed limits stay. (The integrator's substeps grow with it: its mesh-loss term.)"""
    if objective == "peak":
        return max(tau_max, LIFT * float(np.max(np.abs(grid.T_L))))
    return max(tau_max, float(torque_cap or 0.0))


def check_work(N: int, substeps: int, what: str = "the bound") -> None:
    """WorkLimitError (one line) when intervals x substeps exceed MAX_WORK."""
    if N * substeps > MAX_WORK:
        raise WorkLimitError(f"{what}: {N} intervals x {substeps} RK4 substeps = {N * substeps} substeps in one NLP: "
                             f"more than {MAX_WORK}, the bounded work of one solve. Shorten the scenario or lengthen "
                             "--dt (the substeps per interval grow with it, so shortening is what helps)")


def solve(cfg: Config, scn: Scenario, *, band: float | None = 2.0, torque_cap: float | None = None,
          objective: str = "peak", periodic: bool = True, coil_lag: bool = False, drive: str = "full",
          coupling: float | None = None, dt: float = DEFAULT_DT, window: tuple[float, float] | None = None,
          load_scale: float = 1.0, cache: bool = True, verbose: bool = False, max_iter: int = 3000,
          tile: bool = True, end_state: tuple[float, float] | None = None) -> BoundResult:
    """The bound (module docstring). window: only [t0, t1] of the scenario (a period of a periodic load, with
    periodic=True, is the bound of the whole train); load_scale: the load times this. cache: look the answer
    up in / store it into the compile cache's ``bound/`` folder, keyed by everything the solve depends on
    (hil.bound.cache). tile: on a load that repeats at least twice within the horizon, the periodic optimum of
    one period (solved first, cached) tiled over the horizon is the initial guess (hil.bound.warm; the
    result's warm_start says so); with a fixed start it then misses the start's state only. end_state (w_m,
    w_f), with periodic=False only: the reserve the end must keep is that state's flywheel speed and kinetic
    energy instead of the start's (a compared run's own end, so the bound is given the momentum that run did
    not restore)."""
    if objective not in OBJECTIVES:
        raise HilError(f"objective {objective!r}: must be one of {', '.join(OBJECTIVES)}")
    if objective in ("peak", "energy") and not (band is not None and 0 < band < 1e4):
        raise HilError(f"--band {band}: objective {objective} needs a band > 0 rad/s (below 1e4)")
    if objective in ("error", "energy") and not (torque_cap is not None and 0 < torque_cap):
        raise HilError(f"--torque-cap {torque_cap}: objective {objective} needs a torque cap > 0 N m")
    if not (0 < dt <= 0.1):
        raise HilError(f"--dt {dt}: must be within (0, 0.1] s")
    if not (math.isfinite(load_scale) and 0 <= load_scale <= 100):
        raise HilError(f"load scale {load_scale}: must be within 0 .. 100")
    if end_state is not None and (periodic or not all(math.isfinite(float(v)) for v in end_state)):
        raise HilError(f"end_state {end_state}: a fixed start's finite end speeds (w_m, w_f) only")
    p = drive_params(cfg, drive, coil_lag)
    grid = grid_for(scn, dt, window, load_scale)
    p = p.replace(tau_max=lifted_torque(p.tau_max, grid, objective, torque_cap))
    substeps = substeps_for(p, dt, 0, "--dt")
    check_work(grid.N, substeps)
    i_held = None
    if drive == "held":
        from hil.model.clutch import current_for_value

        c_held = cfg.clutch.coupling_max if coupling is None else coupling
        if not cfg.clutch.coupling_min <= c_held <= cfg.clutch.coupling_max:
            raise HilError(f"coupling {c_held:g}: must be within clutch.coupling_min .. coupling_max")
        i_held = float(current_for_value(p, c_held))
    args = dict(band=band, torque_cap=torque_cap, objective=objective, periodic=periodic, coil_lag=coil_lag,
                drive=drive, dt=dt)
    P = warm.load_period(grid) if tile else None
    key = None
    if cache:
        from hil.bound import cache as bcache

        key = bcache.key(p, grid, substeps, i_held, scn.initial, cfg.motor.speed_max, max_iter, tiled=P or 0,
                         end_state=None if end_state is None else [float(v) for v in end_state], **args)
        found = bcache.load(key)
        if found is not None:
            return found
    guess, note = None, ""
    if P is not None:  # one period first (its own solve, cached), tiled as the whole horizon's initial guess
        t0 = float(grid.t[0])
        per = solve(cfg, scn, band=band, torque_cap=torque_cap, objective=objective, periodic=True, coil_lag=coil_lag,
                    drive=drive, coupling=coupling, dt=dt, window=(t0, t0 + P * dt), load_scale=load_scale,
                    cache=cache, verbose=verbose, max_iter=max_iter, tile=False)
        if per.ok:
            guess = warm.tiled(per.trajectories, grid.N, P)
        note = (f"tiled: one period of {P * dt:g} s ({per.status}, {per.iterations} iterations, "
                f"{per.solve_seconds:.0f} s{', cached' if per.cached else ''}; least peak {per.peak_tau_m:.4g})"
                if per.ok else f"cold: the one-period solve did not converge ({per.status})")
    shape = Shape(p.clutch, p.n_table, substeps, grid.N, objective, periodic, drive == "rigid", i_held is not None,
                  math.isfinite(cfg.motor.speed_max))
    with _SOLVE_LOCK:  # CasADi's symbolic construction is not thread safe: one NLP built and solved at a time
        sol = _solve_shape(p, shape, grid, band=band, torque_cap=torque_cap, initial=scn.initial, i_held=i_held,
                           end=scn.initial if end_state is None else end_state,
                           speed_max=cfg.motor.speed_max, verbose=verbose, max_iter=max_iter, guess=guess)
    res = replay(p, grid, substeps, sol, **args)
    res.warm_start = note
    if key is not None:
        bcache.store(key, res)
    return res


@dataclass
class _Sol:
    X: np.ndarray
    U: np.ndarray
    status: str
    success: bool
    iterations: int
    seconds: float


def _solve_shape(p: Params, shape: Shape, grid: Grid, *, band, torque_cap, initial, i_held, speed_max, verbose,
                 max_iter, guess=None, end=None) -> _Sol:
    import casadi as ca

    N, dt = grid.N, grid.dt
    nlp_, lbg, ubg = nlp.build_nlp(p, shape, dt / shape.substeps)
    opts = {"ipopt.max_iter": max_iter, "ipopt.tol": 1e-7, "ipopt.constr_viol_tol": 1e-9,
            "ipopt.print_level": 5 if verbose else 0, "print_time": False, "ipopt.sb": "yes",
            # monotone barrier: the one-period full-drive solve 80 iterations, 37 s (adaptive: 208, 54 s)
            "ipopt.mu_strategy": "monotone",
            # a flat optimum (the peak's tiny regularisation) may stall IPOPT short of tol: stop at an acceptable
            # point whose constraints (the dynamics: the replay) still hold to 1e-8
            "ipopt.acceptable_tol": 1e-5, "ipopt.acceptable_constr_viol_tol": 1e-8, "ipopt.acceptable_iter": 10}
    S = ca.nlpsol("bound", "ipopt", nlp_, opts)
    cap = p.tau_max if torque_cap is None else min(float(torque_cap), p.tau_max)
    by_c = nlp.coupling_control(p)  # the second command is the table value c, the current its inverse
    scal = {"band": band or 0.0, "cap": cap, "P_lim": nlp.POWER_MARGIN * p.P_max,
            "speed_max": speed_max if math.isfinite(speed_max) else 0.0, "w_m0": initial[0], "w_f0": initial[1],
            "i_held": (float(eq.clutch_capacity(p, eq.FLOAT, i_held)) if by_c else i_held) if i_held is not None else 0.0}
    end = initial if end is None else end
    scal["w_f_end"], scal["ke_end"] = float(end[1]), float(eq.kinetic_energy(p, end[0], end[1]))
    P = np.concatenate([[scal[n] for n in nlp.SCALARS], grid.w_ref, grid.T_L])
    # bounds on the variables: the motor's torque, the coil's range, q >= 0, z >= 0
    inf = np.inf
    lbX, ubX = np.full((4, N + 1), -inf), np.full((4, N + 1), inf)
    lo2, hi2 = (p.table_y[0], p.table_y[-1]) if by_c else (0.0, p.i_max)
    lbU = np.vstack([np.full(N, -p.tau_max), np.full(N, lo2)])
    ubU = np.vstack([np.full(N, p.tau_max), np.full(N, hi2)])
    lbx = np.concatenate([lbX.ravel("F"), lbU.ravel("F"), np.zeros(N), [0.0]])
    ubx = np.concatenate([ubX.ravel("F"), ubU.ravel("F"), np.full(N, inf), [inf]])
    # the initial guess: the output on its reference, the motor carrying the load (within the cap), the
    # clutch engaged (or held)
    w0 = np.asarray(grid.w_ref, float)
    tau0 = np.clip(grid.T_L, -cap, cap)
    i0 = p.i_max if i_held is None else i_held
    X0 = np.vstack([w0, w0, tau0, np.full(N + 1, i0)])
    U0 = np.vstack([tau0[:-1], np.full(N, i0)])
    if not shape.periodic:  # a fixed start: a guess the dynamics agree with, from a speed loop on the integrator
        X0, U0 = _simulated_guess(p, grid, shape.substeps, initial, i0, cap)
    q0 = np.maximum(tau0[:-1] * w0[:-1] * dt, 0.0)
    z0 = cap if shape.objective == "peak" else 1.0
    if guess is not None:  # a tiled periodic optimum (hil.bound.warm): its states, commands, energies and peak
        X0, U0, q0 = guess
        z0 = float(np.max(np.abs(U0[0]))) if shape.objective == "peak" else z0
    if by_c:
        U0 = np.vstack([U0[0], eq.clutch_capacity(p, eq.NUMPY, U0[1])])
    x0 = np.concatenate([X0.ravel("F"), U0.ravel("F"), q0, [z0]])
    if guess is not None:
        S = ca.nlpsol("bound", "ipopt", nlp_, {**opts, **WARM_OPTIONS})
    t0 = time.perf_counter()
    out = S(x0=x0, p=P, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    seconds = time.perf_counter() - t0
    st = S.stats()
    x = np.asarray(out["x"]).ravel()
    lay = Layout(N)
    U = lay.U(x)
    if by_c:  # back to the coil current the integrator (and a controller) is given
        U = np.vstack([U[0], nlp.current_of(p, eq.NUMPY, np.clip(U[1], lo2, hi2))])
    return _Sol(lay.X(x), U, str(st.get("return_status", "unknown")), bool(st.get("success", False)),
                int(st.get("iter_count", -1)), seconds)


def _simulated_guess(p: Params, grid: Grid, substeps: int, initial, i0: float, cap: float):
    """States and commands of a proportional speed loop (bandwidth GUESS_BW on the total inertia, the load fed
    forward) run on the integrator from the fixed start: an initial guess that satisfies the dynamics."""
    N, dt = grid.N, grid.dt
    integ = Integrator(p, dt, substeps)
    x = integ.initial_state(initial[0], initial[1], 0.0, 0.0, grid.T_L[0])
    K = GUESS_BW * (p.J_m + p.J_f + p.J_o)
    X, U = np.empty((4, N + 1)), np.empty((2, N))
    for k in range(N + 1):
        X[:, k] = x[[IX["w_m"], IX["w_f"], IX["tau_m"], IX["i_clutch"]]]
        if k == N:
            break
        w_o = eq.output_speed(p, x[IX["w_m"]], x[IX["w_f"]])
        tau = float(np.clip(grid.T_L[k] + K * (grid.w_ref[k] - w_o), -cap, cap))
        lim = eq.torque_limit(p, eq.FLOAT, float(x[IX["w_m"]])) * nlp.POWER_MARGIN
        tau = max(-lim, min(lim, tau))
        U[:, k] = tau, i0
        x = integ.step(x, tau, i0, float(grid.T_L[k]), float(grid.T_L[k + 1]))
    return X, U


def replay(p: Params, grid: Grid, substeps: int, sol: _Sol, **args) -> BoundResult:
    """The optimal commands run on hil.model.Integrator; the result's figures from that run."""
    N, dt = grid.N, grid.dt
    integ = Integrator(p, dt, substeps)
    X, U = sol.X, sol.U
    x = integ.initial_state(X[0, 0], X[1, 0], X[2, 0], X[3, 0], grid.T_L[0])
    xs = np.empty((N + 1, len(x)))
    xs[0] = x
    for k in range(N):
        x = integ.step(x, float(U[0, k]), float(U[1, k]), float(grid.T_L[k]), float(grid.T_L[k + 1]))
        xs[k + 1] = x
    w_m, w_f, tau_m, i_cl = (xs[:, IX[n]] for n in ("w_m", "w_f", "tau_m", "i_clutch"))
    err = float(np.max(np.abs(np.vstack([w_m - X[0], w_f - X[1]])))) if np.isfinite(X).all() else math.inf
    w_o = eq.output_speed(p, w_m, w_f)
    e = grid.w_ref - w_o
    P_m = tau_m * w_m
    t = grid.t
    tau_cmd = np.append(U[0], U[0, -1])
    i_sp = np.append(U[1], U[1, -1])
    T_c = np.asarray(eq.clutch_torque_smooth(p, eq.NUMPY, i_cl, eq.slip(p, w_m, w_f))) if p.clutch != "friction" \
        else np.full(N + 1, np.nan)
    traj = {"t": t, "w_ref": grid.w_ref, "T_L": grid.T_L, "w_m": w_m, "w_f": w_f, "w_o": w_o, "e": e,
            "tau_cmd": tau_cmd, "tau_m": tau_m, "i_sp": i_sp, "i_clutch": i_cl, "T_c": T_c, "P_motor": P_m,
            "W_motor": xs[:, IX["W_motor"]], "W_clutch": xs[:, IX["W_clutch"]]}
    finite = bool(np.isfinite(xs).all())
    return BoundResult(
        status=sol.status, success=sol.success and finite, iterations=sol.iterations, solve_seconds=sol.seconds,
        peak_tau_m=float(np.max(np.abs(tau_m))), peak_tau_cmd=float(np.max(np.abs(U[0]))),
        max_abs_error=float(np.max(np.abs(e))), rms_error=float(np.sqrt(np.mean(e ** 2))),
        energy_motor=_trapz(np.maximum(P_m, 0.0), t), energy_motor_net=float(xs[-1, IX["W_motor"]]),
        energy_clutch_heat=float(xs[-1, IX["W_clutch"]]), peak_motor_power=float(np.max(np.abs(P_m))),
        peak_motor_speed=float(np.max(np.abs(w_m))), flywheel_speed_range=(float(w_f.min()), float(w_f.max())),
        replay_error=err, torque_limit=p.tau_max, trajectories=traj, **args)


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))
