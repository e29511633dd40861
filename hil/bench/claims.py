"""The paper's claims, per experiment, per figure and for the robustness sweep, checked from the metrics and
the telemetry. Each check states its rule (``Finding.rule``), the numbers it compared (``Finding.numbers``)
and whether it can fail at all (``Finding.can_fail``): a rule that holds by construction (a strategy's own
constraint, a property of any model with inertia, an input the scenario fixes) is reported as such and not
counted. A verdict is never written by hand, and an explanation (``Finding.why``) comes from a run that was
made (an ablation or a counterfactual in the experiment's compare list), never from an assumption.

Rules and their thresholds (``RULES``):

* "B better than A" in a metric: B < (1 - 5 %) A.
* "significantly lower" (moving RMS): the mean ratio B/A <= 0.5 and B below A 90 % of the time.
* "practically coincides": relative difference <= 25 %.
* "much closer" (ablation): B full's RMS error <= 0.8 x the better of the other two.
* a rise "after the load changes": the moving RMS with the load's changes >= 1.1 x the same run's with the
  load held (the counterfactual), in the window after most changes.
* "ahead of the load" (lead): the cross-correlation lag of the load's share of P_fw (the run minus its
  load-held counterfactual) against dT_L/dt, with a moving-block bootstrap 95 % interval entirely < 0.
* power balance: the paper's <= 5 %.
* bounded error (sweep): max |e| within 10 % of the reference's largest magnitude.

    findings = CLAIMS["exp1"](Ctx(experiment("exp1"), cfg, scenario.compare, runs))   # list[Finding]
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from hil.analysis.metrics import moving_rms, settling_band
from hil.analysis.report import Finding, fmt
from hil.bench.catalog import RMS_WINDOW, SWEEP_EXPERIMENT, Experiment, experiment
from hil.bench.runner import BenchRun
from hil.config import Config
from hil.scenario import Variant

RULES = {"better": 0.05, "significant": 0.5, "coincide": 0.25, "much": 0.8, "power_balance": 0.05,
         "bounded_error": 0.1, "rise": 1.1, "lead_r": 0.3, "bootstrap": 200, "block": 1.0}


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

    def find(self, strategy: str, exchange: bool | None = None, *, preview: bool | None = None,
             load: str = "", drive: str = "") -> str | None:
        """The label of the first variant of that strategy (and exchange), with the given ablation keys
        (default: none, i.e. the main run of that strategy)."""
        for v in self.variants:
            if self.runs and v.label not in self.runs:  # not run (e.g. --only)
                continue
            if (v.strategy == strategy and (exchange is None or self.exchange(v) == exchange)
                    and v.preview is preview and v.load == load and v.drive == drive):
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


def _e(tel: Mapping[str, np.ndarray]) -> np.ndarray:
    return np.asarray(tel["w_ref"], float) - np.asarray(tel.get("w_o_true", tel["w_o"]), float)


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


def _xcorr_best(x: np.ndarray, y: np.ndarray, L: int) -> tuple[int, float]:
    """(k, r): the shift k in [-L, L] samples maximising |corr(x(t), y(t + k))|."""
    x = x - np.mean(x)
    y = y - np.mean(y)
    n = len(x)
    best = (0, 0.0)
    for k in range(-L, L + 1):
        a, b = (x[: n - k], y[k:]) if k >= 0 else (x[-k:], y[: n + k])
        den = float(np.sqrt(np.sum(a * a) * np.sum(b * b)))
        r = float(np.sum(a * b) / den) if den > 0 else 0.0
        if abs(r) > abs(best[1]):
            best = (k, r)
    return best


def lead_lag(t: np.ndarray, x: np.ndarray, y: np.ndarray, max_lag: float = 0.5) -> tuple[float, float]:
    """(lag, r): the shift tau (s) in [-max_lag, max_lag] maximising |corr(x(t), y(t + tau))| and that
    correlation. tau < 0: y moves before x (y leads)."""
    dt = float(np.median(np.diff(t)))
    L = min(int(max_lag / dt), len(x) // 4)
    k, r = _xcorr_best(np.asarray(x, float), np.asarray(y, float), L)
    return k * dt, r


def lead_interval(t: np.ndarray, x: np.ndarray, y: np.ndarray, max_lag: float = 0.5, step: float = 0.01,
                  n_boot: int = RULES["bootstrap"], block: float = RULES["block"],
                  seed: int = 0) -> tuple[float, float, float, float]:
    """(lag, r, lo, hi): the best lag of y against x (``lead_lag``, on a ``step`` s grid) and its 95 %
    moving-block bootstrap interval: ``n_boot`` series of (x, y) blocks of ``block`` s drawn with
    replacement (blocks longer than max_lag keep the pairs' dependence at every lag tested), seeded."""
    grid = np.arange(float(t[0]), float(t[-1]), step)
    xs, ys = np.interp(grid, t, x), np.interp(grid, t, y)
    n, L = len(grid), min(int(round(max_lag / step)), len(grid) // 4)
    k0, r0 = _xcorr_best(xs, ys, L)
    b = max(L + 1, int(round(block / step)))
    if n < 2 * b:
        return k0 * step, r0, math.nan, math.nan
    rng = np.random.default_rng(seed)
    lags = []
    for _ in range(n_boot):
        starts = rng.integers(0, n - b + 1, size=int(math.ceil(n / b)))
        idx = np.concatenate([np.arange(s, s + b) for s in starts])[:n]
        lags.append(_xcorr_best(xs[idx], ys[idx], L)[0] * step)
    lo, hi = np.percentile(lags, [2.5, 97.5])
    return k0 * step, r0, float(lo), float(hi)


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
    nums = {"rms_A": ra, "rms_B": rb, "max_A": ma, "max_B": mb}
    why = ""
    Bnp = c.find("predictive", True, preview=False)
    if Bnp:
        rnp = c.m(Bnp, "rms_error")
        nums["rms_B_no_preview"] = rnp
        share = (rnp - rb) / (ra - rb) if ra != rb else math.nan
        nums["preview_share"] = share
        why = (f"Ablation (B without the reference's preview, same weights): RMS {fmt(rnp)} rad/s, so the preview "
               f"accounts for {fmt(100 * share, 3)} % of B's advantage over A and the rest is B's planning on "
               "its model with the same feedback.")
    base = c.find("baseline")
    if base:
        nums["rms_baseline"] = c.m(base, "rms_error")
        why += f" The tuned baseline PI: RMS {fmt(nums['rms_baseline'])} rad/s."
    out = [Finding(claim, f"RMS error A {fmt(ra)} vs B {fmt(rb)} rad/s (B/A {_ratio(rb, ra)}), max |e| A "
                          f"{fmt(ma)} vs B {fmt(mb)} rad/s", ok, source=src, why=why.strip(),
                   rule="B's RMS and max |e| both < 0.95 x A's", numbers=nums)]
    # Fig. 11: tracking under a continuously varying reference, oscillation of the error
    oa, ob = c.m(A, "rms_error_rate"), c.m(B, "rms_error_rate")
    out.append(Finding("the predictive strategy shows reduced oscillatory effects in tracking a continuously "
                       "varying reference, compared to energy shaping (Fig. 11)",
                       f"RMS of de/dt A {fmt(oa)} vs B {fmt(ob)} rad/s^2 (B/A {_ratio(ob, oa)})", _less(ob, oa),
                       source="paper, Section 4 (Fig. 11), on the run of Experiment 1",
                       rule="B's RMS error rate < 0.95 x A's", numbers={"rms_error_rate_A": oa, "rms_error_rate_B": ob}))
    return out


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
    ra = moving_rms(t, _e(ta), RMS_WINDOW)
    rb = moving_rms(np.asarray(tb["t"]), _e(tb), RMS_WINDOW)
    n = min(len(ra), len(rb))
    below = float(np.mean(rb[:n] < ra[:n]))
    ratio = float(np.mean(rb[:n]) / np.mean(ra[:n])) if np.mean(ra[:n]) > 0 else math.inf
    out.append(Finding(claim1, f"B's moving RMS ({RMS_WINDOW:g} s) is below A's {100 * below:.0f} % of the time, "
                               f"mean ratio B/A {ratio:.2f}", ratio <= RULES["significant"] and below >= 0.9,
                       source=src, rule=f"mean ratio B/A <= {RULES['significant']:g} and B below A >= 90 % of the time",
                       numbers={"mean_ratio": ratio, "fraction_below": below}))
    changes = load_changes(t, np.asarray(ta["T_L"]))
    held = c.find("energy_shaping", load="held")
    rule2 = (f"in the {RMS_WINDOW:g} s after a load change, A's mean moving RMS >= {RULES['rise']:g} x that of "
             "the same run with the load held (the counterfactual), at most of the changes")
    if not changes:
        out.append(Finding(claim2, "no load regime change within the run (shortened?)", None, source=src, rule=rule2))
    elif not held:
        out.append(Finding(claim2, "", None, source=src, rule=rule2,
                           observed="the compare list has no load-held run of A (the counterfactual this rule needs)"))
    else:
        th = c.tel(held)
        rh = moving_rms(np.asarray(th["t"]), _e(th), RMS_WINDOW)
        rows = []
        for t0, t1 in changes:
            after = (t > t1) & (t <= t1 + RMS_WINDOW)
            before = (t >= t0 - RMS_WINDOW) & (t < t0)
            if after.any() and before.any():
                rows.append((t0, float(np.mean(ra[after])), float(np.mean(rh[after[:len(rh)]])),
                             float(np.mean(ra[before])), float(np.mean(rh[before[:len(rh)]]))))
        up = [r for r in rows if r[1] >= RULES["rise"] * r[2]]
        ok = len(up) > len(rows) / 2 if rows else None
        text = "; ".join(f"at {r[0]:.1f} s: {fmt(r[3])} -> {fmt(r[1])} rad/s with the load's changes, "
                         f"{fmt(r[4])} -> {fmt(r[2])} with the load held" for r in rows)
        why = ""
        if ok is False:
            why = ("The counterfactual (the same reference, the load held) shows the same course of the moving RMS: "
                   "what moves A's error here is the reference's amplitude and frequency, not the load.")
        out.append(Finding(claim2, f"A's mean moving RMS in the {RMS_WINDOW:g} s before -> after each load change: "
                                   f"{text}", ok, source=src, why=why, rule=rule2,
                           numbers={"changes": [{"t": r[0], "after": r[1], "after_held": r[2], "before": r[3],
                                                 "before_held": r[4]} for r in rows]}))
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
    sa, sb = c.m(A, "peak_slip"), c.m(B, "peak_slip")
    ok1 = _less(pa, pb)
    out = [Finding(claim1, f"RMS of P_fw A {fmt(pa)} W vs B {fmt(pb)} W (B/A {_ratio(pb, pa)}); energy through the "
                           f"flywheel A {fmt(ea)} J vs B {fmt(eb)} J; peak slip A {fmt(sa)}, B {fmt(sb)} rad/s", ok1,
                   source=src, rule="A's RMS P_fw < 0.95 x B's",
                   numbers={"rms_P_fw_A": pa, "rms_P_fw_B": pb, "energy_fw_A": ea, "energy_fw_B": eb})]
    tb = c.tel(B)
    t = np.asarray(tb["t"])
    rule2 = (f"lag of the load's share of B's P_fw (B minus B with the load held, 0.25 s smoothing) against "
             f"dT_L/dt: the moving-block bootstrap 95 % interval ({RULES['bootstrap']} resamples, "
             f"{RULES['block']:g} s blocks) entirely < 0 (P_fw first), with |r| >= {RULES['lead_r']:g}")
    held = c.find("predictive", True, load="held")
    if not load_changes(t, np.asarray(tb["T_L"])):
        out.append(Finding(claim2, "no load regime change within the run", None, source=src, rule=rule2))
        return out
    if not held:
        out.append(Finding(claim2, "the compare list has no load-held run of B (the counterfactual this rule "
                                   "needs)", None, source=src, rule=rule2))
        return out
    th = c.tel(held)
    n = min(len(t), len(th["t"]))
    share = _smooth(np.asarray(tb["P_fw"])[:n] - np.asarray(th["P_fw"])[:n], t[:n], 0.25)
    dTL = np.gradient(_smooth(np.asarray(tb["T_L"])[:n], t[:n], 0.25), t[:n])
    lag, r, lo, hi = lead_interval(t[:n], dTL, share)
    nums = {"lag": lag, "r": r, "lag_lo": lo, "lag_hi": hi}
    if not math.isfinite(hi):
        out.append(Finding(claim2, f"lag {lag:+.2f} s (r = {r:+.2f}); the run is too short for the bootstrap", None,
                           source=src, rule=rule2, numbers=nums))
        return out
    ok = hi < 0 and abs(r) >= RULES["lead_r"]
    why = ""
    if not ok:
        why = ("The load's share of P_fw follows the load (interval not below 0): no strategy here knows the load "
               "ahead (the predictive strategy previews the reference only; its load estimate comes from a "
               "disturbance observer on past measurements).")
    out.append(Finding(claim2, f"lag of the load's share of P_fw against dT_L/dt {lag:+.2f} s, 95 % interval "
                               f"[{lo:+.2f}, {hi:+.2f}] s, r = {r:+.2f} (negative lag: P_fw leads)", ok, source=src,
                       why=why, rule=rule2, numbers=nums))
    return out


def claims_exp4(c: Ctx) -> list[Finding]:
    src = "paper, Experiment 4 (Fig. 15)"
    B, Boff = c.find("predictive", True), c.find("predictive", False)
    out = []
    claim1 = "the motor power is smoother than the load power (the exchange loop takes the load's changes)"
    claim2 = "the exchange reduces the peak motor power (B with the exchange on vs off)"
    if not B:
        return [_missing(claim1, "predictive (exchange on) entry", src)]
    tb = c.tel(B)
    t = np.asarray(tb["t"])
    rm, rl = roughness(t, tb["P_motor"]), roughness(t, tb["P_load"])
    nums = {"roughness_P_motor": rm, "roughness_P_load": rl}
    why = ""
    held = c.find("predictive", True, load="held")
    if held:
        th = c.tel(held)
        rh = roughness(np.asarray(th["t"]), th["P_motor"])
        nums["roughness_P_motor_load_held"] = rh
        if rm >= rl:
            why = (f"With the load held (the counterfactual) B's P_motor is about as rough ({fmt(rh)} W/s): its "
                   "changes are the reference's acceleration power, which P_load does not carry.")
    out.append(Finding(claim1, f"B: RMS rate of change (50 ms smoothing) of P_motor {fmt(rm)} W/s vs P_load "
                               f"{fmt(rl)} W/s", rm < rl, source=src, why=why,
                       rule="RMS rate of change of B's P_motor < that of P_load", numbers=nums))
    if not Boff:
        out.append(_missing(claim2, "predictive exchange-off entry", src))
    else:
        pb, po = c.m(B, "peak_motor_power"), c.m(Boff, "peak_motor_power")
        eb, eo = c.m(B, "energy_motor"), c.m(Boff, "energy_motor")
        hb, ho = c.m(B, "energy_clutch_heat"), c.m(Boff, "energy_clutch_heat")
        out.append(Finding(claim2, f"peak motor power B on {fmt(pb)} W vs off {fmt(po)} W; motor energy on {fmt(eb)} "
                                   f"vs off {fmt(eo)} J, clutch heat on {fmt(hb)} vs off {fmt(ho)} J", _less(pb, po),
                           source=src, rule="B's peak motor power with the exchange on < 0.95 x with it off",
                           numbers={"peak_P_on": pb, "peak_P_off": po, "energy_on": eb, "energy_off": eo,
                                    "heat_on": hb, "heat_off": ho}))
    worst = max(c.m(lab, "power_balance_error") for lab in c.runs)
    out.append(Finding("power balance: dE/dt agrees with the power terms within about 5 % on every run",
                       f"largest power_balance_error over the runs {fmt(worst)} (energy_balance_error "
                       f"{fmt(max(c.m(lab, 'energy_balance_error') for lab in c.runs))})",
                       worst <= RULES["power_balance"] if math.isfinite(worst) else None,
                       source="paper, Section 4 (Fig. 5), on the closed-loop runs",
                       rule="max power_balance_error <= 0.05 (per telemetry interval, the integrator's power terms)",
                       numbers={"power_balance_error": worst},
                       why="" if math.isfinite(worst) else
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
    why = ""
    nums = {"rms_A": ra, "rms_B_off": ro, "rms_B_full": rb, "relative_difference": rel}
    np_off = c.find("predictive", False, preview=False)
    if np_off:
        rn = c.m(np_off, "rms_error")
        nums["rms_B_off_no_preview"] = rn
        if rel > RULES["coincide"]:
            why = (f"Ablation: B off without the reference's preview has RMS {fmt(rn)} rad/s, so of the gap "
                   f"A - B off, {fmt(100 * (rn - ro) / (ra - ro), 3) if ra != ro else '-'} % is the preview and the "
                   "rest the planning on the model (torque limits, feedforward, observer) with the coupling held.")
    out = [Finding(claim1, f"RMS error A {fmt(ra)}, B off {fmt(ro)} rad/s (relative difference {100 * rel:.0f} %)",
                   rel <= RULES["coincide"], source=src, why=why, numbers=nums,
                   rule=f"|B off - A| / A <= {RULES['coincide']:g}")]
    ok2 = rb <= RULES["much"] * min(ra, ro)
    out.append(Finding(claim2, f"RMS error B full {fmt(rb)} vs A {fmt(ra)}, B off {fmt(ro)} rad/s", ok2, source=src,
                       rule=f"B full <= {RULES['much']:g} x the better of A and B off",
                       numbers={"rms_A": ra, "rms_B_off": ro, "rms_B_full": rb}))
    share = (ro - rb) / (ra - rb) if ra != rb else math.nan
    out.append(Finding(claim3, f"share of the improvement from A to B full that the exchange brings "
                               f"(B off - B full) / (A - B full) = {fmt(share)}",
                       (share > 0.5) if math.isfinite(share) else None, source=src,
                       rule="(B off - B full) / (A - B full) > 0.5", numbers={"share": share}))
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
    sa, so, sb = (c.m(lab, "saturation_fraction") for lab in (A, Boff, B))
    out = []
    if peak_load <= tmax:
        out.append(Finding("the load exceeds the motor's torque limit (the regime is a limit regime)",
                           f"peak load {fmt(peak_load)} N m <= torque_max {fmt(tmax)} N m (shortened run?)", None,
                           source=src, rule="peak T_L > torque_max"))
    clamp = ("every strategy here bounds its own demand to the motor's limit min(torque_max, power_max/|w_m|) "
             "(the baseline PI's clamp with anti-windup, the predictive strategy's QP constraint), so the "
             "violation indicator is 0 by construction")
    for claim, lab, v in (("baseline A demands more than the allowable motor torque (violation indicator > 0)", A, va),
                          ("B with the exchange disabled exceeds the limit as well (violation indicator > 0)", Boff, vo),
                          ("B in full stays within the allowable motor torque over the whole run", B, vb)):
        out.append(Finding(claim, f"violation indicator {fmt(v)}, peak demand {fmt(c.m(lab, 'peak_tau_cmd'))} N m vs "
                                  f"torque_max {fmt(tmax)} N m", v > 0 if "demands" in claim or "exceeds" in claim
                           else v == 0, source=src, why=f"Not a test: {clamp}.", rule="violation indicator (> 0 / = 0)",
                           numbers={"violation_indicator": v}, can_fail=False))
    rule_sat = "saturation_fraction (delivered torque at the limit) > 0.01"
    out.append(Finding("baseline A and B with the exchange disabled work at the motor's limit during the load peak",
                       f"delivered torque at the limit: A {100 * sa:.0f} %, B off {100 * so:.0f} % of the time",
                       sa > 0.01 and so > 0.01, source=src, rule=f"{rule_sat} for both",
                       numbers={"saturation_A": sa, "saturation_B_off": so}))
    ok = sb <= 0.5 * min(sa, so)
    out.append(Finding("B in full keeps the motor off its limit (the regime becomes feasible)",
                       f"delivered torque at the limit: B full {100 * sb:.0f} % vs A {100 * sa:.0f} %, B off "
                       f"{100 * so:.0f} % of the time", ok, source=src,
                       rule="B full's saturation_fraction <= 0.5 x the lower of A's and B off's",
                       numbers={"saturation_B_full": sb, "saturation_A": sa, "saturation_B_off": so}))
    pa, po, pb = (c.m(lab, "peak_tau_m") for lab in (A, Boff, B))
    ok = _less(pb, pa, 0.01) and _less(pb, po, 0.01)
    out.append(Finding("B in full reduces the peak (delivered) motor torque relative to A and B off",
                       f"peak tau_m A {fmt(pa)}, B off {fmt(po)}, B full {fmt(pb)} N m", ok, source=src,
                       rule="B full's peak tau_m < 0.99 x both others'",
                       numbers={"peak_tau_m_A": pa, "peak_tau_m_B_off": po, "peak_tau_m_B_full": pb}))
    ea, eo, eb = (c.m(lab, "max_abs_error") for lab in (A, Boff, B))
    ok = eb <= 0.25 * eo and eb <= 0.25 * ea
    Ea, Eo, Eb = (c.m(lab, "energy_motor") for lab in (A, Boff, B))
    Ha, Ho, Hb = (c.m(lab, "energy_clutch_heat") for lab in (A, Boff, B))
    Pb, wb = c.m(B, "peak_motor_power"), c.m(B, "peak_motor_speed")
    rel_fw = c.m(B, "energy_flywheel_released")
    out.append(Finding("feasibility under the torque limit is enabled by the energy exchange (the speed is held "
                       "only with the exchange on)",
                       f"max |e| A {fmt(ea)}, B off {fmt(eo)}, B full {fmt(eb)} rad/s; the cost: motor energy A "
                       f"{fmt(Ea)}, B off {fmt(Eo)}, B full {fmt(Eb)} J, clutch heat A {fmt(Ha)}, B off {fmt(Ho)}, "
                       f"B full {fmt(Hb)} J", ok, source=src, rule="B full's max |e| <= 0.25 x both others'",
                       numbers={"max_e_A": ea, "max_e_B_off": eo, "max_e_B_full": eb, "energy_motor_A": Ea,
                                "energy_motor_B_off": Eo, "energy_motor_B_full": Eb, "heat_A": Ha, "heat_B_off": Ho,
                                "heat_B_full": Hb},
                       why=(f"Measured mechanism: B full's motor runs up to {fmt(wb)} rad/s and {fmt(Pb)} W (the power "
                            f"limit) while its flywheel releases {fmt(rel_fw)} J: the clutch slips, so the gear works "
                            "as a variable ratio that lets the motor deliver its full power at the torque limit, "
                            "and that power goes into the clutch as heat as much as into the load.") if ok else ""))
    out.append(Finding("B in full improves the energy utilisation (no more motor energy than A)",
                       f"motor energy A {fmt(Ea)}, B full {fmt(Eb)} J; clutch heat A {fmt(Ha)}, B full {fmt(Hb)} J",
                       Eb <= Ea, source=src, rule="B full's energy_motor <= A's",
                       numbers={"energy_motor_A": Ea, "energy_motor_B_full": Eb, "heat_A": Ha, "heat_B_full": Hb}))
    return out


def _pulse_windows(t: np.ndarray, T_L: np.ndarray) -> tuple[np.ndarray, float]:
    """The samples of the load pulses (T_L above the midpoint of its base and peak) and the base load."""
    base, peak = float(np.percentile(T_L, 10)), float(np.max(T_L))
    return T_L > 0.5 * (base + peak), base


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t))) if len(t) > 1 else 0.0


def claims_pulses(c: Ctx) -> list[Finding]:
    src = "paper, Introduction and Discussion (the central promise)"
    R = c.find("baseline", drive="rigid")
    B, Boff = c.find("predictive", True), c.find("predictive", False)
    if not (R and B and Boff):
        return [_missing("the load-pulse comparison", "rigid-drive baseline, predictive exchange off and "
                         "predictive exchange on entries", src)]
    names = ("peak_tau_m", "peak_motor_power", "energy_motor", "energy_clutch_heat", "max_abs_error", "rms_error")
    val = {lab: {n: c.m(lab, n) for n in names} for lab in (R, B, Boff)}
    tb = c.tel(B)
    t = np.asarray(tb["t"])
    on, base = _pulse_windows(t, np.asarray(tb["T_L"], float))
    extra = np.where(on, (np.asarray(tb["T_L"], float) - base) * np.asarray(tb["w_o"], float), 0.0)
    fw = np.where(on, np.maximum(np.asarray(tb["P_fw"], float), 0.0), 0.0)
    e_extra, e_fw = _trapz(extra, t), _trapz(fw, t)
    share = e_fw / e_extra if e_extra > 0 else math.nan

    def line(n: str, unit: str) -> str:
        return f"rigid {fmt(val[R][n])}, B off {fmt(val[Boff][n])}, B full {fmt(val[B][n])} {unit}"

    out = [Finding("the flywheel meets the load peaks so the motor need not: lower peak motor torque than the "
                   "rigid drive of the same total inertia", "peak tau_m " + line("peak_tau_m", "N m"),
                   _less(val[B]["peak_tau_m"], val[R]["peak_tau_m"]), source=src,
                   rule="B full's peak tau_m < 0.95 x the rigid drive's",
                   numbers={lab: val[lab] for lab in (R, Boff, B)}),
           Finding("... and lower peak motor power than the rigid drive",
                   "peak motor power " + line("peak_motor_power", "W"),
                   _less(val[B]["peak_motor_power"], val[R]["peak_motor_power"]), source=src,
                   rule="B full's peak motor power < 0.95 x the rigid drive's"),
           Finding("... and than the same drive with the exchange off", "peak tau_m " + line("peak_tau_m", "N m")
                   + "; peak power " + line("peak_motor_power", "W"),
                   _less(val[B]["peak_tau_m"], val[Boff]["peak_tau_m"])
                   and _less(val[B]["peak_motor_power"], val[Boff]["peak_motor_power"]), source=src,
                   rule="B full's peak tau_m and peak motor power < 0.95 x B off's"),
           Finding("the pulses are met without worse tracking than the rigid drive",
                   "max |e| " + line("max_abs_error", "rad/s") + "; RMS " + line("rms_error", "rad/s"),
                   val[B]["max_abs_error"] <= val[R]["max_abs_error"],
                   source=src, rule="B full's max |e| <= the rigid drive's"),
           Finding("... with no more motor energy than the rigid drive (improved energy use)",
                   "motor energy " + line("energy_motor", "J") + "; clutch heat " + line("energy_clutch_heat", "J")
                   + f"; during the pulses the flywheel released {fmt(e_fw)} J of the load's extra {fmt(e_extra)} J "
                   f"({fmt(100 * share, 3)} %)", val[B]["energy_motor"] <= val[R]["energy_motor"], source=src,
                   rule="B full's energy_motor <= the rigid drive's",
                   numbers={"pulse_energy_extra": e_extra, "pulse_energy_flywheel": e_fw, "flywheel_share": share})]
    return out


# --- the figures' claims --------------------------------------------------------------------------------
def _stage_end(t: np.ndarray, c_cmd: np.ndarray) -> float:
    """The end of the acceleration stage of the open-loop run: the first time the coupling rises 5 % above
    its initial value (the clutch engaging)."""
    c0 = float(c_cmd[0])
    up = np.nonzero(c_cmd > 1.05 * c0 + 1e-12)[0]
    return float(t[up[0]]) if len(up) else float(t[-1])


def power_balance_sampled(tel: Mapping[str, np.ndarray]) -> float:
    """The paper's check of Fig. 5: the sample-wise numerical derivative of E against the power terms at the
    samples (P_motor - P_mesh - P_load - P_clutch - P_visc - P_dry), max |difference| / max |net power|."""
    t = np.asarray(tel["t"], float)
    if len(t) < 3:
        return math.nan
    net = np.asarray(tel["P_motor"], float) - np.asarray(tel["P_load"], float) - np.asarray(tel["P_clutch"], float)
    for k in ("P_mesh", "P_visc", "P_dry"):
        if k not in tel:
            return math.nan
        net = net - np.asarray(tel[k], float)
    dE = np.gradient(np.asarray(tel["E"], float), t)
    scale = float(np.max(np.abs(net)))
    return float(np.max(np.abs(dE - net)) / scale) if scale > 0 else math.nan


def claims_fig3_5(c: Ctx) -> list[Finding]:
    src3, src4, src5 = "paper, Section 3 (Fig. 3)", "paper, Section 3 (Fig. 4)", "paper, Section 3 (Fig. 5)"
    lab = next(iter(c.runs))
    tel = c.tel(lab)
    t = np.asarray(tel["t"], float)
    w_m, w_f, w_o = (np.asarray(tel[k], float) for k in ("w_m", "w_f", "w_o"))
    t_c = _stage_end(t, np.asarray(tel["c_cmd"], float))
    acc = (t > 0.05) & (t <= t_c)
    lead = float(np.mean(w_m[acc] > w_f[acc])) if acc.any() else math.nan
    E_f = 0.5 * c.cfg.inertia.flywheel * w_f ** 2
    k_c = int(np.searchsorted(t, t_c))
    out = [Finding("during the acceleration stage w_m leads w_f, and the flywheel accumulates energy",
                   f"w_m > w_f at {100 * lead:.0f} % of the samples of the acceleration stage (to t = {t_c:.2f} s); "
                   f"flywheel energy {fmt(E_f[0])} -> {fmt(E_f[min(k_c, len(t) - 1)])} J",
                   bool(lead >= 0.95 and E_f[min(k_c, len(t) - 1)] > E_f[0]), source=src3,
                   rule="w_m > w_f at >= 95 % of the stage's samples and the flywheel's energy rises over it",
                   numbers={"fraction_w_m_ahead": lead, "stage_end": t_c})]
    engaged = (t >= t_c) & (np.asarray(tel["c_cmd"], float) >= 0.9 * float(np.max(tel["c_cmd"])))
    if engaged.any():
        gap0 = float(abs(w_m[engaged][0] - w_f[engaged][0]))
        gap1 = float(abs(w_m[engaged][-1] - w_f[engaged][-1]))
        out.append(Finding("engaging the clutch redistributes the velocities (w_m and w_f converge)",
                           f"|w_m - w_f| {fmt(gap0)} -> {fmt(gap1)} rad/s over the engaged stage", gap1 <= 0.5 * gap0,
                           source=src3, rule="|w_m - w_f| at the end of the engaged stage <= 0.5 x at its start",
                           numbers={"gap_start": gap0, "gap_end": gap1}))
    jump = float(np.max(np.abs(np.diff(w_o)))) if len(w_o) > 1 else 0.0
    out.append(Finding("the coupling's variation and the load step cause no abrupt jumps of w_o (smooth profile)",
                       f"largest change of w_o in one sample {fmt(jump)} rad/s", True, source=src3, can_fail=False,
                       rule="max |w_o(k+1) - w_o(k)|", numbers={"max_step": jump},
                       why="Not a test: the output has inertia and every torque is finite, so no model of this kind "
                           "can make w_o jump."))
    T_L, T_c = np.asarray(tel["T_L"], float), np.asarray(tel["T_c"], float)
    dTL = np.diff(T_L)
    if len(dTL) and float(np.max(np.abs(dTL))) > 0:
        k = int(np.argmax(np.abs(dTL)))
        ts = float(t[k + 1])
        before = (t >= ts - 0.3) & (t < ts)
        after = (t >= ts + 0.2) & (t <= ts + 0.5)
        d_load = float(np.mean(T_L[after]) - np.mean(T_L[before])) if after.any() and before.any() else math.nan
        d_c = float(np.mean(T_c[after]) - np.mean(T_c[before])) if after.any() and before.any() else math.nan
        frac = d_c / d_load if d_load else math.nan
        out.append(Finding("under a load step the abrupt change is mainly compensated by an increase in T_c",
                           f"load step at {ts:.2f} s: T_L +{fmt(d_load)} N m, T_c {fmt(d_c):s} N m (0.2-0.5 s after vs "
                           "0.3 s before)", bool(math.isfinite(frac) and frac >= 0.5), source=src4,
                           rule="the rise of T_c >= 0.5 x the rise of T_L (means 0.2-0.5 s after vs 0.3 s before)",
                           numbers={"delta_T_L": d_load, "delta_T_c": d_c, "ratio": frac}))
        tm = np.asarray(tel["tau_m"], float)
        out.append(Finding("... while the motor torque remains unchanged",
                           f"tau_m {fmt(float(np.mean(tm[before])))} -> {fmt(float(np.mean(tm[after])))} N m", True,
                           source=src4, can_fail=False, rule="the open-loop run's motor torque",
                           why="Not a test: the open-loop scenario holds the motor torque command constant."))
    pb, pi = power_balance_sampled(tel), _metric(c.runs[lab].metrics, "power_balance_error")
    out.append(Finding("the power balance: dE/dt and the analytical power flow agree within about 5 % over the "
                       "whole run, the load step included",
                       f"sample-wise derivative (the paper's check) {fmt(pb)}; per interval against the integrated "
                       f"power terms {fmt(pi)}", bool(math.isfinite(pb) and pb <= RULES["power_balance"]), source=src5,
                       rule="max |dE/dt (np.gradient of E) - net power at the samples| / max |net power| <= 0.05",
                       numbers={"sampled": pb, "interval": pi},
                       why="" if not math.isfinite(pb) or pb <= RULES["power_balance"] else
                       f"The sample-wise derivative smears the load step over two samples; per interval the balance "
                       f"closes to {fmt(pi)}."))
    return out


def claims_fig9_10(c: Ctx) -> list[Finding]:
    src9, src10 = "paper, Section 4 (Fig. 9)", "paper, Section 4 (Fig. 10)"
    A, Aoff, B = c.find("energy_shaping", True), c.find("energy_shaping", False), c.find("predictive", True)
    if not (A and B):
        return [_missing("the load-step comparison", "energy_shaping and predictive entries", src9)]
    out = []
    tel = c.tel(A)
    band = settling_band(np.asarray(tel["w_ref"]))
    st = c.runs[A].metrics.get("settling_time")
    out.append(Finding("energy shaping keeps the drive stable through the load step (the error settles)",
                       f"A settles within {fmt(band)} rad/s at t = {fmt(st)} s, final |e| "
                       f"{fmt(c.m(A, 'final_abs_error'))} rad/s", st is not None, source=src9,
                       rule=f"settling_time defined (|e| ends within the band {fmt(band)} rad/s)",
                       numbers={"settling_time": st}))
    if Aoff:
        ea, eo = c.m(A, "max_abs_error"), c.m(Aoff, "max_abs_error")
        ta, to = c.m(A, "peak_tau_m"), c.m(Aoff, "peak_tau_m")
        ok = ea <= 0.8 * eo and ta <= to * 1.01
        out.append(Finding("the damping comes primarily from the internal energy exchange rather than from more "
                           "motor torque (energy shaping with the exchange on vs off)",
                           f"max |e| on {fmt(ea)} vs off {fmt(eo)} rad/s; peak tau_m on {fmt(ta)} vs off {fmt(to)} N m; "
                           f"coupling asked for {fmt(c.m(A, 'coupling_cmd_min'))}..{fmt(c.m(A, 'coupling_cmd_max'))} "
                           "N m s/rad", ok, source=src9,
                           rule="A on: max |e| <= 0.8 x A off's, with peak tau_m no higher (1 %)",
                           numbers={"max_e_on": ea, "max_e_off": eo, "peak_tau_on": ta, "peak_tau_off": to}))
    ea, eb = c.m(A, "max_abs_error"), c.m(B, "max_abs_error")
    out.append(Finding("under a sharp load change the predictive strategy has the smaller speed deviation",
                       f"max |e| A {fmt(ea)} vs B {fmt(eb)} rad/s", _less(eb, ea), source=src10,
                       rule="B's max |e| < 0.95 x A's", numbers={"max_e_A": ea, "max_e_B": eb}))
    rband = 0.1 * max(ea, eb)
    ra, rb = recovery_time(c.tel(A), rband), recovery_time(c.tel(B), rband)
    ok = rb is not None and (ra is None or rb < ra)
    out.append(Finding("... and the faster recovery to the steady state",
                       f"recovery (from the peak deviation until |e| stays within {fmt(rband)} rad/s, 10 % of the "
                       f"larger peak) A {fmt(ra)} vs B {fmt(rb)} s", ok, source=src10,
                       rule="B recovers into the common band, and sooner than A",
                       numbers={"recovery_A": ra, "recovery_B": rb, "band": rband}))
    return out


def recovery_time(tel: Mapping[str, np.ndarray], band: float) -> float | None:
    """The time from the largest deviation until |e| stays within ``band`` (s); None if it never does."""
    t, e = np.asarray(tel["t"], float), np.abs(_e(tel))
    k = int(np.argmax(e))
    outside = np.nonzero(e[k:] > band)[0]
    if len(outside) == 0:
        return 0.0
    last = k + int(outside[-1])
    return None if last >= len(t) - 1 else float(t[last + 1] - t[k])


def claims_es_law(c: Ctx, study: Mapping[str, Any] | None = None) -> list[Finding]:
    """Energy shaping's adaptive clutch law on the run of Experiment 1: does its coupling move over the range
    the paper describes (low at small errors, high in transients)? ``study``: the coupling study's rows
    (hil.bench.studies) for the why."""
    src = "paper, Section 4 (eqs. 36-37): the adaptive clutch law"
    A = c.find("energy_shaping")
    if not A:
        return []
    tel = c.tel(A)
    cc = np.asarray(tel["c_cmd"], float)
    e = np.abs(_e(tel))
    lo, hi = c.cfg.clutch.coupling_min, c.cfg.clutch.coupling_max
    span = float((np.max(cc) - np.min(cc)) / (hi - lo)) if hi > lo else 0.0
    r = float(np.corrcoef(cc, e)[0, 1]) if np.std(cc) > 0 and np.std(e) > 0 else 0.0
    ok = span >= 0.5 and r > 0.3
    why = ""
    if study:
        why = study.get("why", "")
    return [Finding("the adaptive law moves the coupling over its range: weak at small errors, strong in transients",
                    f"A's coupling {fmt(float(np.min(cc)))}..{fmt(float(np.max(cc)))} of {fmt(lo)}..{fmt(hi)} N m s/rad "
                    f"({100 * span:.0f} % of the range), correlation with |e| r = {r:+.2f}", ok, source=src, why=why,
                    rule="the coupling spans >= 50 % of [coupling_min, coupling_max] and rises with |e| (r > 0.3)",
                    numbers={"span": span, "r": r, "c_min_used": float(np.min(cc)), "c_max_used": float(np.max(cc))})]


CLAIMS: dict[str, Callable[[Ctx], list[Finding]]] = {
    "exp1": claims_exp1, "exp2": claims_exp2, "exp3": claims_exp3, "exp4": claims_exp4, "exp5": claims_exp5,
    "exp6": claims_exp6, "pulses": claims_pulses, "fig3-5": claims_fig3_5, "fig9-10": claims_fig9_10,
}


def claims_sweep(sw, cfg: Config, variants: Sequence[Variant], w_ref_scale: float) -> list[Finding]:
    view = "model mismatch: the controllers on the nominal config" if sw.mismatch else "matched parameters"
    src = f"paper, robustness ({view})"
    ctx = Ctx(experiment(SWEEP_EXPERIMENT), cfg, tuple(variants), {})
    A, Boff, B = ctx.find("baseline"), ctx.find("predictive", False), ctx.find("predictive", True)
    out = []
    if not B:
        return [_missing("robustness of the full strategy", "predictive (exchange on) entry", src)]
    wv = sw.worst[B]["violation_indicator"]
    out.append(Finding("B in full preserves actuator feasibility over the grid (worst violation indicator 0)",
                       f"worst violation indicator of B full {fmt(wv['value'])}", wv["value"] == 0, source=src,
                       can_fail=False, rule="worst violation indicator = 0", numbers={"worst": wv["value"]},
                       why="Not a test: the predictive strategy's demand is bounded by its QP constraints."))
    n = len(sw.points)
    for other, what in ((A, "the baseline"), (Boff, "the ablation (exchange off)")):
        if not other:
            continue
        lower = sum(1 for k in range(n) if _less(sw.metrics[B][k]["peak_tau_m"], sw.metrics[other][k]["peak_tau_m"], 0.01))
        out.append(Finding(f"B in full keeps a lower peak motor torque than {what} across the grid",
                           f"lower at {lower} of {n} grid points (worst peak tau_m: B full "
                           f"{fmt(sw.worst[B]['peak_tau_m']['value'])}, other "
                           f"{fmt(sw.worst[other]['peak_tau_m']['value'])} N m)",
                           lower == n, source=src, rule="B full's peak tau_m < 0.99 x the other's at every grid point",
                           numbers={"lower_at": lower, "points": n}))
    wkey = "max_abs_error_true" if "max_abs_error_true" in sw.worst[B] else "max_abs_error"
    wc = sw.worst[B][wkey]
    wm, k = wc["value"], wc["index"]
    bound = RULES["bounded_error"] * w_ref_scale
    ok = wm is not None and wm <= bound
    held = sum(1 for row in sw.metrics[B] if _metric(row, "max_abs_error") <= bound)
    why = ""
    if not ok:
        row = sw.metrics[B][k]
        sat, w_pk, st, fin = (row.get(n_) for n_ in ("saturation_fraction", "peak_motor_speed", "settling_time",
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
                       f"max |e| of B full within {fmt(bound)} rad/s at {held} of {len(sw.points)} grid points; worst "
                       f"{fmt(wm)} rad/s at {describe_point(wc['point'])}"
                       + (f"; A's worst {fmt(sw.worst[A][wkey]['value'])} rad/s" if A else ""),
                       ok, source=src, why=why, rule=f"B full's max |e| <= {100 * RULES['bounded_error']:.0f} % of "
                                                     "max |w_ref| at every grid point",
                       numbers={"worst": wm, "bound": bound, "held_at": held}))
    sens = sw.sensitivity(B, wkey)
    mech = {k: v for k, v in sens.items() if k != "load_amplitude"}  # the paper's mechanical parameters and the clutch's
    if len(mech) >= 2:
        strongest = max(mech, key=lambda k: mech[k])
        out.append(Finding("of the mechanical parameters, the strongest sensitivity is to the flywheel inertia J_f",
                           "main effect on B full's max |e|: " + ", ".join(f"{k} {fmt(v)}" for k, v in sens.items())
                           + f" rad/s (strongest mechanical: {strongest})", strongest == "flywheel_inertia",
                           source=src, rule="the largest main effect on max |e| among the axes other than the load "
                                            "is flywheel_inertia's", numbers=sens))
    return out


def describe_point(p: Mapping[str, float]) -> str:
    parts = [f"{k} {100 * v:+.0f} %" for k, v in p.items() if v != 0]
    return ", ".join(parts) if parts else "the nominal point"
