"""The ODrive profile (``drivers.motor.protocol: odrive``): the service drives an ODrive axis by CAN Simple.

The seam is ``hil.protocol.profile`` (docs/drives.md); the frames are ``hil.protocol.odrive``'s (the DBC
``dbc/odrive-cansimple.dbc``, ids node_id << 5 | cmd_id). What the service's requests become, as ODrive's
CAN guide leads a user to do it:

    READY (edge)        Set_Controller_Mode(TORQUE_CONTROL, PASSTHROUGH); an armed axis: Set_Axis_State(IDLE)
    ENABLE (edge)       Set_Controller_Mode(TORQUE_CONTROL, PASSTHROUGH), Set_Axis_State(CLOSED_LOOP_CONTROL);
                        enabled only when a heartbeat shows CLOSED_LOOP_CONTROL (service.watchdog.enable_timeout)
    DISABLE (edge)      Set_Axis_State(IDLE)
    FAULT_RESET (edge)  Clear_Errors; verified when a heartbeat shows no error (reset_timeout)
    a latched fault     the service's ramp to 0 (its requests ENABLE meanwhile), then Estop once: the axis disarms
                        with ESTOP_REQUESTED, latched as the service's fault is, until the reset's Clear_Errors
                        (an axis already in an error of its own keeps its word); a stop without a fault (SIGTERM,
                        STOP, the end of a run) is Set_Axis_State(IDLE), re-armed without a reset
    every cycle         Set_Input_Torque (the torque in TORQUE mode, else 0): the torque, and the frame that
                        feeds the axis watchdog (drivers.motor.watchdog_timeout = <axis>.config.watchdog_timeout)
    final               Set_Input_Torque(0), Set_Axis_State(IDLE): torque off, then disarmed

What the axis' frames become: one ``MotorFb`` per Get_Encoder_Estimates (the control-cycle feedback the
monitor watches): w_m = Vel_Estimate turns/s x 2 pi, tau_m = the Torque_Estimate of a Get_Torques taken since
the previous MotorFb (what the axis reported delivering, in the first MotorFb after it, once), else nan: the
frame carries no torque report (a Get_Torques comes every ``odrive.torques_rate``, the estimates every
cycle; the estimator then keeps its own prediction of the delivered torque instead of resetting it each
cycle to a report up to torques_rate old, and the held values, the telemetry's tau_m, keep the last report;
the first MotorFb waits for the first Get_Torques, never with torques_rate 0), and the state of the latest
Heartbeat:

    Axis_Error != 0             FAULT, its MotorFault by the bits (``FAULT_OF``; the word itself is
                                ``error_code``: the log line and the telemetry's motor_error column)
    CLOSED_LOOP_CONTROL         ENABLED
    IDLE                        READY once the controller modes were sent (READY / ENABLE), else DISABLED
    any other state             DISABLED (calibrating, homing, ...: not usable)

The heartbeat back after a silence longer than stale_timeout (the axis may have rebooted: its saved
control mode, input torque 0, perhaps armed by ``startup_closed_loop_control``; the service's feedback went
stale meanwhile and it latched STALE_FEEDBACK): the set-up is forgotten (reported DISABLED until the next
request's edge sends Set_Controller_Mode again); armed without this controller's arm since, the axis is
FAULT (INTERNAL, one log line) and sent Set_Axis_State(IDLE) each heartbeat period while the service does
not ask for ENABLE; it is set up again once the modes went out and it is idle (or armed by this controller).
So an axis that drops to IDLE with no error while the service runs is "MotorDriver left ENABLED" (the state
is watched, not only the error word), and a latched watchdog is CMD_TIMEOUT, which the service's start
resets once (a controller restarted against an axis that stayed up). One difference from the native drive
is the profile's to absorb: ODrive's watchdog runs in IDLE too, while the native drive's command timeout is
armed only in ENABLED. A heartbeat that shows IDLE and WATCHDOG_TIMER_EXPIRED alone, after one that showed
the axis without an error, while the service asks for no torque (a stall of this controller or the bus
while idle, seen at a start), is cleared by the profile (Clear_Errors, once per heartbeat period, one log
line) and reported READY meanwhile; armed, or wanted armed, it is the fault it is. No MotorFb while the latest heartbeat is
older than ``service.watchdog.stale_timeout``: the motor's feedback goes stale and the service stops.
Frames the profile cannot use are counted in ``ignored`` by reason.
"""

