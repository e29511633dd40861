"""The paper's six experiments and its robustness sweep, run and reported (``hil experiments``).

    from hil.bench.experiments import run_experiments
    res = run_experiments(out="runs/experiments")            # embedded default config, all experiments
    res = run_experiments("configs/mr-servo.yaml", out=..., quick=True, jobs=2)
    res.report_path, res.metrics_path, res.findings

Each experiment is a scenario file in configs/scenarios (exp1.yaml .. exp6.yaml) whose ``compare:``
list names the configurations it compares. Experiments 2-4 analyse the run of experiment 1: their files
repeat exp1.yaml's run (reference, load, duration, initial state, compare list), and a run whose
content equals one already made is not run again (the report says which run each experiment analyses).

The claims of the paper are checked from the metrics and the telemetry (``CLAIMS`` below); each check
states its rule, so a verdict is never written by hand. Rules and their thresholds (``RULES``):

* "B better than A" in a metric: B < (1 - 5 %) A.
* "significantly lower" (moving RMS): the mean ratio B/A <= 0.5.
* "practically coincides": relative difference <= 25 %.
* "much closer" (ablation): B full's RMS error <= 0.8 x the better of the other two.
* power balance: the paper's <= 5 %.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from hil.analysis.metrics import CONTRACT_METRICS, moving_rms
from hil.analysis.report import (Finding, findings_summary, fmt, image, metrics_table, render_findings,
                                 TABLE_METRICS)
from hil.bench.runner import BenchRun, run
from hil.config import Config, load_config
from hil.errors import HilError
from hil.scenario import Scenario, Variant, load_scenario
from hil.shipped import DEFAULT_CONFIG, shipped, shipped_dir, shown

QUICK_SCALE = 0.5  # --quick: each experiment (and the sweep's scenario) cut to half its duration
RMS_WINDOW = 1.0  # s, the moving-RMS window T of experiment 2

RULES = {"better": 0.05, "significant": 0.5, "coincide": 0.25, "much": 0.8, "power_balance": 0.05,
         "bounded_error": 0.1}

# best value of a row in the tables (bold)
BEST = {"rms_error": "min", "max_abs_error": "min", "settling_time": "min", "peak_tau_cmd": "min",
        "peak_tau_m": "min", "peak_motor_power": "min", "violation_indicator": "min", "energy_motor": "min",
        "energy_clutch_heat": "min", "saturation_fraction": "min"}


def default_config_path() -> str:
    """The embedded default: the shipped paper-like drive (configs/paper-viscous.yaml, package data)."""
    return str(shipped("config", DEFAULT_CONFIG))


def default_scenario_dir() -> str:
    """The shipped scenarios (configs/scenarios/, package data): exp1.yaml .. exp6.yaml among them."""
    return str(shipped_dir("scenario"))


# --- experiments --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Experiment:
    key: str
    number: int
    title: str
    figure: str
    file: str
    plots: tuple[str, ...]
    focus: str


EXPERIMENTS: tuple[Experiment, ...] = (
    Experiment("exp1", 1, "Quasi-periodic reference tracking", "Figure 12", "exp1.yaml",
               ("speeds", "clutch_load"),
               "tracking of a slowly amplitude- and frequency-modulated speed reference under smooth load "
               "variation and a low-frequency random disturbance"),
    Experiment("exp2", 2, "Moving RMS of the tracking error", "Figure 13", "exp2.yaml", ("moving_rms",),
               f"the moving RMS of e = w_ref - w_o over a trailing window of T = {RMS_WINDOW:g} s"),
    Experiment("exp3", 3, "Energy-exchange power", "Figure 14", "exp3.yaml", ("flywheel_power",),
               "the energy-exchange power P_fw = -d/dt(J_f w_f^2 / 2): how the strategies use the flywheel"),
    Experiment("exp4", 4, "Power decomposition", "Figures 15 and 5", "exp4.yaml",
               ("power_decomposition", "power_balance"),
               "the power flows P_load, P_fw, P_motor, and the power balance dE/dt against the power terms"),
    Experiment("exp5", 5, "Ablation: energy exchange on and off", "Figure 16", "exp5.yaml", ("speeds",),
               "baseline, predictive with the exchange disabled (coupling held) and predictive in full on "
               "one reference with smooth regime changes"),
    Experiment("exp6", 6, "Limit regime: sharply increasing load", "Figure 17", "exp6.yaml",
               ("motor_torque", "speeds", "clutch_load"),
               "a load peak beyond the motor's torque_max: motor torque against its limits, the "
               "constraint-violation indicator"),
)
SWEEP_EXPERIMENT = "exp6"  # the sweep re-runs this experiment's configurations on the grid


def experiment(key: str) -> Experiment:
    for e in EXPERIMENTS:
        if e.key == key:
            return e
    raise HilError(f"experiment {key!r}: must be one of {', '.join(e.key for e in EXPERIMENTS)}")


# --- roles of the compared configurations ---------------------------------------------------------------
@dataclass
class Ctx:
    """What a claim check sees: the experiment's runs by label, its variants with the exchange resolved,
    the config."""

    exp: Experiment
    cfg: Config
    variants: tuple[Variant, ...]
    runs: dict[str, BenchRun]

    def exchange(self, v: Variant) -> bool:
        return self.cfg.control.exchange if v.exchange is None else v.exchange

    def find(self, strategy: str, exchange: bool | None = None) -> str | None:
        for v in self.variants:
            if v.strategy == strategy and (exchange is None or self.exchange(v) == exchange):
                return v.label
        return None

    def m(self, label: str, name: str) -> float:
        """A metric of a run; the tracking errors from the plant's true speed when the run has it (CAN
        backend: the measured speed carries the encoder quantisation)."""
        return _metric(self.runs[label].metrics, name)

    def tel(self, label: str) -> dict[str, np.ndarray]:
        return self.runs[label].telemetry


TRUE_OF = {"rms_error": "rms_error_true", "max_abs_error": "max_abs_error_true"}


def _metric(metrics: Mapping[str, Any], name: str) -> float:
    v = metrics.get(TRUE_OF.get(name, ""))
    if v is None:
        v = metrics.get(name)
    return math.nan if v is None else float(v)


def _missing(claim: str, what: str, source: str) -> Finding:
    return Finding(claim, f"the compare list has no {what}", None, source=source)


def _less(a: float, b: float, margin: float = RULES["better"]) -> bool:
    return a < (1.0 - margin) * b


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.2f}" if b else "inf"


def _smooth(x: np.ndarray, t: np.ndarray, window: float) -> np.ndarray:
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    n = max(1, int(round(window / dt)))
    if n <= 1 or len(x) < n:
        return np.asarray(x, dtype=float)
    xp = np.pad(np.asarray(x, dtype=float), (n // 2, n - 1 - n // 2), mode="edge")  # no dip at the ends
    return np.convolve(xp, np.ones(n) / n, mode="valid")


def load_changes(t: np.ndarray, T_L: np.ndarray, min_rate: float = 0.2) -> list[tuple[float, float]]:
    """Intervals where the (0.25 s smoothed) load changes fast: |dT_L/dt| above half its maximum and above
    min_rate N m/s."""
    if len(t) < 3:
        return []
    s = _smooth(T_L, t, 0.25)
    d = np.abs(np.gradient(s, t))
    thr = max(0.5 * float(np.max(d)), min_rate)
    on = d > thr
    out, k = [], 0
    while k < len(on):
        if on[k]:
            j = k
            while j + 1 < len(on) and on[j + 1]:
                j += 1
            out.append((float(t[k]), float(t[j])))
            k = j + 1
        else:
            k += 1
    return out


def roughness(t: np.ndarray, x: np.ndarray, window: float = 0.05) -> float:
    """RMS of the time derivative of x smoothed over `window` s (W/s for a power)."""
    if len(t) < 3:
        return 0.0
    return float(np.sqrt(np.mean(np.gradient(_smooth(x, t, window), t) ** 2)))


def lead_lag(t: np.ndarray, x: np.ndarray, y: np.ndarray, max_lag: float = 0.5) -> tuple[float, float]:
    """(lag, r): the shift tau (s) in [-max_lag, max_lag] maximising |corr(x(t), y(t + tau))| and that
    correlation. tau < 0: y moves before x (y leads)."""
    dt = float(np.median(np.diff(t)))
    x = np.asarray(x, float) - np.mean(x)
    y = np.asarray(y, float) - np.mean(y)
    n = len(x)
    L = min(int(max_lag / dt), n // 4)
    best = (0.0, 0.0)
    for k in range(-L, L + 1, max(1, L // 100)):
        if k >= 0:
            a, b = x[: n - k], y[k:]
        else:
            a, b = x[-k:], y[: n + k]
        den = float(np.sqrt(np.sum(a * a) * np.sum(b * b)))
        r = float(np.sum(a * b) / den) if den > 0 else 0.0
        if abs(r) > abs(best[1]):
            best = (k * dt, r)
    return best


# --- the claims of the paper, per experiment -----------------------------------------------------------------
def claims_exp1(c: Ctx) -> list[Finding]:
    src = "paper, Experiment 1 (Fig. 12)"
    A, B = c.find("energy_shaping"), c.find("predictive", True)
    claim = "predictive control (B) tracks the quasi-periodic reference more accurately than energy shaping (A)"
    if not (A and B):
        return [_missing(claim, "energy_shaping and predictive (exchange on) entries", src)]
    ra, rb = c.m(A, "rms_error"), c.m(B, "rms_error")
    ma, mb = c.m(A, "max_abs_error"), c.m(B, "max_abs_error")
    ok = _less(rb, ra) and _less(mb, ma)
    return [Finding(claim, f"RMS error A {fmt(ra)} vs B {fmt(rb)} rad/s (B/A {_ratio(rb, ra)}), max |e| A "
                           f"{fmt(ma)} vs B {fmt(mb)} rad/s", ok, source=src)]


def claims_exp2(c: Ctx) -> list[Finding]:
    src = "paper, Experiment 2 (Fig. 13)"
    A, B = c.find("energy_shaping"), c.find("predictive", True)
    claim1 = "the moving RMS error of B stays significantly lower than A's"
    claim2 = "A's moving RMS error rises after the changes of the load regime"
    if not (A and B):
        return [_missing(claim1, "energy_shaping and predictive (exchange on) entries", src)]
    out = []
    ta, tb = c.tel(A), c.tel(B)
    t = np.asarray(ta["t"])
    ra = moving_rms(t, ta["w_ref"] - ta.get("w_o_true", ta["w_o"]), RMS_WINDOW)
    rb = moving_rms(np.asarray(tb["t"]), tb["w_ref"] - tb.get("w_o_true", tb["w_o"]), RMS_WINDOW)
    n = min(len(ra), len(rb))
    below = float(np.mean(rb[:n] < ra[:n]))
    ratio = float(np.mean(rb[:n]) / np.mean(ra[:n])) if np.mean(ra[:n]) > 0 else math.inf
    out.append(Finding(claim1, f"B's moving RMS ({RMS_WINDOW:g} s) is below A's {100 * below:.0f} % of the time, "
                               f"mean ratio B/A {ratio:.2f} (rule: <= {RULES['significant']:g})",
                       ratio <= RULES["significant"] and below >= 0.9, source=src))
    changes = load_changes(t, np.asarray(ta["T_L"]))
    rises = []
    for t0, t1 in changes:
        before = (t >= t0 - RMS_WINDOW) & (t < t0)
        after = (t > t1) & (t <= t1 + RMS_WINDOW)
        if before.any() and after.any():
            rises.append((t0, float(np.mean(ra[after])), float(np.mean(ra[before]))))
    if not rises:
        out.append(Finding(claim2, "no load regime change within the run (shortened?)", None, source=src))
    else:
        up = [r for r in rises if r[1] > 1.1 * r[2]]
        text = "; ".join(f"at {r[0]:.1f} s {fmt(r[2])} -> {fmt(r[1])} rad/s" for r in rises)
        out.append(Finding(claim2, f"A's mean moving RMS in the {RMS_WINDOW:g} s before -> after each load change: "
                                   f"{text}", len(up) > len(rises) / 2, source=src,
                           why="" if len(up) > len(rises) / 2 else
                           "Energy shaping's load observer (a disturbance observer) removes a slowly changing "
                           "load before it shows in the error; what moves its error here is the reference's "
                           "amplitude and frequency, not the load."))
    return out


def claims_exp3(c: Ctx) -> list[Finding]:
    src = "paper, Experiment 3 (Fig. 14)"
    A, B = c.find("energy_shaping"), c.find("predictive", True)
    claim1 = "B uses the flywheel more actively: larger energy-exchange power P_fw than A"
    claim2 = "B's energy-exchange power changes ahead of the load changes (anticipatory)"
    if not (A and B):
        return [_missing(claim1, "energy_shaping and predictive (exchange on) entries", src)]
    pa, pb = c.m(A, "rms_flywheel_power"), c.m(B, "rms_flywheel_power")
    ea = c.m(A, "energy_flywheel_released") + c.m(A, "energy_flywheel_stored")
    eb = c.m(B, "energy_flywheel_released") + c.m(B, "energy_flywheel_stored")
    out = [Finding(claim1, f"RMS of P_fw A {fmt(pa)} W vs B {fmt(pb)} W (B/A {_ratio(pb, pa)}); energy through the "
                           f"flywheel A {fmt(ea)} J vs B {fmt(eb)} J", _less(pa, pb), source=src,
                   why="" if _less(pa, pb) else
                   "With the viscous clutch the flywheel follows the output's speed closely whatever the "
                   "coupling, so P_fw is set mostly by the reference's accelerations, which both strategies "
                   "track; the strategies differ little in it.")]
    tb = c.tel(B)
    t = np.asarray(tb["t"])
    if not load_changes(t, np.asarray(tb["T_L"])):
        out.append(Finding(claim2, "no load regime change within the run", None, source=src))
        return out
    dTL = np.gradient(_smooth(np.asarray(tb["T_L"]), t, 0.25), t)
    lag, r = lead_lag(t, dTL, _smooth(np.asarray(tb["P_fw"]), t, 0.25))
    if abs(r) < 0.3:
        out.append(Finding(claim2, f"P_fw barely correlates with the load's rate of change (best |r| = {abs(r):.2f} "
                                   f"at a shift of {lag:+.2f} s)", None, source=src,
                           why="P_fw follows the reference's accelerations; the strategies do not know the load "
                               "ahead (the predictive strategy previews the reference only; its load estimate "
                               "comes from a disturbance observer on past measurements)."))
    else:
        out.append(Finding(claim2, f"best correlation of P_fw with dT_L/dt r = {r:+.2f} at a shift of {lag:+.2f} s "
                                   "(negative: P_fw leads)", lag < -0.02, source=src,
                           why="" if lag < -0.02 else "No strategy here knows the load ahead: the predictive strategy "
                                                      "previews the reference only."))
    return out


def claims_exp4(c: Ctx) -> list[Finding]:
    src = "paper, Experiment 4 (Fig. 15)"
    A, B = c.find("energy_shaping"), c.find("predictive", True)
    out = []
    claim1 = "the motor power is smoother than the load power (the exchange loop takes the load's changes)"
    claim2 = "the exchange reduces the peak motor power (B below A)"
    if not (A and B):
        return [_missing(claim1, "energy_shaping and predictive (exchange on) entries", src)]
    tb = c.tel(B)
    t = np.asarray(tb["t"])
    rm, rl = roughness(t, tb["P_motor"]), roughness(t, tb["P_load"])
    out.append(Finding(claim1, f"B: RMS rate of change (50 ms smoothing) of P_motor {fmt(rm)} W/s vs P_load "
                               f"{fmt(rl)} W/s", rm < rl, source=src,
                       why="" if rm < rl else
                       "The motor supplies the reference's acceleration power besides the load, and the flywheel, "
                       "coupled to the output, needs its share of that power too: P_motor carries the "
                       "reference's changes, which P_load does not."))
    pa, pb = c.m(A, "peak_motor_power"), c.m(B, "peak_motor_power")
    out.append(Finding(claim2, f"peak motor power A {fmt(pa)} W vs B {fmt(pb)} W", _less(pb, pa), source=src))
    worst = max(c.m(lab, "power_balance_error") for lab in c.runs)
    out.append(Finding("power balance: dE/dt agrees with the power terms within about 5 % (paper, Fig. 5)",
                       f"largest power_balance_error over the runs {fmt(worst)} (energy_balance_error "
                       f"{fmt(max(c.m(lab, 'energy_balance_error') for lab in c.runs))})",
                       worst <= RULES["power_balance"] if math.isfinite(worst) else None,
                       source="paper, Section 4 (Fig. 5)",
                       why="The integrator books the power terms at its own RK4 stages, so the balance closes to "
                           "rounding; the paper's 5 % is the error of a sample-wise derivative."
                       if math.isfinite(worst) and worst < 1e-3 else
                       "" if math.isfinite(worst) else
                       "The check needs the integrated power terms (W_* columns) of the simulator; a service (CAN) "
                       "run's telemetry has measured speeds only."))
    return out


def claims_exp5(c: Ctx) -> list[Finding]:
    src = "paper, Experiment 5 (Fig. 16)"
    A, Boff, B = c.find("baseline"), c.find("predictive", False), c.find("predictive", True)
    claim1 = "B with the energy exchange disabled practically coincides with the baseline A"
    claim2 = "B in full follows the reference much more closely than A and B without exchange"
    claim3 = "the improvement is due to the energy exchange, not to the algorithm"
    if not (A and Boff and B):
        return [_missing(claim1, "baseline, predictive exchange off and predictive exchange on entries", src)]
    ra, ro, rb = c.m(A, "rms_error"), c.m(Boff, "rms_error"), c.m(B, "rms_error")
    rel = abs(ro - ra) / ra if ra else math.inf
    out = [Finding(claim1, f"RMS error A {fmt(ra)}, B off {fmt(ro)} rad/s (relative difference {100 * rel:.0f} %, "
                           f"rule <= {100 * RULES['coincide']:.0f} %)", rel <= RULES["coincide"], source=src,
                   why="" if rel <= RULES["coincide"] else
                   "The predictive strategy with the coupling held still previews the reference and plans the "
                   "motor torque over its horizon; on this drive that alone removes most of the baseline's "
                   "tracking error.")]
    ok2 = rb <= RULES["much"] * min(ra, ro)
    out.append(Finding(claim2, f"RMS error B full {fmt(rb)} vs A {fmt(ra)}, B off {fmt(ro)} rad/s (rule: <= "
                               f"{RULES['much']:g} x the better of the two)", ok2, source=src))
    share = (ro - rb) / (ra - rb) if ra != rb else math.nan
    out.append(Finding(claim3, f"share of the improvement from A to B full that the exchange brings "
                               f"(B off - B full) / (A - B full) = {fmt(share)}",
                       (share > 0.5) if math.isfinite(share) else None, source=src,
                       why="" if math.isfinite(share) and share > 0.5 else
                       "Here the algorithm (preview and planning) brings most of it; with a held coupling the "
                       "flywheel still follows the output through the clutch, as in a classical drive."))
    return out


def claims_exp6(c: Ctx) -> list[Finding]:
    src = "paper, Experiment 6 (Fig. 17)"
    A, Boff, B = c.find("baseline"), c.find("predictive", False), c.find("predictive", True)
    if not (A and Boff and B):
        return [_missing("the three configurations of the limit regime", "baseline, predictive exchange off and "
                         "predictive exchange on entries", src)]
    tmax = c.cfg.motor.torque_max
    peak_load = max(float(np.max(np.abs(c.tel(lab)["T_L"]))) for lab in (A, Boff, B))
    va, vo, vb = (c.m(lab, "violation_indicator") for lab in (A, Boff, B))
    out = []
    if peak_load <= tmax:
        out.append(Finding("the load exceeds the motor's torque limit (the regime is a limit regime)",
                           f"peak load {fmt(peak_load)} N m <= torque_max {fmt(tmax)} N m (shortened run?)", None,
                           source=src))
    out.append(Finding("baseline A demands more than the allowable motor torque (violation indicator > 0)",
                       f"violation indicator A {fmt(va)}, peak demand {fmt(c.m(A, 'peak_tau_cmd'))} N m vs "
                       f"torque_max {fmt(tmax)} N m", va > 0, source=src))
    bounded = "the predictive strategy bounds its own demand (|tau| <= min(torque_max, power_max/|w_m|) is a " \
              "constraint of its QP), so its indicator is 0 by construction, with or without the exchange"
    out.append(Finding("B with the exchange disabled exceeds the limit as well (violation indicator > 0)",
                       f"violation indicator B off {fmt(vo)}; its delivered torque is at the limit "
                       f"{100 * c.m(Boff, 'saturation_fraction'):.0f} % of the time and it loses up to "
                       f"{fmt(c.m(Boff, 'max_abs_error'))} rad/s", vo > 0, source=src,
                       why="" if vo > 0 else f"Not in the indicator: {bounded}; the limit shows up as saturation "
                                             "and speed loss instead."))
    out.append(Finding("B in full stays within the allowable motor torque over the whole run",
                       f"violation indicator B full {fmt(vb)}, peak delivered {fmt(c.m(B, 'peak_tau_m'))} N m",
                       vb == 0, source=src, why=f"True by construction: {bounded}." if vb == 0 else ""))
    pa, po, pb = (c.m(lab, "peak_tau_m") for lab in (A, Boff, B))
    ok = _less(pb, pa, 0.01) and _less(pb, po, 0.01)
    out.append(Finding("B in full reduces the peak (delivered) motor torque relative to A and B off",
                       f"peak tau_m A {fmt(pa)}, B off {fmt(po)}, B full {fmt(pb)} N m", ok, source=src,
                       why="" if ok else "Every configuration drives the motor to its limit during the load peak: "
                                         "the exchange changes what that torque achieves, not its peak."))
    ea, eo, eb = (c.m(lab, "max_abs_error") for lab in (A, Boff, B))
    ok = eb <= 0.25 * eo and eb <= 0.25 * ea
    out.append(Finding("feasibility under the torque limit is enabled by the energy exchange (the speed is held "
                       "only with the exchange on)",
                       f"max |e| A {fmt(ea)}, B off {fmt(eo)}, B full {fmt(eb)} rad/s (rule: B full <= 0.25 x the "
                       f"others)", ok, source=src,
                       why="Mechanism: with the clutch free to slip, the flywheel gives up angular momentum to the "
                           "output while the motor speeds up within its torque limit (up to its power limit: "
                           f"delivered at the limit {100 * c.m(B, 'saturation_fraction'):.0f} % of the time)." if ok
                       else ""))
    return out


CLAIMS: dict[str, Callable[[Ctx], list[Finding]]] = {
    "exp1": claims_exp1, "exp2": claims_exp2, "exp3": claims_exp3, "exp4": claims_exp4, "exp5": claims_exp5,
    "exp6": claims_exp6,
}


def claims_sweep(sw, cfg: Config, variants: Sequence[Variant], w_ref_scale: float) -> list[Finding]:
    src = "paper, robustness"
    ctx = Ctx(experiment(SWEEP_EXPERIMENT), cfg, tuple(variants), {})
    A, B = ctx.find("baseline"), ctx.find("predictive", True)
    out = []
    if not B:
        return [_missing("robustness of the full strategy", "predictive (exchange on) entry", src)]
    wv = sw.worst[B]["violation_indicator"]
    out.append(Finding("B in full preserves actuator feasibility over the grid (worst violation indicator 0)",
                       f"worst violation indicator of B full {fmt(wv['value'])}", wv["value"] == 0, source=src,
                       why="By construction: the predictive strategy's demand is bounded by its constraints."
                       if wv["value"] == 0 else ""))
    if A:
        n = len(sw.points)
        lower = sum(1 for k in range(n) if _less(sw.metrics[B][k]["peak_tau_m"], sw.metrics[A][k]["peak_tau_m"], 0.01))
        out.append(Finding("B in full keeps a lower peak motor torque than the baseline across the grid",
                           f"lower at {lower} of {n} grid points (worst peak tau_m: B full "
                           f"{fmt(sw.worst[B]['peak_tau_m']['value'])}, A {fmt(sw.worst[A]['peak_tau_m']['value'])} N m)",
                           lower == n, source=src,
                           why="" if lower == n else "Both drive the motor to its limit during the load peak."))
    wkey = "max_abs_error_true" if "max_abs_error_true" in sw.worst[B] else "max_abs_error"
    wc = sw.worst[B][wkey]
    wm, k = wc["value"], wc["index"]
    bound = RULES["bounded_error"] * w_ref_scale
    ok = wm is not None and wm <= bound
    held = sum(1 for row in sw.metrics[B] if _metric(row, "max_abs_error") <= bound)
    why = ""
    if not ok:
        row = sw.metrics[B][k]
        sat, w_pk, st, fin = (row.get(n) for n in ("saturation_fraction", "peak_motor_speed", "settling_time",
                                                    "final_abs_error"))
        p_max = cfg.motor.power_max
        why = f"At that point B full's motor is at its torque or power limit {100 * (sat or 0):.0f} % of the time"
        if w_pk:
            why += (f" and reaches {fmt(w_pk)} rad/s, where power_max leaves {fmt(min(cfg.motor.torque_max, p_max / w_pk))}"
                    " N m")
        if st is None:
            why += f"; it has not recovered by the end of the run (|e| = {fmt(fin)} rad/s at the end)"
            if A:
                sa = sw.metrics[A][k].get("settling_time")
                why += (f", while A at the same point settles at t = {sa:.2f} s" if sa is not None
                        else ", nor has A")
            why += "."
        else:
            why += f"; the error is back within the settling band from t = {st:.2f} s."
    out.append(Finding("B in full keeps the tracking error bounded for every variation (stability preserved)",
                       f"max |e| of B full within {100 * RULES['bounded_error']:.0f} % of the reference "
                       f"({fmt(bound)} rad/s) at {held} of {len(sw.points)} grid points; worst {fmt(wm)} rad/s at "
                       f"{describe_point(wc['point'])}"
                       + (f"; A's worst {fmt(sw.worst[A][wkey]['value'])} rad/s" if A else ""),
                       ok, source=src, why=why))
    sens = sw.sensitivity(B, wkey)
    mech = {k: v for k, v in sens.items() if k != "load_amplitude"}  # the paper's parameter set: J_f, friction, clutch
    if len(mech) >= 2:
        strongest = max(mech, key=lambda k: mech[k])
        out.append(Finding("of the mechanical parameters (J_f, viscous friction, clutch bounds), the strongest "
                           "sensitivity is to the flywheel inertia J_f",
                           "main effect on B full's max |e|: " + ", ".join(f"{k} {fmt(v)}" for k, v in sens.items())
                           + f" rad/s (strongest mechanical: {strongest})", strongest == "flywheel_inertia",
                           source=src))
    return out


def describe_point(p: Mapping[str, float]) -> str:
    parts = [f"{k} {100 * v:+.0f} %" for k, v in p.items() if v != 0]
    return ", ".join(parts) if parts else "the nominal point"


# --- running ----------------------------------------------------------------------------------------------
@dataclass
class ExperimentResult:
    exp: Experiment
    scenario: Scenario
    runs: dict[str, BenchRun]
    analyses: str  # the experiment key whose run this one analyses (its own key when it ran itself)
    findings: list[Finding] = field(default_factory=list)
    plots: list[tuple[str, str]] = field(default_factory=list)


@dataclass
class ExperimentsResult:
    config: str
    backend: str
    quick: bool
    duration_scale: float
    experiments: list[ExperimentResult]
    sweep: Any = None  # SweepResult
    sweep_findings: list[Finding] = field(default_factory=list)
    wall: float = 0.0
    wall_runs: float = 0.0
    wall_sweep: float = 0.0
    jobs: int = 1
    report_path: str = ""
    metrics_path: str = ""
    plot_error: str = ""

    @property
    def findings(self) -> list[tuple[str, Finding]]:
        out = [(f"Exp. {e.exp.number}", f) for e in self.experiments for f in e.findings]
        return out + [("Robustness", f) for f in self.sweep_findings]


@dataclass(frozen=True)
class RunTask:
    cfg: Config
    scn: Scenario
    variant: Variant
    backend: str
    duration_scale: float


def run_task(task: RunTask) -> BenchRun:
    return run(task.cfg, task.scn, task.variant, backend=task.backend, duration_scale=task.duration_scale)


def _same_run(a: Scenario, b: Scenario) -> bool:
    return replace(a, name="", source="") == replace(b, name="", source="")


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower() or "run"


def _warm_up(cfg: Config, tasks: Sequence[RunTask]) -> None:
    """Build (and compile, when the config asks for it and the cache lacks it) each distinct predictive
    solver once here, so parallel workers load it from the cache instead of compiling it side by side."""
    from hil.bench.runner import control_period, variant_config
    from hil.control import make_strategy

    seen = []
    for t in tasks:
        if t.variant.strategy != "predictive":
            continue
        vcfg = variant_config(t.cfg, t.variant)
        dt = control_period(vcfg, t.backend)  # the solver's structure depends on the period it runs at
        key = (vcfg.control, vcfg.inertia, vcfg.friction, vcfg.clutch, dt)
        if key in seen:
            continue
        seen.append(key)
        make_strategy(vcfg, dt, "predictive")


def run_experiments(config: str | None = None, out: str | None = None, *, quick: bool = False,
                    backend: str = "offline", jobs: int | None = None, executor=None,
                    keys: Sequence[str] | None = None, duration_scale: float | None = None, sweep: bool = True,
                    sweep_levels: int | None = None, telemetry: bool = False, progress: bool = True,
                    scenario_dir: str | None = None, plots: bool = True, stream=None) -> ExperimentsResult:
    """Run the experiments (all, or `keys`), the robustness sweep, and write out/report.md,
    out/metrics.json and the plots (out/plots/*.png). See the module docstring."""
    from hil.bench.progress import Progress
    from hil.bench.sweep import default_axes, default_jobs, execute, grid, process_pool
    from hil.bench.sweep import sweep as run_sweep

    t_start = time.perf_counter()
    if backend == "can":  # say what is missing before any run starts (one line)
        from hil.bench.can_backend import _firmware_api, _service_api

        _service_api()
        _firmware_api()
    config = config or default_config_path()
    cfg = load_config(config)
    sdir = scenario_dir or default_scenario_dir()
    scale = duration_scale if duration_scale is not None else (QUICK_SCALE if quick else 1.0)
    exps = [experiment(k) for k in keys] if keys else list(EXPERIMENTS)
    scenarios = {e.key: load_scenario(os.path.join(sdir, e.file)) for e in exps}
    for e in exps:
        if not scenarios[e.key].compare:
            raise HilError(f"{scenarios[e.key].source}: compare: an experiment needs the list of configurations "
                           "it compares")
    # unique runs: an experiment whose scenario repeats an earlier one's run analyses that run
    owner: dict[str, str] = {}
    for e in exps:
        owner[e.key] = next((k for k in owner if owner[k] == k and _same_run(scenarios[k], scenarios[e.key])), e.key)
    tasks = [RunTask(cfg, scenarios[e.key], v, backend, scale) for e in exps if owner[e.key] == e.key
             for v in scenarios[e.key].compare]
    jobs = jobs or default_jobs()
    sweep_scn = None
    points: list = []
    axes = ()
    if sweep:
        sweep_scn = scenarios.get(SWEEP_EXPERIMENT) or load_scenario(os.path.join(sdir, experiment(SWEEP_EXPERIMENT).file))
        axes = default_axes(levels=sweep_levels or (2 if quick else 3))
        points = grid(axes)
    bar = Progress(len(tasks) + len(points) * (len(sweep_scn.compare) if sweep_scn else 0), stream=stream,
                   enabled=progress)
    own_pool = executor is None and jobs > 1
    ex = process_pool(jobs) if own_pool else executor
    try:
        bar.note(f"hil experiments: {len(tasks)} runs of {len(exps)} experiments on {cfg.name} ({backend}, "
                 f"duration x{scale:g})" + (f", then a sweep of {len(points)} grid points" if sweep else "")
                 + f", {jobs if ex is not None else 1} process(es)")
        if ex is not None:
            _warm_up(cfg, tasks)
        # the costliest runs first, so parallel workers finish together
        order = sorted(range(len(tasks)), key=lambda k: -(tasks[k].scn.duration
                                                           * (8 if tasks[k].variant.strategy == "predictive" else 1)))
        done = execute(run_task, [tasks[k] for k in order], ex, 1 if ex is None else jobs,
                       lambda t, r: bar.step(f"{t.scn.name}: {t.variant.label}"))
        results: list[BenchRun] = [None] * len(tasks)  # type: ignore[list-item]
        for k, r in zip(order, done):
            results[k] = r
        wall_runs = time.perf_counter() - t_start
        by_scn: dict[str, dict[str, BenchRun]] = {}
        for t, r in zip(tasks, results):
            by_scn.setdefault(id(t.scn), {})[t.variant.label] = r  # type: ignore[index]
        exp_results = []
        for e in exps:
            src_scn = scenarios[owner[e.key]]
            runs = by_scn[id(src_scn)]  # type: ignore[index]
            ctx = Ctx(e, cfg, src_scn.compare, runs)
            exp_results.append(ExperimentResult(e, scenarios[e.key], runs, owner[e.key], CLAIMS[e.key](ctx)))
        sw = None
        sweep_findings: list[Finding] = []
        t_sweep = time.perf_counter()
        if sweep:
            bar.note(f"robustness sweep: {len(points)} grid points x {len(sweep_scn.compare)} configurations "
                     f"on {sweep_scn.name}")
            sw = run_sweep(cfg, sweep_scn, sweep_scn.compare, points, axes=axes, executor=ex, jobs=1 if ex is None else jobs,
                           progress=lambda t, r: bar.step(f"sweep: {t.variant.label}"), backend=backend,
                           duration_scale=scale)
            w_scale = float(np.max(np.abs(sweep_scn.reference(np.linspace(0, sweep_scn.duration * scale, 200)))))
            sweep_findings = claims_sweep(sw, cfg, sweep_scn.compare, w_scale)
        wall_sweep = time.perf_counter() - t_sweep
    finally:
        if own_pool:
            ex.shutdown(wait=True)
    res = ExperimentsResult(config=config, backend=backend, quick=quick, duration_scale=scale,
                            experiments=exp_results, sweep=sw, sweep_findings=sweep_findings,
                            wall_runs=wall_runs, wall_sweep=wall_sweep if sweep else 0.0,
                            jobs=jobs if ex is not None else 1)
    if out:
        write_outputs(res, cfg, out, plots=plots, telemetry=telemetry)
    res.wall = time.perf_counter() - t_start
    if out:
        _write_metrics_json(res, cfg)  # again, with the total wall time
    return res


# --- output -------------------------------------------------------------------------------------------------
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
    _write_metrics_json(res, cfg)


def _write_metrics_json(res: ExperimentsResult, cfg: Config) -> None:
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
             "(`hil/bench/experiments.py`, `RULES`); nothing is written by hand.")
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
    L.append("- Metrics: `hil/analysis/metrics.py` (the contract) and `hil/analysis/report.py` (the extras: "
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
    from hil.bench.sweep import WORST_METRICS
    from hil.analysis.report import UNITS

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
