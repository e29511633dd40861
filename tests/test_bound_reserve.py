"""The fixed start's end reserve given as a compared run's end state (solve's end_state), on the short
problem of tests/test_bound.py (0.2 s, one 5 N m pulse, 4 ms grid; the rigid drive, which converges
reliably from a fixed start)."""

from __future__ import annotations

import pytest

from hil.bound import solve
from hil.config import load_config
from hil.errors import HilError
from hil.scenario import parse_scenario

BAND, DT, CAP = 1.0, 0.004, 4.8  # rad/s, s, N m


def _pulse():
    return parse_scenario({"name": "pulse", "duration": 0.2, "initial": {"w_m": 40.0, "w_f": 40.0},
                           "reference": 40.0,
                           "load": {"table": [[0, 1.0], [0.05, 1.0], [0.06, 5.0], [0.1, 5.0], [0.11, 1.0]]}})


def test_a_smaller_end_reserve_never_costs_more_energy():
    """Fact: the least motor energy with the end allowed the reserve of a run that ended 1 rad/s slower is
    at most the one that must end as fast as it started (a constraint relaxed), and it uses the freedom:
    it ends below the start's speed; the end is then no slower than the given state."""
    cfg = load_config("paper-viscous")
    kw = dict(band=BAND, torque_cap=CAP, objective="energy", drive="rigid", dt=DT, periodic=False, cache=False)
    keep = solve(cfg, _pulse(), **kw)
    spent = solve(cfg, _pulse(), end_state=(39.0, 39.0), **kw)
    assert keep.ok and spent.ok, (keep.status, spent.status)
    assert spent.energy_motor <= keep.energy_motor + 1e-6
    assert spent.trajectories["w_f"][-1] >= 39.0 - 1e-6
    assert spent.trajectories["w_f"][-1] < 40.0 - 0.1
    with pytest.raises(HilError, match="end_state"):
        solve(cfg, _pulse(), end_state=(39.0, 39.0), band=BAND, drive="rigid", dt=DT, cache=False)
