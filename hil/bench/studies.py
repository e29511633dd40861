"""Sensitivity studies the report sets beside the experiments, so a reader sees how much of each gap between
the strategies is tuning:

* ``bandwidth``: the baseline PI at multiples of its tuned bandwidth (kp x f, ki x f^2: the same damping,
  the closed-loop poles of the stiff drive moved by f) on the experiments' scenarios;
* ``coupling``: energy shaping with its adaptive clutch law at the tuned gains and at settings that move
  the coupling over the whole range (the paper's description: weak at small errors, strong in transients),
  on the run of Experiment 1 and the load step of Figures 9-10.

Each study is a list of ``StudyRun`` (a label, the config with the study's control changes, a scenario, the
variant); the orchestration runs them with the experiments' tasks and ``rows`` turns the results into the
report's table.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Mapping, Sequence

from hil.config import Config
from hil.scenario import Scenario, Variant

BANDWIDTH_FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0)
BANDWIDTH_SCENARIOS = ("exp1", "exp5", "exp6", "pulses")
COUPLING_SCENARIOS = ("exp1", "fig9-10")
STUDY_METRICS = ("rms_error", "max_abs_error", "peak_tau_m", "peak_motor_power", "energy_motor",
                 "energy_clutch_heat", "coupling_cmd_min", "coupling_cmd_max", "saturation_fraction")


@dataclass(frozen=True)
class StudyRun:
    study: str  # "bandwidth" | "coupling"
    setting: str  # the row's label, e.g. "x2 (60 rad/s)"
    scenario_key: str  # the experiment whose scenario it runs
    cfg: Config
    scn: Scenario
    variant: Variant
    value: float = 0.0  # the setting's number (the bandwidth factor; 0 for the coupling study)
    backend: str = ""  # the run's own backend ("": the experiments'; the feedback study: offline and can)
    metrics: tuple[str, ...] = ()  # the row's metrics ((): STUDY_METRICS)


def baseline_gains(cfg: Config) -> tuple[float, float]:
    """(kp, ki) of the baseline PI as the config sets them (explicit, or from its bandwidth)."""
    J = cfg.inertia.motor + cfg.inertia.flywheel + cfg.inertia.output
    bc = cfg.control.baseline
    kp = 2.0 * bc.bandwidth * J if bc.kp is None else bc.kp
    ki = bc.bandwidth ** 2 * J if bc.ki is None else bc.ki
    return kp, ki


def baseline_bandwidth(cfg: Config) -> float:
    """The closed-loop bandwidth of the baseline's double-pole design, kp / (2 J_total) (rad/s)."""
    J = cfg.inertia.motor + cfg.inertia.flywheel + cfg.inertia.output
    return baseline_gains(cfg)[0] / (2.0 * J)


def with_baseline(cfg: Config, factor: float) -> Config:
    kp, ki = baseline_gains(cfg)
    bc = replace(cfg.control.baseline, kp=kp * factor, ki=ki * factor * factor)
    return replace(cfg, control=replace(cfg.control, baseline=bc))


def with_energy_shaping(cfg: Config, **changes: Any) -> Config:
    ec = replace(cfg.control.energy_shaping, **changes)
    return replace(cfg, control=replace(cfg.control, energy_shaping=ec))


def bandwidth_study(cfg: Config, scenarios: Mapping[str, Scenario]) -> list[StudyRun]:
    w0 = baseline_bandwidth(cfg)
    out = []
    for f in BANDWIDTH_FACTORS:
        c = cfg if f == 1.0 else with_baseline(cfg, f)
        for key in BANDWIDTH_SCENARIOS:
            if key in scenarios:
                out.append(StudyRun("bandwidth", f"x{f:g} ({f * w0:.0f} rad/s)", key, c, scenarios[key],
                                    Variant(f"baseline x{f:g}", "baseline"), f))
    return out


def coupling_settings(cfg: Config) -> list[tuple[str, Config]]:
    """The coupling study's settings: the tuned law; the law over the whole range (c0 at coupling_min,
    k1 so that 0.1 rad/s of error asks for coupling_max); the same from the passivity coupling c_pass up;
    the coupling held at coupling_max (the stiff gear)."""
    from hil.control.energy_shaping import EnergyShaping
    from hil.model import Params

    p = Params.from_config(cfg)
    es = EnergyShaping(cfg, cfg.simulation.dt, p=p)
    lo, hi = cfg.clutch.coupling_min, cfg.clutch.coupling_max
    k1 = (hi - lo) / 0.1
    return [
        (f"tuned (c0 {es.c0:.3g}, k1 {es.k1:.3g}, k2 {es.k2:.3g})", cfg),
        (f"over the range (c0 = coupling_min {lo:g}, k1 {k1:.3g})", with_energy_shaping(cfg, c0=lo, k1=k1, k2=0.0)),
        (f"from c_pass up (c0 = c_pass {es.c_pass:.3g}, k1 {k1:.3g})",
         with_energy_shaping(cfg, c0=es.c_pass, k1=k1, k2=0.0)),
        (f"held at coupling_max {hi:g}", with_energy_shaping(cfg, c0=hi, k1=0.0, k2=0.0)),
    ]


def coupling_study(cfg: Config, scenarios: Mapping[str, Scenario]) -> list[StudyRun]:
    out = []
    for label, c in coupling_settings(cfg):
        for key in COUPLING_SCENARIOS:
            if key in scenarios:
                out.append(StudyRun("coupling", label, key, c, scenarios[key], Variant(label, "energy_shaping")))
    return out


def rows(runs: Sequence[StudyRun], results: Sequence[Any]) -> list[dict[str, Any]]:
    """One row per (setting, scenario): the study's metrics of that run (JSON-ready)."""
    out = []
    for sr, r in zip(runs, results):
        out.append({"study": sr.study, "setting": sr.setting, "scenario": sr.scenario_key, "value": sr.value,
                    "metrics": {k: r.metrics.get(k) for k in sr.metrics or STUDY_METRICS}})
    return out
