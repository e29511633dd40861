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
                                 TABLE_METRICS, verdict_counts)
from hil.bench.catalog import RMS_WINDOW, ExperimentsResult, experiment
from hil.bench.claims import describe_point
from hil.bench.robustness import WORST_METRICS
from hil.bench.tuned import tuning_record, untuned_warning
from hil.bench.runner import OPEN_LOOP_UNDEFINED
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
        if plots and not er.plots:  # (made already when the orchestration drew them beside the sweeps)
            made = P.standard_plots(*plot_args(er, cfg, pdir)[:-1], **plot_args(er, cfg, pdir)[-1])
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


def plot_args(er, cfg: Config, pdir: str) -> tuple:
    """The arguments of hil.analysis.plots.standard_plots for one experiment's plots (its compared runs)."""
    tels = {lab: er.runs[lab].telemetry for lab in _main_labels(er)}
    return (tels, pdir, er.exp.key, er.exp.plots,
            {"title": er.exp.short, "torque_max": cfg.motor.torque_max, "power_max": cfg.motor.power_max,
             "rms_window": RMS_WINDOW})


def plot_task(args: tuple):
    """One experiment's plots in a worker (module level: picklable): hil.analysis.plots.PlotSet."""
    from hil.analysis import plots as P

    return P.standard_plots(*args[:-1], **args[-1])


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
                         "findings": [f.to_json() for f in er.findings],
                         "bounds": {"band": er.bound_band, "drives": er.bounds} if er.bounds else None}
            for er in res.experiments},
        "sweep": res.sweep.to_json() if res.sweep is not None else None,
        "sweep_matched": next((sw.to_json() for sw in res.sweeps if not sw.mismatch), None),
        "sweep_findings": [f.to_json() for f in res.sweep_findings],
        "claims": claim_table(res),
        "claim_counts": verdict_counts(f for _, f in res.findings),
        "studies": res.studies,
        "tuning": tuning_record(cfg),
        "skipped": res.skipped,
    }
    with open(res.metrics_path, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=1, default=_json_default)


def claim_table(res: ExperimentsResult) -> list[dict]:
    """Every finding with where it is scored: claim, rule, numbers, can_fail, verdict."""
    return [{"where": w, **f.to_json()} for w, f in res.findings]


def _json_default(o: Any):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def _main_labels(er) -> list[str]:
    """The compared runs of an experiment (its ablations and counterfactuals left out): those the plots
    and the main table show."""
    abl = {v.label for v in er.scenario.compare if v.ablation}
    return [lab for lab in er.runs if lab not in abl]


def _cost_benefit(er) -> str:
    """The cost beside the benefit, each compared run against the first: tracking, motor energy, heat."""
    labs = _main_labels(er)
    if len(labs) < 2:
        return ""
    ref = er.runs[labs[0]].metrics

    def pct(a, b):
        return "-" if a is None or b in (None, 0) else f"{100 * (a - b) / abs(b):+.0f} %"

    parts = []
    for lab in labs[1:]:
        m = er.runs[lab].metrics
        parts.append(f"{lab}: RMS error {pct(m.get('rms_error'), ref.get('rms_error'))}, max |e| "
                     f"{pct(m.get('max_abs_error'), ref.get('max_abs_error'))}, motor energy "
                     f"{pct(m.get('energy_motor'), ref.get('energy_motor'))}, clutch heat "
                     f"{pct(m.get('energy_clutch_heat'), ref.get('energy_clutch_heat'))}, motor energy per rad "
                     f"{pct(m.get('energy_per_travel'), ref.get('energy_per_travel'))}")
    return f"Cost beside benefit, against **{labs[0]}**: " + "; ".join(parts) + "."


