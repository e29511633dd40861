"""The bound's answers kept on disk: a solve costs seconds to minutes, so `hil experiments` and the bench
look an answer up before solving. Under the compile cache (hil.codegen.cache_dir()/bound/), one .npz per
answer, keyed by a hash of everything the solve depends on: the drive's parameters, the grid's reference
and load samples, the substeps, the options, the CasADi version and this module's FORMAT. A file that
cannot be read is ignored (solved again); a cache that cannot be written is skipped (one debug line)."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import threading
from pathlib import Path

import numpy as np

FORMAT = 4  # bump when the NLP or the result's meaning changes: old answers are then never used
_log = logging.getLogger("hil.bound")


def folder() -> Path:
    from hil.codegen import cache_dir

    return cache_dir() / "bound"


def key(p, grid, substeps: int, i_held, initial, speed_max: float, max_iter: int, **args) -> str:
    import casadi as ca

    from hil.bound import nlp

    h = hashlib.sha256()
    meta = {"format": FORMAT, "casadi": ca.__version__, "clutch": p.clutch, "substeps": substeps, "i_held": i_held,
            "initial": list(initial), "speed_max": speed_max, "max_iter": max_iter, "reg": [nlp.REG, nlp.REG_RATE],
            "margin": nlp.POWER_MARGIN, **{k: v for k, v in sorted(args.items())}}
    h.update(json.dumps(meta, sort_keys=True, default=float).encode())
    for arr in (p.vector(), grid.t, grid.w_ref, grid.T_L):
        h.update(np.ascontiguousarray(arr, dtype=float).tobytes())
    return h.hexdigest()[:20]


def load(k: str):
    """The BoundResult stored under k, or None."""
    from hil.bound.result import BoundResult

    path = folder() / f"{k}.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            traj = {n[2:]: np.array(z[n]) for n in z.files if n.startswith("t_")}
        meta["flywheel_speed_range"] = tuple(meta["flywheel_speed_range"])
        meta["cached"] = True
        return BoundResult(trajectories=traj, **meta)
    except (OSError, ValueError, KeyError, TypeError):  # absent, torn or of another layout: solved again
        return None


def store(k: str, res) -> None:
    from dataclasses import fields

    meta = {f.name: getattr(res, f.name) for f in fields(res) if f.name not in ("trajectories", "cached")}
    try:
        d = folder()
        d.mkdir(parents=True, exist_ok=True)
        tmp = d / f"{k}.{os.getpid()}.{threading.get_ident()}.tmp.npz"
        np.savez(tmp, meta=json.dumps(meta), **{f"t_{n}": v for n, v in res.trajectories.items()})
        os.replace(tmp, d / f"{k}.npz")
    except OSError as exc:
        _log.debug("bound cache not written (%s)", exc)
