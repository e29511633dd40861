"""The claims of the paper's figures (Figs. 3-5: the open-loop run and its power balance; Figs. 9-10) and
of energy shaping's adaptive clutch law."""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from hil.analysis.metrics import settling_band
from hil.analysis.report import Finding, fmt
from hil.bench.claims.base import RULES, Ctx, _e, _less, _metric, _missing, settled
from hil.bench.claims.signals import _stage_end, power_balance_sampled, recovery_time

def claims_fig3_5(c: Ctx) -> list[Finding]:
    src3, src4, src5 = "paper, Section 3 (Fig. 3)", "paper, Section 3 (Fig. 4)", "paper, Section 3 (Fig. 5)"
    lab = next(iter(c.runs))
    tel = c.tel(lab)
    t = np.asarray(tel["t"], float)
    w_m, w_f, w_o = (np.asarray(tel[k], float) for k in ("w_m", "w_f", "w_o"))
    # the clutch input the run drives: the coupling (viscous law), or the coil current (mr, friction: no c_cmd)
    u = np.asarray(tel["c_cmd"], float)
    if not np.all(np.isfinite(u)) and "i_cmd" in tel:
        u = np.asarray(tel["i_cmd"], float)
    t_c = _stage_end(t, u)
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
    engaged = (t >= t_c) & (u >= 0.9 * float(np.max(u)))
    if engaged.any():
        # from the engagement's start (the clutch input's first rise, t_c), not from where the input is up:
        # by then the redistribution the sentence is about has mostly happened
        k1 = int(np.nonzero(engaged)[0][-1])
        gap0 = float(abs(w_m[min(k_c, len(t) - 1)] - w_f[min(k_c, len(t) - 1)]))
        gap1 = float(abs(w_m[k1] - w_f[k1]))
        out.append(Finding("engaging the clutch redistributes the velocities (w_m and w_f converge)",
                           f"|w_m - w_f| {fmt(gap0)} rad/s as the clutch engages (t = {t_c:.2f} s) -> {fmt(gap1)} "
                           f"rad/s at the end of the engaged stage (t = {float(t[k1]):.2f} s)", gap1 <= 0.5 * gap0,
                           source=src3, rule="|w_m - w_f| at the end of the engaged stage (input >= 90 % of its "
                           "maximum) <= 0.5 x at the engagement's start (the input's first rise)",
                           numbers={"gap_start": gap0, "gap_end": gap1, "engaged_end": float(t[k1])}))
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
    st = settled(c.runs[A].metrics)  # of the true error on the CAN backend (TRUE_OF)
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
