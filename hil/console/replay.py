"""A recorded CAN log of the drive's bus turned back into the service's telemetry (for `hil report`).

    tel, info = telemetry_from_log("run.blf", cfg)     # any python-can format; frames E2E-checked by the DBC

One row per DriveCmd (the controller's answer closes each cycle: feedback, Sync, then StateRequest /
heartbeat / diagnostics, DriveCmd last; with Sync frames, the first DriveCmd of each Sync's cycle), from the
latest good frame of each message at that point:

* ``w_m``, ``tau_m`` (MotorFb), ``w_f``, ``w_o`` (EncoderFb), ``i_clutch`` (ClutchFb, held between its 10 ms
  frames): the measurements, as the service's telemetry has them;
* ``tau_cmd`` = ``tau_out`` = DriveCmd.tau_m_cmd and ``i_cmd`` = DriveCmd.i_clutch_cmd (0 in RELEASE): what
  was sent (a log has the demand after the torque limit only);
* ``w_ref``, ``c_cmd``, ``T_hat`` (CtrlDiag, held between its 20 ms frames); ``T_L`` = ``T_hat``, the load
  as the strategy estimated it (the bus does not carry the true load: the service's telemetry does the same
  when the reference is not a scenario), so the power balance closes only as well as that estimate;
* ``state``, ``fault`` (CtrlHeartbeat), ``motor_state``, ``clutch_state``, ``cycle`` (the Sync's, unwrapped,
  else counted), ``t`` = cycle x period when the log has Sync frames (lockstep: simulated time), else the
  DriveCmd's bus time from the first row;
* the physics columns (T_c, E, P_motor, P_load, P_clutch, P_fw, slip) by the service's own MeasuredTerms.

A motor drive of another protocol (the config's ``drivers.motor.protocol``: cia402, odrive): its frames are
decoded by the very profile the service uses, as a listener (``hil.protocol.profile.make_listener``: CiA 402's
TPDO1 by the object dictionary's layout, ODrive's frames by its DBC), and its feedback stands where MotorFb
does; the telemetry then has the service's ``motor_error`` column too (the drive's error code), and ``info``
the frames of its ids it ignored (``profile_ignored``). The profile's other frames (SYNC, RPDO, heartbeats,
NMT, SDO; ODrive's commands) are neither bad nor feedback.

An encoder drive (``drivers.encoder_drive``): its frames decoded by the service's own role as a listener and its
speed joined into the EncoderFb by the service's own SpeedJoin (``hil.protocol.encoder_drive.EncoderListener``),
so ``w_f`` or ``w_o`` is the drive's, as the service's telemetry has it; ``info["encoder_drive_ignored"]`` the
frames of its ids it ignored; the telemetry's ``encoder_drive_error`` its error code, as the service's has it.

Rows before the first CtrlDiag and before the first complete feedback are left out (nothing to compare).
Frames failing their check are skipped and counted (``info["bad_frames"]``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hil.errors import HilError
from hil.protocol import messages as M

NAN = math.nan
COLUMNS = ("t", "w_ref", "w_m", "w_f", "w_o", "tau_cmd", "tau_m", "c_cmd", "i_cmd", "i_clutch", "T_c", "T_L", "E",
           "P_motor", "P_load", "P_clutch", "P_fw", "e", "slip", "T_hat", "tau_out", "state", "fault", "motor_state",
           "clutch_state", "cycle")


def telemetry_from_log(path: str, cfg: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(telemetry columns, info) of a CAN log; HilError (one line) for a log with nothing to report."""
    from hil.model import Params
    from hil.protocol.codec import get_codec
    from hil.protocol.encoder_drive import encoder_listener
    from hil.protocol.errors import ProtocolError
    from hil.protocol.profile import error_columns, make_listener
    from hil.protocol.recording import decode_log
    from hil.service.telemetry import MeasuredTerms

    codec = get_codec(cfg.can.dbc or None)
    period = 1.0 / cfg.service.rate_hz
    p = Params.from_config(cfg)
    terms = MeasuredTerms(p, cfg.clutch.type, cfg.control.slip_floor, period, cfg.service.derivative_tau)
    rx = codec.receiver_for(cfg.can)
    profile = make_listener(cfg)  # None: drive.dbc's MotorFb
    encoder = encoder_listener(cfg, dbc_ids=set(codec.by_id))  # None: the encoder node's EncoderFb as it is
    # the drives' error codes (motor_error, encoder_drive_error), as the service's telemetry has them
    code_columns, codes = error_columns(profile, encoder.drive if encoder is not None else None, (), None)
    latest: dict[str, Any] = {}
    rows: list[tuple] = []
    bad = frames = 0
    cycle: int | None = None
    counted = -1
    t0 = NAN
    try:
        for fr in decode_log(path, codec, rx, profile, encoder):
            frames += 1
            if fr.payload is None:
                bad += 1
                continue
            name = fr.name
            pl = fr.payload
            if name == "Sync":
                cycle = pl.cycle if cycle is None else M.unwrap_cycle(cycle, pl.cycle)
                continue
            if name != "DriveCmd":
                latest[name] = pl
                continue
            counted += 1
            m, e, c, d = (latest.get(k) for k in ("MotorFb", "EncoderFb", "ClutchFb", "CtrlDiag"))
            if m is None or e is None or c is None or d is None:
                continue
            hb = latest.get("CtrlHeartbeat")
            k = cycle if cycle is not None else counted
            if rows and cycle is not None and rows[-1][-1] == k:
                continue  # a second DriveCmd in one Sync's cycle (the final frames at exit): the cycle has its row
            if t0 != t0:
                t0 = fr.timestamp
            t = k * period if cycle is not None else fr.timestamp - t0
            i_cmd = pl.i_clutch_cmd if pl.clutch_mode != M.ClutchMode.RELEASE else 0.0
            T_L = d.T_hat
            s = p.a * (e.w_f - m.w_m)  # slip by Willis, as the service's telemetry
            phys = terms.of(m.w_m, e.w_f, m.tau_m, c.i_clutch, s, T_L)
            rows.append((t, d.w_ref, m.w_m, e.w_f, e.w_o, pl.tau_m_cmd, m.tau_m, d.c_cmd, i_cmd, c.i_clutch, phys[0], T_L,
                         *phys[1:], d.w_ref - e.w_o, s, d.T_hat, pl.tau_m_cmd,
                         float(hb.controller_state) if hb is not None else NAN,
                         float(hb.controller_fault) if hb is not None else NAN, float(m.motor_state),
                         float(c.clutch_state), float(k))
                        + (tuple(codes()) if codes is not None else ()))
    except ProtocolError as exc:
        raise HilError(str(exc)) from None
    if not rows:
        which = f"its {profile.protocol} motor drive" if profile is not None else "drive.dbc"
        raise HilError(f"{path}: no cycle with the drives' feedback, a DriveCmd and the controller's CtrlDiag "
                       f"({frames} frames): not a log of a controller speaking {which} with its diagnostics")
    if profile is not None and getattr(profile, "rated_source", None) == "":  # CiA 402: 0x6077's unit unknown
        raise HilError(f"{path}: the CiA 402 drive's rated torque (0x6076) is not in this log (its start's SDO answer) "
                       "and drivers.motor.cia402.rated_torque is 0: its torque cannot be scaled; state it in the config")
    a = np.array(rows, dtype=float)
    tel = {name: a[:, k] for k, name in enumerate(COLUMNS + code_columns)}
    good = np.isfinite(tel["w_ref"]) & np.isfinite(tel["w_o"]) & np.isfinite(tel["w_m"])
    k0 = int(np.argmax(good)) if good.any() else len(good)
    tel = {n: v[k0:] for n, v in tel.items()}
    if len(tel["t"]) < 2:
        raise HilError(f"{path}: fewer than 2 cycles with a speed reference and speeds")
    info = {"frames": frames, "bad_frames": bad, "rows": len(tel["t"]), "lockstep_cycles": cycle is not None}
    if profile is not None:
        info["profile_ignored"] = dict(profile.ignored)  # ("frames" counts drive.dbc's and the drive's feedback)
    if encoder is not None:
        info["encoder_drive_ignored"] = dict(encoder.drive.ignored)
    return tel, info
