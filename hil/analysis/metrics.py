"""Telemetry -> metrics (paper, section 5), per the metrics contract. Works on simulated, bench and
real-service telemetry alike; only the balance checks need the simulator's energy integrals.

Definitions (SI units):

* rms_error, max_abs_error: of e = w_ref - w_o over the run (rad/s).
* settling_time: the first t from which |e| stays within the band max(0.5 % of max |w_ref|, 0.05 rad/s)
  to the end of the run (s); None if the last sample is outside. (The band is a servo speed loop's
  steady accuracy; the former max(2 %, 0.5 rad/s) was wider than every error of Experiments 1-5, so it
  read 0 for every strategy there.)
* peak_tau_cmd, peak_tau_m: max |tau_cmd|, max |tau_m| (N m); peak_motor_power: max |tau_m w_m| (W).
* violation_indicator: fraction of time |tau_cmd| > torque_max.
* energy_motor: integral of max(P_motor, 0) (J, motor input); energy_regenerated: of max(-P_motor, 0);
  energy_clutch_heat, energy_load: integrals of P_clutch, P_load (trapezoid over the samples).
* energy_balance_error: max over t of |E(t) - E(0) - integral of the power terms| divided by the
  integral of |P_motor| + |P_load|.
* power_balance_error: over each telemetry interval, the finite-difference dE/dt against the interval's
  mean net power (from the integrator's own energy integrals), max |difference| / max |P_motor|.

Extra metrics (``extended_metrics``, the bench's; SI units), beside CONTRACT_METRICS:

* saturation_fraction: fraction of time the delivered |tau_m| is at the motor's limit
  min(torque_max, power_max / |w_m|) (within 0.5 %): how long the motor works at its limit, whatever
  the strategy demanded (a strategy that bounds its own demand has violation_indicator 0 by design);
  None when a sample's w_m or tau_m is not a finite number (its limit is unknown: never counted as off it).
* rms_flywheel_power: RMS of P_fw (W); energy_flywheel_released / energy_flywheel_stored: integrals of
  max(P_fw, 0) and max(-P_fw, 0) (J).
* peak_load_power: max |P_load| (W).
* peak_slip: max |w_f - w_o| (rad/s); peak_motor_speed: max |w_m| (rad/s).
* final_abs_error: |w_ref - w_o| at the last sample (rad/s): whether a run ended on track.
* energy_losses: the energy dissipated (J): clutch heat + mesh + viscous + Coulomb, from the integrator's
  own integrals when present, else the trapezoid of the power columns there are.
* energy_per_travel: energy_motor per radian the output turned, integral of |w_o| (J/rad): the motor
  energy a strategy spends per unit of the motion it delivers (the report sets it beside the tracking
  error: energy per unit of tracking).
* coupling_cmd_min, coupling_cmd_max, coupling_cmd_mean: the range and mean of the coupling the strategy
  asked for (N m s/rad): whether an adaptive clutch law moves at all.
* rms_error_rate: RMS of de/dt (rad/s^2): how oscillatory the tracking error is.
* rms_error_true, max_abs_error_true, settling_time_true, final_abs_error_true: the same from the plant's
  true output speed, when the telemetry has the bench's ``w_o_true`` column (a CAN bench run: the
  contract's metrics then come from the measured, encoder-quantised speed, whose one count at 1 kHz, about
  1.5 rad/s with 4096 counts, is 7x the settling band of a 40 rad/s reference: a settling time of the
  measured error says which count the last sample fell on).
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Mapping

import numpy as np

from hil.model import equations as eq

CONTRACT_METRICS = ("rms_error", "max_abs_error", "settling_time", "peak_tau_cmd", "peak_tau_m",
                    "peak_motor_power", "violation_indicator", "energy_motor", "energy_clutch_heat",
                    "energy_load", "energy_balance_error", "power_balance_error")

EXTRA_METRICS = ("saturation_fraction", "rms_flywheel_power", "energy_flywheel_released",
                 "energy_flywheel_stored", "peak_load_power", "peak_slip", "peak_motor_speed", "final_abs_error",
                 "energy_losses", "energy_per_travel", "coupling_cmd_min", "coupling_cmd_max", "coupling_cmd_mean",
                 "rms_error_rate")
SETTLING_FRACTION = 0.005  # of max |w_ref|: the settling band
SETTLING_FLOOR = 0.05  # rad/s: the band's floor (a reference at rest)

_W_TERMS = ("W_motor", "W_mesh", "W_load", "W_clutch", "W_visc", "W_dry")


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def net_work(tel: Mapping[str, np.ndarray]) -> np.ndarray | None:
    """Cumulative net work of the power terms (J), from the integrator's own integrals when present."""
    if all(k in tel for k in _W_TERMS):
        W = {k: np.asarray(tel[k]) for k in _W_TERMS}
        net = W["W_motor"] - W["W_mesh"] - W["W_load"] - W["W_clutch"] - W["W_visc"] - W["W_dry"]
        return net - net[0]
    return None


