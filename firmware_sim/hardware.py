"""The virtual hardware: motor driver, clutch driver, encoder node and plant on one python-can bus.

Lockstep (the virtual hardware is the time master)::

    hw = VirtualHardware(cfg, bus, scenario)    # any python-can bus (virtual, remote, socketcan, ...)
    hw.start()          # cycle 0: MotorFb, EncoderFb, ClutchFb, then Sync(cycle=0)
    while ...:
        ...             # the controller reads the feedback and the Sync, answers with its commands
        hw.poll()       # drain the bus: StateRequest / DriveCmd go to the drivers (E2E-checked)
        hw.advance()    # step the plant one period with the drivers' setpoints, then feedback + Sync

``poll`` and ``advance`` never block and start no thread, so a bench alternates controller and
hardware in one process on a ``virtual`` bus, deterministically, as fast as the CPU allows. Commands
consumed by ``poll`` before ``advance`` act over the period that ``advance`` steps (zero-order hold).
The same object runs in real time (``runtime.run_realtime``: frames at their DBC cycle times, no Sync)
and across processes (``runtime.run_lockstep``: waits for the controller's DriveCmd after each Sync).

Without a bus (``bus=None``) frames go nowhere but are returned by ``advance``/``start`` and fed in
with ``receive``: the pure core, for tests.

On a ``hil.protocol.direct`` port (the controller in this process, the bench's lockstep) the payloads are
handed over as their frames would carry them, without frames: a scenario's faults on messages and
``record`` need frames and are refused there; faults on nodes, encoders and the coil act as on a bus.

The motor drive is the one the config names (``drivers.motor.protocol``, ``firmware_sim.profiles``): native
is drive.dbc's MotorDriver; another protocol's node wraps the same MotorDriver (``self.motor``, the plant's
and the faults' interface), takes the frames of its ids and sends its own after each period, before the
Sync; drive.dbc's MotorFb is then not sent and the DriveCmd's / StateRequest's motor parts are not used.
An encoder drive (``drivers.encoder_drive``: ``firmware_sim.profiles.EncoderDriveSim``, node ``EncoderDrive``
of a scenario's faults) is a second such node whose encoder reads the flywheel or the output shaft; its frames
go out after the motor drive's, before the EncoderFb.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from firmware_sim.drivers import ClutchDriver, EncoderNode, MotorDriver, Transition
from firmware_sim.faults import FaultSchedule, FrameFaults
from firmware_sim.profiles import make_drive, make_encoder_drive
from firmware_sim.plant import Truth, VirtualPlant
from hil.config import Config
from hil.scenario import FaultInjection, Scenario
from hil.protocol.bus import poller
from hil.protocol.codec import Codec, get_codec
from hil.protocol.direct import DirectPort
from hil.protocol.errors import ProtocolError
from hil.protocol.messages import CtrlHeartbeat, DriveCmd, StateRequest, Sync

log = logging.getLogger("firmware_sim")
_Message = can.Message  # (a global: the module attribute looked up per payload otherwise)

SYNC_MODULO = 1 << 20
COMMAND_MESSAGES = ("DriveCmd", "StateRequest")


@dataclass
class HardwareStats:
    cycles: int
    t: float
    sent: dict[str, int]  # frames put on the bus, per message
    received: int  # frames taken from the bus
    commands: int  # valid DriveCmd frames consumed
    rx_failures: dict[str, int]  # the receiver's failure counts by kind
    dropped: int  # frames dropped by fault injection
    send_errors: int  # bus.send raised


class VirtualHardware:
    """The drivers, the encoder node and the plant of one drive, speaking drive.dbc on a bus."""

    def __init__(self, cfg: Config, bus: can.BusABC | None = None, scenario: Scenario | None = None, *,
                 lockstep: bool = True, period: float | None = None, codec: Codec | None = None,
                 load: Callable[[float], float] | None = None, initial: tuple[float, float] | None = None,
                 compile: bool | None = None, listener: Callable[[Transition], None] | None = None,
                 record: bool = False):
        self.cfg = cfg
        self.bus = bus
        # a DirectPort (hil.protocol.direct, one-process lockstep): payloads as the frames carry them, no frames
        self.direct = isinstance(bus, DirectPort)
        self._poll = (bus.poll if self.direct else poller(bus)) if bus is not None else None
        self._drain = bus.drain if self.direct else None
        self.lockstep = lockstep
        self.drivers = cfg.drivers
        self.period = float(period) if period else cfg.service.period
        self.schedule = FaultSchedule(scenario.faults if scenario is not None else (), self.period)
        if load is None and scenario is not None:
            load = scenario.load
        if initial is None:
            initial = scenario.initial if scenario is not None else Scenario.initial
        self.codec = codec if codec is not None else get_codec(cfg.can.dbc or None)
        self.listener = listener
        self.transitions: list[Transition] = []
        self.record = record
        self.frames: list[can.Message] = []  # every frame sent (record=True)
        self.tap: Callable[[can.Message, bool], None] | None = None  # sees every frame: (msg, received)

        mfb, efb, cfb = (self.codec.spec(n) for n in ("MotorFb", "EncoderFb", "ClutchFb"))
        self.plant = VirtualPlant(cfg, self.period, load, initial, compile, drifts=self.schedule.faults)
        d = self.drivers
        self.motor = MotorDriver(cfg.motor, d.motor, self.period, self._on_transition,
                                 w_range=mfb.signal("w_m").maximum, tau_range=mfb.signal("tau_m").maximum)
        self.clutch = ClutchDriver(cfg.clutch, d.clutch, self.period, self._on_transition,
                                   i_range=cfb.signal("i_clutch").maximum)
        self.encoder = EncoderNode(d.encoder.cpr, self.period, d.encoder.speed_window, self._on_transition,
                                   w_range=efb.signal("w_f").maximum, estimator=d.encoder.speed_estimator,
                                   bandwidth=d.encoder.pll_bandwidth)
        self._nodes = {"MotorDriver": self.motor, "ClutchDriver": self.clutch, "Encoder": self.encoder}
        # the motor drive's protocol (None: drive.dbc's MotorDriver itself)
        self.drive = make_drive(cfg, self.motor, self.period, lockstep)
        self._drive_ids = self.drive.ids if self.drive is not None else frozenset()
        self.enc_drive = make_encoder_drive(cfg, self.period, lockstep, self._on_transition)  # None: none
        self._enc_ids = self.enc_drive.ids if self.enc_drive is not None else frozenset()
        if self.enc_drive is not None:
            self._nodes["EncoderDrive"] = self.enc_drive.core
        self._new_senders()
        # the drivers check the controller's frames by the same E2E rules as the controller checks theirs
        self.rx = self.codec.receiver_for(cfg.can, "MotorDriver", "ClutchDriver", "Encoder")
        self._cmd_ids = {self.codec.spec(n).frame_id for n in COMMAND_MESSAGES}
        self._name_of = {s.frame_id: s.name for s in self.codec.messages.values()}
        self._every = {n: max(1, round((self.codec.spec(n).period(self.period) or self.period) / self.period))
                       for n in ("MotorFb", "EncoderFb", "ClutchFb", "Sync")}
        # the faults on messages, acting on the frames both ways (firmware_sim.faults)
        self._frame_faults = FrameFaults(self.schedule, self.codec.messages,
                                         {s.name: s.data_ids for s in self.codec.messages.values()})
        self._msg_faults = self._frame_faults.by_message
        if self.direct and (self._msg_faults or record):
            what = "recording frames" if record else "faults on messages (" + ", ".join(self._msg_faults) + ")"
            raise ValueError(f"virtual hardware on a direct port: {what} need frames on a bus")
        self._direct_send: dict[str, Callable[[Any], Any]] = {}  # message -> the direct port's send of it
        if self.direct:
            for n in ("MotorFb", "EncoderFb", "ClutchFb", "Sync"):
                try:
                    self._direct_send[n] = bus.sender(self.codec.spec(n).payload)
                except ProtocolError:  # a port that does not send it: refused by send when first sent
                    self._direct_send[n] = bus.send
        # (the same, unpacked in the hot path without a lookup per message)
        self._direct_senders = tuple(self._direct_send.get(n) for n in ("MotorFb", "EncoderFb", "ClutchFb", "Sync"))
        self._clutch_every = self._every["ClutchFb"]
        self._clutch_sent = -(10**9)  # cycle of the last ClutchFb
        self._off: dict[str, FaultInjection] = {}  # nodes powered off by a silence/restart fault
        self.cycle = 0
        self.started = False
        self.commands = 0
        self.commands_since_sync = 0
        self.received = 0
        self.send_errors = 0
        self.sent: dict[str, int] = dict.fromkeys(("MotorFb", "EncoderFb", "ClutchFb", "Sync"), 0)
        self.sent_drive = 0  # frames the motor drive node sent (a profile's)
        self.controller_heartbeat: CtrlHeartbeat | None = None
        self.controller_sync: int | None = None

    @property
    def dropped(self) -> int:
        """Frames dropped by fault injection (both ways)."""
        return self._frame_faults.dropped

    # --- time ----------------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulated time of the present period boundary, s."""
        return self.plant.t

    def _new_senders(self, *nodes: str) -> None:
        for node in nodes or ("MotorDriver", "ClutchDriver", "Encoder", "TimeMaster"):
            setattr(self, "_tx_" + node, self.codec.sender(node))

    # --- the lockstep cycle --------------------------------------------------------------------------
    def start(self) -> list[can.Message]:
        """Cycle 0: sensors seeded as if running, faults at t = 0 applied, cycle-0 frames (+ Sync) sent."""
        if self.started:
            return []
        self.started = True
        t = self.t
        p = self.plant
        self._power_events(t)
        self.motor.encoder.seed(p.th_m, p.w_m)
        self.motor.w = self.motor.encoder.speed
        self.encoder.seed(t, p.th_f, p.w_f, p.th_o, p.w_o)
        if self.enc_drive is not None:
            self.enc_drive.seed(p)
        self.motor.tau = p.tau_m
        self._apply_fault_state(t)
        self.motor.check(t)
        self.clutch.check(t)
        return self._emit_cycle()

    def poll(self) -> int:
        """Consume every frame waiting on the bus (non-blocking); returns how many."""
        poll = self._poll
        if poll is None:
            return 0
        if self.direct:  # the payloads as their frames would carry them, all at once
            payloads = self._drain()
            if not payloads:
                return 0
            t = self.plant._t
            for payload in payloads:
                self.received += 1
                if payload.__class__ is _Message:  # a drive profile's frame (DirectPort.frame)
                    aid = payload.arbitration_id
                    if aid in self._drive_ids and self.motor.powered:  # (_node_frame, inline: each frame)
                        out = self.drive.receive(payload, t)
                        if out:
                            self._drive_frames(out)
                    if aid in self._enc_ids:
                        out = self.enc_drive.receive(payload, t)
                        if out:
                            self._drive_frames(out)
                else:
                    self._take(payload, t)  # (a method call, not a bound method held: no object made)
            return len(payloads)
        n = 0
        take = self.receive
        while True:
            msg = poll()
            if msg is None:
                return n
            n += 1
            take(msg)

    def advance(self, emit: bool = True) -> list[can.Message]:
        """Step the plant one period with the drivers' setpoints, measure, check, and (``emit``) send
        the feedback frames due in the new cycle and, in lockstep, the Sync that starts it."""
        if not self.started:
            self.start()
        if self._frame_faults.pending_rx:
            self._deliver_due()
        motor, clutch, plant = self.motor, self.clutch, self.plant
        tau_sp = motor.torque_setpoint()
        i_sp = clutch.current_setpoint()
        faults = self.schedule.faults  # (not the schedule's __bool__: a Python call, twice a period)
        if faults:
            plant.coil_open = self.schedule.active("open_coil", self.t) is not None
        plant.step(tau_sp, i_sp)
        self.cycle = plant.cycle
        t = plant._t
        if faults:
            self._power_events(t)
            self._measure_with_faults(t)
        else:
            th_m, tau_m, i_clutch, th_f, th_o = plant.sensors()
            motor.measure(t, th_m, tau_m)
            clutch.measure(t, i_clutch)
            self.encoder.measure(t, th_f, th_o)
            if self.enc_drive is not None:
                self.enc_drive.measure(t, plant)
        if not emit:
            return []
        return self._emit_direct() if self.direct else self._emit_cycle()

    def catch_up(self, periods: int) -> list[can.Message]:
        """Real time, woken late: step ``periods`` (>= 1) plant periods at once, the last one as ``advance``
        (only the newest frames go out, the others are not sent), and hand the drivers the frames that
        queued meanwhile as they came: the i-th of the m queued DriveCmds (with the frames before it) in
        period ``periods - m + i`` (aligned to the end; a surplus in the first), the frames after the last
        in the last period. So the command watchdogs see the controller's own silence, not this loop's
        lateness; ``periods`` 1 is ``poll`` + ``advance``."""
        poll = self._poll
        queued: list[can.Message] = []
        if poll is not None:
            while (msg := poll()) is not None:
                queued.append(msg)
        drive_id = self.codec.spec("DriveCmd").frame_id
        cmds = [k for k, m in enumerate(queued) if m.arbitration_id == drive_id]
        m = len(cmds)
        j = 0  # the next queued frame to hand in
        for k in range(periods - 1):
            due = k - (periods - m)  # the last DriveCmd due by this period
            if due >= 0:
                upto = cmds[min(due, m - 1)] + 1
                while j < upto:
                    self.receive(queued[j])
                    j += 1
            self.advance(emit=False)
        for msg in queued[j:]:
            self.receive(msg)
        return self.advance()

    def step(self) -> list[can.Message]:
        """``poll`` then ``advance``."""
        self.poll()
        return self.advance()

    def run(self, cycles: int) -> None:
        """Advance ``cycles`` periods consuming whatever arrives (no controller waited for)."""
        self.start()
        for _ in range(cycles):
            self.poll()
            self.advance()

    # --- received frames -----------------------------------------------------------------------------
    def receive(self, msg: can.Message) -> None:
        """One frame from the bus: fault injection of its message, then E2E check and the drivers."""
        self.received += 1
        if self.tap is not None:
            self.tap(msg, True)
        aid = msg.arbitration_id
        if aid in self._drive_ids or aid in self._enc_ids:
            self._node_frame(msg, self.plant.t)
            if aid in self._drive_ids or aid not in self._name_of:  # (an ODrive encoder axis hears every id of
                return  # its node's 32, drive.dbc's among them: those go on to the drive.dbc nodes too)
        if self._msg_faults and msg.arbitration_id in self._cmd_ids:
            msg = self._frame_faults.received(self._name_of[msg.arbitration_id], msg, self.plant.t, self.cycle)
            if msg is None:
                return
        self._deliver(msg)

    def _node_frame(self, msg: can.Message, t: float) -> None:
        """A frame of a drive node's ids: to the motor drive node and / or the encoder drive (a SYNC, an NMT
        broadcast to both)."""
        aid = msg.arbitration_id
        if aid in self._drive_ids and self.motor.powered:
            self._drive_frames(self.drive.receive(msg, t))
        if aid in self._enc_ids:
            self._drive_frames(self.enc_drive.receive(msg, t))

    def _deliver(self, msg: can.Message) -> None:
        rx = self.rx
        before = rx.last_failure
        payload = rx.check(msg)
        t = self.plant.t
        if payload is None:
            if rx.last_failure is not before and msg.arbitration_id in self._cmd_ids:
                if self.drive is None:
                    self.motor.on_bad_frame(t)
                self.clutch.on_bad_frame(t)
            return
        self._take(payload, t)

    def _take(self, payload: Any, t: float) -> None:
        """A good command, request, heartbeat or Sync of the controller, to the drivers."""
        cls = payload.__class__
        if cls is DriveCmd:
            if self.drive is None:
                self.motor.on_command(payload, t)
            self.clutch.on_command(payload, t)
            self.commands += 1
            self.commands_since_sync += 1
        elif cls is StateRequest:
            if self.drive is None:
                self.motor.on_request(payload.motor_request, t)
            self.clutch.on_request(payload.clutch_request, t)
        elif cls is CtrlHeartbeat:
            self.controller_heartbeat = payload
        elif cls is Sync:
            self.controller_sync = payload.cycle

    def _deliver_due(self) -> None:
        for msg in self._frame_faults.due_received(self.cycle):
            self._deliver(msg)

    # --- faults that act on the nodes and the plant --------------------------------------------------
    def _power_events(self, t: float) -> None:
        sch = self.schedule
        if not sch:
            return
        for f in sch.faults:
            if f.kind != "silence" or not f.restart or f.node not in self._nodes:
                continue
            node = self._nodes[f.node]
            if f.active(t) and f.node not in self._off:
                self._off[f.node] = f
                node.power_off(t)
            elif not f.active(t) and self._off.get(f.node) is f:
                del self._off[f.node]
                node.boot(t)
                if f.node != "EncoderDrive":  # (a drive.dbc node: its counters from 0)
                    self._new_senders(f.node)
                if f.node == "ClutchDriver":
                    self._clutch_sent = -(10**9)  # its 10 ms schedule starts again at boot

    def _apply_fault_state(self, t: float) -> dict[str, Any]:
        sch = self.schedule
        stuck = {ch for ch in ("w_m", "w_f", "w_o") if sch.active("stick_encoder", t, channel=ch)}
        lost = {ch for ch in ("w_m", "w_f", "w_o") if sch.active("lose_encoder", t, channel=ch)}
        self.motor.injected = sch.active_codes("MotorDriver", t)
        self.clutch.injected = sch.active_codes("ClutchDriver", t)
        self.motor.encoder_lost = "w_m" in lost
        return {"stuck": stuck, "lost": lost}

    def _measure_with_faults(self, t: float) -> None:
        plant = self.plant
        st = self._apply_fault_state(t)
        stuck, lost = st["stuck"], st["lost"]
        self.motor.measure(t, plant.th_m, plant.tau_m, stuck="w_m" in stuck, lost="w_m" in lost,
                           injected=self.motor.injected)
        self.clutch.measure(t, plant.i_clutch, coil_open=plant.coil_open, injected=self.clutch.injected)
        self.encoder.measure(t, plant.th_f, plant.th_o, stuck=stuck, lost=lost)
        if self.enc_drive is not None:  # the same shaft's encoder faults act on it too
            sh = self.enc_drive.shaft
            self.enc_drive.measure(t, plant, stuck=sh in stuck, lost=sh in lost)

    # --- sent frames ---------------------------------------------------------------------------------
    def _emit_cycle(self) -> list[can.Message]:
        if self.direct:
            return self._emit_direct()
        if not (self.schedule.faults or self.record or self.tap is not None or self._frame_faults.pending_tx):
            return self._emit_plain()
        out: list[can.Message] = []
        for m in self._frame_faults.due_sent(self.cycle):
            self._put(m, out)
        for tx, name, payload in self._due():
            self._send(tx, name, payload, out)
        return out

    def _due(self) -> list[tuple[Any, str, Any]]:
        """(sender, message, payload) of the frames due in this cycle: MotorFb, EncoderFb, ClutchFb every
        10 ms, the lockstep Sync; a silenced or powered-off node's left out."""
        c = self.cycle
        silent = self._silenced(self.t) if self.schedule.faults else ()
        due = []
        if self.drive is not None:
            if self.motor.powered and "MotorDriver" not in silent:
                self._drive_frames(self.drive.emit(self.t))
        elif self.motor.powered and "MotorDriver" not in silent:
            due.append((self._tx_MotorDriver, "MotorFb", self.motor.feedback()))
        if self.enc_drive is not None and "EncoderDrive" not in silent:
            self._drive_frames(self.enc_drive.emit(self.t))
        if self.encoder.powered and "Encoder" not in silent:
            due.append((self._tx_Encoder, "EncoderFb", self.encoder.feedback()))
        if c - self._clutch_sent >= self._every["ClutchFb"] and self.clutch.powered:
            self._clutch_sent = c  # due every 10 ms (after a real-time overrun: the first cycle sent)
            if "ClutchDriver" not in silent:
                due.append((self._tx_ClutchDriver, "ClutchFb", self.clutch.feedback()))
        if self.lockstep and "TimeMaster" not in silent:
            due.append((self._tx_TimeMaster, "Sync", Sync(c % SYNC_MODULO)))
        self.commands_since_sync = 0
        return due

    def _emit_direct(self) -> list[Any]:
        """``_emit_cycle`` on a direct port: the due payloads handed over as their frames would carry them
        (no message faults there: refused when built); returns the payloads handed over."""
        send, sent = self._direct_send, self.sent
        if self.schedule.faults:  # a node may be silenced or off: the general list
            out = []
            for _, name, payload in self._due():
                out.append(send[name](payload))
                sent[name] += 1
            return out
        # without faults every node is powered and heard (as _emit_plain): the hot path of the bench
        c = self.cycle
        send_motor, send_encoder, send_clutch, send_sync = self._direct_senders
        if self.drive is None:
            out = [send_motor(self.motor.feedback()), send_encoder(self.encoder.feedback())]
            sent["MotorFb"] += 1
        else:
            t = self.plant._t
            frames = self.drive.emit(t)
            if frames:
                out = [*self._drive_frames(frames), send_encoder(self.encoder.feedback())]
            else:
                out = [send_encoder(self.encoder.feedback())]
        sent["EncoderFb"] += 1
        if self.enc_drive is not None:
            frames = self.enc_drive.emit(self.plant._t)
            if frames:
                out += self._drive_frames(frames)
        if c - self._clutch_sent >= self._clutch_every:
            self._clutch_sent = c
            out.append(send_clutch(self.clutch.feedback()))
            sent["ClutchFb"] += 1
        if self.lockstep:
            out.append(send_sync(Sync(c % SYNC_MODULO)))
            sent["Sync"] += 1
        self.commands_since_sync = 0
        return out

    def _emit_plain(self) -> list[can.Message]:
        """``_emit_cycle`` without faults, recording or tap: the hot path of a plain lockstep run."""
        c = self.cycle
        if self.drive is None:
            out = [self._tx_MotorDriver.encode(self.motor.feedback()), self._tx_Encoder.encode(self.encoder.feedback())]
        else:
            self._drive_frames(self.drive.emit(self.t))
            out = [self._tx_Encoder.encode(self.encoder.feedback())]
        if self.enc_drive is not None:
            self._drive_frames(self.enc_drive.emit(self.t))
        if c - self._clutch_sent >= self._every["ClutchFb"]:
            self._clutch_sent = c
            out.append(self._tx_ClutchDriver.encode(self.clutch.feedback()))
        if self.lockstep:
            out.append(self._tx_TimeMaster.encode(Sync(c % SYNC_MODULO)))
        self.commands_since_sync = 0
        sent = self.sent
        for m in out:
            sent[self._name_of[m.arbitration_id]] += 1
        bus = self.bus
        if bus is not None:
            for m in out:
                self._bus_send(bus, m)
        return out

    def _bus_send(self, bus: Any, msg: can.Message) -> None:
        """One frame on the bus; a failure counted and logged (the first, then every 1000th), never raised."""
        try:
            bus.send(msg)
        except can.CanError as exc:
            self.send_errors += 1
            if self.send_errors == 1 or self.send_errors % 1000 == 0:
                log.warning("bus send failed (%d so far): %s", self.send_errors, exc)

    def _drive_frames(self, frames: Any) -> Any:
        """The motor drive node's frames, sent now (on a direct port handed over as they are); returns them."""
        bus = self.bus
        if self.direct and self.tap is None and not self.record:  # the bench's hot path
            for msg in frames:
                self.sent_drive += 1
                bus.frame(msg)
            return frames
        for msg in frames:
            self.sent_drive += 1
            if self.record:
                self.frames.append(msg)
            if self.tap is not None:
                self.tap(msg, False)
            if bus is None:
                continue
            if self.direct:
                bus.frame(msg)
                continue
            self._bus_send(bus, msg)
        return frames

    def _silenced(self, t: float) -> tuple[str, ...]:
        return tuple(f.node for f in self.schedule.faults if f.kind == "silence" and f.active(t))

    def _send(self, tx: Any, name: str, payload: Any, out: list) -> None:
        faults = self._msg_faults.get(name)
        if faults is None:
            self._put(tx.encode(payload), out)
            return
        msg = self._frame_faults.sent(tx, name, payload, faults, self.t, self.cycle)
        if msg is not None:
            self._put(msg, out)

    def _put(self, msg: can.Message, out: list) -> None:
        out.append(msg)
        self.sent[self._name_of[msg.arbitration_id]] += 1
        if self.record:
            self.frames.append(msg)
        if self.tap is not None:
            self.tap(msg, False)
        if self.bus is not None:
            try:
                self.bus.send(msg)
            except can.CanError as exc:
                self.send_errors += 1
                if self.send_errors == 1 or self.send_errors % 1000 == 0:
                    log.warning("bus send failed (%d so far): %s", self.send_errors, exc)

    # --- reporting -----------------------------------------------------------------------------------
    def _on_transition(self, tr: Transition) -> None:
        self.transitions.append(tr)
        log.info(tr.line())
        if self.listener is not None:
            self.listener(tr)

    def truth(self) -> Truth:
        """The plant's true values now (for `_true` telemetry columns)."""
        return self.plant.truth()

    def stats(self) -> HardwareStats:
        sent = {k: v for k, v in self.sent.items() if v}
        return HardwareStats(self.cycle, self.t, sent, self.received, self.commands,
                             self.rx.totals(), self.dropped, self.send_errors)



__all__ = ["HardwareStats", "VirtualHardware"]
