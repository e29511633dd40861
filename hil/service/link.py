"""The service's CAN link (ros2_control's hardware interface: read and write): the Controller node's view
of drive.dbc on one python-can bus.

    link = Link(bus, codec, cfg.can, period, lockstep=True, can_log=rec)
    link.route = {MotorFb: monitor.take_motor, ...}   # where each good payload goes
    link.read()                                        # drain the RX queue: E2E-check, decode, route
    link.write(cycle, requests, state, fault, motor_mode, clutch_mode, tau, i)   # StateRequest, heartbeat, DriveCmd
    link.final(state, fault, safe_hold)                # the last frames: torque off, drivers disabled

Read: every waiting frame, without blocking and without a thread (``hil.protocol.bus.poller``, the
project's one receive fast path), at most ``MAX_FRAMES`` a cycle; each checked and decoded by the
receiver (``Receiver.check``: a bad frame is counted, never used, and its failure handed to
``on_bad``), each good payload handed to its ``route``. The Sync frame is the link's own (frame timing):
in lockstep it is the cycle, unwrapped from its 20-bit counter (``sync_new``, ``sync_cycle``, the Syncs
skipped). A failing receive is a bus problem, counted like a failing send. SupervisorRef is the link's
to gate: a service started without a supervisor (``supervisor=False``: `hil run --speed` / `--scenario`)
drops those frames before any check and counts them (``supervisor_ignored``), so no node on the bus can
stop, start or reset it by that frame (docs/wire-contract.md, "SupervisorRef"). On a ``DirectPort``
(``hil.protocol.direct``: the other end in this process, the bench's lockstep) the payloads come already as
their frames would carry them and go out the same way: no frames, no receiver.

Write, in this order: StateRequest (on change and at its DBC cycle time), CtrlHeartbeat (at its cycle time
and on every change of state: ``heartbeat_due``), the diagnostics CtrlDiag and CtrlTiming at their cycle
times (what only the controller knows, for listeners such as `hil monitor`: ``note`` takes each cycle's
values, ``Diagnostics`` keeps them and the maxima, a value outside its DBC range goes as SNA or, for the
timing maxima, as the range's top), DriveCmd last (in lockstep it closes the cycle's answer). A send
that raises is counted (``send_errors``); ``failing_cycles`` counts the cycles in a row whose DriveCmd
(or receive) failed: the fault policy's BUS input.

A motor drive of another protocol than drive.dbc's (``profile``: ``hil.protocol.profile``, docs/drives.md):
the frames of its ids go to the profile, whose MotorFb takes the route of MotorFb; its frames of the
cycle go out just before the DriveCmd (which, in lockstep, closes the answer), its final frames before the
final DriveCmd. On a direct port its frames travel as ``can.Message`` objects (``DirectPort.frame``).
An encoder drive (``encoder_drive``: ``hil.protocol.encoder_drive``) likewise: its frames' DriveSpeed takes
the route of DriveSpeed (``hil.service.speeds``), its frames of the cycle (a SYNC, if any) go out after the
motor profile's; it has no final frames (never enabled).
"""

from __future__ import annotations

import logging
import time
from typing import Any, Callable

import can

from hil.protocol.bus import poller
from hil.protocol.codec import Codec
from hil.protocol.direct import DirectPort
from hil.protocol.messages import (
    SYNC_CYCLE_MODULO,
    AdaptDiag,
    MotorFb,
    ClutchMode,
    CtrlDiag,
    CtrlHeartbeat,
    CtrlTiming,
    DriveCmd,
    DriverRequest,
    MotorMode,
    StateRequest,
    StrategyStatus,
    SupervisorMode,
    Sync,
    unwrap_cycle,
)
from hil.protocol.profile import MotorProfile
from hil.settings.can import CanConfig

log = logging.getLogger("hil.service")

MAX_FRAMES = 2000  # frames one read takes at most (a flood cannot hold the cycle)
NAN = float("nan")
STRATEGY_STATUS = tuple(StrategyStatus(k) for k in range(7))  # by value: an index, not an enum lookup per cycle
SUPERVISOR_MODES = {None: SupervisorMode.IGNORED, "watch": SupervisorMode.WATCHED, "hold": SupervisorMode.HOLD}