def energy_balance_error(tel: Mapping[str, np.ndarray]) -> float:
    net = net_work(tel)
    if net is None:
        return math.nan
    t, E = tel["t"], tel["E"]
    scale = _trapz(np.abs(tel["P_motor"]) + np.abs(tel["P_load"]), t)
    if scale <= 0:
        scale = max(float(np.max(np.abs(E))), 1e-12)
    return float(np.max(np.abs(E - E[0] - net)) / scale)


def power_balance_error(tel: Mapping[str, np.ndarray]) -> float:
    net = net_work(tel)
    if net is None or len(tel["t"]) < 2:
        return math.nan
    dt = np.diff(tel["t"])
    dE = np.diff(tel["E"]) / dt
    p_net = np.diff(net) / dt
    scale = float(np.max(np.abs(tel["P_motor"])))
    if scale <= 0:
        scale = max(float(np.max(np.abs(dE))), 1e-12)
    return float(np.max(np.abs(dE - p_net)) / scale)


def settling_band(w_ref: np.ndarray) -> float:
    """The settling band (rad/s): max(SETTLING_FRACTION max |w_ref|, SETTLING_FLOOR)."""
    return max(SETTLING_FRACTION * float(np.max(np.abs(w_ref))) if len(w_ref) else 0.0, SETTLING_FLOOR)


def settling_time(t: np.ndarray, e: np.ndarray, w_ref: np.ndarray) -> float | None:
    """The time from which |e| stays within the settling band; None if it never does. A sample whose error
    is not a number (a diverged or missing value) is outside the band: never reported as settled."""
    band = settling_band(np.asarray(w_ref))
    outside = np.nonzero(~(np.abs(e) <= band))[0]
    if len(outside) == 0:
        return float(t[0])
    last = outside[-1]
    if last == len(t) - 1:
        return None
    return float(t[last + 1])


def moving_rms(t: np.ndarray, e: np.ndarray, window: float) -> np.ndarray:
    """RMS of e over the trailing window (s), at every sample (shorter at the start)."""
    c = np.concatenate([[0.0], np.cumsum(np.asarray(e) ** 2)])
    start = np.searchsorted(t, t - window, side="left")
    n = np.arange(1, len(t) + 1) - start
    return np.sqrt((c[1:] - c[start]) / np.maximum(n, 1))


