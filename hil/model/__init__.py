"""The physics of docs/model.md: parameters, equations (one source), integrator."""

from hil.model import equations
from hil.model.integrator import AUX, IX, NX, STATE, Integrator, RunResult, choose_substeps, stiffness_rate
from hil.model.params import Params

__all__ = ["equations", "Params", "Integrator", "RunResult", "STATE", "IX", "NX", "AUX", "choose_substeps",
           "stiffness_rate"]
