"""The warm start of a bound on a periodic load: the periodic optimum of one load period, tiled.

A load (and reference) that repeats every P intervals of the grid (load-pulses: a pulse every 1.5 s) has a
periodic optimum over one period whose trajectory, repeated, satisfies the dynamics and every constraint of
the whole horizon at the same peak, except where the horizon is not a whole number of periods: load-pulses'
6.5 s are 4 1/3 periods, so the tiled guess ends at the period's phase 0.5 s, not at its start, and the whole
horizon's periodic condition (end = start) is the one constraint the guess violates (by the state's change
over that third of a period). The solve starts from it instead of from "the output on its reference, the
clutch engaged": measured on load-pulses, the one-period solve and the whole solve from the tiled guess
converge where the cold whole solve had not after 21 CPU minutes (docs/bound.md).
"""

from __future__ import annotations

import numpy as np

from hil.bound.nlp import Grid

MIN_PERIODS = 2  # a warm start is tiled only when the horizon holds at least this many periods


def load_period(grid: Grid, tol: float = 1e-9) -> int | None:
    """The least P (intervals) with the load and the reference at node k + P equal to those at node k for
    every node of the grid, P at most N / MIN_PERIODS; None if there is none (not periodic on this grid)."""
    N = grid.N
    for P in range(1, N // MIN_PERIODS + 1):
        if (np.max(np.abs(grid.T_L[P:] - grid.T_L[:-P])) <= tol
                and np.max(np.abs(grid.w_ref[P:] - grid.w_ref[:-P])) <= tol):
            return P
    return None


def tiled(traj: dict, N: int, P: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X (4, N+1), U (2, N), q (N)) of the whole grid from one period's optimum as replayed (its
    trajectories: P + 1 nodes): node k takes the period's node k mod P, interval k its interval k mod P; q
    (J) each interval's positive motor energy from the replay's energy state."""
    if len(traj["t"]) != P + 1:
        raise ValueError(f"the period's trajectory has {len(traj['t'])} nodes, not P + 1 = {P + 1}")
    Xp = np.vstack([traj["w_m"], traj["w_f"], traj["tau_m"], traj["i_clutch"]])
    Up = np.vstack([traj["tau_cmd"][:-1], traj["i_sp"][:-1]])
    qp = np.maximum(np.diff(traj["W_motor"]), 0.0)
    k = np.arange(N + 1) % P
    return Xp[:, k], Up[:, k[:-1]], qp[k[:-1]]
