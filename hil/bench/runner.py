"""The bench runner: one scenario, one compared configuration, through one backend.

    from hil.bench import run
    r = run(cfg, scn, variant)                  # offline: hil.sim on the model alone (no CAN)
    r = run(cfg, scn, variant, backend="can")   # the service and the virtual hardware over CAN (lockstep)
    r.telemetry, r.metrics, r.wall

Backends:

* ``offline``: ``hil.sim.simulate``: the strategy runs on the model's own speeds, no bus, no encoders.
* ``can``: the real controller service (``hil.service``) and the virtual hardware (``firmware_sim``)
  speaking drive.dbc on a bus (see ``hil.bench.can_backend``): lockstep on an in-process virtual bus by
  default, real time across processes as an option. This is the composition root of the product: the
  only place that imports both ``hil.service`` and ``firmware_sim``, and only when this backend is asked
  for, so the controller side runs where ``firmware_sim`` is absent.

A variant (``hil.scenario.Variant``: strategy, exchange on/off, fixed coupling, preview) becomes a config
with the control overrides applied (``variant_config``); everything else comes from the config and the
scenario. ``drive: rigid`` runs the rigid drive of the same total inertia (``rigid_drive``), ``load: held``
the scenario with its load held at its value at t = 0 (the counterfactual of the load's changes).

Model mismatch: ``run(cfg, scn, variant, plant=perturbed)`` runs the controller on ``cfg`` (its model,
gains and clutch map inverse) against a plant built from ``perturbed`` (the robustness sweep's default
view: the controllers keep the nominal config while the plant is perturbed).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from hil.analysis.report import run_metrics
from hil.config import Config
from hil.errors import HilError
from hil.scenario import Scenario, Variant

BACKENDS = ("offline", "can")
# the metrics an open-loop run (no speed reference, w_ref = 0) does not have: null in its metrics
OPEN_LOOP_UNDEFINED = ("rms_error", "max_abs_error", "settling_time", "final_abs_error", "rms_error_rate",
                       "rms_error_true", "max_abs_error_true", "settling_time_true", "final_abs_error_true")


@dataclass
class BenchRun:
    """One run: telemetry (the contract's columns and extras), metrics (the contract's and the bench's
    extras), what ran and how long it took."""

    scenario: str
    label: str
    strategy: str
    backend: str
    telemetry: dict[str, np.ndarray]
    metrics: dict[str, float | None]
    wall: float  # s
    info: dict[str, Any] = field(default_factory=dict)


# Expected wall seconds per simulated second of one run, by backend and strategy, and per run (set-up,
# metrics): measured on the 2-core shared VM (paper-viscous, exp1/exp6, load ~3; CAN lockstep at 1 kHz).
# Only their ratios matter: they weigh the progress bar's steps and order the runs costliest first.
RUN_COST = {"offline": {"baseline": 0.005, "energy_shaping": 0.02, "predictive": 0.1},
            "can": {"baseline": 0.35, "energy_shaping": 0.3, "predictive": 1.0}}
RUN_OVERHEAD = {"offline": 0.01, "can": 0.1}


def expected_cost(strategy: str | None, backend: str, sim_seconds: float) -> float:
    """The expected wall time of one run (s, see RUN_COST): an estimate's weight, never a measurement."""
    per = RUN_COST.get(backend, RUN_COST["can"])
    return RUN_OVERHEAD.get(backend, 0.1) + max(0.0, sim_seconds) * per.get(strategy or "", per["baseline"])


def control_period(cfg: Config, backend: str = "offline") -> float:
    """The control period a run of this backend uses (s): the simulation's dt offline, the service's period
    (service.rate_hz) on the CAN backend, where the virtual hardware steps at the service's rate."""
    if backend == "can":
        return cfg.service.period
    return cfg.simulation.dt


RIGID_CAPACITY = 1.0e4  # N m: the solid coupling of the rigid drive (far beyond any torque the drive makes)


def rigid_drive(cfg: Config) -> Config:
    """The rigid drive of the same total inertia: this drive with its clutch replaced by a solid coupling (a
    friction clutch whose capacity, at any coil current, is far beyond any torque here, so it never slips:
    model.md's stuck clutch, the gear one 1:1 body of inertia J_m + J_f + J_o), the same motor, friction
    and mesh losses. The classical drive the paper compares its architecture with."""
    c = cfg.clutch
    solid = replace(c, type="friction", table=((0.0, RIGID_CAPACITY), (c.current_max, RIGID_CAPACITY)), coil_tau=0.0,
                    coil_slew=0.0, viscosity=0.0)
    return replace(cfg, name=f"{cfg.name} (rigid)", clutch=solid)


