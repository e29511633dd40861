"""What every claim check shares: the rules' thresholds (``RULES``), the check's view of an experiment's runs
(``Ctx``) and the small comparisons the rules are written in."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from hil.analysis.report import Finding
from hil.bench.catalog import Experiment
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


TRUE_OF = {"rms_error": "rms_error_true", "max_abs_error": "max_abs_error_true",
           "settling_time": "settling_time_true", "final_abs_error": "final_abs_error_true"}


def settled(metrics: Mapping[str, Any]) -> float | None:
    """The settling time of a run, of its true error where the bench has it (CAN backend: the measured one
    is quantised coarser than the band); None when the error does not end within the band."""
    return metrics.get("settling_time_true", metrics.get("settling_time"))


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

