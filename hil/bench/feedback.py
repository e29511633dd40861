"""The feedback study of the bench report: what the strategies' speeds through CAN cost in tracking, by the
drives' speed estimate (``drivers.*.speed_estimator``: the M-method's 1.53 rad/s quanta or a PLL's smooth
but late speed) and the controller's estimator (``service.estimator.kind``: ``held``, the frames as they
come, or ``kalman``, the filter on hil.model): Experiments 1 and 5, predictive (B) and baseline, each
through the CAN backend (lockstep) in the four combinations, beside the same run offline (the strategy
on the model's own speeds). The measure is the tracking error from the plant's true output speed
(``rms_error_true``) and its ratio to the offline run's; the peak torque demand shows the quantisation
noise the strategy turns into torque.

``feedback_study`` gives the runs (``hil.bench.studies.StudyRun`` with their own backend), run with the
experiments' tasks; ``feedback_section`` the report's table from their rows (``hil.bench.studies.rows``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Mapping, Sequence

from hil.bench.studies import StudyRun
from hil.config import Config
from hil.scenario import Scenario, Variant

SCENARIOS = ("exp1", "exp5")
STRATEGIES = ("predictive", "baseline")
DRIVES = ("m_method", "pll")
ESTIMATORS = ("held", "kalman")
METRICS = ("rms_error", "rms_error_true", "peak_tau_cmd", "max_abs_error_true")


def with_feedback(cfg: Config, drives: str, estimator: str) -> Config:
    """``cfg`` with every drive reporting ``drives``' speed estimate and the service's ``estimator``."""
    d = cfg.drivers
    drivers = replace(d, motor=replace(d.motor, speed_estimator=drives),
                      encoder=replace(d.encoder, speed_estimator=drives))
    service = replace(cfg.service, estimator=replace(cfg.service.estimator, kind=estimator))
    return replace(cfg, drivers=drivers, service=service)


def can_available() -> bool:
    """The CAN backend can run here (hil.service and firmware_sim present)."""
    try:
        from hil.bench.can_backend import _firmware_api, _service_api

        _service_api()
        _firmware_api()
    except Exception:  # HilError: firmware_sim (or the service) absent on this PC
        return False
    return True


def feedback_study(cfg: Config, scenarios: Mapping[str, Scenario]) -> list[StudyRun]:
    """The study's runs (none where the CAN backend is absent): per scenario and strategy the offline run,
    then the four CAN runs (drives x estimator)."""
    if not can_available():
        return []
    out = []
    for key in SCENARIOS:
        if key not in scenarios:
            continue
        for strategy in STRATEGIES:
            v = Variant(strategy, strategy)
            out.append(StudyRun("feedback", f"{strategy}: offline", key, cfg, scenarios[key], v, backend="offline",
                                metrics=METRICS))
            for drives in DRIVES:
                for est in ESTIMATORS:
                    out.append(StudyRun("feedback", f"{strategy}: {drives} + {est}", key,
                                        with_feedback(cfg, drives, est), scenarios[key], v, backend="can",
                                        metrics=METRICS))
    return out


def feedback_section(rows: Sequence[dict[str, Any]], cfg: Config) -> list[str]:
    """The report's table: true RMS tracking error through CAN and its ratio to offline, peak torque."""
    from hil.analysis.report import fmt
    from hil.bench.catalog import experiment

    fb = [r for r in rows if r["study"] == "feedback"]
    if not fb:
        return []
    d = cfg.drivers
    L = ["## Feedback through CAN: the drives' speed estimate and the controller's estimator", "",
         f"Through CAN the strategies see the drives' speeds: the M-method (the count difference over one period, "
         f"quanta of 2 pi / ({cfg.motor.encoder_cpr} counts x 1 ms) = "
         f"{6.283185307179586 / (cfg.motor.encoder_cpr * cfg.service.period):.2f} rad/s) or a tracking PLL "
         f"(ODrive's, bandwidth {d.motor.pll_bandwidth:g} rad/s: smooth, about {2e3 / d.motor.pll_bandwidth:.1f} ms "
         "late), taken as they come (`held`) or through the Kalman filter on the model (`kalman`, "
         "`service.estimator`, docs/estimator.md). RMS e true: from the plant's true output speed; x offline: "
         "its ratio to the same run on the model's own speeds; the first cycles through CAN wait for the drives "
         "to enable (about 10 ms without torque), which alone adds a few hundredths of a rad/s here.", ""]
    scns = list(dict.fromkeys(r["scenario"] for r in fb))
    L.append("| strategy: drives + estimator | " + " | ".join(
        f"{experiment(k).short}: RMS e true / x offline / peak tau_cmd" for k in scns) + " |")
    L.append("|---|" + "---:|" * len(scns))
    offline = {(r["scenario"], r["setting"].split(":")[0]): r["metrics"].get("rms_error") for r in fb
               if r["setting"].endswith(": offline")}
    for setting in dict.fromkeys(r["setting"] for r in fb):
        cells = []
        strategy = setting.split(":")[0]
        for k in scns:
            r = next((x for x in fb if x["setting"] == setting and x["scenario"] == k), None)
            m = r["metrics"] if r else {}
            e = m.get("rms_error_true")
            if e is None:
                e = m.get("rms_error")  # the offline run: the model's own speeds are true
            ref = offline.get((k, strategy))
            ratio = e / ref if e is not None and ref else None
            cells.append(f"{fmt(e)} / {fmt(ratio)} / {fmt(m.get('peak_tau_cmd'))}")
        L.append(f"| {setting} | " + " | ".join(cells) + " |")
    L.append("")
    return L