class Diagnostics:
    """The values of the diagnostics frames: the latest cycle's (CtrlDiag) and the timing maxima since the
    last CtrlTiming; each made encodable (a value outside its DBC range: nan, i.e. SNA; a maximum beyond
    its range: the range's top, which the DBC comment reads as "at least")."""

    def __init__(self, codec: Codec, supervisor_mode: str | None):
        d, t = codec.spec("CtrlDiag"), codec.spec("CtrlTiming")
        self._ranges = tuple((s.minimum, s.maximum) for s in (d.signal("w_ref"), d.signal("T_hat"), d.signal("c_cmd")))
        self._top = t.signal("late_max").maximum
        self.mode = SUPERVISOR_MODES[supervisor_mode]
        self._status = -1.0  # the latest status column (its StrategyStatus: ``status``, asked per CtrlDiag)
        self.values = (NAN, NAN, NAN)  # w_ref, T_hat, c_cmd
        self.overruns = 0
        self.late_max = self.solve_max = self.busy_max = NAN
        self.rate_degraded = 0  # the rate watch's latest window (hil.service.timing.RateWatch), set per window
        self.adapt: Any = None  # the AdaptDiag the adaptation keeps up to date (hil.service.adaptation); None: none
        a = codec.spec("AdaptDiag")
        self._adapt_ranges = tuple((s.minimum, s.maximum) for s in (a.signal(n) for n in (
            "k_clutch", "k_clutch_sd", "k_friction_m", "k_friction_f")))

    def note(self, status: float, w_ref: float, T_hat: float, c_cmd: float, late: float, solve: float, busy: float,
             overruns: int) -> None:
        """One cycle's values (status: the telemetry's status column; s for the times; nan: none)."""
        self._status = status
        self.values = (w_ref, T_hat, c_cmd)
        self.overruns = overruns
        if not late <= self.late_max:  # also the first value after a reset (nan)
            self.late_max = late
        if solve == solve and not solve <= self.solve_max:
            self.solve_max = solve
        if not busy <= self.busy_max:
            self.busy_max = busy

    @property
    def status(self) -> StrategyStatus:
        """The latest cycle's strategy status as CtrlDiag carries it."""
        status = self._status
        return STRATEGY_STATUS[int(status) + 1] if -1 <= status <= 5 else StrategyStatus.IDLE

    def diag(self) -> CtrlDiag:
        v = [x if lo <= x <= hi else NAN for x, (lo, hi) in zip(self.values, self._ranges)]  # nan fails both
        return CtrlDiag(self.status, self.rate_degraded, *v)

    def adapt_diag(self) -> AdaptDiag | None:
        """The AdaptDiag frame (a value outside its range: SNA; a standard deviation beyond it: the top)."""
        f = self.adapt
        if f is None:
            return None
        (l0, h0), (_, h1), (l2, h2), (l3, h3) = self._adapt_ranges
        sd = f.k_clutch_sd
        return AdaptDiag(f.adaptation, f.k_clutch if l0 <= f.k_clutch <= h0 else NAN,
                         NAN if sd != sd else (h1 if sd > h1 else sd),
                         f.k_friction_m if l2 <= f.k_friction_m <= h2 else NAN,
                         f.k_friction_f if l3 <= f.k_friction_f <= h3 else NAN)

    def timing(self) -> CtrlTiming:
        """The timing frame; the maxima start again."""
        top = self._top

        def sat(x: float) -> float:
            return NAN if x != x else (top if x > top else (0.0 if x < 0.0 else x))

        out = CtrlTiming(self.mode, self.overruns % 4096, sat(self.late_max), sat(self.solve_max), sat(self.busy_max))
        self.late_max = self.solve_max = self.busy_max = NAN
        return out


