"""`hil identify` end to end: a record and BASE in, the identified values (with intervals) out.

    ident = identify(base_cfg, record, hold_out=9.0)
    ident.values          # every config value the run determines (or holds at BASE, saying why)
    ident.fitted_config() # BASE with the fitted values (hil.config.Config)

Order: checks that the record can say anything (one line each if not), the coil (hil.identify.coil), the
mechanics and the clutch map (hil.identify.fit) on all but the last ``hold_out`` seconds, then the
held-out part simulated with the fitted and with BASE's numbers (NRMSE).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from hil.config import CLUTCH_TABLE, Config, Triple
from hil.identify import fit as F
from hil.identify.coil import CoilFit, fit_coil
from hil.identify.record import Record, RecordError
from hil.model import Params
from hil.model.integrator import choose_substeps

SUBSTEP_MARGIN = 1.5  # the fit's substeps resolve a drive this much stiffer than BASE (inertias down 25 % ...)


@dataclass
class Value:
    """One config value: where it goes, BASE's and the identified number, its 95 % interval."""

    key: tuple  # ("inertia", "motor"), ("clutch", "coupling_table", 3) ...
    label: str  # model symbol (J_m, b_f, c(1.5 A), tau_coil ...)
    unit: str
    base: float
    value: float
    lo: float  # 95 % interval (nan when held)
    hi: float
    identified: bool
    note: str = ""  # why held, or what was adjusted
    hint: str = ""  # what would excite it better
    ref: float = 0.0  # the magnitude its sigma is relative to (a table value: the table's largest); 0: itself
    digits: int | None = None  # significant digits FITTED.yaml writes (value is rounded to them); None: exact

    @property
    def rel_sigma(self) -> float:
        if not self.identified or not math.isfinite(self.hi - self.lo):
            return math.nan
        return (self.hi - self.lo) / 3.92 / max(abs(self.ref or self.value), 1e-300)

    def dotted(self) -> str:
        k = self.key
        return ".".join(str(p) for p in k[:-1]) + (f"[{k[-1]}]" if isinstance(k[-1], int) else f".{k[-1]}")


@dataclass
class Identification:
    base: Config
    record: Record
    coil: CoilFit
    fit: F.FitResult
    problem: F.Problem
    values: list[Value]
    validation: dict[str, Any] | None  # fitted numbers on the held-out part
    validation_base: dict[str, Any] | None  # BASE's numbers on it
    hold_out: tuple[float, float] | None  # s, the held-out time span
    wall: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def value(self, label: str) -> Value:
        return next(v for v in self.values if v.label == label)

    def fitted_config(self) -> Config:
        """BASE with the identified values (the same numbers FITTED.yaml gets)."""
        cfg = self.base
        by = {v.key: v.value for v in self.values}
        inertia = Triple(*(by[("inertia", b)] for b in ("motor", "flywheel", "output")))
        fr = cfg.friction
        friction = replace(fr, viscous=Triple(*(by[("friction", "viscous", b)] for b in ("motor", "flywheel", "output"))),
                           coulomb=Triple(*(by[("friction", "coulomb", b)] for b in ("motor", "flywheel", "output"))))
        key = CLUTCH_TABLE[cfg.clutch.type][0]
        table = tuple((x, by[("clutch", key, k)]) for k, (x, _) in enumerate(cfg.clutch.table))
        changes = {"table": table, "coil_tau": by[("clutch", "coil_tau")], "coil_slew": by[("clutch", "coil_slew")]}
        for name in ("coupling_min", "coupling_max", "viscosity"):
            if ("clutch", name) in by:
                changes[name] = by[("clutch", name)]
        gear = replace(cfg.gear, efficiency=by[("gear", "efficiency")])
        return replace(cfg, inertia=inertia, friction=friction, gear=gear, clutch=replace(cfg.clutch, **changes))


