"""Robustness sweep (paper, section 5): a grid of parameter variations around the nominal config, every
compared configuration run at every grid point, and the worst case over the grid per configuration.

    from hil.bench.robustness import default_axes, grid, sweep
    res = sweep(cfg, scn, scn.compare, grid(default_axes()))             # parallel processes (all cores)
    res = sweep(cfg, scn, scn.compare, points, executor=my_executor)     # any concurrent.futures.Executor
    res = sweep(cfg, scn, scn.compare, points, jobs=1)                   # serially, in this process
    res.worst["B: full"]["peak_tau_m"]  ->  {"value": 7.2, "point": {"flywheel_inertia": 0.3, ...}}

Two views. **Model mismatch** (the default, ``mismatch=True``; the paper's "moderate modelling
uncertainties"): the controllers keep the nominal config (their model, gains, clutch map inverse and coil
model) while the plant is perturbed, as a controller commissioned on the data sheet meets the real machine.
**Matched** (``mismatch=False``, the second view): the perturbed config is handed to the controllers too,
i.e. parameter dispersion with a perfect model.

Axes (relative changes, each level applied as a factor 1 + level):

* ``flywheel_inertia``: inertia.flywheel (paper: +-30 %).
* ``viscous_friction``: friction.viscous of all three bodies (paper: +-20 %).
* ``load_amplitude``: the scenario's load signal T_L(t) scaled as a whole (paper: +-50 %).
* ``clutch_bounds``: clutch.coupling_min and coupling_max with the clutch's current table scaled alike
  (a stronger or weaker clutch of the same type; the paper varies the coupling bounds by an amount its
  text lost: +-25 % here by default).
* ``clutch_map``: the shape of the clutch's current table, its ends kept: the plant's value at current i
  is the nominal table's at i_max (i / i_max)^(1 + level) (+30 %: the map sags in the middle, -30 %:
  it bulges), so the controller's inverse map asks for the wrong current.
* ``coil_lag``: clutch.coil_tau, the coil's lag (+-50 % by default).

``default_axes(levels)``: levels evenly spaced from -x to +x per axis (2: the corners, 3: -, 0, +, ...),
``PAPER_AXES`` the first four, ``ALL_AXES`` all six.

Tasks are small picklable objects run by a module-level function, so a cluster executor (Dask
distributed's ``Client.get_executor()``, for example) runs large grids unchanged; results are keyed by
grid index, so the worst case does not depend on the order in which tasks finish. Ties go to the first
grid point in grid order.

The predictive strategy runs in the config's compile mode (control.predictive.compile) by default. Its
generated solver (``hil.control.rti.solver_function``) is keyed only by its structure: horizon N, RK4
substeps per stage and the coil-lag state; the model's numbers and the weights are its run-time input
``theta``, so one compiled solver serves every grid point of that structure (the substeps follow the
stiffness of the point's coupling range and inertias, so a grid may need a few). ``sweep`` builds (and
compiles, when the cache lacks it) each distinct solver once in this process before the tasks start
(``hil.bench.warmup``), so parallel workers load it from the cache instead of compiling it side by side;
the tasks run through ``hil.bench.parallel.execute``.
"""

from __future__ import annotations

import itertools
import math
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from hil.bench.parallel import execute
from hil.bench.warmup import warm_up
from hil.config import Config
from hil.errors import HilError
from hil.scenario import Scenario, Signal, Variant

WORST_METRICS = ("peak_tau_m", "peak_tau_cmd", "rms_error", "max_abs_error", "violation_indicator",
                 "saturation_fraction", "peak_motor_power", "energy_motor", "energy_clutch_heat")
KEPT_METRICS = WORST_METRICS + ("settling_time", "peak_motor_speed", "final_abs_error")
TRUE_METRICS = ("rms_error_true", "max_abs_error_true")  # CAN backend: from the plant's true output speed
KEPT_TRUE = ("settling_time_true", "final_abs_error_true")  # ... kept per point too (the findings' why)


