"""The predictive warm-up: each distinct predictive solver the coming runs need, built (and compiled, when
the compile mode asks for it and the disk cache lacks it) once in this process before parallel workers
start, so they load it from the cache instead of compiling it side by side.

The generated solver (``hil.control.rti.solver_function``) is keyed only by its structure: horizon N, RK4
substeps per stage and the coil-lag state, and the compile mode; the model's numbers and the weights are
its run-time input ``theta``, so one solver serves every run of that structure (the substeps follow the
stiffness of the run's coupling range and inertias and the control period the run uses: simulation.dt
offline, service.rate_hz on the CAN backend).

    key = solver_structure(cfg, variant, "offline")            # (N, substeps, coil lag, compile) or None
    built = warm_up([(cfg, variant, "can", None), ...])        # what was built: one record per structure
"""

from __future__ import annotations

from typing import Any, Iterable

from hil.bench.runner import control_period, variant_config
from hil.config import Config
from hil.scenario import Variant

# one coming run: (config, variant, backend, predictive compile mode or None for the config's)
Run = tuple[Config, Variant, str, "str | None"]


def solver_structure(cfg: Config, variant: Variant, backend: str,
                     predictive_compile: str | None = None) -> tuple[int, int, bool, str] | None:
    """(N, substeps, coil lag, compile mode): the key of the predictive solver a run uses
    (``hil.control.rti.solver_function``), None for other strategies."""
    if variant.strategy != "predictive":
        return None
    from hil.control.common import resolve_plant
    from hil.control.rti import stage_substeps, uses_coil_lag
    from hil.model import Params

    vcfg = variant_config(cfg, variant, predictive_compile)
    plant = resolve_plant(vcfg, control_period(vcfg, backend), p=Params.from_config(vcfg))
    pc = vcfg.control.predictive
    return pc.horizon, stage_substeps(plant, pc), uses_coil_lag(plant, pc), pc.compile


def warm_up(runs: Iterable[Run]) -> list[dict[str, Any]]:
    """Build each distinct predictive solver of the runs once in this process; what was built (structure,
    compiled or not, the library or why not, how many runs use it), in the order of first use."""
    from hil.control import rti

    keys = [k for k in (solver_structure(*r) for r in runs) if k is not None]
    out: list[dict[str, Any]] = []
    for key in dict.fromkeys(keys):  # distinct, in run order
        _, _, compiled, note = rti.solver_function(*key)
        N, nsub, lag, mode = key
        out.append({"horizon": N, "substeps": nsub, "coil_lag": lag, "compile": mode, "compiled": compiled,
                    "note": note, "tasks": keys.count(key)})
    return out
