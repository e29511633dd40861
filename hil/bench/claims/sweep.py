"""The robustness sweep's claims: feasibility, peak torque against the others, bounded error and the strongest
sensitivity over the grid of parameter variations."""

from __future__ import annotations

from typing import Mapping, Sequence

from hil.analysis.report import Finding, fmt
from hil.bench.catalog import SWEEP_EXPERIMENT, experiment
from hil.bench.claims.base import RULES, Ctx, _less, _metric, _missing, settled
from hil.config import Config
from hil.scenario import Variant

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
        sat, w_pk = row.get("saturation_fraction"), row.get("peak_motor_speed")
        st, fin = settled(row), _metric(row, "final_abs_error")  # the true error's on the CAN backend
        p_max = cfg.motor.power_max
        why = f"At that point B full's motor is at its torque or power limit {100 * (sat or 0):.0f} % of the time"
        if w_pk:
            why += (f" and reaches {fmt(w_pk)} rad/s, where power_max leaves {fmt(min(cfg.motor.torque_max, p_max / w_pk))}"
                    " N m")
        if st is None:
            why += f"; it has not recovered by the end of the run (|e| = {fmt(fin)} rad/s at the end)"
            if A:
                sa = settled(sw.metrics[A][k])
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
