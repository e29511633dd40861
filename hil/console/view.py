"""What a listener learns of the controller and the drives from the bus alone (the core of `hil monitor`).

    view = BusView(codec, cfg)            # cfg: a Config (rates, E2E rules, the clutch law) or None (DBC defaults)
    for msg in frames:
        view.take(msg)                    # any frame, in bus order; a bad one is counted by kind, never used
    snap = view.snapshot(now)             # one JSON-able dict (SI units; nan and "never" as None)

Pure bookkeeping, no I/O, no clock of its own: times are the frames' bus timestamps (``msg.timestamp``,
s) and the ``now`` a snapshot is asked for. Every frame goes through the project's receiver with every
message addressed (a monitor's receiver: CRC, counter, length, ranges, by kind), so the view shows only
values that passed the same checks the controller applies.

The snapshot (keys are a contract of `hil monitor --once --json`, README):

* ``controller``: state and latched fault (CtrlHeartbeat), the fault's ``cause`` as far as the bus shows it
  (the drivers' fault codes, the feedback this listener sees stale, its own E2E failures, |w_m|), the
  supervisor mode and strategy status (CtrlDiag, CtrlTiming), the loop's timing: the last CtrlTiming's
  maxima and the worst seen since the monitor started, overruns (unwrapped from their 12 bits),
  ``rate_degraded`` (CtrlDiag: the controller's loop skipped more than service.rate_warning's fraction of
  its periods in its latest window; None before a CtrlDiag);
* ``drives``: the drivers' states and fault codes, the encoder node's status, the commanded modes;
* ``values``: w_ref, w_m, w_f, w_o, the tracking error e = w_ref - w_o, slip w_f - w_o, tau_cmd (what
  DriveCmd asks), tau_m (what MotorFb reports delivered), T_hat, i_cmd, i_clutch, c_cmd (the coupling
  demand) and, with a config, ``coupling``: the clutch law's torque at the measured current and slip over
  the slip (N m s/rad, nan where the slip is under the config's slip floor);
* ``adaptation`` (AdaptDiag): service.adaptation's mode and the Kalman filter's factors on the config's clutch
  law and motor / flywheel friction (1 = the config), the clutch factor's standard deviation, and each
  factor's drift from the config in % (``drift_clutch`` = 100 (k_clutch - 1), ...); None before the first
  AdaptDiag (or from a controller without one);
* ``messages``: per message, the age of its last good frame, its rate over the last ``window`` s against
  the DBC's (``expected``: control-cycle frames at service.rate_hz), good and bad frames;
* ``e2e``: refused frames by kind over all messages (and ``lost``: frames a counter step showed missing);
* ``bus``: the load over the window per wall second (worst-case stuffed bits of the frames seen / bitrate,
  as `hil dbc` counts), frames/s (per wall second), the DBC's worst case at the configured rates, unknown
  ids, error frames; with Syncs in the window (lockstep, or service.sync) also ``time_rate``, the
  controller's seconds per wall second (the Syncs' cycles over their timestamps: a lockstep run goes
  faster than real time) and ``load_controller``, the load per second of the controller's own time (what
  the same frames would load a bus running in real time with: the figure to hold against the DBC's
  worst case); both None without Syncs (the controller's time is then the wall's);
* ``motor_drive``: with a motor drive of another protocol than drive.dbc's (``drivers.motor.protocol`` of the
  config: cia402, odrive) its ``protocol``, ``node_id``, ``error_code`` (0x603F, the axis error word),
  ``restarted`` (why its set-up is gone, "" none), ``rated_torque`` and its ``rated_source`` (CiA 402), and the
  frames of its ids it ``ignored`` by reason; None for the native drive. Its feedback is decoded through the
  very profile the service uses (``hil.protocol.profile.make_listener``) and shown as MotorFb: ``values``,
  ``drives``, ``at_sync`` and ``messages["MotorFb"]`` (``ok``: feedback frames decoded, ``bad``: ignored); the
  bus's ``worst_case`` is then the one with the drive's frames (``hil.protocol.fit.profile_bus_load``);
* ``encoder_drive`` (only with ``drivers.encoder_drive``): the drive read only for its encoder, decoded as the
  service decodes it (``hil.protocol.encoder_drive.EncoderListener``: the role's own decoder as a listener, the
  service's own SpeedJoin): its ``protocol``, ``node_id``, ``shaft`` (w_f | w_o), ``state`` (its own: the axis
  state, the CiA 402 power state; None before a frame), ``fault`` (why its speed is not used, as the service
  logs it; "" none), ``error_code``, ``restarted``, its latest speed ``w`` (rad/s) and that speed's ``age`` (s),
  ``speeds`` decoded and the frames it ``ignored`` by reason. The EncoderFb everywhere (``values``, ``drives``,
  ``at_sync``, ``messages["EncoderFb"]``'s age and rate; its ok / bad: the encoder node's frames) is then the
  joined one the service controls on; a fault the drive reports is its ``encoder_status`` FAULT and, latched,
  the cause "Encoder FAULT (encoder drive ...: the fault)"; the bus's ``worst_case`` counts its frames;
* ``cycle``: the latest Sync's cycle (lockstep, or a controller with service.sync), unwrapped; ``at_sync``:
  that cycle and the speeds w_m, w_f, w_o as of its Sync (the cycle's feedback precedes its Sync), the very
  values of the controller's telemetry row of that cycle (``values`` has the latest frames, which may be a
  cycle further).
"""