def _variant_text(v: Variant, cfg: Config) -> str:
    cc = cfg.control
    ex = cc.exchange if v.exchange is None else v.exchange
    text = f"`{v.strategy}`"
    if v.drive == "rigid":
        text += ", the rigid drive of the same total inertia (the clutch a solid coupling)"
    elif v.strategy == "baseline" or not ex:
        c = v.fixed_coupling if v.fixed_coupling is not None else (
            cc.fixed_coupling if cc.fixed_coupling is not None else cfg.clutch.coupling_max)
        text += f", coupling held at {c:g} N m s/rad"
    else:
        text += f", coupling free in [{cfg.clutch.coupling_min:g}, {cfg.clutch.coupling_max:g}] N m s/rad"
    if v.preview is False:
        text += ", without the reference's preview"
    if v.load == "held":
        text += ", the load held at its t = 0 value (counterfactual)"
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
             + f"; {n_runs} runs and {len(res.studies)} study runs in {res.wall_runs:.1f} s"
             + (f", sweeps {res.wall_sweep:.1f} s" if res.sweeps else "") + f" on {res.jobs} process(es).")
    L.append("")
    L.append("Strategies (paper, section 4): **A** = energy shaping (`energy_shaping`, paper eqs. 36-37, reactive); "
             "**B** = predictive (`predictive`, finite-horizon optimal control, real-time iteration); `baseline` = "
             "classical speed PI with the clutch held, its output clamped to the motor's limit with anti-windup "
             "(the paper's Strategy A of Experiments 5-6). \"Exchange off\" holds the clutch coupling fixed "
             "(`control.exchange: off`).")
    L.append("")
    warn = untuned_warning(res.provenance or tuning_record(cfg)["provenance"], res.config)
    if warn:
        L += [f"**{warn}**", ""]
    L += _tuning_section(cfg)
    L.append("## What the runs show, claim by claim")
    L.append("")
    L.append("Each verdict is computed from the metrics and the telemetry by the rule stated with it "
             "(`hil/bench/claims/`, `RULES`); nothing is written by hand. A rule that holds by construction "
             "(\"can fail?\" no: a strategy's own constraint, a property of any model with inertia, an input the "
             "scenario fixes) is shown as *by construction* and not counted. Explanations come from the ablation "
             "and counterfactual runs listed under each experiment.")
    L.append("")
    counts = verdict_counts(f for _, f in res.findings)
    tested = counts["reproduced"] + counts["not_reproduced"] + counts["not_decidable"]
    L.append(f"**{counts['reproduced']} of the {tested} claims whose rule can fail are reproduced**, "
             f"{counts['not_reproduced']} not, {counts['not_decidable']} not decidable here; "
             f"{counts['by_construction']} more hold by construction and are not counted.")
    L.append("")
    L.append(findings_summary(res.findings))
    L.append("")
    if res.plot_error:
        L.append(f"(Plots skipped: {res.plot_error}.)")
        L.append("")
    for key, why in res.skipped.items():
        L.append(f"({experiment(key).heading} not run: {why}.)")
        L.append("")
    keys = [x.exp.key for x in res.experiments]
    for er in res.experiments:
        e = er.exp
        L.append(f"## {e.heading}: {e.title} (paper {e.figure})")
        L.append("")
        L.append(f"Scenario `{shown(er.scenario.source) or er.scenario.name}`: {e.focus}.")
        if er.analyses != e.key:
            L.append(f"It analyses the run of {experiment(er.analyses).heading} (same scenario content; run once).")
        L.append("")
        src = res.experiments[keys.index(er.analyses)].scenario if er.analyses in keys else er.scenario
        if src.compare:
            L.append("Compared: " + "; ".join(f"**{v.label}** = {_variant_text(v, cfg)}" for v in src.compare
                                              if not v.ablation) + ".")
            abl = [v for v in src.compare if v.ablation]
            if abl:
                L.append("Ablations and counterfactuals (in the claims' rules and explanations, not in the plots): "
                         + "; ".join(f"**{v.label}** = {_variant_text(v, cfg)}" for v in abl) + ".")
        else:
            L.append("Open loop: the scenario's motor torque and clutch coupling drive the model directly. It has "
                     "no speed reference (w_ref is 0), so the tracking metrics (" + ", ".join(
                         f"`{m}`" for m in OPEN_LOOP_UNDEFINED if not m.endswith("_true"))
                     + ") are not defined for it (null, shown as -).")
        L.append("")
        main = _main_labels(er)
        if er.analyses == e.key or e.key == "exp1":
            L.append(metrics_table({lab: er.runs[lab].metrics for lab in main}, TABLE_METRICS, BEST))
            extra = [lab for lab in er.runs if lab not in main]
            if extra:
                L.append("")
                L.append("Ablations and counterfactuals:")
                L.append("")
                L.append(metrics_table({lab: er.runs[lab].metrics for lab in extra}, ABLATION_METRICS, BEST))
        else:
            L.append(metrics_table({lab: er.runs[lab].metrics for lab in main},
                                   _FOCUS_METRICS.get(e.key, CONTRACT_METRICS), BEST))
            L.append("")
            L.append(f"(Selected rows; the full table is under {experiment(er.analyses).heading}.)")
        L.append("")
        cb = _cost_benefit(er)
        if cb and (er.analyses == e.key):
            L.append(cb)
            L.append("")
        if er.bounds:
            from hil.bench.bounds import bound_lines

            L += bound_lines(src.compare, er.runs, cfg, er.bounds, er.bound_band)
        elif er.bound_note:
            L += [er.bound_note, ""]
        if er.findings:
            L.append(render_findings(er.findings))
            L.append("")
        for path, caption in er.plots:
            L.append(f"{caption}:")
            L.append("")
            L.append(image(path, caption, out))
            L.append("")
    L += _studies_section(res, cfg)
    from hil.bench.feedback import feedback_section

    L += feedback_section(res.studies, cfg)
    for sw in res.sweeps:
        L += _sweep_section(res, sw, cfg)
    L.append("## Notes")
    L.append("")
    L.append("- Metrics: `hil/analysis/metrics.py` (the contract's and the extras: "
             "`saturation_fraction`, flywheel energies, `peak_slip`, `energy_losses`, `energy_per_travel`, the "
             "coupling range asked for). `violation_indicator` is the fraction of time the *demanded* torque "
             "exceeds torque_max (0 by construction for every strategy here: each bounds its demand); "
             "`saturation_fraction` is the fraction of time the *delivered* torque is at the motor's limit "
             "min(torque_max, power_max/|w_m|). `settling_time`: the band is max(0.5 % of max |w_ref|, 0.05 rad/s).")
    L.append("- Energy: `energy_motor` is the motor's input (J), `energy_clutch_heat` the clutch's heat, "
             "`energy_per_travel` the motor energy per radian the output turned (J/rad); each experiment's cost "
             "beside benefit line sets them against the tracking.")
    L.append("- The paper's reference signals, load profiles and parameter values were lost in its text extraction: "
             "the experiment scenarios (`configs/scenarios/exp*.yaml`, commented) and the drive (`--config`) are "
             "this project's choices, so every verdict above holds for them, not for the paper's own numbers.")
    if res.backend == "can":
        L.append("- CAN backend: the contract's speeds are the controller's measurements (encoder-quantised); the "
                 "verdicts on tracking use the plant's true output speed (`rms_error_true`, `max_abs_error_true`, "
                 "`settling_time_true`).")
    L.append("- Telemetry columns per run: `hil experiments --telemetry` writes them as CSV under `runs/`.")
    L.append("")
    return "\n".join(L)


