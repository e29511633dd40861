"""The bound's tiled warm start (hil.bound.warm) and its ideal-coil clutch command, on short problems: a
train of two 5 N m pulses 0.2 s apart at a 4 ms grid (50 intervals a period), each solve a few seconds."""

from __future__ import annotations

import numpy as np
import pytest

from hil.bound import solve, warm
from hil.bound.nlp import coupling_control, current_of
from hil.bound.optimum import drive_params, grid_for
from hil.config import load_config
from hil.model import equations as eq
from hil.model.integrator import IX, Integrator, substeps_for
from hil.scenario import load_scenario, parse_scenario

BAND = 1.0  # rad/s
DT = 0.004  # s
PERIOD = 0.2  # s


def _train(periods: int = 2):
    table = []
    for k in range(periods):
        t = k * PERIOD
        table += [[t + 0.05, 1.0], [t + 0.06, 5.0], [t + 0.1, 5.0], [t + 0.11, 1.0]]
    return parse_scenario({"name": "train", "duration": periods * PERIOD, "initial": {"w_m": 40.0, "w_f": 40.0},
                           "reference": 40.0, "load": {"table": [[0.0, 1.0]] + table}})


@pytest.fixture(scope="module")
def cfg():
    return load_config("paper-viscous")


@pytest.fixture(scope="module")
def period(cfg):
    return solve(cfg, _train(1), band=BAND, drive="full", dt=DT, cache=False)


def test_the_load_pulse_scenario_repeats_every_one_and_a_half_seconds():
    """Fact: load-pulses' load (pulses at 0.5, 2.0, 3.5, 5.0 s) is 1.5 s periodic over all of its 6.5 s (the
    base before the first pulse is the end of the period before it), so its 2 ms grid repeats every 750
    intervals: 4 1/3 periods; a load with one pulse does not repeat."""
    grid = grid_for(load_scenario("load-pulses"), 0.002)
    assert warm.load_period(grid) == 750
    assert grid.N == 3250
    assert warm.load_period(grid_for(_train(1), DT)) is None


def test_the_ideal_coils_command_is_the_table_value_and_its_inverse_is_exact(cfg):
    """Fact: with an ideal coil the NLP commands the clutch's table value c, and the current it hands the
    integrator is the inverse table value: c(i(c)) = c across the table's kinks; with the coil lag the current
    stays the command (its state lags, the table is not inverted)."""
    p = drive_params(cfg, "full", coil_lag=False)
    assert coupling_control(p)
    assert not coupling_control(drive_params(cfg, "full", coil_lag=True))
    assert not coupling_control(drive_params(cfg, "rigid", coil_lag=False))
    c = np.linspace(p.table_y[0], p.table_y[-1], 1001)
    i = current_of(p, eq.NUMPY, c)
    assert np.all(np.diff(i) > 0) and i[0] == pytest.approx(0.0) and i[-1] == pytest.approx(p.i_max)
    assert np.max(np.abs(eq.clutch_capacity(p, eq.NUMPY, i) - c)) < 1e-12


def test_a_periodic_optimum_tiled_is_a_trajectory_of_the_whole_train_at_the_same_peak(cfg, period):
    """Fact: the load repeats, so the one-period periodic optimum's commands, repeated, run on the integrator
    from its start reproduce the tiled states at every node of two periods, keep the band and have its
    peak: a feasible point of the two-period problem."""
    assert period.ok, period.status
    scn = _train(2)
    grid = grid_for(scn, DT)
    P = warm.load_period(grid)
    assert P == round(PERIOD / DT)
    X, U, q = warm.tiled(period.trajectories, grid.N, P)
    p = drive_params(cfg, "full", False).replace(tau_max=period.torque_limit)
    integ = Integrator(p, DT, substeps_for(p, DT, 0, "--dt"))
    x = integ.initial_state(X[0, 0], X[1, 0], X[2, 0], X[3, 0], grid.T_L[0])
    worst = 0.0
    for k in range(grid.N):
        x = integ.step(x, float(U[0, k]), float(U[1, k]), float(grid.T_L[k]), float(grid.T_L[k + 1]))
        worst = max(worst, abs(x[IX["w_m"]] - X[0, k + 1]), abs(x[IX["w_f"]] - X[1, k + 1]))
    assert worst < 1e-6
    e = eq.output_speed(p, X[0], X[1]) - grid.w_ref
    assert np.max(np.abs(e)) <= BAND + 1e-6
    assert np.max(np.abs(U[0])) == pytest.approx(period.peak_tau_cmd, abs=1e-12)
    assert np.all(q >= 0)


def test_the_warm_started_train_is_no_worse_than_its_tiled_guess(cfg, period):
    """Fact: the tiled guess is feasible for the two-period problem, so its optimum's peak is at most the
    period's (IPOPT's tolerance); the result says it started from the tiled period."""
    r = solve(cfg, _train(2), band=BAND, drive="full", dt=DT, cache=False)
    assert r.ok, r.status
    assert r.warm_start.startswith("tiled")
    assert r.peak_tau_cmd <= period.peak_tau_cmd + 1e-5
