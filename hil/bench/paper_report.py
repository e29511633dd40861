"""The report of the paper's experiments: report.md (per experiment a table of the strategies, the plots,
each claim's verdict with its rule and numbers; the sweep's worst cases and sensitivities), metrics.json,
the plots, the runs' telemetry on request, and the terminal summary.

    write_outputs(res, cfg, "runs/experiments")   # res: hil.bench.catalog.ExperimentsResult
    print(summary_text(res))
"""

from __future__ import annotations

import json
import os
import re
from typing import Any, Sequence

import numpy as np

from hil.analysis.metrics import CONTRACT_METRICS
from hil.analysis.report import (UNITS, findings_summary, fmt, image, metrics_table, render_findings,
                                 TABLE_METRICS)
from hil.bench.catalog import RMS_WINDOW, ExperimentsResult, experiment
from hil.bench.claims import describe_point
from hil.bench.sweep import WORST_METRICS
from hil.config import Config
from hil.errors import HilError
from hil.scenario import Variant
from hil.shipped import shown

# best value of a row in the tables (bold)
BEST = {"rms_error": "min", "max_abs_error": "min", "settling_time": "min", "peak_tau_cmd": "min",
        "peak_tau_m": "min", "peak_motor_power": "min", "violation_indicator": "min", "energy_motor": "min",
        "energy_clutch_heat": "min", "saturation_fraction": "min"}



def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower() or "run"



def write_outputs(res: ExperimentsResult, cfg: Config, out: str, plots: bool = True, telemetry: bool = False) -> None:
    from hil.analysis import plots as P
    from hil.analysis.telemetry import write_csv

    try:
        os.makedirs(out, exist_ok=True)
    except OSError as exc:
        raise HilError(f"--out {out}: cannot create the output folder ({exc.strerror})") from None
    pdir = os.path.join(out, "plots")
    for er in res.experiments:
        if plots:
            tels = {lab: r.telemetry for lab, r in er.runs.items()}
            made = P.standard_plots(tels, pdir, er.exp.key, er.exp.plots, title=f"Exp. {er.exp.number}",
                                    torque_max=cfg.motor.torque_max, power_max=cfg.motor.power_max,
                                    rms_window=RMS_WINDOW)
            er.plots = made.files
            res.plot_error = res.plot_error or made.error
        if telemetry and er.analyses == er.exp.key:
            rdir = os.path.join(out, "runs", er.exp.key)
            os.makedirs(rdir, exist_ok=True)
            for lab, r in er.runs.items():
                write_csv(os.path.join(rdir, f"{_slug(lab)}.csv"), r.telemetry)
    res.report_path = os.path.join(out, "report.md")
    res.metrics_path = os.path.join(out, "metrics.json")
    with open(res.report_path, "w", encoding="utf-8") as fh:
        fh.write(render_report(res, cfg, out))
    write_metrics_json(res, cfg)


def write_metrics_json(res: ExperimentsResult, cfg: Config) -> None:
    data = {
        "config": res.config, "config_name": cfg.name, "backend": res.backend, "quick": res.quick,
        "duration_scale": res.duration_scale, "jobs": res.jobs,
        "wall": {"total": res.wall, "runs": res.wall_runs, "sweep": res.wall_sweep},
        "experiments": {
            er.exp.key: {"title": er.exp.title, "figure": er.exp.figure, "scenario": er.scenario.source,
                         "analyses_run_of": er.analyses,
                         "runs": {lab: {"strategy": r.strategy, "wall": r.wall, "metrics": r.metrics}
                                  for lab, r in er.runs.items()},
                         "findings": [f.to_json() for f in er.findings]}
            for er in res.experiments},
        "sweep": res.sweep.to_json() if res.sweep is not None else None,
        "sweep_findings": [f.to_json() for f in res.sweep_findings],
    }
    with open(res.metrics_path, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=1, default=_json_default)


def _json_default(o: Any):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def _variant_text(v: Variant, cfg: Config) -> str:
    cc = cfg.control
    ex = cc.exchange if v.exchange is None else v.exchange
    text = f"`{v.strategy}`"
    if v.strategy == "baseline" or not ex:
        c = v.fixed_coupling if v.fixed_coupling is not None else (
            cc.fixed_coupling if cc.fixed_coupling is not None else cfg.clutch.coupling_max)
        text += f", coupling held at {c:g} N m s/rad"
    else:
        text += f", coupling free in [{cfg.clutch.coupling_min:g}, {cfg.clutch.coupling_max:g}] N m s/rad"
    return text