ABLATION_METRICS = ("rms_error", "max_abs_error", "peak_tau_m", "peak_motor_power", "energy_motor",
                    "energy_clutch_heat", "rms_flywheel_power")


def _tuning_section(cfg: Config) -> list[str]:
    t = tuning_record(cfg)
    b, e, p = t["baseline"], t["energy_shaping"], t["predictive"]
    bad = [s for s, v in t["provenance"].items() if not v["tuned"]]
    how = ("one procedure (`hil tune`, docs/tuning.md): the same optimiser with the same budget of closed-loop "
           "evaluations on the same training scenarios (`configs/scenarios/train-*.yaml`, disjoint from the "
           "experiments), minimising the same cost, and written into the config's `control:` section")
    if not bad:
        head = (f"Every strategy's free gains were chosen for this pair by {how}; each carries the procedure's "
                "provenance mark (`control.tuned`, checked against the pair and the gains). ")
    else:
        ok = [s for s in t["provenance"] if s not in bad]
        head = (f"The fair comparison needs every strategy's free gains chosen for this pair by {how}. **Not so "
                f"here**: the gains of {', '.join(bad)} carry no valid provenance mark for this pair"
                + (f" (tuned: {', '.join(ok)})" if ok else "") + ", so a gap between the strategies may be "
                "tuning, not strategy (`tuning.provenance` in metrics.json). ")
    return ["## Tuning", "",
            head + "The gains of this run: "
            f"baseline kp {fmt(b['kp'])} N m s/rad, ki {fmt(b['ki'])} N m/rad (bandwidth {fmt(b['bandwidth'])} rad/s); "
            f"energy shaping k_w {fmt(e['k_w'])}, c0 {fmt(e['c0'])}, k1 {fmt(e['k1'])}, k2 {fmt(e['k2'])}; "
            f"predictive weights torque_rate {fmt(p['torque_rate'])}, clutch_heat {fmt(p['clutch_heat'])}, "
            f"coupling_rate {fmt(p['coupling_rate'])} (tracking {fmt(p['tracking'])}). How much of each gap is "
            "tuning: the baseline's bandwidth study below.", ""]


