"""Reports: telemetry and metrics -> Markdown. Works on bench runs and on real service logs alike (only
the telemetry contract's columns are needed; extras are used when present).

    extended_metrics(tel, torque_max, power_max)   # the bench's extra metrics (added to the contract's)
    metrics_table({"A": metrics_a, "B": metrics_b})  # Markdown table, configurations side by side
    Finding(claim, observed, verdict)               # one checked claim; render_findings(...) lists them
    telemetry_report(runs, out_dir, torque_max)     # report.md + plots for any set of telemetry (logs)

Extra metrics (SI units), beside hil.analysis.metrics.CONTRACT_METRICS:

* saturation_fraction: fraction of time the delivered |tau_m| is at the motor's limit
  min(torque_max, power_max / |w_m|) (within 0.5 %): how long the motor works at its limit, whatever
  the strategy demanded (a strategy that bounds its own demand has violation_indicator 0 by design).
* rms_flywheel_power: RMS of P_fw (W); energy_flywheel_released / energy_flywheel_stored: integrals of
  max(P_fw, 0) and max(-P_fw, 0) (J).
* peak_load_power: max |P_load| (W).
* peak_slip: max |w_f - w_o| (rad/s); peak_motor_speed: max |w_m| (rad/s).
* final_abs_error: |w_ref - w_o| at the last sample (rad/s): whether a run ended on track.
* rms_error_true, max_abs_error_true: the tracking error from the plant's true output speed, when the
  telemetry has the bench's ``w_o_true`` column (a CAN bench run: the contract's rms_error then comes
  from the measured, encoder-quantised speed).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from hil.analysis.metrics import CONTRACT_METRICS, compute_metrics

EXTRA_METRICS = ("saturation_fraction", "rms_flywheel_power", "energy_flywheel_released",
                 "energy_flywheel_stored", "peak_load_power", "peak_slip", "peak_motor_speed", "final_abs_error")

UNITS = {
    "rms_error": "rad/s", "max_abs_error": "rad/s", "settling_time": "s", "peak_tau_cmd": "N m",
    "peak_tau_m": "N m", "peak_motor_power": "W", "violation_indicator": "-", "energy_motor": "J",
    "energy_regenerated": "J", "energy_clutch_heat": "J", "energy_load": "J", "energy_balance_error": "-",
    "power_balance_error": "-", "peak_clutch_torque": "N m", "peak_flywheel_power": "W", "duration": "s",
    "saturation_fraction": "-", "rms_flywheel_power": "W", "energy_flywheel_released": "J",
    "energy_flywheel_stored": "J", "peak_load_power": "W", "peak_slip": "rad/s", "rms_error_true": "rad/s",
    "peak_motor_speed": "rad/s", "final_abs_error": "rad/s",
    "max_abs_error_true": "rad/s",
}

# The table of every experiment: the contract's metrics, then the extras that explain them.
TABLE_METRICS = CONTRACT_METRICS + ("energy_regenerated", "peak_clutch_torque", "peak_flywheel_power") + EXTRA_METRICS \
    + ("rms_error_true", "max_abs_error_true")


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def torque_limit(w_m: np.ndarray, torque_max: float, power_max: float | None) -> np.ndarray:
    """min(torque_max, power_max / |w_m|) per sample (N m)."""
    w = np.abs(np.asarray(w_m, dtype=float))
    if power_max is None or power_max <= 0:
        return np.full(w.shape, float(torque_max))
    with np.errstate(divide="ignore"):
        return np.minimum(float(torque_max), np.where(w > 0, power_max / np.maximum(w, 1e-300), np.inf))


def extended_metrics(tel: Mapping[str, np.ndarray], torque_max: float,
                     power_max: float | None = None) -> dict[str, float | None]:
    t = np.asarray(tel["t"], dtype=float)
    out: dict[str, float | None] = {}
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    tau_m = np.abs(np.asarray(tel["tau_m"], dtype=float))
    limit = torque_limit(tel["w_m"], torque_max, power_max)
    at = tau_m >= 0.995 * limit
    out["saturation_fraction"] = float(np.sum(at[:-1] * np.diff(t)) / duration) if duration > 0 else float(np.mean(at))
    P_fw = np.asarray(tel["P_fw"], dtype=float)
    out["rms_flywheel_power"] = float(np.sqrt(np.mean(P_fw ** 2)))
    out["energy_flywheel_released"] = _trapz(np.maximum(P_fw, 0.0), t)
    out["energy_flywheel_stored"] = _trapz(np.maximum(-P_fw, 0.0), t)
    out["peak_load_power"] = float(np.max(np.abs(tel["P_load"])))
    out["peak_slip"] = float(np.max(np.abs(np.asarray(tel["w_f"]) - np.asarray(tel["w_o"]))))
    out["peak_motor_speed"] = float(np.max(np.abs(tel["w_m"])))
    out["final_abs_error"] = float(abs(tel["w_ref"][-1] - tel["w_o"][-1])) if len(t) else None
    if "w_o_true" in tel:
        e = np.asarray(tel["w_ref"], dtype=float) - np.asarray(tel["w_o_true"], dtype=float)
        out["rms_error_true"] = float(np.sqrt(np.mean(e ** 2)))
        out["max_abs_error_true"] = float(np.max(np.abs(e)))
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in out.items()}


def fmt(v: float | None, digits: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if v == 0:
        return "0"
    if not math.isfinite(v):
        return str(v)
    a = abs(v)
    if a >= 1e5 or a < 1e-3:
        return f"{v:.{digits - 1}e}"
    return f"{v:.{digits}g}"


def metrics_table(columns: Mapping[str, Mapping[str, float | None]], names: Sequence[str] = TABLE_METRICS,
                  best: Mapping[str, str] | None = None) -> str:
    """Markdown table: one row per metric, one column per configuration. ``best`` maps a metric to
    "min" or "max": the best column of that row is set in bold."""
    labels = list(columns)
    head = "| metric | unit | " + " | ".join(labels) + " |"
    sep = "|---|---|" + "---:|" * len(labels)
    rows = [head, sep]
    for n in names:
        if not any(n in columns[lab] for lab in labels):
            continue
        vals = [columns[lab].get(n) for lab in labels]
        cells = [fmt(v) for v in vals]
        rule = (best or {}).get(n)
        numeric = [v for v in vals if isinstance(v, (int, float)) and v is not None]
        if rule and len(numeric) > 1 and len(set(numeric)) > 1:
            target = min(numeric) if rule == "min" else max(numeric)
            cells = [f"**{c}**" if v == target else c for c, v in zip(cells, vals)]
        rows.append(f"| `{n}` | {UNITS.get(n, '')} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


@dataclass
class Finding:
    """A claim checked against the runs: what was claimed, what the runs show, and the verdict
    (True: reproduced, False: not reproduced, None: not decidable here); why: the reason when known."""

    claim: str
    observed: str
    verdict: bool | None
    why: str = ""
    source: str = ""  # where the claim is made (e.g. "paper, Experiment 1")

    @property
    def mark(self) -> str:
        return {True: "reproduced", False: "NOT reproduced", None: "not decidable"}[self.verdict]

    def to_json(self) -> dict:
        return {"claim": self.claim, "observed": self.observed, "verdict": self.mark, "why": self.why,
                "source": self.source}


def render_findings(findings: Iterable[Finding]) -> str:
    lines = []
    for f in findings:
        line = f"- **{f.mark}**: {f.claim} — {f.observed}."
        if f.why:
            line += f" {f.why}"
        lines.append(line)
    return "\n".join(lines)


def findings_summary(rows: Iterable[tuple[str, Finding]]) -> str:
    out = ["| where | claim | verdict | what the runs show |", "|---|---|---|---|"]
    for where, f in rows:
        out.append(f"| {where} | {f.claim} | {f.mark} | {f.observed} |")
    return "\n".join(out)


def image(path: str, alt: str, base: str) -> str:
    return f"![{alt}]({os.path.relpath(path, base)})"


def telemetry_report(runs: Mapping[str, Mapping[str, np.ndarray]], out_dir: str, torque_max: float,
                     power_max: float | None = None, title: str = "Telemetry report",
                     rms_window: float = 1.0) -> str:
    """report.md (metrics side by side, the standard plots) for any set of telemetry, e.g. service logs
    read with hil.analysis.telemetry.read_csv. Returns the report's path."""
    from hil.analysis import plots

    os.makedirs(out_dir, exist_ok=True)
    columns = {}
    for label, tel in runs.items():
        m = dict(compute_metrics(tel, torque_max))
        m.update(extended_metrics(tel, torque_max, power_max))
        columns[label] = m
    lines = [f"# {title}", "", metrics_table(columns), ""]
    made = plots.standard_plots(runs, out_dir, "log", torque_max=torque_max, power_max=power_max,
                                rms_window=rms_window)
    if made.error:
        lines += [f"(plots skipped: {made.error})", ""]
    for path, caption in made.files:
        lines += [f"{caption}", "", image(path, caption, out_dir), ""]
    path = os.path.join(out_dir, "report.md")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines))
    return path