from __future__ import annotations

import math
from collections import deque
from enum import IntEnum
from typing import Any

import can

from hil.protocol import messages as M
from hil.protocol.busload import bus_load, frame_bits
from hil.protocol.codec import Codec
from hil.protocol.e2e import FAILURE_KINDS

NAN = math.nan
FEEDBACK = ("MotorFb", "EncoderFb", "ClutchFb")
OVERRUN_MODULO = 4096  # CtrlTiming.overruns is 12 bits


def _num(v: Any) -> Any:
    """A JSON value: enum members by name, nan/inf as None, numbers as they are."""
    if isinstance(v, IntEnum):
        return v.name
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


class BusView:
    """The latest good payload of every message of the DBC, with its timing, and what follows from them."""

    def __init__(self, codec: Codec, cfg: Any = None, window: float = 1.0):
        from hil.settings.can import CanConfig
        from hil.settings.service import ServiceConfig

        self.codec = codec
        self.cfg = cfg
        can_cfg = cfg.can if cfg is not None else CanConfig()
        self.rate_hz = cfg.service.rate_hz if cfg is not None else ServiceConfig().rate_hz
        self.bitrate = can_cfg.bitrate
        self.window = float(window)
        self.rx = codec.receiver_for(can_cfg)  # every message, the config's E2E rules (MaxDeltaCounter, resync)
        period = 1.0 / self.rate_hz
        self.expected = {s.name: (1.0 / s.period(period) if s.period(period) else None)
                         for s in codec.messages.values()}
        self.stale_after = {s.name: can_cfg.timeout(s, period) for s in codec.messages.values()}
        self.worst_case = bus_load(codec, self.bitrate, self.rate_hz).fraction
        self.latest: dict[str, Any] = {}
        self.stamp: dict[str, float] = {}
        self._times: dict[str, deque] = {name: deque() for name in codec.messages}
        self._bits: deque = deque()
        self._bits_sum = 0
        self._syncs: deque = deque()  # (timestamp, unwrapped cycle) of the Syncs in the window
        self.period = period
        self.frames = 0
        self.first = NAN
        self.last = NAN
        self.cycle: int | None = None
        self.at_sync: dict[str, Any] | None = None  # the speeds as of the latest Sync (its cycle's feedback)
        self.overruns: int | None = None
        self._overruns_raw: int | None = None
        self.worst = {"late_max": NAN, "solve_max": NAN, "busy_max": NAN}
        self._terms = None
        # the motor drive's own protocol (CiA 402, ODrive): its frames decoded by the service's profile, as MotorFb
        self.profile = None
        self._pids: frozenset[int] = frozenset()
        self._pknown: frozenset[int] = frozenset()
        self._profile_ok = 0
        # the encoder drive (drivers.encoder_drive): its speed joined into the EncoderFb by the service's SpeedJoin
        self.enc = None
        self._ts = NAN
        if cfg is not None:
            from hil.protocol.encoder_drive import encoder_listener
            from hil.protocol.profile import make_listener

            self.profile = make_listener(cfg)
            self.enc = encoder_listener(cfg, self._joined, set(codec.by_id))
            if self.profile is not None:
                self._pids = self.profile.rx_ids
                self._pknown = frozenset(f.frame_id for f in type(self.profile).frames(cfg)) - set(codec.by_id)
            if self.profile is not None or self.enc is not None:
                from hil.protocol.fit import profile_bus_load

                # what `hil check-config` holds: the drives' frames too (the encoder drive's, fit._frames)
                self.worst_case = profile_bus_load(cfg, codec, type(self.profile) if self.profile is not None else None)
        if cfg is not None:
            from hil.model import Params
            from hil.service.telemetry import MeasuredTerms

            self._terms = MeasuredTerms(Params.from_config(cfg), cfg.clutch.type, cfg.control.slip_floor, period,
                                        cfg.service.derivative_tau)
            self._slip_floor = cfg.control.slip_floor

    # --- frames in ----------------------------------------------------------------------------------

    def take(self, msg: can.Message) -> Any:
        """One frame off the bus: checked, counted; the payload when good (else None)."""
        ts = msg.timestamp
        self.frames += 1
        if self.first != self.first:
            self.first = ts
        self.last = ts
        if not msg.is_error_frame:
            bits = frame_bits(min(len(msg.data), 8), msg.is_extended_id)
            self._bits.append((ts, bits))
            self._bits_sum += bits
        cid = msg.arbitration_id
        self._ts = ts
        enc = self.enc
        if enc is not None and enc.owns(msg):
            enc.take(msg)  # its speed into the join (an EncoderFb to _joined when paired)
            if cid not in self._pids and cid not in self._pknown:  # (a SYNC or NMT id the motor drive shares)
                return None
        if (cid in self._pids or cid in self._pknown) and not msg.is_extended_id and not msg.is_error_frame:
            payload = self.profile.take(msg) if cid in self._pids else None
            if payload is None:
                return None
            self._profile_ok += 1
        else:
            payload = self.rx.check(msg)
            if payload is None:
                return None
            if enc is not None and payload.__class__ is M.EncoderFb:
                enc.encoder(payload)  # the encoder node's: joined with the drive's speed, as the service does
                return payload
        return self._put(payload, ts)

    def _joined(self, fb: M.EncoderFb) -> None:
        """The EncoderFb the service's SpeedJoin hands on (the encoder drive's speed in it), as the latest."""
        self._put(fb, self._ts)

    def _put(self, payload: Any, ts: float) -> Any:
        name = payload.__class__.__name__
        self.latest[name] = payload
        self.stamp[name] = ts
        self._times[name].append(ts)
        if name == "Sync":
            self.cycle = payload.cycle if self.cycle is None else M.unwrap_cycle(self.cycle, payload.cycle)
            self._syncs.append((ts, self.cycle))
            # the cycle's feedback came before its Sync (docs/wire-contract.md): the speeds of this very cycle
            m, e = self.latest.get("MotorFb"), self.latest.get("EncoderFb")
            self.at_sync = {"cycle": self.cycle, "w_m": _num(m.w_m) if m else None,
                            "w_f": _num(e.w_f) if e else None, "w_o": _num(e.w_o) if e else None}
        elif name == "CtrlTiming":
            raw = int(payload.overruns)
            if self._overruns_raw is None:
                self.overruns = raw
            else:
                self.overruns += (raw - self._overruns_raw) % OVERRUN_MODULO
            self._overruns_raw = raw
            for k in self.worst:
                v = getattr(payload, k)
                if v == v and not v <= self.worst[k]:
                    self.worst[k] = v
        return payload

    # --- one snapshot -------------------------------------------------------------------------------

    def _prune(self, now: float) -> None:
        lo = now - self.window
        for q in self._times.values():
            while q and q[0] < lo:
                q.popleft()
        b = self._bits
        while b and b[0][0] < lo:
            self._bits_sum -= b.popleft()[1]
        while self._syncs and self._syncs[0][0] < lo:
            self._syncs.popleft()

    def time_rate(self) -> float | None:
        """The controller's seconds per wall second over the window, from its Syncs (cycles x period over
        their bus timestamps); None with fewer than two Syncs or no wall time between them."""
        if len(self._syncs) < 2:
            return None
        (t0, c0), (t1, c1) = self._syncs[0], self._syncs[-1]
        if t1 <= t0 or c1 <= c0:
            return None
        return (c1 - c0) * self.period / (t1 - t0)

    def age(self, name: str, now: float) -> float | None:
        ts = self.stamp.get(name)
        return None if ts is None else max(0.0, now - ts)

    def _get(self, name: str, field: str) -> Any:
        p = self.latest.get(name)
        return getattr(p, field) if p is not None else None

    def values(self) -> dict[str, Any]:
        g = self._get
        w_ref, w_m, w_f, w_o = g("CtrlDiag", "w_ref"), g("MotorFb", "w_m"), g("EncoderFb", "w_f"), g("EncoderFb", "w_o")
        i_clutch = g("ClutchFb", "i_clutch")

        def diff(a, b):
            return a - b if a is not None and b is not None else None

        slip = diff(w_f, w_o)
        coupling = None
        if self._terms is not None and None not in (w_m, w_f, i_clutch) and slip is not None \
                and abs(slip) >= self._slip_floor:
            T_c = self._terms.clutch_torque(i_clutch, slip, w_m, w_f, g("MotorFb", "tau_m") or 0.0, NAN)
            coupling = T_c / slip if T_c == T_c else None
        out = {"w_ref": w_ref, "w_m": w_m, "w_f": w_f, "w_o": w_o, "e": diff(w_ref, w_o), "slip": slip,
               "tau_cmd": g("DriveCmd", "tau_m_cmd"), "tau_m": g("MotorFb", "tau_m"), "T_hat": g("CtrlDiag", "T_hat"),
               "i_cmd": g("DriveCmd", "i_clutch_cmd"), "i_clutch": i_clutch, "c_cmd": g("CtrlDiag", "c_cmd"),
               "coupling": coupling}
        return {k: _num(v) for k, v in out.items()}

    def adaptation(self) -> dict[str, Any] | None:
        """The controller's adaptation as its AdaptDiag says (None: none heard)."""
        a = self.latest.get("AdaptDiag")
        if a is None:
            return None

        def pct(k):
            return 100.0 * (k - 1.0) if k == k else None

        return {"mode": _num(a.adaptation), "k_clutch": _num(a.k_clutch), "k_clutch_sd": _num(a.k_clutch_sd),
                "k_friction_m": _num(a.k_friction_m), "k_friction_f": _num(a.k_friction_f),
                "drift_clutch": pct(a.k_clutch), "drift_friction_m": pct(a.k_friction_m),
                "drift_friction_f": pct(a.k_friction_f)}

    def cause(self, now: float) -> str:
        """What the bus shows of the latched fault's cause ("" when no fault)."""
        fault = self._get("CtrlHeartbeat", "controller_fault")
        if fault is None or fault == M.ControllerFault.NONE:
            return ""
        g = self._get
        out = []
        if fault == M.ControllerFault.DRIVER_FAULT:
            if g("MotorFb", "motor_state") == M.DriverState.FAULT:
                out.append(f"MotorDriver FAULT ({g('MotorFb', 'motor_fault').name})")
            if g("ClutchFb", "clutch_state") == M.DriverState.FAULT:
                out.append(f"ClutchDriver FAULT ({g('ClutchFb', 'clutch_fault').name})")
            status = g("EncoderFb", "encoder_status")
            if status not in (None, M.EncoderStatus.OK):
                ed = self.enc.drive if self.enc is not None else None
                why = f" (encoder drive {ed.protocol} node {ed.node_id}: {ed.fault})" if ed is not None and ed.fault else ""
                out.append(f"Encoder {status.name}{why}")
            if not out:
                out.append("no driver in FAULT now: a driver not ENABLED in time, or one that left ENABLED")
        elif fault == M.ControllerFault.STALE_FEEDBACK:
            for name in FEEDBACK:
                age = self.age(name, now)
                if age is None:
                    out.append(f"{name} never seen here")
                elif age > self.stale_after[name]:
                    out.append(f"{name} silent for {age * 1e3:.0f} ms")
            mode = g("CtrlTiming", "supervisor_mode")
            if mode == M.SupervisorMode.WATCHED:
                age = self.age("SupervisorRef", now)
                if age is None or age > self.stale_after["SupervisorRef"]:
                    out.append("supervisor silent" + ("" if age is None else f" for {age * 1e3:.0f} ms"))
            if not out:
                out.append("every feedback frame fresh here: the controller missed them, or they came back")
        elif fault == M.ControllerFault.E2E:
            bad = {k: v for k, v in self.rx.totals().items() if v}
            out.append("bad frames seen here: " + (", ".join(f"{k} {v}" for k, v in bad.items()) if bad else "none"))
        elif fault == M.ControllerFault.OVERSPEED:
            w_m = g("MotorFb", "w_m")
            out.append(f"|w_m| = {abs(w_m):.1f} rad/s now" if w_m is not None and w_m == w_m else "w_m not seen")
        elif fault == M.ControllerFault.WILLIS and self.cfg is not None:
            w_m, w_f, w_o = g("MotorFb", "w_m"), g("EncoderFb", "w_f"), g("EncoderFb", "w_o")
            if None not in (w_m, w_f, w_o):
                a, b = self.cfg.gear.a, self.cfg.gear.b
                out.append(f"w_o - (a w_m + b w_f) = {w_o - (a * w_m + b * w_f):.2f} rad/s now")
        elif fault == M.ControllerFault.BUS:
            out.append("the controller's sends failing, or (lockstep) no Sync from the time master")
        elif fault == M.ControllerFault.CLUTCH_HEAT:
            out.append("the clutch's estimated temperature above clutch_heat.limit (the controller's log names it)")
        elif fault == M.ControllerFault.INTERNAL:
            late = self.worst["late_max"]
            out.append("lost time or a strategy error (the controller's log names it)"
                       + (f"; worst lateness seen {late * 1e3:.2f} ms" if late == late else ""))
        return "; ".join(out)

    def snapshot(self, now: float | None = None) -> dict[str, Any]:
        """Everything the view knows at ``now`` (default: the last frame's time), JSON-able."""
        if now is None:
            now = self.last if self.last == self.last else 0.0
        self._prune(now)
        g = self._get
        span = min(self.window, now - self.first) if self.first == self.first else 0.0
        span = span if span > 0 else self.window
        timing = self.latest.get("CtrlTiming")
        controller = {
            "state": _num(g("CtrlHeartbeat", "controller_state")),
            "fault": _num(g("CtrlHeartbeat", "controller_fault")),
            "cause": self.cause(now),
            "supervisor_mode": _num(g("CtrlTiming", "supervisor_mode")),
            "strategy_status": _num(g("CtrlDiag", "strategy_status")),
            # the controller's latest window skipped more than service.rate_warning's fraction of its periods
            "rate_degraded": None if g("CtrlDiag", "rate_degraded") is None else bool(g("CtrlDiag", "rate_degraded")),
            "overruns": self.overruns,
            **{k: _num(getattr(timing, k)) if timing is not None else None for k in self.worst},
            **{k.replace("_max", "_worst"): _num(v) for k, v in self.worst.items()},
        }
        drives = {k: _num(g(m, k)) for m, k in (("MotorFb", "motor_state"), ("MotorFb", "motor_fault"),
                                                ("ClutchFb", "clutch_state"), ("ClutchFb", "clutch_fault"),
                                                ("EncoderFb", "encoder_status"), ("DriveCmd", "motor_mode"),
                                                ("DriveCmd", "clutch_mode"))}
        messages = {}
        for name in self.codec.messages:
            st = self.rx.stats(name)
            messages[name] = {"age": _num(self.age(name, now)), "rate": len(self._times[name]) / span,
                              "expected": self.expected[name], "ok": st.ok, "bad": st.failures}
        prof = self.profile
        motor_drive = None
        if prof is not None:
            messages["MotorFb"]["ok"] = self._profile_ok
            messages["MotorFb"]["bad"] = sum(prof.ignored.values())
            motor_drive = {"protocol": prof.protocol, "node_id": prof.node_id, "error_code": prof.error_code,
                           "restarted": prof.lost, "ignored": dict(prof.ignored)}
            if hasattr(prof, "rated_source"):
                motor_drive.update(rated_torque=_num(prof.rated), rated_source=prof.rated_source or None)
        encoder_drive = None
        if self.enc is not None:
            ed, sp = self.enc.drive, self.enc.speed
            encoder_drive = {"protocol": ed.protocol, "node_id": ed.node_id, "shaft": ed.shaft,
                             "state": ed.state_name() or None, "fault": ed.fault, "error_code": ed.profile.error_code,
                             "restarted": ed.lost, "w": _num(sp.w) if sp is not None else None,
                             "age": _num(max(0.0, now - self.enc.stamp)) if sp is not None else None,
                             "speeds": self.enc.speeds, "ignored": dict(ed.ignored)}
        e2e = dict(self.rx.totals())
        e2e["lost"] = sum(self.rx.stats(n).lost for n in self.codec.messages)
        load = self._bits_sum / span / self.bitrate
        rate = self.time_rate()
        bus = {"load": load, "frames_per_s": len(self._bits) / span,
               "worst_case": self.worst_case, "bitrate": self.bitrate, "unknown_id": self.rx.unknown_id,
               "error_frames": self.rx.error_frames, "time_rate": rate,
               "load_controller": load / rate if rate is not None else None}
        snap = {"time": now, "listening": (now - self.first) if self.first == self.first else 0.0,
                "frames": self.frames, "cycle": self.cycle, "at_sync": self.at_sync, "controller": controller,
                "drives": drives, "motor_drive": motor_drive,
                "values": self.values(), "adaptation": self.adaptation(),
                "messages": messages, "e2e": {k: e2e[k] for k in (*FAILURE_KINDS, "lost")},
                "bus": bus}
        if encoder_drive is not None:  # only with the section (the snapshot without it as it always was)
            snap["encoder_drive"] = encoder_drive
        return snap