class Link:
    """The Controller node on one python-can bus (owned by the caller)."""

    def __init__(self, bus: can.BusABC, codec: Codec, can_cfg: CanConfig, period: float, *, lockstep: bool,
                 can_log: Any = None, supervisor: bool = True, supervisor_mode: str | None = None,
                 profile: MotorProfile | None = None, encoder_drive: Any = None):
        self.bus = bus
        self.codec = codec
        ep = codec.endpoint_for(can_cfg, "Controller")
        self.rx = ep.receiver
        self.encode = ep.encode
        self.rx_ids = ep.rx_ids
        self.lockstep = lockstep
        self.can_log = can_log
        # a DirectPort (hil.protocol.direct: one-process lockstep) hands over checked payloads, no frames
        self.direct = isinstance(bus, DirectPort)
        if self.direct and can_log is not None:
            raise ValueError("a CAN log needs frames: a direct port carries none")
        self._poll = bus.poll if self.direct else poller(bus)
        # a direct port: every waiting payload in one call, the DriveCmd by its own sender (no lookup per payload)
        self._drain = bus.drain if self.direct else None
        self._send_drive = bus.sender(DriveCmd) if self.direct else None
        # where good payloads go (class -> handler) and where refused frames are reported
        self.route: dict[type, Callable[[Any], None]] = {}
        self.on_bad: Callable[[Any], None] = lambda failure: None
        # frame timing of the periodic commands, in cycles
        self.hb_every = max(1, int(round((codec.spec("CtrlHeartbeat").cycle_time or 0.01) / period)))
        self.req_every = max(1, int(round((codec.spec("StateRequest").cycle_time or 0.1) / period)))
        self._req_sent: tuple[int, int] | None = None
        self.req_cycle = -10 ** 9  # cycle of the last StateRequest sent
        self._hb_cycle = -10 ** 9
        self._hb_dirty = True
        self.diagnostics = Diagnostics(codec, supervisor_mode if supervisor else None)
        self.note = self.diagnostics.note
        self.diag_every = max(1, int(round((codec.spec("CtrlDiag").cycle_time or 0.02) / period)))
        self.timing_every = max(1, int(round((codec.spec("CtrlTiming").cycle_time or 0.1) / period)))
        self.adapt_every = max(1, int(round((codec.spec("AdaptDiag").cycle_time or 0.1) / period)))
        self._diag_due = self._timing_due = self._adapt_due = -10 ** 9  # the cycle each is next due at
        # send failures
        self.send_errors = 0
        self.failing_cycles = 0  # cycles in a row with a failing DriveCmd send (or receive)
        self.failing = False  # the last cycle's DriveCmd (or a receive) failed
        # lockstep: the Sync frame is the cycle
        self.sync_cycle: int | None = None  # the latest Sync's cycle, unwrapped
        self.sync_new = False  # a Sync came since the last cycle took it
        self.sync_ts = 0.0  # its receive timestamp (time.time() based), 0 if none
        self.syncs_skipped = 0
        # without a supervisor its frames are dropped unchecked (a bad one is no E2E fault of this service)
        self._drop_id = -1 if supervisor else codec.spec("SupervisorRef").frame_id
        self.supervisor_ignored = 0
        # the motor drive's profile (None: drive.dbc's own MotorFb / DriveCmd)
        self.profile = profile
        self._pids = profile.rx_ids if profile is not None else frozenset()
        self.encoder_drive = encoder_drive  # an encoder drive (None: none)
        self._eids = encoder_drive.rx_ids if encoder_drive is not None else frozenset()

    # --- read ---------------------------------------------------------------------------------------

    def read(self) -> None:
        """Take every waiting frame (at most MAX_FRAMES; from a direct port every payload its other end, in this
        process, sent since the last read), never blocking."""
        if self.direct:  # deliver() inline: the Sync is the link's own, the others to their route
            # what the other end in this process sent since the last read (its own cycle's payloads: bounded)
            route = self.route
            for payload in self._drain():
                cls = payload.__class__
                if cls is Sync:
                    self._sync(payload, 0.0)
                elif cls is can.Message:  # a profile's frame (DirectPort.frame)
                    if payload.arbitration_id in self._eids:
                        self._take_encoder_drive(payload)
                    else:  # _take_profile() inline: its MotorFb, if it carries one, takes MotorFb's route
                        fb = self.profile.take(payload)
                        if fb is not None:
                            handler = route.get(MotorFb)
                            if handler is not None:
                                handler(fb)
                else:
                    handler = route.get(cls)
                    if handler is not None:
                        handler(payload)
            return
        poll = self._poll
        take = self.take
        rec = self.can_log
        try:
            for _ in range(MAX_FRAMES):
                msg = poll()
                if msg is None:
                    break
                if rec is not None:
                    rec(msg)
                take(msg)
        except Exception as exc:  # a closed or broken bus: counted, BUS fault after a few cycles
            self.bus_problem(f"receive failed: {type(exc).__name__}: {exc}")

    def take(self, msg: can.Message) -> None:
        """One received frame: E2E-check and decode; a good payload to its route, a refused one reported."""
        if msg.arbitration_id in self._pids:
            self._take_profile(msg)
            return
        if msg.arbitration_id in self._eids:
            self._take_encoder_drive(msg)
            return
        if msg.arbitration_id == self._drop_id and not msg.is_extended_id:
            self.supervisor_ignored += 1
            if self.supervisor_ignored == 1:
                log.warning("SupervisorRef ignored: this service was started without --supervisor (counted)")
            return
        rx = self.rx
        before = rx.last_failure
        payload = rx.check(msg)
        if payload is None:
            f = rx.last_failure
            if f is not before:
                self.on_bad(f)
            return
        self.deliver(payload, msg.timestamp)

    def _take_profile(self, msg: can.Message) -> None:
        """A frame of the motor drive's profile: its MotorFb, if it carries one, takes MotorFb's route."""
        fb = self.profile.take(msg)
        if fb is not None:
            handler = self.route.get(MotorFb)
            if handler is not None:
                handler(fb)

    def _take_encoder_drive(self, msg: can.Message) -> None:
        """A frame of the encoder drive: its DriveSpeed, if it carries one, takes DriveSpeed's route."""
        speed = self.encoder_drive.take(msg)
        if speed is not None:
            handler = self.route.get(speed.__class__)
            if handler is not None:
                handler(speed)

    def deliver(self, payload: Any, ts: float) -> None:
        """One good payload (received at ``ts``, time.time() based; 0: unknown): the Sync is the link's own,
        the others go to their route."""
        cls = payload.__class__
        if cls is Sync:
            self._sync(payload, ts)
            return
        handler = self.route.get(cls)
        if handler is not None:
            handler(payload)

    def _sync(self, payload: Sync, ts: float) -> None:
        """A good Sync: in lockstep the cycle (unwrapped), new until the cycle takes it."""
        if self.lockstep:
            prev = self.sync_cycle
            if self.sync_new:
                self.syncs_skipped += 1
            self.sync_cycle = payload.cycle if prev is None else unwrap_cycle(prev, payload.cycle)
            self.sync_new = True
            self.sync_ts = ts

    def wait_sync(self, timeout: float, perf: Callable[[], float]) -> bool:
        """Lockstep: block up to ``timeout`` s for the next Sync (frames before it are taken as they come);
        True if one came."""
        got = self.sync_new
        if self.direct:  # one process: nothing arrives while this end waits
            self.read()
            return self.sync_new
        deadline = perf() + timeout
        bus = self.bus
        while not got:
            remaining = deadline - perf()
            if remaining <= 0:
                break
            try:
                msg = bus.recv(remaining)
            except Exception as exc:
                self.bus_problem(f"receive failed: {type(exc).__name__}: {exc}")
                time.sleep(min(remaining, 0.01))
                continue
            if msg is None:
                break
            if self.can_log is not None:
                self.can_log(msg)
            self.take(msg)
            got = self.sync_new
        return got

    def take_sync(self) -> tuple[int, float] | None:
        """Lockstep: the new Sync's (cycle, lateness in s from its receive timestamp), once; None if none."""
        if not self.sync_new:
            return None
        self.sync_new = False
        late = 0.0
        ts = self.sync_ts
        if ts > 0.0:
            late = time.time() - ts
            if late < 0.0 or late > 10.0:
                late = 0.0
        return self.sync_cycle, late

    # --- write --------------------------------------------------------------------------------------

    def heartbeat_due(self) -> None:
        """Send the heartbeat with the next write (the controller's state changed)."""
        self._hb_dirty = True

    def write(self, cycle: int, requests: tuple[int, int], state: int, fault: int, motor_mode: MotorMode,
              clutch_mode: ClutchMode, tau_m: float, i_clutch: float) -> None:
        """The cycle's frames: StateRequest (on change and every req_every cycles), CtrlHeartbeat (every
        hb_every cycles and when due), DriveCmd last; its failure is what ``failing`` reports."""
        send = self.send
        if requests != self._req_sent or cycle - self.req_cycle >= self.req_every:
            if send(StateRequest(DriverRequest(requests[0]), DriverRequest(requests[1]))):
                self._req_sent = requests
                self.req_cycle = cycle
        if self._hb_dirty or cycle - self._hb_cycle >= self.hb_every:
            if send(CtrlHeartbeat(state, fault)):
                self._hb_cycle = cycle
                self._hb_dirty = False
        if cycle >= self._diag_due:
            self._diag_due = cycle + self.diag_every
            send(self.diagnostics.diag())
        if cycle >= self._timing_due:
            self._timing_due = cycle + self.timing_every
            send(self.diagnostics.timing())
        if cycle >= self._adapt_due:
            self._adapt_due = cycle + self.adapt_every
            frame = self.diagnostics.adapt_diag()
            if frame is not None:
                send(frame)
        if self.profile is not None:  # the motor drive's frames of the cycle, before the DriveCmd that closes it
            self.profile.service_fault = fault
            msgs = self.profile.write(cycle, requests[0], motor_mode, tau_m)
            if self.direct:  # send_frame() inline: handed over in one call
                self.bus.frames(msgs)
            else:
                for msg in msgs:
                    self.send_frame(msg)
        if self.encoder_drive is not None:  # its SYNC, if it sends one (never a command)
            for msg in self.encoder_drive.write(cycle):
                self.send_frame(msg)
        if self.direct:  # send() inline: a direct port takes it or raises (never a failed send)
            self._send_drive(DriveCmd(motor_mode, clutch_mode, tau_m, i_clutch))
            self.failing_cycles = 0
            self.failing = False
        elif send(DriveCmd(motor_mode, clutch_mode, tau_m, i_clutch)):
            self.failing_cycles = 0
            self.failing = False
        else:
            self.failing_cycles += 1
            self.failing = True

    def send_sync(self, cycle: int) -> None:
        """Wall clock with service.sync: the Sync frame that starts the cycle (the service is the time master)."""
        self.send(Sync(cycle % SYNC_CYCLE_MODULO))

    def final(self, state: int, fault: int, safe_hold: bool) -> None:
        """The last frames: torque off and the drivers told to disable (a clutch held in its safe state
        stays enabled: its own command watchdog then applies its safe reaction)."""
        clutch_req = DriverRequest.NONE if safe_hold else DriverRequest.DISABLE
        mode = ClutchMode.HOLD if safe_hold else ClutchMode.RELEASE
        self.send(StateRequest(DriverRequest.DISABLE, clutch_req))
        self.send(CtrlHeartbeat(state, fault))
        if self.profile is not None:
            for msg in self.profile.final():
                self.send_frame(msg)
        self.send(DriveCmd(MotorMode.OFF, mode, 0.0, 0.0))

    def send(self, payload: Any) -> bool:
        if self.direct:
            self.bus.send(payload)  # a value it cannot carry is the FrameError encode raises
            return True
        return self.send_frame(self.encode(payload))

    def send_frame(self, msg: can.Message) -> bool:
        """A frame as it is (a profile's): sent, counted and logged as ``send``'s; on a direct port handed over."""
        if self.direct:
            self.bus.frame(msg)
            return True
        try:
            self.bus.send(msg)
        except Exception as exc:  # can.CanError, OSError, a closed remote socket, ...
            self.send_errors += 1
            if self.send_errors == 1 or self.send_errors % 1000 == 0:
                log.warning("CAN send failed (%d so far): %s", self.send_errors, exc)
            return False
        if self.can_log is not None:
            msg.timestamp = time.time()
            self.can_log.write(msg, tx=True)
        return True

    def poll_frame(self) -> Any:
        """The next waiting frame or payload, never blocking (a profile's start, ``ProfileIO``); a frame is recorded
        in the CAN log as ``read``'s are (the start's SDO answers too: a replay learns 0x6076 from them)."""
        msg = self._poll()
        if self.can_log is not None and msg is not None and not self.direct:
            self.can_log(msg)
        return msg

    def bus_problem(self, why: str) -> None:
        """A receive that failed: counted as a failing cycle (the BUS fault's input) and a send error."""
        self.send_errors += 1
        self.failing = True
        self.failing_cycles += 1
        if self.send_errors == 1 or self.send_errors % 1000 == 0:
            log.warning("CAN %s", why)

    def reset_failures(self) -> None:
        """After an accepted reset: the count of failing cycles starts again."""
        self.failing_cycles = 0