from __future__ import annotations

import logging
import math
from typing import Any, Sequence

import can

from hil.errors import ConfigError
from hil.protocol.errors import FrameError
from hil.protocol.messages import DriverRequest, DriverState, MotorFault, MotorFb, MotorMode
from hil.protocol.odrive import TURN, AxisError, AxisState, CanSimple, ControlMode, InputMode, error_names, \
    layouts, state_name
from hil.protocol.profile import FrameUse, MotorProfile, frame

log = logging.getLogger("hil.service")
WATCHDOG = int(AxisError.WATCHDOG_TIMER_EXPIRED)
# the members the per-cycle paths compare with, looked up once (an enum member's lookup is a Python call in 3.11)
_IDLE, _CLOSED_LOOP = AxisState.IDLE, AxisState.CLOSED_LOOP_CONTROL
_ENABLE, _TORQUE = DriverRequest.ENABLE, MotorMode.TORQUE
_ENABLED, _READY, _DISABLED, _FAULT = DriverState.ENABLED, DriverState.READY, DriverState.DISABLED, DriverState.FAULT
_NO_FAULT, _INTERNAL = MotorFault.NONE, MotorFault.INTERNAL

NAN = math.nan
RX = ("Heartbeat", "Get_Encoder_Estimates", "Get_Torques")  # what the service takes from the axis
EVENT_RATE = 10.0  # Hz: the worst-case rate counted for the event frames (state changes, resets)
# ODrive error bits -> the service's MotorFault (the first that applies, in this order)
FAULT_OF = (
    (AxisError.VELOCITY_LIMIT_VIOLATION | AxisError.SPINOUT_DETECTED, MotorFault.OVERSPEED),
    (AxisError.CURRENT_LIMIT_VIOLATION | AxisError.DC_BUS_OVER_CURRENT | AxisError.DC_BUS_OVER_REGEN_CURRENT,
     MotorFault.OVERCURRENT),
    (AxisError.MOTOR_OVER_TEMP | AxisError.INVERTER_OVER_TEMP | AxisError.THERMISTOR_DISCONNECTED,
     MotorFault.OVERTEMP),
    (AxisError.MISSING_ESTIMATE, MotorFault.ENCODER),
    (0xFFFFFFFF & ~int(AxisError.WATCHDOG_TIMER_EXPIRED), MotorFault.INTERNAL),  # any other bit
    (AxisError.WATCHDOG_TIMER_EXPIRED, MotorFault.CMD_TIMEOUT),  # only the watchdog: the controller's absence
)


def fault_of(error: int) -> MotorFault:
    """The MotorFault of an ODrive Axis_Error word (NONE for 0)."""
    for bits, fault in FAULT_OF:
        if error & bits:
            return fault
    return MotorFault.NONE


