"""The equations of docs/model.md, written once.

Every function takes the parameters ``p`` (a ``Params`` or its symbolic view) and an ``ops`` backend
(``FLOAT``, ``NUMPY`` or ``casadi_ops()``), so the same lines give Python floats for the controllers,
numpy arrays for telemetry and CasADi expressions for the plant integrator and the predictive
controller. Units: rad/s, N m, W, J, A, s.

State x = (w_m, w_f): motor (sun) and flywheel (ring) speeds; w_o = a w_m + b w_f (Willis).
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np


def _if_else_float(cond, a, b):
    return a if cond else b


FLOAT = SimpleNamespace(
    tanh=math.tanh, fabs=abs, fmin=min, fmax=max, exp=math.exp, sign=lambda v: math.copysign(1.0, v) if v else 0.0,
    if_else=_if_else_float,
)
NUMPY = SimpleNamespace(tanh=np.tanh, fabs=np.abs, fmin=np.minimum, fmax=np.maximum, exp=np.exp, sign=np.sign,
                        if_else=np.where)
_CASADI = None


def casadi_ops() -> SimpleNamespace:
    global _CASADI
    if _CASADI is None:
        import casadi as ca

        _CASADI = SimpleNamespace(tanh=ca.tanh, fabs=ca.fabs, fmin=ca.fmin, fmax=ca.fmax, exp=ca.exp, sign=ca.sign,
                                  if_else=ca.if_else)
    return _CASADI


# --- kinematics -----------------------------------------------------------------------------------
def output_speed(p, w_m, w_f):
    """Willis: w_o = a w_m + b w_f."""
    return p.a * w_m + p.b * w_f


def slip(p, w_m, w_f):
    """Clutch slip s = w_f - w_o = a (w_f - w_m), rad/s."""
    return p.a * (w_f - w_m)


def sg(p, ops, w):
    """Smooth sign tanh(w / w_eps) of the Coulomb and mesh terms."""
    return ops.tanh(w / p.w_eps)


_tanh = math.tanh  # the FLOAT fast paths below: FLOAT.tanh bound once


# --- tables and clutch laws ----------------------------------------------------------------------
def table_segments(xs, ys) -> tuple[tuple[float, float, float], ...]:
    """A table's segments (x_k, dx_k, slope_k) for table_value's FLOAT path, for a caller that looks the same
    table up every cycle: slope_k = (ys[k+1] - ys[k]) / dx_k is the quotient table_value forms, formed once."""
    return tuple((float(xs[k]), float(xs[k + 1] - xs[k]), float((ys[k + 1] - ys[k]) / (xs[k + 1] - xs[k])))
                 for k in range(len(xs) - 1))


def table_value(ops, xs, ys, x, segments=None):
    """Piecewise-linear table y(x), held constant outside [xs[0], xs[-1]] (xs strictly increasing). With
    FLOAT (the 1 kHz hot path) the same sum stops at the first segment x does not reach: the rest add
    zero (nan stays nan); ``segments`` (FLOAT only: table_segments(xs, ys)) gives it the slopes formed
    once, the same numbers in the same order."""
    if ops is FLOAT:
        if x != x:
            return x
        y = ys[0]
        if segments is not None:
            for x0, dx, slope in segments:
                d = x - x0
                if d <= 0.0:
                    break
                y = y + slope * (d if d < dx else dx)
            return y
        for k in range(len(xs) - 1):
            d = x - xs[k]
            if d <= 0.0:
                break
            dx = xs[k + 1] - xs[k]
            y = y + (ys[k + 1] - ys[k]) / dx * (d if d < dx else dx)
        return y
    y = ys[0]
    for k in range(len(xs) - 1):
        dx = xs[k + 1] - xs[k]
        y = y + (ys[k + 1] - ys[k]) / dx * ops.fmin(ops.fmax(x - xs[k], 0.0), dx)
    return y


def clutch_capacity(p, ops, i, segments=None):
    """The clutch's table value at current i: c(i) (viscous), T_y(i) (mr) or T_cap(i) (friction).
    ``segments``: table_segments(p.table_x, p.table_y) for a caller that asks every cycle (FLOAT only)."""
    return table_value(ops, p.table_x, p.table_y, i, segments)


def clutch_torque_smooth(p, ops, i, s, segments=None):
    """T_c(i, s) for the laws that are functions of the slip (viscous, mr); N m, T_c s >= 0."""
    if p.clutch == "viscous":
        return clutch_capacity(p, ops, i, segments) * s
    if p.clutch == "mr":
        return clutch_capacity(p, ops, i, segments) * ops.tanh(s / p.s_eps) + p.c_v * s
    raise ValueError("the friction clutch torque depends on its stick/slip mode: use friction_torque")


# --- motor ---------------------------------------------------------------------------------------
def torque_limit(p, ops, w_m):
    """The motor's torque limit min(tau_max, P_max / |w_m|), N m: |tau_m| <= it. The one definition, for
    the plant, the strategies, the service's output and the reports. With FLOAT (the 1 kHz hot path)
    the same by one comparison: no division below the corner speed P_max / tau_max, nan for a nan
    speed."""
    if ops is FLOAT:
        aw = abs(w_m)
        return p.tau_max if aw * p.tau_max <= p.P_max else p.P_max / aw
    return ops.fmin(p.tau_max, p.P_max / ops.fmax(ops.fabs(w_m), 1e-9))


def limit_torque(p, ops, tau, w_m):
    lim = torque_limit(p, ops, w_m)
    return ops.fmin(ops.fmax(tau, -lim), lim)


def effective_torque(p, ops, tau_m, w_m):
    """Torque after mesh losses, dissipative in both power quadrants: tau_m - (1-eta)|tau_m| sg(w_m). With
    FLOAT (the 1 kHz hot path) the same expression without the backend's indirections."""
    if ops is FLOAT:
        return tau_m - (1.0 - p.eta) * abs(tau_m) * _tanh(w_m / p.w_eps)
    return tau_m - (1.0 - p.eta) * ops.fabs(tau_m) * sg(p, ops, w_m)