@dataclass(frozen=True)
class Axis:
    name: str
    levels: tuple[float, ...]  # relative changes, e.g. (-0.3, 0.0, 0.3)
    what: str = ""


AXIS_INFO = {
    "flywheel_inertia": "inertia.flywheel J_f",
    "viscous_friction": "friction.viscous (motor, flywheel, output)",
    "load_amplitude": "the load T_L(t) as a whole",
    "clutch_bounds": "clutch.coupling_min/max with the clutch's current table",
    "clutch_map": "the shape of the clutch's current table (ends kept)",
    "coil_lag": "clutch.coil_tau",
}
PAPER_AXES = ("flywheel_inertia", "viscous_friction", "load_amplitude", "clutch_bounds")
ALL_AXES = tuple(AXIS_INFO)
SPANS = {"flywheel_inertia": 0.3, "viscous_friction": 0.2, "load_amplitude": 0.5, "clutch_bounds": 0.25,
         "clutch_map": 0.3, "coil_lag": 0.5}
MAX_LEVELS = 9  # a grid of 9 levels on six axes is 531441 points: a cluster's job, not a laptop's


def levels_of(x: float, levels: int) -> tuple[float, ...]:
    """``levels`` relative changes evenly spaced from -x to +x (0 among them when levels is odd)."""
    if levels == 2:
        return (-x, x)
    return tuple(round(-x + 2 * x * k / (levels - 1), 12) for k in range(levels))


def default_axes(levels: int = 3, names: Sequence[str] = PAPER_AXES, **spans: float) -> tuple[Axis, ...]:
    """Axes ``names`` (default the paper's four) at ``levels`` levels each (2: the corners -, +; 3: -, 0, +;
    up to MAX_LEVELS), spans from SPANS unless given (``flywheel=0.3`` etc. by axis name)."""
    if not isinstance(levels, int) or not 2 <= levels <= MAX_LEVELS:
        raise HilError(f"sweep levels = {levels!r}: must be an integer from 2 (the corners) to {MAX_LEVELS}")
    for n in names:
        if n not in AXIS_INFO:
            raise HilError(f"sweep axis {n!r}: must be one of {', '.join(AXIS_INFO)}")
    return tuple(Axis(n, levels_of(spans.get(n, SPANS[n]), levels), AXIS_INFO[n]) for n in names)


def grid(axes: Sequence[Axis], include_nominal: bool = True) -> list[dict[str, float]]:
    """Every combination of the axes' levels (first axis slowest); the all-zero point first when asked for
    and not already in the grid."""
    names = [a.name for a in axes]
    for a in axes:
        if a.name not in AXIS_INFO:
            raise HilError(f"sweep axis {a.name!r}: must be one of {', '.join(AXIS_INFO)}")
        if any(not (-1.0 < x < 10.0) for x in a.levels):
            raise HilError(f"sweep axis {a.name}: levels {a.levels}: each must be > -1 (a factor 1 + level > 0)")
    pts = [dict(zip(names, combo)) for combo in itertools.product(*(a.levels for a in axes))]
    zero = {n: 0.0 for n in names}
    if include_nominal and zero not in pts:
        pts.insert(0, zero)
    return pts


@dataclass(frozen=True)
class ScaledSignal(Signal):
    """factor * signal(t)."""

    signal: Signal
    factor: float

    def values(self, t):
        return self.factor * self.signal.values(t)

    def integral(self, t):
        return self.factor * self.signal.integral(t)