HINTS = {
    "J_m": "faster torque changes with the clutch released (segment A)",
    "J_o": "torque changes with the clutch released and engaged (the flywheel's reaction a b J_o)",
    "J_f": "speed changes with the clutch engaged (segment B)",
    "b_m": "steady motor speeds at several levels with the clutch released",
    "b_f": "the flywheel coasting at several speeds with the clutch released",
    "b_o": "the output at several speeds, with the flywheel and the motor apart",
    "T_dm": "the motor turning both ways at low speed",
    "T_df": "the flywheel turning both ways",
    "T_do": "the output turning both ways while the flywheel does not",
    "eta": "torque of both signs at speed (motoring and braking)",
    "c_v": "(not separable from the viscous friction: see the note)",
    "table": "slip of both signs at currents near this breakpoint (a friction plate: torque bursts that make it "
             "slip; it carries about torque_max / a at most)",
    "coil_tau": "current steps timed off the 10 ms feedback grid",
    "coil_slew": "current steps larger than slew x coil_tau",
}


def check_excitation(rec: Record, p: Params) -> None:
    """One line for a record that cannot determine the model (no torque, no motion, no slip)."""
    quantum = 2 * math.pi / 4096 / rec.dt
    if rec.n * rec.dt < 5.0:
        raise RecordError(f"{rec.source}: {rec.n * rec.dt:.2f} s of valid rows: identification needs at least 5 s "
                          "(configs/scenarios/identify.yaml runs 60 s)")
    if np.ptp(rec.tau_m) < 0.01 * p.tau_max:
        raise RecordError(f"{rec.source}: the motor torque never changes by 1 % of torque_max: nothing shows the "
                          "inertias (run configs/scenarios/identify.yaml)")
    if np.ptp(rec.w_m) < 5 * quantum:
        raise RecordError(f"{rec.source}: the motor hardly turned (w_m within {np.ptp(rec.w_m):.3g} rad/s): nothing "
                          "shows the friction or the inertias (run configs/scenarios/identify.yaml)")
    slip = p.a * (rec.w_f - rec.w_m)
    if not np.any(np.abs(slip) > p.a * 4 * quantum):
        raise RecordError(f"{rec.source}: the clutch never slipped (|w_f - w_m| below 4 speed quanta): its map "
                          "cannot be identified (run configs/scenarios/identify.yaml)")


def identify(base: Config, rec: Record, *, hold_out: float = 9.0, segment: float = 0.5, window: int = 5,
             log=None) -> Identification:
    """See the module docstring. hold_out: seconds at the end kept back for validation (0: none)."""
    t0 = time.perf_counter()
    p = Params.from_config(base)
    check_excitation(rec, p)
    substeps = choose_substeps(p, SUBSTEP_MARGIN * rec.dt)
    wall: dict[str, float] = {}
    coil = fit_coil(rec, p, substeps)
    wall["coil"] = time.perf_counter() - t0
    pc = p.replace(tau_coil=coil.tau, slew=coil.slew)
    k_val = rec.n
    if hold_out > 0:
        k_val = int(np.searchsorted(rec.t, rec.t[-1] - hold_out))
        if k_val * rec.dt < 5.0:
            raise RecordError(f"{rec.source}: --hold-out {hold_out:g} s leaves {k_val * rec.dt:.2f} s to fit on "
                              "(at least 5 s needed)")
    train = rec.cut(0, k_val)
    table_key = CLUTCH_TABLE[p.clutch][0]
    cpr = base.motor.encoder_cpr
    notes: list[str] = []
    rescaled = stiffer = False  # each refit at most once: c(0) scaled with the table, more substeps
    drag_note = ""
    while True:
        thetas = F.parameter_set(pc, table_key)
        if drag_note:
            thetas[[th.name for th in thetas].index("table_y[0]")].note = drag_note
        prob = F.Problem(train, pc, thetas, coil.i_sim[:k_val], substeps=substeps, window=window, segment=segment,
                         cpr=cpr)
        t1 = time.perf_counter()
        res = F.fit(prob, log=log)
        wall["fit"] = time.perf_counter() - t1
        c0 = None if rescaled else _drag_from_table(pc, thetas, res)
        if c0 is not None:
            rescaled = True
            drag_note = (f"BASE's c(0) {pc.table_y[0]:.4g} left the b at 0: scaled as the table fitted "
                         f"(x{c0 / pc.table_y[0]:.3f}) and held")
            notes.append(f"refitted with c(0) {c0:.4g} N m s/rad ({drag_note})")
            pc = pc.replace(table_y=(c0,) + tuple(pc.table_y[1:]))
            continue
        need = choose_substeps(res.params, rec.dt)
        if need <= substeps or stiffer:
            break
        stiffer = True
        notes.append(f"the fitted drive is stiffer than BASE: refitted with {need} substeps (was {substeps})")
        substeps = need
    validation = validation_base = None
    span = None
    if k_val < rec.n - 2 * window:
        held = rec.cut(k_val, rec.n)
        t2 = time.perf_counter()
        validation = F.validate(prob, held, res.theta, coil.i_sim[k_val:])
        base_theta = np.array([th.base for th in thetas])
        validation_base = F.validate(prob, held, base_theta, coil.i_sim[k_val:])
        wall["validate"] = time.perf_counter() - t2
        span = (float(held.t[0]), float(held.t[-1]))
    values = _values(base, p, thetas, res, coil, table_key)
    notes += _held_damper_note(pc, thetas, res)
    wall["total"] = time.perf_counter() - t0
    return Identification(base, rec, coil, res, prob, values, validation, validation_base, span, wall,
                          notes + list(res.messages))