# --- dynamics ------------------------------------------------------------------------------------
def generalized_forces(p, ops, w_m, w_f, tau_m, T_c, T_L):
    """Per-body torques (Q_m, Q_f, Q_o) of model.md before the Willis constraint is eliminated. With FLOAT
    (the 1 kHz hot path) the same expressions in the same order, the calls inlined (sg(w_m) once: the mesh
    and the Coulomb term take the same value)."""
    if ops is FLOAT:
        w_eps = p.w_eps
        w_o = p.a * w_m + p.b * w_f
        sg_m = _tanh(w_m / w_eps)
        Q_m = (tau_m - (1.0 - p.eta) * abs(tau_m) * sg_m) - p.b_m * w_m - p.T_dm * sg_m
        Q_f = -p.b_f * w_f - p.T_df * _tanh(w_f / w_eps) - T_c
        Q_o = -T_L - p.b_o * w_o - p.T_do * _tanh(w_o / w_eps) + T_c
        return Q_m, Q_f, Q_o
    w_o = output_speed(p, w_m, w_f)
    Q_m = effective_torque(p, ops, tau_m, w_m) - p.b_m * w_m - p.T_dm * sg(p, ops, w_m)
    Q_f = -p.b_f * w_f - p.T_df * sg(p, ops, w_f) - T_c
    Q_o = -T_L - p.b_o * w_o - p.T_do * sg(p, ops, w_o) + T_c
    return Q_m, Q_f, Q_o


