"""A virtual ODrive axis (firmware 0.6, CAN Simple): the motor drive when ``drivers.motor.protocol: odrive``.

A ``DriveNode`` (``firmware_sim.profiles``) around the hardware's ``MotorDriver`` core, which keeps the
torque path to the plant, the encoder and its speed estimate, the protections (overspeed, overcurrent, a
lost encoder), the injected faults and power off / boot; this node adds what ODrive's axis does on the bus,
as ODrive documents it (docs.odriverobotics.com, "CAN Protocol", "Watchdog Timer"):

- states: boots in IDLE (a calibrated axis, ``pre_calibrated``: the core READY); Set_Axis_State
  (CLOSED_LOOP_CONTROL) arms it (the core ENABLED) when no error is latched and the encoder has an estimate
  (else it stays IDLE: procedure result DISARMED, or MISSING_ESTIMATE); Set_Axis_State(IDLE) disarms it;
- torque: in CLOSED_LOOP_CONTROL with control mode TORQUE_CONTROL and input mode PASSTHROUGH the input
  torque of the latest Set_Input_Torque (persisting, as ODrive's input_torque does), clamped and folded back
  at the speed limit by the core; any other mode: no torque (a real axis in ODrive's default
  VELOCITY_CONTROL would hold a speed instead: the service sets TORQUE_CONTROL before it arms, and must);
- errors: ``disarm_reason`` latches each error that disarmed the axis, the active errors are the causes
  present now (the core's fault while its cause lasts); the Heartbeat's Axis_Error is their OR. An error
  disarms to IDLE. Clear_Errors clears both; a cause still present sets its bit again (the core refuses its
  reset), and the axis stays IDLE until armed again;
- the watchdog (``<axis>.config.enable_watchdog`` True, ``watchdog_timeout`` = ``drivers.motor.watchdog_timeout``):
  every frame with the axis' node id feeds it, whatever its cmd and length (ODrive feeds it before it decodes
  the frame); expired, WATCHDOG_TIMER_EXPIRED (latched; the core's CMD_TIMEOUT). As ODrive's ``Axis::do_checks``
  it runs in every state: an axis left alone reports it until a master clears it;
- Estop: disarms with ESTOP_REQUESTED (latched);
- frames out after each plant period: Get_Encoder_Estimates every period (none while the encoder has no
  estimate), the Heartbeat every ``odrive.heartbeat_rate``, Get_Torques every ``odrive.torques_rate``;
- a frame of its node that is no message of the DBC, a wrong length or a non-finite float: counted
  (``cs.refused``) and ignored (it still fed the watchdog). Remote (RTR) requests are not answered.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import can

from firmware_sim.drivers import EPS_T, MotorDriver
from firmware_sim.profiles import DriveNode
from hil.protocol.profile import frame
from hil.protocol.errors import FrameError
from hil.protocol.messages import ClutchMode, DriveCmd, DriverRequest, DriverState, MotorFault, MotorMode
from hil.protocol.odrive import (
    CMD_MASK,
    TURN,
    AxisError,
    AxisState,
    CanSimple,
    ControlMode,
    InputMode,
    ProcedureResult,
    error_names,
    frame_id,
)

NAN = math.nan
_ENABLED, _FAULT, _DISABLED = DriverState.ENABLED, DriverState.FAULT, DriverState.DISABLED
_RELEASE = ClutchMode.RELEASE
_REQ_NONE = DriverRequest.NONE
_CLOSED_LOOP, _IDLE = int(AxisState.CLOSED_LOOP_CONTROL), int(AxisState.IDLE)  # (the Heartbeat's, every period)
# the core's faults as ODrive error bits (a scenario's driver_fault injections on MotorDriver act through it)
BITS = {MotorFault.CMD_TIMEOUT: AxisError.WATCHDOG_TIMER_EXPIRED, MotorFault.OVERSPEED:
        AxisError.VELOCITY_LIMIT_VIOLATION, MotorFault.OVERCURRENT: AxisError.CURRENT_LIMIT_VIOLATION,
        MotorFault.E2E: AxisError.DRV_FAULT, MotorFault.OVERTEMP: AxisError.MOTOR_OVER_TEMP,
        MotorFault.ENCODER: AxisError.MISSING_ESTIMATE, MotorFault.INTERNAL: AxisError.DRV_FAULT}


class ODriveNode(DriveNode):
    """One ODrive axis on the motor shaft (see the module docstring)."""

    protocol = "odrive"

    def __init__(self, cfg: Any, core: MotorDriver, period: float, lockstep: bool):
        super().__init__(cfg, core, period, lockstep)
        od = cfg.drivers.motor.odrive
        self.cs = cs = CanSimple(self.node_id)
        self.ids = self.ids_for(cfg)
        self.watchdog_timeout = cfg.drivers.motor.watchdog_timeout  # <axis>.config.watchdog_timeout
        core.watchdog_timeout = math.inf  # drive.dbc's DriveCmd timeout is not this drive's: its watchdog is
        self._every_hb = max(1, round(od.heartbeat_rate / period))
        self._every_tq = max(1, round(od.torques_rate / period)) if od.torques_rate > 0 else 0
        ids = cs.ids
        self._hb_id, self._enc_id, self._tq_id = ids["Heartbeat"], ids["Get_Encoder_Estimates"], ids["Get_Torques"]
        lay = cs.layouts
        # the DBC's struct layouts (hil.protocol.odrive, checked against cantools at load), called directly
        self._pack_hb, self._pack_enc, self._pack_tq = (lay[n].packer.pack for n in
                                                        ("Heartbeat", "Get_Encoder_Estimates", "Get_Torques"))
        self._torque_id = ids["Set_Input_Torque"]
        self._unpack_torque = lay["Set_Input_Torque"].packer.unpack
        self.frames_in = 0  # frames of this node taken (each fed the watchdog)
        self._boot(0.0)

    @classmethod
    def ids_for(cls, cfg: Any) -> frozenset[int]:
        """Every id of the node (node_id << 5 | 0..31): ODrive feeds its watchdog on any of them."""
        node = cfg.drivers.motor.node_id
        return frozenset(frame_id(node, c) for c in range(CMD_MASK + 1))

    def _boot(self, t: float) -> None:
        self.disarm_reason = 0
        self.procedure_result = ProcedureResult.SUCCESS
        self.control_mode = ControlMode.VELOCITY_CONTROL  # ODrive's default; the service sets TORQUE_CONTROL
        self.input_mode = InputMode.PASSTHROUGH
        self.input_torque = 0.0
        self._mode = MotorMode.OFF  # the core's motor mode for the present control / input modes
        self.t_fed = t  # the watchdog counts from boot
        self._k = 0  # periods since boot: the cyclic messages' schedule
        self._core_bit = 0  # the error bit of the core's present fault (0: none noted)
        self.core.on_request(DriverRequest.READY, t)  # IDLE: ready to arm

    # --- what the heartbeat shows ------------------------------------------------------------------
    @property
    def active_errors(self) -> int:
        """The causes present now: the core's fault while it lasts."""
        return self._core_bit if self.core.state == _FAULT else 0

    @property
    def axis_error(self) -> int:
        """The Heartbeat's Axis_Error: active_errors | disarm_reason."""
        return self.active_errors | self.disarm_reason

    @property
    def state(self) -> AxisState:
        return AxisState.CLOSED_LOOP_CONTROL if self.core.state == _ENABLED else AxisState.IDLE

    # --- frames in ---------------------------------------------------------------------------------
    def receive(self, msg: can.Message, t: float) -> Sequence[can.Message]:
        core = self.core
        if not core.powered:
            return ()
        self.frames_in += 1
        self.t_fed = t  # any frame to the axis feeds its watchdog (ODrive feeds before it decodes)
        data = msg.data
        if msg.arbitration_id == self._torque_id and len(data) == 8 and not (msg.is_extended_id or
                                                                             msg.is_remote_frame):
            v = self._unpack_torque(data)[0]  # the per-cycle frame's fast path
            if v - v == 0.0:  # finite
                self.input_torque = v
                core.on_command(DriveCmd(self._mode, _RELEASE, v, 0.0), t)
                return ()
        try:
            decoded = self.cs.decode(msg.arbitration_id, msg.data, msg.is_extended_id, msg.is_remote_frame)
        except FrameError:
            return ()  # counted in cs.refused
        if decoded is None:
            return ()
        name, v = decoded
        if name == "Set_Input_Torque":
            self.input_torque = v[0]
            self._command(t)
        elif name == "Set_Axis_State":
            self._request(v[0], t)
        elif name == "Set_Controller_Mode":
            try:
                self.control_mode, self.input_mode = ControlMode(v[0]), InputMode(v[1])
            except ValueError:
                self.procedure_result = ProcedureResult.INVALID_STATE
            self._command(t)
        elif name == "Clear_Errors":
            self._clear(t)
        elif name == "Estop":
            self._disarm(AxisError.ESTOP_REQUESTED, MotorFault.INTERNAL, "Estop", t)
        # the axis' own messages (Heartbeat, Get_Encoder_Estimates, ...) from another sender: ignored
        return ()

    def _command(self, t: float) -> None:
        torque = self.control_mode == ControlMode.TORQUE_CONTROL and self.input_mode == InputMode.PASSTHROUGH
        self._mode = MotorMode.TORQUE if torque else MotorMode.OFF
        self.core.on_command(DriveCmd(self._mode, _RELEASE, self.input_torque, 0.0), t)

    def _request(self, requested: int, t: float) -> None:
        core = self.core
        if requested == AxisState.CLOSED_LOOP_CONTROL:
            if core.state == _ENABLED:
                return
            err = self.axis_error
            if err:
                self.procedure_result = ProcedureResult.DISARMED
                core._emit(t, "IDLE", "IDLE", f"CLOSED_LOOP_CONTROL refused: {error_names(err)} latched "
                                              "(Clear_Errors first)")
                return
            if core.state == _DISABLED:
                core.on_request(DriverRequest.READY, t)
            core.on_request(DriverRequest.ENABLE, t)
            if core.state != _ENABLED:  # the core refused: no encoder estimate
                self.disarm_reason |= AxisError.MISSING_ESTIMATE
                self.procedure_result = ProcedureResult.DISARMED
            else:
                self.procedure_result = ProcedureResult.SUCCESS
        elif requested == AxisState.IDLE:
            if core.state == _ENABLED:
                core.on_request(DriverRequest.READY, t)
        else:  # calibration, homing, ...: not played
            self.procedure_result = ProcedureResult.INVALID_STATE

    def _clear(self, t: float) -> None:
        core = self.core
        self.disarm_reason = 0
        self._core_bit = 0
        if core.state == _FAULT:
            core.on_request(DriverRequest.NONE, t)  # FAULT_RESET acts on its edge
            core.on_request(DriverRequest.FAULT_RESET, t)  # refused (stays FAULT) while a cause is present
        if core.state == _DISABLED:
            core.on_request(DriverRequest.READY, t)
        if core.state == _FAULT:  # the cause is present: its bit is set again
            self._core_bit = BITS.get(core.fault, AxisError.DRV_FAULT)
            self.disarm_reason |= self._core_bit

    def _disarm(self, bit: int, fault: MotorFault, why: str, t: float) -> None:
        self.disarm_reason |= bit
        core = self.core
        if core.state != _FAULT:
            core._trip(fault, why, t)
            self._core_bit = bit  # reported as ``bit``, not as the core fault's own bit

    # --- after each plant period -------------------------------------------------------------------
    def emit(self, t: float) -> Sequence[can.Message]:
        core = self.core
        if not core.powered:
            return ()
        if core.last_request == _REQ_NONE and core.state == _DISABLED:  # the core booted (a restart
            self._boot(t)  # fault's power off / on): the axis boots with it, IDLE, no error, its watchdog anew
        self._k += 1
        if t - self.t_fed >= self.watchdog_timeout - EPS_T and not self.disarm_reason & AxisError.WATCHDOG_TIMER_EXPIRED:
            self._disarm(AxisError.WATCHDOG_TIMER_EXPIRED, MotorFault.CMD_TIMEOUT,
                         f"watchdog: no frame for {(t - self.t_fed) * 1e3:.1f} ms (timeout "
                         f"{self.watchdog_timeout * 1e3:g} ms)", t)
        if core.state == _FAULT and not self._core_bit:  # the core tripped (a protection, an injected fault)
            self._core_bit = BITS.get(core.fault, AxisError.DRV_FAULT)
            self.disarm_reason |= self._core_bit
        elif core.state != _FAULT:
            self._core_bit = 0
        out = []
        k = self._k - 1  # each cyclic message first goes out in the first period after boot
        if k % self._every_hb == 0:
            out.append(self.heartbeat())
        if self._every_tq and k % self._every_tq == 0:
            target = self.input_torque if core.state == _ENABLED else 0.0
            out.append(frame(self._tq_id, self._pack_tq(target, core.tau)))
        w = core.w
        if w == w:
            enc = core.encoder
            h = enc._history  # (Encoder.count, inline: every period)
            out.append(frame(self._enc_id, self._pack_enc((h[-1] if h else 0) / enc.cpr, w / TURN)))
        return out

    def heartbeat(self) -> can.Message:
        # axis_error and state, inline (the heartbeat goes out every period at heartbeat_rate 1 ms)
        st = self.core.state
        error = (self._core_bit if st == _FAULT else 0) | self.disarm_reason
        return frame(self._hb_id, self._pack_hb(error, _CLOSED_LOOP if st == _ENABLED else _IDLE,
                                                int(self.procedure_result), 0))