def compute_metrics(tel: Mapping[str, np.ndarray], torque_max: float) -> dict[str, float | None]:
    t = np.asarray(tel["t"])
    e = np.asarray(tel["w_ref"]) - np.asarray(tel["w_o"])
    P_motor = np.asarray(tel["P_motor"])
    over = np.abs(np.asarray(tel["tau_cmd"])) > torque_max
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    if duration > 0:
        # time-weighted: each sample stands for the interval that follows it
        violation = float(np.sum(over[:-1] * np.diff(t)) / duration)
    else:
        violation = float(np.mean(over)) if len(over) else 0.0
    m: dict[str, float | None] = {
        "rms_error": float(np.sqrt(np.mean(e ** 2))),
        "max_abs_error": float(np.max(np.abs(e))),
        "settling_time": settling_time(t, e, np.asarray(tel["w_ref"])),
        "peak_tau_cmd": float(np.max(np.abs(tel["tau_cmd"]))),
        "peak_tau_m": float(np.max(np.abs(tel["tau_m"]))),
        "peak_motor_power": float(np.max(np.abs(tel["tau_m"] * np.asarray(tel["w_m"])))),
        "violation_indicator": violation,
        "energy_motor": _trapz(np.maximum(P_motor, 0.0), t),
        "energy_regenerated": _trapz(np.maximum(-P_motor, 0.0), t),
        "energy_clutch_heat": _trapz(np.asarray(tel["P_clutch"]), t),
        "energy_load": _trapz(np.asarray(tel["P_load"]), t),
        "energy_balance_error": energy_balance_error(tel),
        "power_balance_error": power_balance_error(tel),
        "peak_clutch_torque": float(np.max(np.abs(tel["T_c"]))),
        "peak_flywheel_power": float(np.max(np.abs(tel["P_fw"]))),
        "duration": duration,
    }
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in m.items()}


def motor_torque_limit(w_m, torque_max: float, power_max: float | None = None) -> np.ndarray:
    """The motor's torque limit min(torque_max, power_max / |w_m|) per sample (N m), by the model's own
    ``hil.model.equations.torque_limit``, from the config's numbers (a log has no Params); no power limit
    when power_max is None. nan where w_m is not finite (an infinite one too): an unknown speed has an
    unknown limit, never a number; its users decide what an unknown sample means (saturation_fraction:
    None)."""
    limits = SimpleNamespace(tau_max=float(torque_max), P_max=float(power_max) if power_max else math.inf)
    w = np.asarray(w_m, dtype=float)
    lim = np.asarray(eq.torque_limit(limits, eq.NUMPY, w), dtype=float)
    return np.where(np.isfinite(w), lim, math.nan)


def extended_metrics(tel: Mapping[str, np.ndarray], torque_max: float,
                     power_max: float | None = None) -> dict[str, float | None]:
    t = np.asarray(tel["t"], dtype=float)
    out: dict[str, float | None] = {}
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    tau_m = np.abs(np.asarray(tel["tau_m"], dtype=float))
    limit = motor_torque_limit(tel["w_m"], torque_max, power_max)
    if np.all(np.isfinite(limit) & np.isfinite(tau_m)):
        at = tau_m >= 0.995 * limit
        out["saturation_fraction"] = (float(np.sum(at[:-1] * np.diff(t)) / duration) if duration > 0
                                      else float(np.mean(at)))
    else:  # a sample whose limit or torque is unknown is neither at the limit nor off it
        out["saturation_fraction"] = None
    P_fw = np.asarray(tel["P_fw"], dtype=float)
    out["rms_flywheel_power"] = float(np.sqrt(np.mean(P_fw ** 2)))
    out["energy_flywheel_released"] = _trapz(np.maximum(P_fw, 0.0), t)
    out["energy_flywheel_stored"] = _trapz(np.maximum(-P_fw, 0.0), t)
    out["peak_load_power"] = float(np.max(np.abs(tel["P_load"])))
    out["peak_slip"] = float(np.max(np.abs(np.asarray(tel["w_f"]) - np.asarray(tel["w_o"]))))
    out["peak_motor_speed"] = float(np.max(np.abs(tel["w_m"])))
    out["final_abs_error"] = float(abs(tel["w_ref"][-1] - tel["w_o"][-1])) if len(t) else None
    if all(k in tel for k in ("W_clutch", "W_mesh", "W_visc", "W_dry")):
        W = sum(np.asarray(tel[k], dtype=float) for k in ("W_clutch", "W_mesh", "W_visc", "W_dry"))
        out["energy_losses"] = float(W[-1] - W[0]) if len(t) else 0.0
    else:
        out["energy_losses"] = sum(_trapz(np.asarray(tel[k], dtype=float), t)
                                   for k in ("P_clutch", "P_mesh", "P_visc", "P_dry") if k in tel)
    travel = _trapz(np.abs(np.asarray(tel["w_o"], dtype=float)), t)
    e_motor = _trapz(np.maximum(np.asarray(tel["P_motor"], dtype=float), 0.0), t)
    out["energy_per_travel"] = e_motor / travel if travel > 0 else None
    c = np.asarray(tel["c_cmd"], dtype=float) if "c_cmd" in tel else np.array([])
    c = c[np.isfinite(c)]
    out["coupling_cmd_min"] = float(np.min(c)) if c.size else None
    out["coupling_cmd_max"] = float(np.max(c)) if c.size else None
    out["coupling_cmd_mean"] = float(np.mean(c)) if c.size else None
    e_all = np.asarray(tel["w_ref"], dtype=float) - np.asarray(tel.get("w_o_true", tel["w_o"]), dtype=float)
    out["rms_error_rate"] = float(np.sqrt(np.mean(np.gradient(e_all, t) ** 2))) if len(t) > 2 else None
    if "w_o_true" in tel:
        e = np.asarray(tel["w_ref"], dtype=float) - np.asarray(tel["w_o_true"], dtype=float)
        out["rms_error_true"] = float(np.sqrt(np.mean(e ** 2)))
        out["max_abs_error_true"] = float(np.max(np.abs(e)))
        out["settling_time_true"] = settling_time(t, e, np.asarray(tel["w_ref"])) if len(t) else None
        out["final_abs_error_true"] = float(abs(e[-1])) if len(e) else None
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in out.items()}