def render_report(res: ExperimentsResult, cfg: Config, out: str) -> str:
    L: list[str] = []
    L.append(f"# The paper's experiments on `{cfg.name}`")
    L.append("")
    n_runs = sum(len(er.runs) for er in res.experiments if er.analyses == er.exp.key)
    L.append(f"Config `{shown(res.config)}`; backend `{res.backend}` "
             + ("(the model alone, `hil.sim`: no CAN, no encoders)" if res.backend == "offline" else
                "(the controller service and the virtual hardware over CAN, lockstep)")
             + f"; durations x{res.duration_scale:g}" + (" (--quick)" if res.quick else "")
             + f"; {n_runs} runs in {res.wall_runs:.1f} s"
             + (f", sweep {res.wall_sweep:.1f} s" if res.sweep is not None else "") + f" on {res.jobs} process(es).")
    L.append("")
    L.append("Strategies (paper, section 4): **A** = energy shaping (`energy_shaping`, paper eqs. 36-37, reactive); "
             "**B** = predictive (`predictive`, finite-horizon optimal control, real-time iteration); `baseline` = "
             "classical speed PI with the clutch held (the paper's Strategy A of Experiments 5-6). "
             "\"Exchange off\" holds the clutch coupling fixed (`control.exchange: off`).")
    L.append("")
    L.append("## What the runs show, claim by claim")
    L.append("")
    L.append("Each verdict is computed from the metrics and the telemetry by the rule stated with it "
             "(`hil/bench/claims.py`, `RULES`); nothing is written by hand.")
    L.append("")
    L.append(findings_summary(res.findings))
    L.append("")
    not_rep = [(w, f) for w, f in res.findings if f.verdict is False]
    if not_rep:
        L.append(f"**Not reproduced with this model and these parameters: {len(not_rep)} of "
                 f"{len(res.findings)} claims** (the reasons, where known, are under each experiment).")
        L.append("")
    if res.plot_error:
        L.append(f"(Plots skipped: {res.plot_error}.)")
        L.append("")
    for er in res.experiments:
        e = er.exp
        L.append(f"## Experiment {e.number}: {e.title} (paper {e.figure})")
        L.append("")
        L.append(f"Scenario `{shown(er.scenario.source) or er.scenario.name}`: {e.focus}.")
        if er.analyses != e.key:
            L.append(f"It analyses the run of Experiment {experiment(er.analyses).number} (same scenario content; "
                     "run once).")
        L.append("")
        src = res.experiments[[x.exp.key for x in res.experiments].index(er.analyses)].scenario \
            if er.analyses in [x.exp.key for x in res.experiments] else er.scenario
        L.append("Compared: " + "; ".join(f"**{v.label}** = {_variant_text(v, cfg)}" for v in src.compare) + ".")
        L.append("")
        if er.analyses == e.key or e.key == "exp1":
            L.append(metrics_table({lab: r.metrics for lab, r in er.runs.items()}, TABLE_METRICS, BEST))
        else:
            L.append(metrics_table({lab: r.metrics for lab, r in er.runs.items()},
                                   _FOCUS_METRICS.get(e.key, CONTRACT_METRICS), BEST))
            L.append("")
            L.append(f"(Selected rows; the full table is under Experiment {experiment(er.analyses).number}.)")
        L.append("")
        if er.findings:
            L.append(render_findings(er.findings))
            L.append("")
        for path, caption in er.plots:
            L.append(f"{caption}:")
            L.append("")
            L.append(image(path, caption, out))
            L.append("")
    if res.sweep is not None:
        L += _sweep_section(res, cfg)
    L.append("## Notes")
    L.append("")
    L.append("- Metrics: `hil/analysis/metrics.py` (the contract's and the extras: "
             "`saturation_fraction`, flywheel energies, `peak_slip`). `violation_indicator` is the fraction of "
             "time the *demanded* torque exceeds torque_max; `saturation_fraction` is the fraction of time the "
             "*delivered* torque is at the motor's limit min(torque_max, power_max/|w_m|).")
    L.append("- The paper's reference signals, load profiles and parameter values were lost in its text extraction: "
             "the experiment scenarios (`configs/scenarios/exp*.yaml`, commented) and the drive (`--config`) are "
             "this project's choices, so every verdict above holds for them, not for the paper's own numbers.")
    if res.backend == "can":
        L.append("- CAN backend: the contract's speeds are the controller's measurements (encoder-quantised); the "
                 "verdicts on tracking use the plant's true output speed (`rms_error_true`, `max_abs_error_true`).")
    L.append("- Telemetry columns per run: `hil experiments --telemetry` writes them as CSV under `runs/`.")
    L.append("")
    return "\n".join(L)


_FOCUS_METRICS = {
    "exp2": ("rms_error", "max_abs_error", "settling_time"),
    "exp3": ("rms_flywheel_power", "peak_flywheel_power", "energy_flywheel_released", "energy_flywheel_stored",
             "peak_slip", "energy_clutch_heat"),
    "exp4": ("peak_load_power", "peak_motor_power", "peak_flywheel_power", "energy_motor", "energy_regenerated",
             "energy_load", "energy_clutch_heat", "energy_balance_error", "power_balance_error"),
}