def _drag_from_table(p: Params, thetas: list[F.Theta], res: F.FitResult) -> float | None:
    """A viscous clutch's c(0) held at BASE's that left a b at its bound 0 (``_held_damper_note``): c(0) scaled
    as the fitted table is (an eddy-current clutch's drag at zero current and its coupling are one rotor's
    conductivity: heat and wear scale them alike), else None. Only where c(0) is still BASE's (once)."""
    if p.clutch != "viscous" or not _held_damper_note(p, thetas, res):
        return None
    ratio = np.array(res.params.table_y[1:]) / np.array(p.table_y[1:])
    # 4 digits: the table's scale is known to about 0.1 % (a held value is written as it is)
    return float(f"{p.table_y[0] * np.mean(ratio):.4g}") if np.all(np.isfinite(ratio)) else None


def _held_damper_note(p: Params, thetas: list[F.Theta], res: F.FitResult) -> list[str]:
    """A held clutch damper (a viscous clutch's c(0), an MR clutch's c_v) and the b at their bound 0: the b
    absorb an error of the held one only where that leaves them >= 0. A clutch drifted weaker than BASE (its
    whole law scaled: heat, wear) drags less at zero current too; then the record's damping is below what the
    held damper gives alone and the misfit goes into the inertias and the table (a table at 0.8 of BASE's,
    c(0) included, came out at 0.84 with J_m +62 % and b_m, b_o at 0: docs/identification.md)."""
    held = {"viscous": "table_y[0]", "mr": "c_v"}.get(p.clutch)
    if held is None:
        return []
    at0 = [th.name for th in thetas if th.name in ("b_m", "b_f", "b_o") and not th.fixed
           and float(getattr(res.params, th.name)) <= 1e-9 * th.scale]
    if not at0:
        return []
    what, sym = (("the zero-current coupling", "c(0)") if p.clutch == "viscous" else
                 ("the post-yield viscosity", "c_v"))
    return [f"{', '.join(at0)} fitted at the bound 0 with {what} {sym} held at {_held_value(p, sym)}: the record's damping "
            f"is below what that {sym} gives alone, so the b cannot absorb its error and the inertias and the clutch "
            f"table are biased; {sym} is likely lower still (a weaker clutch drags less at zero current too): put a "
            f"lower {sym} in BASE and fit again"]


def _held_value(p: Params, sym: str) -> str:
    return f"{p.table_y[0]:.4g} N m s/rad" if sym == "c(0)" else f"{p.c_v:.4g} N m s/rad"


def digits_for(v: float, half: float) -> int:
    """Significant digits that show a value to about a tenth of its interval's half-width (3..9)."""
    if not (math.isfinite(half) and half > 0 and v != 0):
        return 5
    return int(min(9, max(3, math.ceil(math.log10(abs(v) / half)) + 2)))


def exact_digits(v: float) -> int:
    """The fewest significant digits (at least 3) that write v exactly (read back as the same float)."""
    return next((d for d in range(3, 17) if float(f"{v:.{d}g}") == v), 17)


def rounded(v: float, digits: int) -> float:
    """v as written with `digits` significant digits (FITTED.yaml's numbers, hil.identify.output)."""
    return float(f"{v:.{digits}g}")