def format_table(metrics: Mapping[str, float | None], names=CONTRACT_METRICS) -> str:
    lines = []
    width = max(len(n) for n in names)
    for n in names:
        v = metrics.get(n)
        lines.append(f"{n:<{width}}  {'-' if v is None else f'{v:.6g}'}")
    return "\n".join(lines)


def sampled_power_balance(tel: Mapping[str, np.ndarray]) -> dict | None:
    """The power balance from the samples alone (a log has no energy integrals): per telemetry interval the
    finite-difference dE/dt against the interval's mean of P_motor - P_load - P_clutch (- P_mesh - P_visc -
    P_dry where the log has them), over the intervals whose both ends have every term finite (a service's
    rows before it drives have no load estimate). {"max_residual": W, "rms_residual": W, "relative": the largest
    of max |P_motor|,
    "intervals": used, "of": all, "terms": the extra terms}; None where no interval has them all."""
    need = ("t", "E", "P_motor", "P_load", "P_clutch")
    if not all(k in tel for k in need) or len(tel["t"]) < 2:
        return None
    a = {k: np.asarray(tel[k], dtype=float) for k in need}
    p = a["P_motor"] - a["P_load"] - a["P_clutch"]
    extra = ""
    for k in ("P_mesh", "P_visc", "P_dry"):
        if k in tel:
            p = p - np.asarray(tel[k], dtype=float)
            extra += f" - {k}"
    ok = np.isfinite(p) & np.isfinite(a["E"]) & np.isfinite(a["t"])
    dt = np.diff(a["t"])
    use = ok[1:] & ok[:-1] & (dt > 0)
    if not use.any():
        return None
    res = (np.diff(a["E"])[use] / dt[use]) - 0.5 * (p[1:] + p[:-1])[use]
    worst = float(np.max(np.abs(res)))
    pm = np.abs(a["P_motor"][ok])
    scale = float(np.max(pm)) if len(pm) else 0.0
    return {"max_residual": worst, "rms_residual": float(np.sqrt(np.mean(res ** 2))),
            "relative": worst / scale if scale > 0 else None, "intervals": int(use.sum()),
            "of": int(len(dt)), "terms": extra}