def _solver_sentence(solvers: Sequence[dict]) -> str:
    """How the sweep ran the predictive solver (hil.bench.sweep.warm_up's record)."""
    if not solvers:
        return "No predictive run on the grid."
    parts = []
    for s in solvers:
        what = (f"N {s['horizon']}, {s['substeps']} RK4 substeps a stage"
                + (", coil lag" if s["coil_lag"] else "") + f": {s['tasks']} runs")
        if s["compiled"]:
            parts.append(f"{what}, one compiled solver shared by all of them")
        else:
            parts.append(f"{what}, evaluated in process ({s['note']})")
    return ("The predictive solver is keyed by its structure only (the model's numbers and the weights are "
            "run-time parameters), built once before the grid runs: " + "; ".join(parts) + ".")


def _sweep_section(res: ExperimentsResult, cfg: Config) -> list[str]:
    sw = res.sweep
    L = ["## Robustness sweep", ""]
    L.append(f"Scenario `{sw.scenario}` (Experiment 6), every configuration at each of {len(sw.points)} grid points "
             f"({sw.wall:.1f} s). Axes (relative changes): "
             + "; ".join(f"{a.name} ({a.what}) {', '.join(f'{100 * x:+.0f} %' for x in a.levels)}" for a in sw.axes)
             + ". " + _solver_sentence(sw.solvers))
    L.append("")
    L.append("Worst case over the grid (and where it occurs):")
    L.append("")
    head = "| metric | unit | " + " | ".join(sw.labels) + " |"
    L += [head, "|---|---|" + "---:|" * len(sw.labels)]
    for m in WORST_METRICS:
        cells = []
        for lab in sw.labels:
            w = sw.worst[lab][m]
            cells.append(f"{fmt(w['value'])} ({describe_point(w['point'])})")
        L.append(f"| `{m}` | {UNITS.get(m, '')} | " + " | ".join(cells) + " |")
    L.append("")
    nom = sw.nominal_index()
    if nom is not None:
        L.append("At the nominal point: " + "; ".join(
            f"{lab}: peak tau_m {fmt(sw.metrics[lab][nom]['peak_tau_m'])} N m, rms_error "
            f"{fmt(sw.metrics[lab][nom]['rms_error'])} rad/s, violation {fmt(sw.metrics[lab][nom]['violation_indicator'])}"
            for lab in sw.labels) + ".")
        L.append("")
    L.append("Main effect of each axis (spread of the metric's mean over the axis' levels):")
    L.append("")
    L.append("| configuration | metric | " + " | ".join(a.name for a in sw.axes) + " |")
    L.append("|---|---|" + "---:|" * len(sw.axes))
    for lab in sw.labels:
        for m in ("max_abs_error", "rms_error", "peak_tau_m"):
            s = sw.sensitivity(lab, m)
            L.append(f"| {lab} | `{m}` | " + " | ".join(fmt(s[a.name]) for a in sw.axes) + " |")
    L.append("")
    if res.sweep_findings:
        L.append(render_findings(res.sweep_findings))
        L.append("")
    return L


def summary_text(res: ExperimentsResult) -> str:
    """The terminal summary: per experiment that ran, the key metrics side by side; the verdict counts."""
    names = ("rms_error", "max_abs_error", "peak_tau_cmd", "peak_tau_m", "violation_indicator", "peak_motor_power")
    lines = []
    for er in res.experiments:
        if er.analyses != er.exp.key:
            continue
        labels = list(er.runs)
        w = max(len(n) for n in names)
        cw = max(12, *(len(lab) for lab in labels))
        lines.append(f"Experiment {er.exp.number}: {er.exp.title} ({er.scenario.name})")
        lines.append(f"  {'':<{w}}  " + "  ".join(f"{lab:>{cw}}" for lab in labels))
        for n in names:
            lines.append(f"  {n:<{w}}  " + "  ".join(f"{fmt(er.runs[lab].metrics.get(n)):>{cw}}" for lab in labels))
    if res.sweep is not None:
        lines.append(f"Robustness sweep: {len(res.sweep.points)} grid points; worst case per configuration:")
        for lab in res.sweep.labels:
            wc = res.sweep.worst[lab]
            lines.append(f"  {lab}: peak_tau_m {fmt(wc['peak_tau_m']['value'])}, rms_error {fmt(wc['rms_error']['value'])},"
                         f" violation_indicator {fmt(wc['violation_indicator']['value'])}")
    counts = {v: sum(1 for _, f in res.findings if f.verdict is v) for v in (True, False, None)}
    lines.append(f"Claims of the paper: {counts[True]} reproduced, {counts[False]} not reproduced, "
                 f"{counts[None]} not decidable (see the report)")
    return "\n".join(lines)