def apply_point(cfg: Config, scn: Scenario, point: Mapping[str, float]) -> tuple[Config, Scenario]:
    """The config and scenario of one grid point (relative changes; unknown axes are an error)."""
    for name in point:
        if name not in AXIS_INFO:
            raise HilError(f"sweep point: axis {name!r}: must be one of {', '.join(AXIS_INFO)}")
    f = {n: 1.0 + float(point.get(n, 0.0)) for n in AXIS_INFO}
    if f["flywheel_inertia"] != 1.0:
        cfg = replace(cfg, inertia=replace(cfg.inertia, flywheel=cfg.inertia.flywheel * f["flywheel_inertia"]))
    if f["viscous_friction"] != 1.0:
        v, k = cfg.friction.viscous, f["viscous_friction"]
        cfg = replace(cfg, friction=replace(cfg.friction, viscous=replace(
            v, motor=v.motor * k, flywheel=v.flywheel * k, output=v.output * k)))
    if f["clutch_bounds"] != 1.0:
        c, k = cfg.clutch, f["clutch_bounds"]
        cfg = replace(cfg, clutch=replace(c, coupling_min=c.coupling_min * k, coupling_max=c.coupling_max * k,
                                          table=tuple((x, y * k) for x, y in c.table)))
        cc = cfg.control
        if cc is not None and cc.fixed_coupling is not None:
            cfg = replace(cfg, control=replace(cc, fixed_coupling=cc.fixed_coupling * k))
    if f["clutch_map"] != 1.0:
        c, g = cfg.clutch, f["clutch_map"]
        xs, ys = [x for x, _ in c.table], [y for _, y in c.table]
        i_max = max(xs)
        warped = np.interp([i_max * (x / i_max) ** g for x in xs], xs, ys) if i_max > 0 else ys
        cfg = replace(cfg, clutch=replace(c, table=tuple((x, float(y)) for x, y in zip(xs, warped))))
    if f["coil_lag"] != 1.0:
        cfg = replace(cfg, clutch=replace(cfg.clutch, coil_tau=cfg.clutch.coil_tau * f["coil_lag"]))
    if f["load_amplitude"] != 1.0:
        scn = replace(scn, load=ScaledSignal(scn.load, f["load_amplitude"]))
    return cfg, scn


@dataclass(frozen=True)
class SweepTask:
    index: int
    cfg: Config
    scn: Scenario
    variant: Variant
    point: tuple[tuple[str, float], ...]
    backend: str = "offline"
    duration_scale: float = 1.0
    predictive_compile: str | None = None  # None: the config's compile mode
    mismatch: bool = True  # the controller keeps cfg; only the plant gets the point's parameters

    def solver_run(self):
        """The run as the predictive warm-up sees it (hil.bench.warmup.Run): the controller's config."""
        cfg = self.cfg if self.mismatch else apply_point(self.cfg, self.scn, dict(self.point))[0]
        return cfg, self.variant, self.backend, self.predictive_compile


def run_task(task: SweepTask) -> tuple[int, str, dict[str, float | None]]:
    """One grid point of one configuration (module level: picklable for any executor)."""
    from hil.bench.runner import run

    cfg, scn = apply_point(task.cfg, task.scn, dict(task.point))
    if task.mismatch:
        r = run(task.cfg, scn, task.variant, backend=task.backend, duration_scale=task.duration_scale,
                predictive_compile=task.predictive_compile, plant=cfg)
    else:
        r = run(cfg, scn, task.variant, backend=task.backend, duration_scale=task.duration_scale,
                predictive_compile=task.predictive_compile)
    keep = KEPT_METRICS + tuple(k for k in TRUE_METRICS + KEPT_TRUE if k in r.metrics)
    return task.index, task.variant.label, {k: r.metrics.get(k) for k in keep}