def accelerations(p, Q_m, Q_f, Q_o):
    """Solve M dx/dt = Q = [Q_m + a Q_o, Q_f + b Q_o] for (dw_m, dw_f) (2x2, closed form)."""
    a, b = p.a, p.b
    M11 = p.J_m + a * a * p.J_o
    M12 = a * b * p.J_o
    M22 = p.J_f + b * b * p.J_o
    q1 = Q_m + a * Q_o
    q2 = Q_f + b * Q_o
    det = M11 * M22 - M12 * M12
    return (M22 * q1 - M12 * q2) / det, (M11 * q2 - M12 * q1) / det


def locked(p, ops, w_m, w_f, tau_m, T_L):
    """Rigid body of a stuck clutch (w_m = w_f = w_o): its acceleration and the torque T_stick the
    clutch must carry to keep the slip at zero."""
    Q_m, Q_f, Q_o = generalized_forces(p, ops, w_m, w_f, tau_m, 0.0, T_L)
    alpha = (Q_m + Q_f + Q_o) / (p.J_m + p.J_f + p.J_o)
    T_stick = ((p.J_m + p.a * p.J_o) * alpha - Q_m - p.a * Q_o) / p.a
    return alpha, T_stick


def derivatives(p, ops, w_m, w_f, tau_m, T_c, T_L):
    """dx/dt for a given clutch torque."""
    return accelerations(p, *generalized_forces(p, ops, w_m, w_f, tau_m, T_c, T_L))


def internal_reaction(p, ops, w_m, w_f, tau_m, T_c, T_L, dw_m, dw_f):
    """lambda = J_o dw_o/dt - Q_o, the torque the gear gives the carrier; sun gets -a lambda, ring -b lambda."""
    _, _, Q_o = generalized_forces(p, ops, w_m, w_f, tau_m, T_c, T_L)
    return p.J_o * (p.a * dw_m + p.b * dw_f) - Q_o


# --- energy and power ----------------------------------------------------------------------------
def kinetic_energy(p, w_m, w_f):
    """E = 1/2 (J_m w_m^2 + J_f w_f^2 + J_o w_o^2), J."""
    w_o = output_speed(p, w_m, w_f)
    return 0.5 * (p.J_m * w_m * w_m + p.J_f * w_f * w_f + p.J_o * w_o * w_o)


POWER_TERMS = ("P_motor", "P_mesh", "P_load", "P_clutch", "P_visc", "P_dry")


def powers(p, ops, w_m, w_f, tau_m, T_c, T_L):
    """The power terms of model.md, W: dE/dt = P_motor - P_mesh - P_load - P_clutch - P_visc - P_dry."""
    w_o = output_speed(p, w_m, w_f)
    s = w_f - w_o
    return {
        "P_motor": tau_m * w_m,
        "P_mesh": (1.0 - p.eta) * ops.fabs(tau_m) * sg(p, ops, w_m) * w_m,
        "P_load": T_L * w_o,
        "P_clutch": T_c * s,
        "P_visc": p.b_m * w_m * w_m + p.b_f * w_f * w_f + p.b_o * w_o * w_o,
        "P_dry": (p.T_dm * sg(p, ops, w_m) * w_m + p.T_df * sg(p, ops, w_f) * w_f
                  + p.T_do * sg(p, ops, w_o) * w_o),
    }


def net_power(pw: dict[str, Any]):
    return pw["P_motor"] - pw["P_mesh"] - pw["P_load"] - pw["P_clutch"] - pw["P_visc"] - pw["P_dry"]


def steady_state(p, T_L: float, c: float) -> dict[str, float]:
    """Quasi-stationary relations (viscous law, friction neglected): tau_m = T_L, T_c = -(b/a) T_L,
    s = -(b/a) T_L / c, w_m - w_f = (b/a^2) T_L / c, clutch heat (b/a)^2 T_L^2 / c."""
    ratio = p.b / p.a
    return {
        "tau_m": T_L,
        "T_c": -ratio * T_L,
        "slip": -ratio * T_L / c,
        "w_m_minus_w_f": p.b / (p.a * p.a) * T_L / c,
        "P_clutch": ratio * ratio * T_L * T_L / c,
    }