def _as_written(values: list[Value]) -> None:
    """Round each value to the digits FITTED.yaml writes (an identified one to a tenth of its interval, a held
    one exactly), so every rule between values (a monotone table, the coupling range inside it) is made on
    the numbers written and fitted_config() is the file. The table shares its finest digits: rounding at
    one precision is monotone, so it stays non-decreasing, and its held entries stay BASE's."""
    for v in values:
        v.digits = digits_for(v.value, 0.5 * (v.hi - v.lo)) if v.identified else exact_digits(v.value)
    table = [v for v in values if isinstance(v.key[-1], int)]
    for v in table:
        v.digits = max(t.digits for t in table)
    for v in values:
        v.value = rounded(v.value, v.digits)


def _interval(v: float, s: float, lo: float = -math.inf) -> tuple[float, float]:
    """The 95 % interval v +- 1.96 s, cut at the parameter's bound (friction, a table value >= 0)."""
    if not math.isfinite(s):
        return math.nan, math.nan
    return max(v - 1.96 * s, lo), v + 1.96 * s


def _values(base: Config, p: Params, thetas: list[F.Theta], res: F.FitResult, coil: CoilFit,
            table_key: str) -> list[Value]:
    out: list[Value] = []
    fp = res.params
    for j, th in enumerate(thetas):
        if th.name.startswith("table_y["):
            continue
        v = float(getattr(fp, th.name))
        lo, hi = _interval(v, res.sigma[j], th.lo) if not th.fixed else (math.nan, math.nan)
        out.append(Value(th.key, th.name, th.unit, float(getattr(p, th.name)), v, lo, hi, not th.fixed, th.note,
                         HINTS.get(th.name, "")))
    tab_thetas = [th for th in thetas if th.name.startswith("table_y[")]
    for k, (x, y_base) in enumerate(base.clutch.table):
        y = float(fp.table_y[k])
        s = float(res.table_sigma[k]) if k < len(res.table_sigma) else math.nan
        th = tab_thetas[k]
        held = th.fixed and all(t.fixed for t in tab_thetas[:k + 1])
        lo, hi = _interval(y, s, 0.0) if not held else (math.nan, math.nan)
        sym = {"viscous": "c", "mr": "T_y", "friction": "T_cap"}[p.clutch]
        out.append(Value(("clutch", table_key, k), f"{sym}({x:g} A)", tab_thetas[0].unit, float(y_base), y, lo, hi,
                         not held, th.note if th.fixed else "", HINTS["table"], ref=max(fp.table_y)))
    out.append(Value(("clutch", "coil_tau"), "tau_coil", "s", base.clutch.coil_tau, coil.tau,
                     *_interval(coil.tau, coil.tau_sigma), True, "", HINTS["coil_tau"]))
    if coil.fitted_slew:
        out.append(Value(("clutch", "coil_slew"), "slew", "A/s", base.clutch.coil_slew, coil.slew,
                         *_interval(coil.slew, coil.slew_sigma), True, "", HINTS["coil_slew"]))
    else:
        why = ("BASE has no slew limit (0: unlimited)" if base.clutch.coil_slew == 0 else
               "the slew limit was never reached (every current change slower than it): held at BASE")
        out.append(Value(("clutch", "coil_slew"), "slew", "A/s", base.clutch.coil_slew, base.clutch.coil_slew,
                         math.nan, math.nan, False, why, HINTS["coil_slew"]))
    _as_written(out)
    if p.clutch == "viscous":  # the controller's coupling range must stay inside the table as written
        c = base.clutch
        xs = [x for x, _ in c.table]
        ys = [v.value for v in out if v.key[:2] == ("clutch", table_key)]
        c_lo, c_hi = ys[0], float(np.interp(c.current_max, xs, ys))
        if c.coupling_min < c_lo:
            out.append(Value(("clutch", "coupling_min"), "coupling_min", "N m s/rad", c.coupling_min, c_lo,
                             math.nan, math.nan, False, "raised to the fitted c(0 A) (the coupling cannot go lower)",
                             digits=exact_digits(c_lo)))
        if c.coupling_max > c_hi:
            out.append(Value(("clutch", "coupling_max"), "coupling_max", "N m s/rad", c.coupling_max, c_hi,
                             math.nan, math.nan, False,
                             "lowered to the fitted c(current_max) (the coupling cannot go higher)",
                             digits=exact_digits(c_hi)))
    return out