@dataclass
class SweepResult:
    axes: tuple[Axis, ...]
    points: list[dict[str, float]]
    labels: list[str]
    metrics: dict[str, list[dict[str, float | None]]]  # label -> per grid point
    scenario: str = ""
    wall: float = 0.0
    worst: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    solvers: list[dict[str, Any]] = field(default_factory=list)  # the predictive solvers (see warm_up)
    mismatch: bool = True  # the view: controllers on the nominal config (True) or on the perturbed one

    def __post_init__(self) -> None:
        if not self.worst:
            self.worst = worst_case(self.points, self.metrics)

    def nominal_index(self) -> int | None:
        for k, p in enumerate(self.points):
            if all(v == 0.0 for v in p.values()):
                return k
        return None

    def sensitivity(self, label: str, metric: str) -> dict[str, float]:
        """Main effect of each axis on a metric: the spread (max - min) over the axis' levels of the
        metric's mean over the rest of the grid."""
        vals = np.array([_num(m.get(metric)) for m in self.metrics[label]])
        out = {}
        for a in self.axes:
            means = []
            for lv in a.levels:
                sel = [k for k, p in enumerate(self.points) if p.get(a.name, 0.0) == lv]
                if sel:
                    means.append(float(np.nanmean(vals[sel])))
            out[a.name] = (max(means) - min(means)) if len(means) > 1 else 0.0
        return out

    def to_json(self) -> dict:
        return {"scenario": self.scenario, "wall": self.wall,
                "view": "mismatch" if self.mismatch else "matched",
                "axes": [{"name": a.name, "levels": list(a.levels), "what": a.what} for a in self.axes],
                "points": self.points, "worst": self.worst, "metrics": self.metrics, "solvers": self.solvers}


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def worst_case(points: Sequence[Mapping[str, float]],
               metrics: Mapping[str, Sequence[Mapping[str, float | None]]]) -> dict[str, dict[str, dict[str, Any]]]:
    """Per label and metric of WORST_METRICS: the largest value over the grid and the first grid point
    that has it (a missing value, e.g. a run that never settled, counts as worst)."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for label, rows in metrics.items():
        out[label] = {}
        present = [m for m in TRUE_METRICS if rows and rows[0] is not None and m in rows[0]]
        for m in WORST_METRICS + tuple(present):
            best_k, best_v = None, -math.inf
            for k, row in enumerate(rows):
                v = row.get(m)
                v = math.inf if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)
                if v > best_v:
                    best_k, best_v = k, v
            if best_k is not None:
                out[label][m] = {"value": None if math.isinf(best_v) else best_v, "point": dict(points[best_k]),
                                 "index": best_k}
    return out


def sweep(cfg: Config, scn: Scenario, variants: Sequence[Variant], points: Sequence[Mapping[str, float]] | None = None,
          *, axes: Sequence[Axis] | None = None, executor: Executor | None = None, jobs: int | None = None,
          progress: Callable[[Any, Any], None] | None = None, backend: str = "offline", duration_scale: float = 1.0,
          predictive_compile: str | None = None, mismatch: bool = True) -> SweepResult:
    """Run every variant at every grid point; the worst case per variant (see the module docstring).
    mismatch: the controllers keep cfg while the plant gets each point's parameters (default); False: the
    point's config is the controllers' too (the matched view).

    predictive_compile: the predictive strategy's compile mode for the grid runs (auto | on | off); None
    (default): the config's. The solver is keyed by its structure only (the plant's numbers are run-time
    parameters), so a compiled one is built once per structure, here, before the tasks start, and
    shared by every grid point; "off" evaluates it in process (no compile, several times slower a cycle).
    """
    import time

    axes = tuple(axes) if axes is not None else default_axes()
    points = [dict(p) for p in (points if points is not None else grid(axes))]
    if not variants:
        raise HilError(f"{scn.source or scn.name}: the sweep needs at least one configuration (compare: list)")
    labels = [v.label for v in variants]
    tasks = [SweepTask(k * len(variants) + j, cfg, scn, v, tuple(sorted(p.items())), backend, duration_scale,
                       predictive_compile, mismatch)
             for k, p in enumerate(points) for j, v in enumerate(variants)]
    start = time.perf_counter()
    solvers = warm_up(t.solver_run() for t in tasks)
    results = execute(run_task, tasks, executor, jobs, progress)
    metrics: dict[str, list] = {lab: [None] * len(points) for lab in labels}
    for index, label, m in results:
        metrics[label][index // len(variants)] = m
    return SweepResult(axes=axes, points=points, labels=labels, metrics=metrics, scenario=scn.name,
                       wall=time.perf_counter() - start, solvers=solvers, mismatch=mismatch)
