"""What the identification fits: the parameter set of a clutch type (``parameter_set``: each quantity with
its config key, unit, bounds and typical magnitude; ``hold``: one kept at BASE, and why) and the map from
the fitted vector theta (the clutch table as its first value and increments) to the model's Params vector
(``Mapping``, with d p / d theta for the kernel's sensitivities)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.model import Params

NAMES = Params.scalar_names()
K_TABLE = len(NAMES)  # index of table_x[0] in Params.vector(); table_y follows


@dataclass
class Theta:
    """One fitted quantity (in natural units; its config key says where it goes)."""

    name: str  # Params name (J_m, ...) or table_y[k]
    key: tuple  # config path, e.g. ("inertia", "motor") or ("clutch", "coupling_table", k)
    unit: str
    base: float
    lo: float
    hi: float
    scale: float  # typical magnitude (screening, reports)
    fixed: bool = False
    note: str = ""


FRICTION_KEYS = {"b_m": ("viscous", "motor"), "b_f": ("viscous", "flywheel"), "b_o": ("viscous", "output"),
                 "T_dm": ("coulomb", "motor"), "T_df": ("coulomb", "flywheel"), "T_do": ("coulomb", "output")}


def parameter_set(p: Params, table_key: str) -> list[Theta]:
    """The quantities fitted for this clutch type, with bounds and typical magnitudes."""
    out = [Theta(n, ("inertia", k), "kg m^2", getattr(p, n), 1e-3 * getattr(p, n), 1e3 * getattr(p, n), getattr(p, n))
           for n, k in (("J_m", "motor"), ("J_f", "flywheel"), ("J_o", "output"))]
    for n, (kind, body) in FRICTION_KEYS.items():
        v = getattr(p, n)
        typ = max(v, 1e-5 if kind == "viscous" else 1e-3)
        out.append(Theta(n, ("friction", kind, body), "N m s/rad" if kind == "viscous" else "N m", v, 0.0, 1e3 * typ,
                         typ))
    out.append(Theta("eta", ("gear", "efficiency"), "", p.eta, 0.5, 1.0, 0.05))
    ys = p.table_y
    unit = {"viscous": "N m s/rad", "mr": "N m", "friction": "N m"}[p.clutch]
    y_max = max(ys)
    for k, y in enumerate(ys):
        inc = y if k == 0 else y - ys[k - 1]
        out.append(Theta(f"table_y[{k}]", ("clutch", table_key, k), unit, inc, 0.0, 10.0 * y_max + 1.0,
                         max(y_max / len(ys), 1e-6)))
    if p.clutch == "viscous":
        hold(out[-len(ys)], "the zero-current coupling c(0) is a viscous damper like b_m, b_f, b_o (with two "
                             "speeds, four dampers make one 2x2 damping matrix): held at BASE, the b absorb it")
    if p.clutch == "mr":
        out.append(Theta("c_v", ("clutch", "viscosity"), "N m s/rad", p.c_v, 0.0, 1.0, max(p.c_v, 1e-3)))
        hold(out[-1], "the post-yield viscosity c_v is a viscous damper like b_m, b_f, b_o (with two speeds, four "
                       "dampers make one 2x2 damping matrix): held at BASE, the b absorb it")
    return out


def hold(th: Theta, why: str) -> None:
    th.fixed = True
    th.note = why


class Mapping:
    """theta (the increments form of the table) <-> the Params vector; d p_sel / d theta."""

    def __init__(self, p: Params, thetas: list[Theta]):
        self.p = p
        self.thetas = thetas
        nt = p.n_table
        self.index: list[int] = []  # the p-vector entries the kernel differentiates
        for th in thetas:
            if not th.name.startswith("table_y["):
                self.index.append(NAMES.index(th.name))
        self.n_scalar = len(self.index)
        self.index += [K_TABLE + nt + k for k in range(nt)]
        n = len(thetas)
        self.T = np.zeros((len(self.index), n))  # d p_sel / d theta
        k_tab = [j for j, th in enumerate(thetas) if th.name.startswith("table_y[")]
        j_s = 0
        for j, th in enumerate(thetas):
            if not th.name.startswith("table_y["):
                self.T[j_s, j] = 1.0
                j_s += 1
        for r in range(nt):  # y_r = sum of the increments 0..r
            for c in range(r + 1):
                self.T[self.n_scalar + r, k_tab[c]] = 1.0
        self.base_vec = p.vector()

    def vector(self, theta: np.ndarray) -> np.ndarray:
        v = self.base_vec.copy()
        v[self.index] = self.T @ theta
        return v

    def params(self, theta: np.ndarray) -> Params:
        v = self.vector(theta)
        vals = {n: float(v[k]) for k, n in enumerate(NAMES)}
        nt = self.p.n_table
        return self.p.replace(**vals, table_y=tuple(float(y) for y in v[K_TABLE + nt:K_TABLE + 2 * nt]))
