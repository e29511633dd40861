"""Strategy factory and the closed loop of ``hil simulate``.

The closed loop runs the strategy once per period dt on the model's own speeds (no CAN, no noise):
feedback at t_k = k dt, command held over [t_k, t_k+1) (zero-order hold), the clutch map inverse turns
the coupling demand into the coil current setpoint at the measured slip, the load goes linearly between
its values at the period ends. The reference's rate is its mean over the coming period and its preview
the values at the coming period ends (a scenario knows its future).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from hil.config import Config
from hil.control.clutch_map import ClutchMap
from hil.settings.control import STRATEGIES
from hil.control.types import STATUSES, Feedback, Reference, Strategy
from hil.errors import HilError
from hil.model import Params, RunResult, equations as eq
from hil.model.integrator import IX, sample_aux


def make_strategy(cfg: Config, dt: float, name: str | None = None,
                  clock: Callable[[], float] | None = None, *, p: Params) -> Strategy:
    """The strategy `name` (default: the config's control.strategy) for control period dt (s), on the
    model parameters ``p`` (``Params.from_config(cfg)``, built once by the caller and passed down).

    clock: a monotonic clock in s (e.g. time.perf_counter) for the predictive strategy's time budget; None
    (simulation) disables the lateness check so runs stay deterministic.
    """
    name = name or cfg.control.strategy
    if name == "baseline":
        from hil.control.baseline import Baseline

        return Baseline(cfg, dt, p=p)
    if name == "energy_shaping":
        from hil.control.energy_shaping import EnergyShaping

        return EnergyShaping(cfg, dt, p=p)
    if name == "predictive":
        from hil.control.predictive import Predictive

        return Predictive(cfg, dt, clock=clock, p=p)
    raise HilError(f"strategy {name!r}: must be one of {', '.join(STRATEGIES)}")


@dataclass(frozen=True)
class BuildReport:
    """What constructing one strategy built: the compiled functions it loaded (hil.codegen.Built, compiled
    now or taken from the cache) and, where one was evaluated in process instead, why (``note``)."""

    strategy: str
    built: tuple
    note: str
    seconds: float


def build_for_run(cfg: Config, names: Sequence[str]) -> list[BuildReport]:
    """Build ahead every compiled function the strategies ``names`` need at the service's control period
    (``hil build``, and ``hil run`` before it opens the bus): each strategy is constructed as the service
    does, so the process-wide caches (and the compile cache) then hold what the service will ask for."""
    from hil import codegen

    p = Params.from_config(cfg)
    out = []
    for name in names:
        seen, t0 = len(codegen.builds()), time.perf_counter()
        strategy = make_strategy(cfg, cfg.service.period, name, p=p)
        solver = getattr(strategy, "solver", None)  # the predictive strategy's RtiSolver
        note = "" if solver is None or solver.compiled else f"evaluated in process ({solver.note})"
        out.append(BuildReport(name, tuple(codegen.builds()[seen:]), note, time.perf_counter() - t0))
    return out


def clutch_map(cfg: Config, p: Params) -> ClutchMap:
    return ClutchMap(p, cfg.control.slip_floor)


def closed_loop(cfg: Config, scn, integ, N: int, strategy: str | Strategy | None = None) -> dict[str, np.ndarray]:
    """Run scn for N periods of integ.dt with a strategy (name, instance or None: scenario, then config);
    returns the telemetry contract's columns plus T_hat (load estimate) and status (index in STATUSES)."""
    from hil.sim import telemetry_from_run

    p, dt = integ.p, integ.dt
    if isinstance(strategy, Strategy):
        strat = strategy
        strat.reset()
    else:
        strat = make_strategy(cfg, dt, strategy or scn.strategy, p=p)
    cmap = clutch_map(cfg, p)
    a, b = p.a, p.b
    t = np.round(np.arange(N + 1) * dt, 12)
    H = strat.preview_periods
    w_all = np.asarray(scn.reference(np.round(np.arange(N + 2 + H) * dt, 12)), dtype=float)
    load = np.asarray(scn.load(t), dtype=float)
    w_list = w_all.tolist()
    load_list = load.tolist()
    x = integ.initial_state(*scn.initial, tau_m=0.0, i_clutch=0.0, T_L=load_list[0])
    xs = np.empty((N + 1, len(x)))
    tau_cmd = np.empty(N + 1)
    c_cmd = np.empty(N + 1)
    i_cmd = np.empty(N + 1)
    T_hat = np.empty(N + 1)
    status = np.empty(N + 1)
    code = {s: float(k) for k, s in enumerate(STATUSES)}
    iw_m, iw_f, ii = IX["w_m"], IX["w_f"], IX["i_clutch"]
    for k in range(N + 1):
        xs[k] = x
        w_m, w_f = float(x[iw_m]), float(x[iw_f])
        fb = Feedback(w_m, w_f, a * w_m + b * w_f, float(x[ii]))
        ref = Reference(w_list[k], (w_list[k + 1] - w_list[k]) / dt, w_all[k + 1:k + 1 + H] if H else None)
        cmd = strat.update(fb, ref, float(t[k]))
        i_sp = cmap.current(cmd, eq.slip(p, w_m, w_f))
        tau_cmd[k], c_cmd[k], i_cmd[k] = cmd.tau_m, cmd.coupling, i_sp
        T_hat[k], status[k] = cmd.T_hat, code[cmd.status]
        if k < N:
            x = integ.step(x, cmd.tau_m, i_sp, load_list[k], load_list[k + 1])
    aux = np.column_stack(sample_aux(p, eq.NUMPY, xs.T, load))
    run = RunResult(t=t, x=xs, aux=aux)
    tel = telemetry_from_run(p, run, w_all[:N + 1], tau_cmd, c_cmd, i_cmd, load)
    tel["T_hat"] = T_hat
    tel["status"] = status
    return tel