def _studies_section(res: ExperimentsResult, cfg: Config) -> list[str]:
    if not res.studies:
        return []
    L = ["## Sensitivity: how much of each gap is tuning", ""]
    bw = [r for r in res.studies if r["study"] == "bandwidth"]
    if bw:
        L.append("The baseline PI at multiples of its tuned bandwidth (kp x f, ki x f^2), beside the tuned energy "
                 "shaping (A) and predictive (B) of the same experiment:")
        L.append("")
        scns = list(dict.fromkeys(r["scenario"] for r in bw))
        L.append("| baseline | " + " | ".join(f"{experiment(k).short}: RMS e / max abs e / peak tau_m / motor energy"
                                             for k in scns) + " |")
        L.append("|---|" + "---:|" * len(scns))
        for setting in dict.fromkeys(r["setting"] for r in bw):
            cells = []
            for k in scns:
                r = next((x for x in bw if x["setting"] == setting and x["scenario"] == k), None)
                m = r["metrics"] if r else {}
                cells.append(" / ".join(fmt(m.get(n)) for n in ("rms_error", "max_abs_error", "peak_tau_m",
                                                               "energy_motor")))
            L.append(f"| {setting} | " + " | ".join(cells) + " |")
        for lab_of in (("energy_shaping", True), ("predictive", True)):
            cells = []
            for k in scns:
                er = next((x for x in res.experiments if x.exp.key == k), None)
                lab = None
                if er is not None:
                    lab = next((v.label for v in er.scenario.compare if v.strategy == lab_of[0] and not v.ablation
                                and v.exchange in (None, True) and not v.drive), None)
                m = er.runs[lab].metrics if lab else {}
                cells.append(" / ".join(fmt(m.get(n)) for n in ("rms_error", "max_abs_error", "peak_tau_m",
                                                               "energy_motor")))
            L.append(f"| tuned {lab_of[0]} | " + " | ".join(cells) + " |")
        L.append("")
    cp = [r for r in res.studies if r["study"] == "coupling"]
    if cp:
        L.append("Energy shaping's adaptive clutch law (c = c0 + k1 |e| + k2 |de/dt|, clamped to the coupling range): "
                 "the tuned gains against settings that move the coupling over the whole range:")
        L.append("")
        L.append("| setting | scenario | coupling asked for | RMS e | max abs e | clutch heat | motor energy |")
        L.append("|---|---|---|---:|---:|---:|---:|")
        for r in cp:
            m = r["metrics"]
            L.append(f"| {r['setting']} | {experiment(r['scenario']).short} | {fmt(m['coupling_cmd_min'])}.."
                     f"{fmt(m['coupling_cmd_max'])} N m s/rad | {fmt(m['rms_error'])} | {fmt(m['max_abs_error'])} | "
                     f"{fmt(m['energy_clutch_heat'])} J | {fmt(m['energy_motor'])} J |")
        L.append("")
    return L