def held_load(scn: Scenario) -> Scenario:
    """The scenario with its load held at its value at t = 0 (the counterfactual: what the load's changes do
    is the difference between the two runs)."""
    from hil.scenario import Constant

    return replace(scn, load=Constant(float(scn.load(0.0))))


def variant_config(cfg: Config, variant: Variant | None, predictive_compile: str | None = None) -> Config:
    """The config with the variant's control overrides (exchange, fixed coupling, preview, the rigid drive)
    and, when given, the predictive strategy's compile mode (auto | on | off)."""
    if variant is not None and variant.drive == "rigid":
        cfg = rigid_drive(cfg)
    cc = cfg.control
    changes: dict[str, Any] = {}
    pc = cc.predictive
    if variant is not None:
        if variant.exchange is not None:
            changes["exchange"] = variant.exchange
        if variant.fixed_coupling is not None:
            c_min, c_max = cfg.clutch.coupling_min, cfg.clutch.coupling_max
            if not c_min <= variant.fixed_coupling <= c_max:
                raise HilError(f"{variant.label}: fixed_coupling = {variant.fixed_coupling:g}: must be within "
                               f"clutch.coupling_min .. clutch.coupling_max ({c_min:g} .. {c_max:g})")
            changes["fixed_coupling"] = variant.fixed_coupling
        if variant.preview is not None:
            pc = replace(pc, preview=variant.preview)
    if predictive_compile is not None:
        pc = replace(pc, compile=predictive_compile)
    if pc is not cc.predictive:
        changes["predictive"] = pc
    return replace(cfg, control=replace(cc, **changes)) if changes else cfg


def default_variant(cfg: Config, scn: Scenario) -> Variant:
    name = scn.strategy or cfg.control.strategy
    return Variant(label=name, strategy=name)


def scaled(scn: Scenario, duration_scale: float = 1.0) -> Scenario:
    """The scenario cut to duration_scale of its duration (the signals unchanged: the start of the run)."""
    if duration_scale == 1.0:
        return scn
    if not 0 < duration_scale <= 1.0:
        raise HilError(f"duration scale = {duration_scale!r}: must be in (0, 1]")
    return replace(scn, duration=scn.duration * duration_scale)


def run(cfg: Config, scn: Scenario, variant: Variant | None = None, *, backend: str = "offline",
        duration_scale: float = 1.0, predictive_compile: str | None = None,
        can_options: dict[str, Any] | None = None, plant: Config | None = None) -> BenchRun:
    """Run one scenario with one configuration on a backend (see the module docstring); ``plant``: the
    plant's own config when it differs from the controller's (model mismatch), None: the same."""
    if backend not in BACKENDS:
        raise HilError(f"backend {backend!r}: must be one of {', '.join(BACKENDS)}")
    scn = scaled(scn, duration_scale)
    open_loop = scn.open_loop is not None and variant is None
    if not open_loop and variant is None:
        variant = default_variant(cfg, scn)
    if variant is not None and variant.load == "held":
        scn = held_load(scn)
    vcfg = variant_config(cfg, variant, predictive_compile)
    pcfg = None if plant is None else variant_config(plant, variant, predictive_compile)
    start = time.perf_counter()
    info: dict[str, Any] = {}
    if backend == "offline":
        from hil.sim import simulate

        res = simulate(pcfg or vcfg, scn, strategy=None if open_loop else variant.strategy,
                       controller=None if pcfg is None else vcfg)
        tel = res.telemetry
    else:
        if open_loop:
            raise HilError(f"{scn.source or scn.name}: an open-loop scenario bypasses the controller service: "
                           "run it with `hil simulate` (backend offline)")
        from hil.bench.can_backend import run_can

        opts = dict(can_options or {})
        if pcfg is not None:
            opts["plant_cfg"] = pcfg
        tel, info = run_can(vcfg, scn, variant.strategy, **opts)
    wall = time.perf_counter() - start
    metrics = run_metrics(tel, cfg.motor.torque_max, cfg.motor.power_max)  # the one definition (hil report too)
    if open_loop:  # no reference: an error against w_ref = 0 is the speed itself, no tracking figure
        metrics.update({k: None for k in OPEN_LOOP_UNDEFINED if k in metrics})
    return BenchRun(scenario=scn.name, label="open loop" if open_loop else variant.label,
                    strategy="open_loop" if open_loop else variant.strategy, backend=backend, telemetry=tel,
                    metrics=metrics, wall=wall, info=info)