class ODriveProfile(MotorProfile):
    """One ODrive axis as the motor drive (see the module docstring)."""

    protocol = "odrive"
    drive_name = "ODrive"

    def __init__(self, cfg: Any, period: float):
        super().__init__(cfg, period)
        od = cfg.drivers.motor.odrive
        stale = cfg.service.watchdog.stale_timeout
        problems = self.problems(cfg)
        if problems:
            raise ConfigError(problems)
        self.cs = cs = CanSimple(self.node_id)
        self.rx_ids = self.rx_ids_for(cfg)
        ids = cs.ids
        self._hb_id, self._enc_id, self._tq_id = (ids[n] for n in RX)
        self._hb_limit = max(1, int(math.ceil(stale / period - 1e-9)))  # cycles a heartbeat stays good
        # the (id, data) of the frames whose content never changes: a new can.Message each time one is sent
        self._modes = self._msg("Set_Controller_Mode", ControlMode.TORQUE_CONTROL, InputMode.PASSTHROUGH)
        self._arm = self._msg("Set_Axis_State", AxisState.CLOSED_LOOP_CONTROL)
        self._idle = self._msg("Set_Axis_State", AxisState.IDLE)
        self._clear = self._msg("Clear_Errors", 0)
        self._estop = self._msg("Estop")
        self.estops = 0  # Estop frames sent (one per latched fault of the service, after its torque ramp)
        self._estopped = False  # decided for the present latched fault (sent, or the axis already in its own error)
        self._torque_id = ids["Set_Input_Torque"]
        self._torque = layouts()["Set_Input_Torque"].packer.pack  # the DBC's layout, called directly
        self._decode = cs.decode
        self._unpack_enc = layouts()["Get_Encoder_Estimates"].packer.unpack
        self._unpack_hb = layouts()["Heartbeat"].packer.unpack  # (error, state, result, flag byte: unmasked)
        # what the latest frames said
        self.cycle = -1
        self.axis_state: int | None = None
        self.axis_error = 0
        self.hb_cycle: int | None = None
        self.tau = NAN  # the latest Torque_Estimate
        self._tau_new = False  # a Get_Torques came since the last MotorFb
        self._hold_tau = False  # a listener's MotorFb carries the latest report every time (it has no estimator)
        self._want_tau = od.torques_rate > 0
        self.modes_sent = False
        self._request = DriverRequest.NONE
        self.idle_watchdog = False  # the latest heartbeat: only WATCHDOG_TIMER_EXPIRED, IDLE, no torque wanted
        self.idle_clears = 0
        self._clear_due = -1
        self._hb_every = max(1, int(round(od.heartbeat_rate / period)))
        self.heartbeats = 0
        # the heartbeat back after a silence longer than stale_timeout: the axis may have rebooted (ODrive's
        # saved control mode, input torque 0, perhaps armed by startup_closed_loop_control): not set up by
        # this controller until its set-up is sent again
        self.setup_lost = False
        self.resumed = 0
        self._idle_due = -1
        self._runs_since_hb = 0  # cycles run (writes) since the latest heartbeat

    def _msg(self, name: str, *values: Any) -> tuple[int, bytes]:
        return self.cs.ids[name], self.cs.encode(name, *values)

    # --- frames in ---------------------------------------------------------------------------------
    def take(self, msg: can.Message) -> MotorFb | None:
        data = msg.data
        if msg.arbitration_id == self._enc_id and len(data) == 8 and not (msg.is_extended_id or msg.is_remote_frame):
            # the per-cycle frame's fast path: the DBC's layout (struct, checked against cantools at load)
            pos, vel = self._unpack_enc(data)
            if pos - pos == 0.0 and vel - vel == 0.0:  # finite (inf - inf and nan are nan)
                return self._estimates(vel)
        elif msg.arbitration_id == self._hb_id and len(data) == 8 and not (msg.is_extended_id or msg.is_remote_frame):
            # the heartbeat's (every period with the shipped 1 ms rate): its two integers need no check
            error, state, _, _ = self._unpack_hb(data)
            self._heartbeat(error, state)
            return None
        try:
            decoded = self._decode(msg.arbitration_id, msg.data, msg.is_extended_id, msg.is_remote_frame)
        except FrameError as exc:
            self.ignored[exc.kind] += 1
            return None
        if decoded is None:
            self.ignored["not_this_node"] += 1
            return None
        name, v = decoded
        aid = msg.arbitration_id
        if aid == self._enc_id:
            return self._estimates(v[1])
        if aid == self._hb_id:
            self._heartbeat(v[0], v[1])
        elif aid == self._tq_id:
            self.tau = v[1]
            self._tau_new = True
        else:  # a command frame of this node from another master (or echoed): not feedback
            self.ignored["not_feedback"] += 1
        return None

    def _estimates(self, vel: float) -> MotorFb | None:
        """The MotorFb of a good Get_Encoder_Estimates (Vel_Estimate in turns/s), or None without a fresh state."""
        if self.hb_cycle is None or self.cycle - self.hb_cycle > self._hb_limit:
            self.ignored["heartbeat_stale"] += 1  # no state to go with the speed: the feedback goes stale
            return None
        if self._want_tau and self.tau != self.tau:
            self.ignored["no_torque_yet"] += 1  # the first MotorFb waits for the first Get_Torques
            return None
        state, fault = self.drive_state()
        if self._tau_new or self._hold_tau:  # the torque report goes with the first estimate after its
            # Get_Torques, once (a listener: every time, the last report standing, as the service's telemetry)
            self._tau_new = False
            return MotorFb(state, vel * TURN, self.tau, fault)
        return MotorFb(state, vel * TURN, NAN, fault)  # no new report: this frame carries no torque

    def _heartbeat(self, error: int, state: int) -> None:
        self.heartbeats += 1
        if self.hb_cycle is not None and self._runs_since_hb > self._hb_limit:
            # counted in cycles this controller ran (a stall of its own is no silence of the axis)
            log.warning("ODrive node %d: heartbeat back after %.0f ms of silence, state %s (the axis may have "
                        "rebooted): set up again before it is armed", self.node_id,
                        (self.cycle - self.hb_cycle) * self.period * 1e3, state_name(state))
            self.resumed += 1
            self.setup_lost = True
            self.modes_sent = False
            self._request = DriverRequest.NONE  # the next request's edge sends the set-up again
        self.hb_cycle = self.cycle
        self._runs_since_hb = 0
        # the axis watchdog runs in IDLE too (the native drive's command timeout only while ENABLED): expired
        # while the axis was idle and the service wants no torque, it is cleared here, not a fault
        idle_wd = error == WATCHDOG and state == _IDLE and self._request != _ENABLE \
            and self.axis_state == _IDLE and not (self.axis_error and not self.idle_watchdog)
        if idle_wd and not self.idle_watchdog:
            log.info("ODrive node %d: the axis watchdog expired while idle (no frame of this controller reached it "
                     "for its watchdog_timeout): Clear_Errors", self.node_id)
            self.idle_clears += 1
        self.idle_watchdog = idle_wd
        if error != self.axis_error:
            if error:
                log.warning("ODrive node %d: axis error 0x%X (%s), state %s", self.node_id, error, error_names(error),
                            state_name(state))
            else:
                log.info("ODrive node %d: axis error cleared (was 0x%X), state %s", self.node_id, self.axis_error,
                         state_name(state))
        elif state != self.axis_state and self.axis_state is not None:
            log.info("ODrive node %d: axis state %s -> %s", self.node_id, state_name(self.axis_state),
                     state_name(state))
        self.axis_error = self.error_code = error
        self.axis_state = state

    def listen(self) -> None:
        """A listener (hil monitor, hil report of a CAN log): IDLE without an error is READY, as the service
        sees it once its start sent the controller modes (it sends them at every start); each feedback with the
        latest torque report, as the service's telemetry holds it."""
        self.modes_sent = True
        self._hold_tau = True

    def drive_state(self) -> tuple[DriverState, MotorFault]:
        """The latest heartbeat as the service's (DriverState, MotorFault)."""
        if self.axis_error and not self.idle_watchdog:
            return _FAULT, fault_of(self.axis_error)
        st = self.axis_state
        if st == _CLOSED_LOOP:
            if self.setup_lost:
                return _FAULT, _INTERNAL  # armed, not by this controller since it came back
            return _ENABLED, _NO_FAULT
        if st == _IDLE and self.modes_sent:
            return _READY, _NO_FAULT
        return _DISABLED, _NO_FAULT

    # --- frames out --------------------------------------------------------------------------------
    def write(self, cycle: int, request: DriverRequest, mode: MotorMode, tau_m: float) -> Sequence[can.Message]:
        self.cycle = cycle  # tick(cycle), inlined
        self._runs_since_hb += 1
        out = []
        if self.idle_watchdog and cycle >= self._clear_due:
            out.append(self._clear)  # again after a heartbeat period, until a heartbeat shows it cleared
            self._clear_due = cycle + self._hb_every
        if request != self._request:
            self._request = request
            if request == DriverRequest.ENABLE:
                if self.idle_watchdog and self._clear not in out:
                    out.append(self._clear)  # before the arm: the axis refuses it with an error latched
                out += (self._modes, self._arm)
                self.modes_sent = True
            elif request == DriverRequest.READY:
                out.append(self._modes)
                self.modes_sent = True
                if self.axis_state == AxisState.CLOSED_LOOP_CONTROL:
                    out.append(self._idle)
            elif request == DriverRequest.DISABLE:
                out.append(self._idle)
                self.modes_sent = False
            elif request == DriverRequest.FAULT_RESET:
                out.append(self._clear)
        if self.setup_lost:
            if self.axis_state == AxisState.CLOSED_LOOP_CONTROL and request != DriverRequest.ENABLE:
                if cycle >= self._idle_due or self._idle in out:  # armed without this controller's set-up:
                    if self._idle not in out:  # disarmed, again each heartbeat period until one shows it idle
                        out.append(self._idle)
                    self._idle_due = cycle + self._hb_every
            elif self.modes_sent and (self.axis_state == AxisState.IDLE or request == DriverRequest.ENABLE):
                self.setup_lost = False  # set up again (the modes sent; idle, or armed by this controller now)
                log.info("ODrive node %d: set up again (TORQUE_CONTROL, PASSTHROUGH)", self.node_id)
        if self.service_fault:
            # a fault stop: once the torque is ramped out (the request no longer ENABLE), Estop latches the axis
            # down (ESTOP_REQUESTED) until the reset's Clear_Errors, as the service's fault is until its reset;
            # an axis already latched in an error of its own is left with its own word. Decided once per latched
            # fault: never again while it lasts (a reset's Clear_Errors is being verified then)
            if not self._estopped and request == DriverRequest.READY:
                self._estopped = True
                if self.drive_state()[0] != DriverState.FAULT:
                    out.append(self._estop)
                    self.estops += 1
                    log.warning("ODrive node %d: Estop (the service latched a fault): the axis disarms with "
                                "ESTOP_REQUESTED, latched until the reset's Clear_Errors", self.node_id)
        else:
            self._estopped = False
        tau = tau_m if mode == _TORQUE and tau_m == tau_m else 0.0
        torque = frame(self._torque_id, self._torque(tau))
        if not out:
            return (torque,)
        return [frame(i, d) for i, d in out] + [torque]

    def tick(self, cycle: int) -> None:
        """The cycle now (each write's; an axis only read, hil.protocol.encoder_drive's, is told it alone): the
        heartbeat's age is counted in the cycles this controller ran."""
        self.cycle = cycle
        self._runs_since_hb += 1

    def final(self) -> Sequence[can.Message]:
        self._request = DriverRequest.DISABLE
        return [frame(self._torque_id, self._torque(0.0)), frame(*self._idle)]

    def describe(self) -> str:
        return f"ODrive CAN Simple node {self.node_id}"

    # --- check-config ------------------------------------------------------------------------------
    @classmethod
    def frames(cls, cfg: Any) -> list[FrameUse]:
        od, node = cfg.drivers.motor.odrive, cfg.drivers.motor.node_id
        rate = cfg.service.rate_hz
        cs = CanSimple(node)
        lay = cs.layouts

        def use(name: str, hz: float, sender: str) -> FrameUse:
            return FrameUse(f"{name} (ODrive node {node})", cs.ids[name], lay[name].length, hz, sender)

        out = [use("Set_Input_Torque", rate, "Controller"), use("Get_Encoder_Estimates", rate, "ODrive"),
               use("Heartbeat", 1.0 / od.heartbeat_rate, "ODrive")]
        if od.torques_rate > 0:
            out.append(use("Get_Torques", 1.0 / od.torques_rate, "ODrive"))
        out += [use(n, EVENT_RATE, "Controller")
                for n in ("Set_Controller_Mode", "Set_Axis_State", "Clear_Errors", "Estop")]
        return out

    @classmethod
    def problems(cls, cfg: Any) -> list[str]:
        """The heartbeat, the axis state the service watches, must come more often than stale_timeout."""
        hb, stale = cfg.drivers.motor.odrive.heartbeat_rate, cfg.service.watchdog.stale_timeout
        if hb < stale:
            return []
        return [f"drivers.motor.odrive.heartbeat_rate = {hb:g}: must be shorter than service.watchdog.stale_timeout "
                f"({stale:g} s): the axis state is watched on it"]

    @classmethod
    def rx_ids_for(cls, cfg: Any) -> frozenset[int]:
        cs = CanSimple(cfg.drivers.motor.node_id)
        return frozenset(cs.ids[n] for n in RX)