_FOCUS_METRICS = {
    "exp2": ("rms_error", "max_abs_error", "settling_time", "energy_motor", "energy_clutch_heat", "energy_per_travel"),
    "exp3": ("rms_flywheel_power", "peak_flywheel_power", "energy_flywheel_released", "energy_flywheel_stored",
             "peak_slip", "energy_motor", "energy_clutch_heat", "energy_per_travel"),
    "exp4": ("peak_load_power", "peak_motor_power", "peak_flywheel_power", "energy_motor", "energy_regenerated",
             "energy_load", "energy_clutch_heat", "energy_balance_error", "power_balance_error"),
}


def _solver_sentence(solvers: Sequence[dict]) -> str:
    """How the sweep ran the predictive solver (hil.bench.robustness.warm_up's record)."""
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


def _sweep_section(res: ExperimentsResult, sw, cfg: Config) -> list[str]:
    if sw.mismatch:
        L = ["## Robustness sweep: model mismatch (the default view)", "",
             "The controllers keep the nominal config (their model, gains, clutch map inverse, coil model) while "
             "the plant is perturbed: the paper's \"moderate modelling uncertainties\". The claims are scored on "
             "this view.", ""]
    else:
        L = ["## Robustness sweep: matched parameters (the second view)", "",
             "The perturbed config is handed to the controllers too: parameter dispersion with a perfect model.", ""]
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
    if res.sweep_findings and sw.mismatch:
        L.append(render_findings(res.sweep_findings))
        L.append("")
    return L


def summary_text(res: ExperimentsResult) -> str:
    """The terminal summary: per experiment that ran, the key metrics side by side; the verdict counts."""
    names = ("rms_error", "max_abs_error", "peak_tau_m", "peak_motor_power", "saturation_fraction", "energy_motor",
             "energy_clutch_heat")
    lines = []
    for er in res.experiments:
        if er.analyses != er.exp.key:
            continue
        labels = _main_labels(er)
        w = max(len(n) for n in names)
        cw = max(12, *(len(lab) for lab in labels))
        lines.append(f"{er.exp.heading}: {er.exp.title} ({er.scenario.name})")
        lines.append(f"  {'':<{w}}  " + "  ".join(f"{lab:>{cw}}" for lab in labels))
        for n in names:
            lines.append(f"  {n:<{w}}  " + "  ".join(f"{fmt(er.runs[lab].metrics.get(n)):>{cw}}" for lab in labels))
    for sw in res.sweeps:
        view = "model mismatch" if sw.mismatch else "matched"
        lines.append(f"Robustness sweep ({view}): {len(sw.points)} grid points; worst case per configuration:")
        for lab in sw.labels:
            wc = sw.worst[lab]
            lines.append(f"  {lab}: max_abs_error {fmt(wc['max_abs_error']['value'])} "
                         f"({describe_point(wc['max_abs_error']['point'])}), peak_tau_m {fmt(wc['peak_tau_m']['value'])}, "
                         f"energy_motor {fmt(wc['energy_motor']['value'])}")
    pulse = next((er for er in res.experiments if er.exp.key == "pulses"), None)
    if pulse is not None and pulse.findings:
        held = sum(1 for f in pulse.findings if f.verdict is True)
        lines.append(f"Load pulses (the central promise): {held} of {len(pulse.findings)} of its claims hold "
                     "(see the report)")
    c = verdict_counts(f for _, f in res.findings)
    tested = c["reproduced"] + c["not_reproduced"] + c["not_decidable"]
    lines.append(f"Claims of the paper: {c['reproduced']} of {tested} reproduced (rules that can fail), "
                 f"{c['not_reproduced']} not reproduced, {c['not_decidable']} not decidable; {c['by_construction']} "
                 "hold by construction and are not counted (see the report)")
    warn = untuned_warning(res.provenance, res.config)
    if warn:
        lines.append(warn)
    return "\n".join(lines)
