"""A recorded run as the fitter sees it: the measured signals only, one row per control period.

From the service's telemetry CSV (``hil run --telemetry``; its columns by name) or from a CAN log
(``--can-log``, any python-can format, decoded and E2E-checked through the DBC, for runs recorded by
other tools). What each row means, in the timing of the bus (feedback, then the command answering it):

* ``w_m, w_f, w_o`` (rad/s): the drivers' encoder speed estimates at t_k, the mean speed over the period
  ending at t_k (count difference, quantised; firmware_sim.encoder);
* ``tau_m`` (N m): the torque the motor driver reports delivering at t_k;
* ``i_cmd`` (A): the coil current setpoint sent at t_k, applied over [t_k, t_k + dt);
* ``i_meas`` (A): the measured coil current at t_k where a fresh ClutchFb came in, else nan;
* ``T_L`` (N m): the load column of the telemetry (the scenario's, known), else 0;
* ``fresh``: the row's speeds and torque came in this cycle (the telemetry's age_motor and age_encoder are
  0; a wall-clock run can miss a frame, and the service then holds the last one): the fit leaves out
  every window with a held row.

Never the ``*_true`` columns of a bench run: those are what the tests compare the fit with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.errors import HilError

NEEDED = ("t", "w_m", "w_f", "w_o", "tau_m", "i_cmd", "i_clutch")


class RecordError(HilError):
    """A log that cannot be identified from (a missing column, too short, no excitation)."""


@dataclass
class Record:
    source: str
    dt: float  # s, the control period
    t: np.ndarray
    w_m: np.ndarray
    w_f: np.ndarray
    w_o: np.ndarray
    tau_m: np.ndarray
    i_cmd: np.ndarray
    i_meas: np.ndarray
    T_L: np.ndarray
    fresh: np.ndarray | None = None  # bool per row; None: all fresh

    def __post_init__(self) -> None:
        if self.fresh is None:
            self.fresh = np.ones(len(self.t), dtype=bool)

    @property
    def n(self) -> int:
        return len(self.t)

    def cut(self, k0: int, k1: int) -> "Record":
        """Rows k0 .. k1 - 1."""
        f = {name: getattr(self, name)[k0:k1]
             for name in ("t", "w_m", "w_f", "w_o", "tau_m", "i_cmd", "i_meas", "T_L", "fresh")}
        return Record(self.source, self.dt, **f)


def _period(t: np.ndarray, nominal: float, source: str) -> float:
    if len(t) < 3:
        raise RecordError(f"{source}: {len(t)} rows: too short to identify anything")
    dt = float(np.median(np.diff(t)))
    if not (dt > 0 and abs(dt - nominal) <= 0.1 * nominal):
        raise RecordError(f"{source}: rows every {dt * 1e3:.3g} ms, but the config's control period (service.rate_hz) "
                          f"is {nominal * 1e3:g} ms")
    return nominal


def from_columns(cols: dict[str, np.ndarray], nominal_dt: float, source: str) -> Record:
    """A Record from telemetry columns (by name); the first rows without valid speeds are dropped."""
    missing = [c for c in NEEDED if c not in cols]
    if missing:
        raise RecordError(f"{source}: missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)}: "
                          f"identification needs {', '.join(NEEDED)} (a `hil run --telemetry` CSV has them)")
    t = np.asarray(cols["t"], dtype=float)
    dt = _period(t, nominal_dt, source)
    i_meas = np.asarray(cols["i_clutch"], dtype=float).copy()
    if "age_clutch" in cols:  # the service's telemetry holds the last ClutchFb: keep the fresh samples only
        age = np.asarray(cols["age_clutch"], dtype=float)
        i_meas[~(age == 0)] = np.nan
    T_L = np.asarray(cols["T_L"], dtype=float).copy() if "T_L" in cols else np.zeros(len(t))
    T_L[~np.isfinite(T_L)] = 0.0
    fresh = np.ones(len(t), dtype=bool)
    for c in ("age_motor", "age_encoder"):
        if c in cols:
            fresh &= np.asarray(cols[c], dtype=float) == 0
    rec = Record(source, dt, t, *(np.asarray(cols[c], dtype=float) for c in ("w_m", "w_f", "w_o", "tau_m", "i_cmd")),
                 i_meas, T_L, fresh)
    tau_out = np.asarray(cols["tau_out"], dtype=float) if "tau_out" in cols else None
    return _valid_part(_regular(rec, tau_out))


def _regular(rec: Record, tau_out: np.ndarray | None) -> Record:
    """The record on a row per period: cycles the controller missed (a wall-clock run under load skips
    cycles: no row) are filled in as the drives saw them: the last command held (torque: the last sent,
    tau_out, else the last reported; coil setpoint: the last), speeds interpolated but marked not fresh (no
    window uses them), no coil sample."""
    k = np.round((rec.t - rec.t[0]) / rec.dt).astype(np.int64)
    if len(k) > 1 and not np.all(np.diff(k) >= 1):
        raise RecordError(f"{rec.source}: rows out of time order, or two rows in one control period")
    N = int(k[-1]) + 1
    if N == rec.n:
        return rec
    if N > 4 * rec.n:
        raise RecordError(f"{rec.source}: {rec.n} rows spread over {N} control periods: too many cycles missing")
    have = np.zeros(N, dtype=bool)
    have[k] = True
    last = np.maximum.accumulate(np.where(have, np.arange(N), 0))  # index of the last present row
    pos = np.cumsum(have) - 1  # its row in rec

    def held(a):
        return np.asarray(a)[pos[last]]

    grid = np.arange(N)
    out = {c: np.interp(grid, k, getattr(rec, c)) for c in ("w_m", "w_f", "w_o", "T_L")}
    tau = held(rec.tau_m if tau_out is None else tau_out)
    tau[have] = rec.tau_m
    i_meas = np.full(N, np.nan)
    i_meas[k] = rec.i_meas
    fresh = np.zeros(N, dtype=bool)
    fresh[k] = rec.fresh
    return Record(rec.source, rec.dt, np.round(rec.t[0] + grid * rec.dt, 12), out["w_m"], out["w_f"], out["w_o"], tau,
                  held(rec.i_cmd), i_meas, out["T_L"], fresh)


def _valid_part(rec: Record) -> Record:
    good = np.isfinite(rec.w_m) & np.isfinite(rec.w_f) & np.isfinite(rec.w_o) & np.isfinite(rec.tau_m) \
        & np.isfinite(rec.i_cmd)
    if not good.any():
        raise RecordError(f"{rec.source}: no row with all of w_m, w_f, w_o, tau_m, i_cmd finite")
    k0 = int(np.argmax(good))
    bad_after = np.flatnonzero(~good[k0:])
    k1 = k0 + int(bad_after[0]) if len(bad_after) else rec.n
    return rec.cut(k0, k1)


def from_csv(path: str, nominal_dt: float) -> Record:
    from hil.analysis.telemetry import read_csv

    try:
        cols = read_csv(path)
    except FileNotFoundError:
        raise RecordError(f"{path}: no such telemetry file") from None
    except (ValueError, StopIteration, UnicodeDecodeError) as exc:
        raise RecordError(f"{path}: not a telemetry CSV ({str(exc).splitlines()[0][:80]})") from None
    return from_columns(cols, nominal_dt, path)


def from_can_log(path: str, nominal_dt: float, codec=None, cfg=None) -> Record:
    """Rows rebuilt from a CAN log: each MotorFb starts a row (the drivers send MotorFb, EncoderFb and every
    10 ms ClutchFb, then the controller answers with DriveCmd); frames failing their E2E check are skipped.
    With ``cfg`` naming a motor drive of another protocol (drivers.motor.protocol), its feedback decoded by the
    service's profile (``hil.protocol.profile.make_listener``) is the MotorFb; with an encoder drive
    (drivers.encoder_drive) the EncoderFb is the service's join of the encoder node's and the drive's speed
    (``hil.protocol.encoder_drive.EncoderListener``)."""
    from hil.protocol.codec import get_codec
    from hil.protocol.encoder_drive import encoder_listener
    from hil.protocol.profile import make_listener
    from hil.protocol.recording import decode_log

    codec = codec or get_codec()
    profile = make_listener(cfg) if cfg is not None else None
    encoder = encoder_listener(cfg, dbc_ids=set(codec.by_id))  # None without one (or without cfg)
    rows: list[list[float]] = []  # t, w_m, tau_m, w_f, w_o, i_meas, i_cmd, tau_cmd
    nan = math.nan
    bad = 0
    last_cmd = last_tau = 0.0
    for fr in decode_log(path, codec, None, profile, encoder):
        if fr.payload is None:
            bad += 1
            continue
        name = fr.name
        pl = fr.payload
        if name == "MotorFb":
            rows.append([fr.timestamp, pl.w_m, pl.tau_m, nan, nan, nan, last_cmd, last_tau])
        elif not rows:
            continue
        elif name == "EncoderFb":
            rows[-1][3], rows[-1][4] = pl.w_f, pl.w_o
        elif name == "ClutchFb":
            rows[-1][5] = pl.i_clutch
        elif name == "DriveCmd":
            i = pl.i_clutch_cmd if int(pl.clutch_mode) == 1 else 0.0  # CURRENT mode; RELEASE/HOLD: see docs
            rows[-1][6] = last_cmd = i if i == i else 0.0
            tau = pl.tau_m_cmd if int(pl.motor_mode) == 1 else 0.0  # TORQUE mode
            rows[-1][7] = last_tau = tau if tau == tau else 0.0
    if not rows:
        raise RecordError(f"{path}: no MotorFb frame: not a log of this drive's bus (drive.dbc)")
    a = np.array(rows, dtype=float)
    cols = {"t": a[:, 0], "w_m": a[:, 1], "tau_m": a[:, 2], "w_f": a[:, 3], "w_o": a[:, 4], "i_clutch": a[:, 5],
            "i_cmd": a[:, 6]}
    rec = Record(path, _period(cols["t"], nominal_dt, path), cols["t"], cols["w_m"], cols["w_f"], cols["w_o"],
                 cols["tau_m"], cols["i_cmd"], cols["i_clutch"], np.zeros(len(a)))
    return _valid_part(_regular(rec, a[:, 7]))
