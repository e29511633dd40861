"""The paper's claims, per experiment and for the robustness sweep, checked from the metrics and the
telemetry. Each check states its rule, so a verdict is never written by hand. Rules and their thresholds
(``RULES``):

* "B better than A" in a metric: B < (1 - 5 %) A.
* "significantly lower" (moving RMS): the mean ratio B/A <= 0.5.
* "practically coincides": relative difference <= 25 %.
* "much closer" (ablation): B full's RMS error <= 0.8 x the better of the other two.
* power balance: the paper's <= 5 %.
* bounded error (sweep): max |e| within 10 % of the reference's largest magnitude.

    findings = CLAIMS["exp1"](Ctx(experiment("exp1"), cfg, scenario.compare, runs))   # list[Finding]
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from hil.analysis.metrics import moving_rms
from hil.analysis.report import Finding, fmt
from hil.bench.catalog import RMS_WINDOW, SWEEP_EXPERIMENT, Experiment, experiment
from hil.bench.runner import BenchRun
from hil.config import Config
from hil.scenario import Variant

RULES = {"better": 0.05, "significant": 0.5, "coincide": 0.25, "much": 0.8, "power_balance": 0.05,
         "bounded_error": 0.1}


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
