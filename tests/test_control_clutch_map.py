"""The clutch map inverse (coupling or torque demand + measured slip -> coil current) against the forward
laws of hil.model.equations, and the motor-torque inverse of the mesh loss."""

import math

import numpy as np
import pytest

from conftest import PAIRS, config_path
from hil.config import load_config
from hil.control.clutch_inverse import ClutchMap
from hil.control.common import motor_torque_for
from hil.model import Params, equations as eq
from hil.model.clutch import current_for_value

SLIPS = (-40.0, -7.5, -1.3, -0.2, 0.0, 0.05, 0.8, 3.0, 25.0)


def _map(name, floor=1.0):
    cfg = load_config(config_path(name))
    p = Params.from_config(cfg)
    return cfg, p, ClutchMap(p, floor)


@pytest.mark.parametrize("name", PAIRS)
def test_table_inverse_matches_the_model_inverse(name):
    """The scalar hot-path inverse is the same function as hil.model.clutch.current_for_value: the
    smallest current reaching a table value, saturated to [0, current_max]."""
    _, p, cm = _map(name)
    ys = np.linspace(-1.0, max(p.table_y) * 1.2, 257)
    ref = current_for_value(p, ys)
    got = np.array([cm.current_for_value(float(y)) for y in ys])
    assert np.allclose(got, ref, rtol=0, atol=1e-12)
    assert got.min() >= 0.0 and got.max() <= p.i_max


@pytest.mark.parametrize("name", ("paper-viscous", "mr-servo"))
def test_coupling_demand_reproduces_c_times_slip(name):
    """Viscous and MR: the current found for a coupling c at slip s makes the forward law give T_c = c s
    exactly, for every c the clutch can reach at that slip (the MR off-state torque T_y(0) and the
    saturation at current_max bound what is reachable)."""
    cfg, p, cm = _map(name)
    checked = 0
    for s in SLIPS:
        for c in np.linspace(cfg.clutch.coupling_min, cfg.clutch.coupling_max, 23):
            i = cm.for_coupling(float(c), s)
            assert 0.0 <= i <= p.i_max
            T = eq.clutch_torque_smooth(p, eq.FLOAT, i, s)
            lo = cm.coupling_of(0.0, s)  # what the clutch does at 0 A
            hi = cm.coupling_of(p.i_max, s)
            if lo + 1e-9 < c < hi - 1e-9:
                assert T == pytest.approx(c * s, rel=1e-9, abs=1e-12)
                checked += 1
            else:  # saturated: the nearest reachable coupling
                assert T == pytest.approx(min(max(c, lo), hi) * s, rel=1e-9, abs=1e-12)
    assert checked > 50


def test_friction_coupling_demand_emulates_viscous_law_outside_the_floor():
    """Friction clutch: slipping faster than slip_floor it carries T_cap sign(s) = c s; nearer to zero
    slip its capacity is c * slip_floor, so a stuck clutch holds instead of being released."""
    cfg, p, cm = _map("friction-plate", floor=1.0)
    for s in SLIPS:
        for c in (0.05, 0.3, 1.0, 2.0):
            i = cm.for_coupling(c, s)
            cap = eq.clutch_capacity(p, eq.FLOAT, i)
            want = c * max(abs(s), 1.0)
            assert cap == pytest.approx(min(want, max(p.table_y)), rel=1e-9)
            if abs(s) > 1.0 and want < max(p.table_y):
                assert cm.torque(i, s) == pytest.approx(c * s, rel=1e-9)


@pytest.mark.parametrize("name", PAIRS)
def test_torque_demand_reproduces_torque_or_releases(name):
    """A torque demand T_c with T_c s >= 0 is met by the forward law (within capacity); one against the
    slip cannot be met by a dissipative clutch and releases it (0 A)."""
    _, p, cm = _map(name, floor=0.5)
    for s in (-12.0, -2.0, 2.0, 9.0):
        for T in (0.3, 1.5, 4.0):
            T_s = math.copysign(T, s)
            i = cm.for_torque(T_s, s)
            got = cm.torque(i, s)
            i_hi = p.i_max
            if abs(cm.torque(i_hi, s)) > T + 1e-9 and abs(cm.torque(0.0, s)) < T - 1e-9:
                assert got == pytest.approx(T_s, rel=1e-9)
            assert got * s >= 0.0
            assert cm.for_torque(-T_s, s) == 0.0


def test_stuck_friction_clutch_holds_torque_of_either_sign():
    """Near zero slip a friction clutch holds either direction: the capacity asked for is |T_c|."""
    _, p, cm = _map("friction-plate", floor=0.5)
    for T in (-3.0, 3.0):
        assert eq.clutch_capacity(p, eq.FLOAT, cm.for_torque(T, 0.1)) == pytest.approx(3.0, rel=1e-9)


@pytest.mark.parametrize("name", PAIRS)
def test_coupling_of_inverts_for_coupling(name):
    """coupling_of(i, s), the coupling a current realises, is the inverse of for_coupling where the
    table is strictly increasing (what the predictive strategy uses to know the acting coupling)."""
    cfg, p, cm = _map(name)
    for s in SLIPS:
        for c in (0.3, 0.9, 1.5):
            i = cm.for_coupling(c, s)
            if 0.0 < i < p.i_max:
                assert cm.coupling_of(i, s) == pytest.approx(c, rel=1e-9)


@pytest.mark.parametrize("name", PAIRS)
def test_current_is_monotone_in_the_demand(name):
    """More coupling (or more torque) never asks for less current, and the result is always within
    [0, current_max], also for NaN and negative demands."""
    _, p, cm = _map(name)
    for s in (-5.0, 0.0, 5.0):
        cur = [cm.for_coupling(c, s) for c in np.linspace(0.0, 3.0, 61)]
        assert all(b >= a - 1e-12 for a, b in zip(cur, cur[1:]))
    for bad in (math.nan, -1.0, 1e9):
        assert 0.0 <= cm.for_coupling(bad, 1.0) <= p.i_max
        assert 0.0 <= cm.for_torque(bad, 1.0) <= p.i_max


@pytest.mark.parametrize("w_m", (-300.0, -0.05, 0.0, 0.02, 50.0))
def test_motor_torque_for_inverts_the_mesh_loss(w_m):
    """tau_e = tau - (1 - eta)|tau| sg(w_m) is monotone in tau, so the feedforward's inverse is exact."""
    p = Params.from_config(load_config(config_path("paper-viscous")))
    for tau_e in (-5.0, -0.3, 0.0, 0.4, 6.9):
        tau = motor_torque_for(p, tau_e, w_m)
        assert eq.effective_torque(p, eq.FLOAT, tau, w_m) == pytest.approx(tau_e, rel=1e-12, abs=1e-15)
