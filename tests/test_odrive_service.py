"""The service's safety with an ODrive axis as the motor drive (issue 23 item 5, the ODrive profile): the
tests the native drive has, against the virtual ODrive axis (firmware_sim/odrive.py) in lockstep on an
in-process virtual bus, the frames on the bus read with the CAN Simple codec: the enable handshake, feedback
loss, a frozen controller stopped by the axis watchdog, a fault latched and cleared, the safe stop, a
restart against an axis that stayed up, garbage and wrong-node frames ignored and counted."""

from __future__ import annotations

import signal
import time

import can
import pytest
from rigs import Rig, channel, config, restarts, scenario, wall_run

from hil.protocol import odrive as od
from hil.protocol.messages import DriverRequest, DriverState, MotorFault
from hil.protocol.odrive_profile import ODriveProfile, fault_of
from hil.service.state import Fault, State

NAME = "paper-viscous-odrive"
NODE = 1
RUN_30 = {"reference": {"steps": [[0.0, 30.0]]}, "duration": 5.0}
CS = od.CanSimple(NODE)
NAMES = {CS.ids[n]: n for n in CS.ids}


class ODriveRig(Rig):
    """The shared lockstep rig, stamped: every CAN Simple frame the spy saw (name, values, the service cycle it
    was sent in or answered after) in ``frames``."""

    def __init__(self, *a, **kw):
        super().__init__(*a, stamped=True, **kw)

    @property
    def frames(self) -> list[tuple[str, tuple, int]]:
        out = []
        for aid, data, c in self.seen:
            name = NAMES.get(aid)
            if name is not None and len(data) == CS.layout(name).length:
                out.append((name, CS.layout(name).unpack(data), c))
        return out

    def sent(self, name: str) -> list[tuple[tuple, int]]:
        return [(v, c) for n, v, c in self.frames if n == name]


def odrive_config(service: dict | None = None, **sections):
    cfg = config(service, name=NAME, **sections)
    assert cfg.drivers.motor.protocol == "odrive"  # (an edit of drivers.motor must keep its protocol)
    return cfg


def test_the_shipped_odrive_config_is_the_paper_pair_with_the_motor_profile_changed():
    native, cfg = config(), odrive_config()
    assert cfg.drivers.motor.protocol == "odrive" and cfg.drivers.motor.node_id == NODE
    for sec in ("gear", "inertia", "friction", "motor", "clutch", "simulation", "control", "service", "can"):
        assert getattr(cfg, sec) == getattr(native, sec), sec


def test_enable_handshake_sets_torque_control_then_arms_and_waits_for_the_heartbeat():
    """Fact: the service's enable sends Set_Controller_Mode(TORQUE_CONTROL, PASSTHROUGH) before
    Set_Axis_State(CLOSED_LOOP_CONTROL), and it drives only once a heartbeat shows CLOSED_LOOP_CONTROL: the
    first non-zero Set_Input_Torque comes after that heartbeat."""
    rig = ODriveRig(odrive_config(), scenario(RUN_30))
    try:
        rig.run_until(lambda: rig.svc.driving, 500)
        rig.step(20)
        modes = rig.sent("Set_Controller_Mode")
        arm = [c for v, c in rig.sent("Set_Axis_State") if v[0] == od.AxisState.CLOSED_LOOP_CONTROL]
        assert modes and modes[0][0] == (od.ControlMode.TORQUE_CONTROL, od.InputMode.PASSTHROUGH)
        assert arm and modes[0][1] <= arm[0]
        closed = next(c for v, c in rig.sent("Heartbeat") if v[1] == od.AxisState.CLOSED_LOOP_CONTROL)
        first_torque = next(c for v, c in rig.sent("Set_Input_Torque") if v[0] != 0.0)
        assert arm[0] <= closed < first_torque
        assert rig.hw.drive.state == od.AxisState.CLOSED_LOOP_CONTROL
    finally:
        rig.close()


def test_an_axis_that_never_arms_is_a_driver_fault_within_enable_timeout():
    """Fact: the heartbeat is the verification: an axis that ignores Set_Axis_State stays IDLE, and the
    service latches DRIVER_FAULT after service.watchdog.enable_timeout with no torque ever sent."""
    rig = ODriveRig(odrive_config(), scenario(RUN_30))
    try:
        rig.hw.drive._request = lambda requested, t: None  # the axis never arms
        rig.run_until(lambda: rig.svc.fault != Fault.NONE, 600)
        assert rig.svc.fault == Fault.DRIVER_FAULT and "not ENABLED within enable_timeout" in rig.svc.sm.fault_reason
        assert all(v[0] == 0.0 for v, _ in rig.sent("Set_Input_Torque"))
    finally:
        rig.close()


def test_silent_axis_zeroes_torque_within_the_staleness_limit_and_one_cycle():
    """Fact: the axis silenced while running (no estimates, no heartbeat) -> the torque command is exactly 0
    within watchdog.stale_timeout + one cycle of the last good Get_Encoder_Estimates, never again non-zero;
    STALE_FEEDBACK, SAFE_STOP."""
    t_loss = 0.3
    rig = ODriveRig(odrive_config(), scenario({**RUN_30, "faults": [{"kind": "silence", "node": "MotorDriver",
                                                                     "start": t_loss}]}))
    try:
        lim = rig.svc.lim
        stale = lim.stale_of("MotorFb")
        rig.step(int(t_loss / 1e-3) - 1)
        assert rig.svc.driving and abs(rig.cmds[-1].tau_m_cmd) > 0.0
        loss_cycle = rig.hw.cycle + 1
        rig.step(stale.cycles + 10)
        cycles = list(rig.col("cycle"))
        tau = list(rig.col("tau_out"))
        k_loss = cycles.index(loss_cycle)
        zero_at = next(k for k in range(k_loss, len(tau)) if tau[k] == 0.0)
        assert (cycles[zero_at] - (loss_cycle - 1)) * 1e-3 <= stale.seconds + 1e-3 + 1e-9
        assert all(v == 0.0 for v in tau[zero_at:])
        # what went on the bus to the axis: Set_Input_Torque 0 from that cycle on
        sent = [(v[0], c) for v, c in rig.sent("Set_Input_Torque") if c >= cycles[zero_at]]
        assert sent and all(v == 0.0 for v, _ in sent)
        assert rig.svc.fault == Fault.STALE_FEEDBACK and rig.svc.state == State.SAFE_STOP
    finally:
        rig.close()


def test_heartbeat_lost_alone_stops_the_feedback():
    """Fact: estimates without a heartbeat carry no state: once the latest heartbeat is older than
    stale_timeout the profile hands on no MotorFb (counted), so the motor's feedback goes stale."""
    cfg = odrive_config()
    p = ODriveProfile(cfg, 1e-3)
    hb = can.Message(arbitration_id=CS.ids["Heartbeat"], data=CS.encode("Heartbeat", 0, 8, 0, 0), is_extended_id=False)
    tq = can.Message(arbitration_id=CS.ids["Get_Torques"], data=CS.encode("Get_Torques", 0.5, 0.5),
                     is_extended_id=False)
    est = can.Message(arbitration_id=CS.ids["Get_Encoder_Estimates"], data=CS.encode("Get_Encoder_Estimates", 0.0, 2.0),
                      is_extended_id=False)
    p.write(0, 3, 1, 0.0)
    assert p.take(est) is None and p.ignored["heartbeat_stale"] == 1  # none heard yet
    p.take(hb)
    p.take(tq)
    fb = p.take(est)
    assert fb.motor_state == DriverState.ENABLED and fb.w_m == pytest.approx(2.0 * od.TURN) and fb.tau_m == 0.5
    limit = round(cfg.service.watchdog.stale_timeout / 1e-3)
    p.write(limit, 3, 1, 0.0)
    assert p.take(est) is not None
    p.write(limit + 1, 3, 1, 0.0)
    assert p.take(est) is None and p.ignored["heartbeat_stale"] == 2


def test_estop_is_decided_once_per_latched_fault_never_during_its_reset():
    """Fact (seen in the wall-clock soak: the reset's Clear_Errors verified a few cycles after the heartbeat
    showed it): an axis in its own error when the service's fault ramps out gets no Estop, and none later while
    that fault lasts, so a reset's Clear_Errors is never undone by an Estop before the service accepts it;
    an axis not in error gets exactly one; a new fault after the reset decides again."""
    p = ODriveProfile(odrive_config(), 1e-3)

    def hb(error, state):
        p.take(can.Message(arbitration_id=CS.ids["Heartbeat"], data=CS.encode("Heartbeat", error, state, 0, 0),
                           is_extended_id=False))

    def names(cycle, request):
        return [NAMES[f.arbitration_id] for f in p.write(cycle, request, 0, 0.0)]

    p.write(0, DriverRequest.ENABLE, 0, 0.0)
    hb(0, od.AxisState.CLOSED_LOOP_CONTROL)
    hb(od.AxisError.WATCHDOG_TIMER_EXPIRED, od.AxisState.IDLE)  # the axis' own last line acted
    p.service_fault = int(Fault.DRIVER_FAULT)
    assert "Estop" not in names(1, DriverRequest.READY)
    assert "Clear_Errors" in names(2, DriverRequest.FAULT_RESET)
    hb(0, od.AxisState.IDLE)  # cleared; the service verifies it a few cycles later
    assert all("Estop" not in names(c, DriverRequest.READY) for c in range(3, 8)) and p.estops == 0
    p.service_fault = 0
    names(8, DriverRequest.ENABLE)
    hb(0, od.AxisState.CLOSED_LOOP_CONTROL)
    p.service_fault = int(Fault.STALE_FEEDBACK)  # a fault not of the axis: ramped (ENABLE), then one Estop
    assert "Estop" not in names(9, DriverRequest.ENABLE)
    assert names(10, DriverRequest.READY).count("Estop") == 1
    assert all("Estop" not in names(c, DriverRequest.READY) for c in range(11, 15)) and p.estops == 1


def test_the_final_frames_zero_the_torque_then_disarm_the_axis_whatever_the_request_before():
    """Fact (the service's last frames, sent after its ramp and on every exit path: docs/drives.md): an armed
    axis gets Set_Input_Torque 0 then Set_Axis_State(IDLE), as ODrive's own guide stops an axis, even when the
    service never passed through READY (a crash's close, a lost bus): the final frames alone disarm it, they do
    not rely on the READY edge's IDLE."""
    p = ODriveProfile(odrive_config(), 1e-3)
    p.write(0, DriverRequest.ENABLE, 1, 0.5)  # armed and driving: no READY edge before the end
    frames = p.final()
    assert [NAMES[f.arbitration_id] for f in frames] == ["Set_Input_Torque", "Set_Axis_State"]
    assert CS.decode(frames[0].arbitration_id, frames[0].data)[1][0] == 0.0
    assert CS.decode(frames[1].arbitration_id, frames[1].data)[1][0] == od.AxisState.IDLE


def test_a_rebooted_axis_is_set_up_again_before_it_is_armed_and_one_armed_by_itself_is_disarmed():
    """Fact (the heartbeat stops and resumes: the axis may have rebooted, its saved control mode, input torque 0,
    perhaps armed by startup_closed_loop_control): after a heartbeat silence longer than stale_timeout the
    profile forgets its set-up: DISABLED until the next request's edge sends Set_Controller_Mode again; an axis
    that comes back armed without this controller's arm is FAULT and sent Set_Axis_State(IDLE) each heartbeat
    period; idle and set up, it is READY again."""
    cfg = odrive_config(drivers={"motor.odrive.heartbeat_rate": 0.01})  # a period of 10 cycles: the repeat seen
    p = ODriveProfile(cfg, 1e-3)

    def msg(name, *v):
        return can.Message(arbitration_id=CS.ids[name], data=CS.encode(name, *v), is_extended_id=False)

    def names(frames):
        return [NAMES[f.arbitration_id] for f in frames]

    tq, est = msg("Get_Torques", 0.0, 0.0), msg("Get_Encoder_Estimates", 0.0, 0.0)
    p.write(0, DriverRequest.READY, 0, 0.0)
    p.take(msg("Heartbeat", 0, od.AxisState.IDLE, 0, 0))
    p.take(tq)
    assert p.take(est).motor_state == DriverState.READY
    gap = round(cfg.service.watchdog.stale_timeout / 1e-3) + 50  # silent (rebooting) while this controller runs
    for c in range(1, gap + 1):
        assert p.write(c, DriverRequest.READY, 0, 0.0)[-1].arbitration_id == CS.ids["Set_Input_Torque"]
    p.take(msg("Heartbeat", 0, od.AxisState.CLOSED_LOOP_CONTROL, 0, 0))  # back, armed by itself
    assert p.resumed == 1 and p.setup_lost
    p.take(tq)
    fb = p.take(est)
    assert fb.motor_state == DriverState.FAULT and fb.motor_fault == MotorFault.INTERNAL
    out = names(p.write(gap + 1, DriverRequest.READY, 0, 0.0))  # the READY edge again: modes, IDLE, torque 0
    assert out == ["Set_Controller_Mode", "Set_Axis_State", "Set_Input_Torque"]
    assert names(p.write(gap + 2, DriverRequest.READY, 0, 0.0)) == ["Set_Input_Torque"]  # IDLE: one per period
    p.take(msg("Heartbeat", 0, od.AxisState.CLOSED_LOOP_CONTROL, 0, 0))
    assert names(p.write(gap + 1 + p._hb_every, DriverRequest.READY, 0, 0.0)) == ["Set_Axis_State", "Set_Input_Torque"]
    p.take(msg("Heartbeat", 0, od.AxisState.IDLE, 0, 0))
    p.write(gap + 20, DriverRequest.READY, 0, 0.0)
    assert not p.setup_lost and p.take(est).motor_state == DriverState.READY
    # came back idle (the usual reboot): DISABLED until the set-up is sent again by the next edge
    for c in range(gap + 21, 2 * gap + 1):
        p.write(c, DriverRequest.READY, 0, 0.0)
    p.take(msg("Heartbeat", 0, od.AxisState.IDLE, 0, 0))
    assert p.resumed == 2 and p.take(est).motor_state == DriverState.DISABLED
    assert names(p.write(2 * gap + 1, DriverRequest.READY, 0, 0.0)) == ["Set_Controller_Mode", "Set_Input_Torque"]
    assert p.take(est).motor_state == DriverState.READY
    # a stall of this controller (no cycles run, its cycle number jumps) is no silence of the axis
    p.write(10 * gap, DriverRequest.READY, 0, 0.0)
    p.take(msg("Heartbeat", 0, od.AxisState.IDLE, 0, 0))
    assert p.resumed == 2 and not p.setup_lost


def test_a_power_cycled_axis_gets_its_torque_mode_again_before_the_service_drives_it():
    """Fact: the axis power-cycled while running (silence with restart, 0.3-0.4 s: it boots IDLE in ODrive's
    default VELOCITY_CONTROL): the service latches STALE_FEEDBACK with the torque 0; once its heartbeat is back
    the profile sends Set_Controller_Mode(TORQUE_CONTROL, PASSTHROUGH) again while the axis is idle, and no
    non-zero torque goes out until, after the reset, the arm was sent and a heartbeat shows
    CLOSED_LOOP_CONTROL; the axis then runs in TORQUE_CONTROL."""
    scn = scenario({**RUN_30, "faults": [{"kind": "silence", "node": "MotorDriver", "restart": True,
                                          "start": 0.3, "end": 0.4}]})
    rig = ODriveRig(odrive_config(), scn)
    try:
        rig.run_until(lambda: rig.svc.fault != Fault.NONE, 700)
        assert rig.svc.fault == Fault.STALE_FEEDBACK
        rig.run_until(lambda: rig.hw.t > 0.45, 300)
        drive = rig.hw.drive
        assert rig.svc.link.profile.resumed == 1 and not rig.svc.link.profile.setup_lost
        back = next(c for n, v, c in rig.frames if n == "Heartbeat" and c >= 300)  # its first after the boot at 0.4 s
        assert back >= 399  # (stamped with the service cycle that read it)
        modes_again = [c for n, v, c in rig.frames if n == "Set_Controller_Mode" and c >= back]
        assert modes_again and drive.control_mode == od.ControlMode.TORQUE_CONTROL
        assert drive.state == od.AxisState.IDLE
        rig.svc.request_reset("test")
        rig.run_until(lambda: rig.svc.driving, 500)
        rig.step(20)
        after = [(n, v, c) for n, v, c in rig.frames if c >= back]
        modes = next(c for n, v, c in after if n == "Set_Controller_Mode")
        arm = next(c for n, v, c in after if n == "Set_Axis_State" and v[0] == od.AxisState.CLOSED_LOOP_CONTROL)
        closed = next(c for n, v, c in after if n == "Heartbeat" and v[1] == od.AxisState.CLOSED_LOOP_CONTROL)
        first_torque = next(c for n, v, c in after if n == "Set_Input_Torque" and v[0] != 0.0)
        assert modes <= arm <= closed < first_torque
        assert drive.control_mode == od.ControlMode.TORQUE_CONTROL and drive.state == od.AxisState.CLOSED_LOOP_CONTROL
        assert rig.svc.fault == Fault.NONE
    finally:
        rig.close()


def test_axis_error_bits_map_to_the_service_faults():
    assert fault_of(0) == MotorFault.NONE
    assert fault_of(od.AxisError.WATCHDOG_TIMER_EXPIRED) == MotorFault.CMD_TIMEOUT
    assert fault_of(od.AxisError.WATCHDOG_TIMER_EXPIRED | od.AxisError.DRV_FAULT) == MotorFault.INTERNAL
    assert fault_of(od.AxisError.VELOCITY_LIMIT_VIOLATION) == MotorFault.OVERSPEED
    assert fault_of(od.AxisError.CURRENT_LIMIT_VIOLATION) == MotorFault.OVERCURRENT
    assert fault_of(od.AxisError.MISSING_ESTIMATE) == MotorFault.ENCODER
    assert fault_of(od.AxisError.MOTOR_OVER_TEMP) == MotorFault.OVERTEMP


def test_a_frozen_controller_is_stopped_by_the_axis_watchdog_then_held_until_a_reset():
    """Fact: the controller stops sending while the plant runs on: the axis' watchdog
    (drivers.motor.watchdog_timeout, 100 ms) disarms it to IDLE with WATCHDOG_TIMER_EXPIRED within one period
    of the timeout after the last frame, its torque under 1 % one period later; the controller, running again,
    latches DRIVER_FAULT (CMD_TIMEOUT) with the axis error in its telemetry's motor_error column, holds it, and
    a reset's Clear_Errors lets it drive again."""
    rig = ODriveRig(odrive_config(), scenario(RUN_30))
    try:
        rig.step(300)
        hw, svc = rig.hw, rig.svc
        assert svc.driving and abs(hw.plant.tau_m) > 0.05
        t_last = hw.t - hw.period
        tau_before = hw.plant.tau_m
        timeout = hw.drivers.motor.watchdog_timeout
        torque = rig.freeze(round(timeout / hw.period) + 20)
        trip = next(tr for tr in hw.transitions if tr.node == "MotorDriver" and tr.new == "FAULT")
        assert "watchdog" in trip.reason
        assert t_last + timeout - 1e-9 <= trip.t <= t_last + timeout + hw.period + 1e-9
        assert hw.drive.state == od.AxisState.IDLE and hw.drive.axis_error == od.AxisError.WATCHDOG_TIMER_EXPIRED
        after = [tau for t, tau in torque if t >= trip.t + hw.period - 1e-9]
        assert after and all(abs(tau) < 0.01 * abs(tau_before) for tau in after)
        rig.step(30)
        assert svc.fault == Fault.DRIVER_FAULT and "CMD_TIMEOUT" in svc.sm.fault_reason
        assert rig.col("motor_error")[-1] == float(od.AxisError.WATCHDOG_TIMER_EXPIRED)
        rig.step(200)
        assert svc.state == State.SAFE_STOP and hw.drive.axis_error != 0
        svc.request_reset("test")
        rig.run_until(lambda: svc.driving, limit=1000)
        rig.step(20)
        assert any(True for _ in rig.sent("Clear_Errors"))
        assert svc.fault == Fault.NONE and hw.drive.state == od.AxisState.CLOSED_LOOP_CONTROL
        assert rig.col("motor_error")[-1] == 0.0
    finally:
        rig.close()


def test_a_drive_fault_latches_and_clears_only_once_its_cause_is_gone():
    """Fact: an injected drive fault (window 0.3-0.5 s) disarms the axis with DRV_FAULT: DRIVER_FAULT with
    the error word in the telemetry; a reset inside the window sends Clear_Errors but the cause sets the bit
    again and the reset is refused; one after the window is accepted and the drive runs again."""
    scn = scenario({**RUN_30, "faults": [{"kind": "driver_fault", "node": "MotorDriver", "fault": "INTERNAL",
                                          "start": 0.3, "end": 0.5}]})
    rig = ODriveRig(odrive_config(), scn)
    try:
        rig.step(330)
        assert rig.svc.fault == Fault.DRIVER_FAULT and rig.hw.drive.state == od.AxisState.IDLE
        assert rig.col("motor_error")[-1] == float(od.AxisError.DRV_FAULT)
        rig.svc.request_reset("test")
        rig.step(120)
        assert rig.sent("Clear_Errors") and rig.svc.fault == Fault.DRIVER_FAULT
        rig.step(60)  # past the window
        rig.svc.request_reset("test")
        rig.run_until(lambda: rig.svc.driving, 300)
        assert rig.svc.fault == Fault.NONE and rig.hw.drive.axis_error == 0
    finally:
        rig.close()


def test_a_latched_fault_estops_the_axis_after_the_ramp_and_only_the_reset_clears_it():
    """Fact (the stop categories: a fault is a latched stop, reset by a deliberate act; a stop is not): the
    encoder node silenced 0.3-0.45 s (a fault not of the axis: STALE_FEEDBACK) -> the torque ramped to 0, then
    one Estop, after the last non-zero Set_Input_Torque; the heartbeat shows ESTOP_REQUESTED and IDLE; a
    Set_Axis_State(CLOSED_LOOP_CONTROL) from another master is refused while it is latched; the reset sends
    Clear_Errors and drives again, with no further Estop."""
    scn = scenario({**RUN_30, "faults": [{"kind": "silence", "node": "Encoder", "start": 0.3, "end": 0.45}]})
    rig = ODriveRig(odrive_config(), scn)
    try:
        rig.run_until(lambda: rig.svc.fault != Fault.NONE, 700)
        assert rig.svc.fault == Fault.STALE_FEEDBACK
        rig.step(100)
        estops = rig.sent("Estop")
        assert len(estops) == 1 and rig.svc.link.profile.estops == 1
        last_torque = max(c for v, c in rig.sent("Set_Input_Torque") if v[0] != 0.0)
        assert last_torque < estops[0][1]
        assert all(v[0] == 0.0 for v, c in rig.sent("Set_Input_Torque") if c >= estops[0][1])
        hb = rig.sent("Heartbeat")[-1][0]
        assert hb[0] == od.AxisError.ESTOP_REQUESTED and hb[1] == od.AxisState.IDLE
        assert rig.col("motor_error")[-1] == float(od.AxisError.ESTOP_REQUESTED)
        drive = rig.hw.drive
        drive.receive(can.Message(arbitration_id=CS.ids["Set_Axis_State"], is_extended_id=False,
                                  data=CS.encode("Set_Axis_State", od.AxisState.CLOSED_LOOP_CONTROL)), rig.hw.t)
        assert drive.state == od.AxisState.IDLE and drive.procedure_result == od.ProcedureResult.DISARMED
        rig.svc.request_reset("test")
        rig.run_until(lambda: rig.svc.driving, 500)
        rig.step(20)
        assert rig.sent("Clear_Errors") and rig.svc.fault == Fault.NONE and drive.axis_error == 0
        assert drive.state == od.AxisState.CLOSED_LOOP_CONTROL and len(rig.sent("Estop")) == 1
    finally:
        rig.close()


def test_an_axis_dropping_to_idle_without_an_error_is_a_driver_fault():
    """Fact (field notes: a heartbeat with no error while the axis had dropped to IDLE): the state is watched,
    not only the error word: IDLE with Axis_Error 0 while running -> DRIVER_FAULT 'left ENABLED', torque 0."""
    rig = ODriveRig(odrive_config(), scenario(RUN_30))
    try:
        rig.run_until(lambda: rig.svc.driving, 500)
        rig.step(50)
        rig.hw.drive.core.on_request(DriverRequest.READY, rig.hw.t)  # the axis disarms itself, no error
        assert rig.hw.drive.axis_error == 0
        rig.step(20)
        assert rig.svc.fault == Fault.DRIVER_FAULT and "left ENABLED" in rig.svc.sm.fault_reason
        assert rig.col("tau_out")[-1] == 0.0
    finally:
        rig.close()


def test_safe_stop_sends_torque_zero_then_idle():
    """Fact: the service's stop (what SIGTERM requests) ramps the torque to 0 and its final frames are
    Set_Input_Torque(0) then Set_Axis_State(IDLE): the axis ends IDLE with no error and no torque."""
    rig = ODriveRig(odrive_config(), scenario(RUN_30))
    try:
        rig.run_until(lambda: rig.svc.driving, 500)
        rig.step(50)
        rig.svc.request_stop("SIGTERM")
        rig.step(10)
        assert rig.svc.state == State.READY and rig.col("tau_out")[-1] == 0.0
        n = len(rig.frames)
        rig.svc.close("SIGTERM")
        rig.hw.poll()
        rig.hw.advance()
        rig._spy()
        last = [(name, v) for name, v, _ in rig.frames[n:] if name in ("Set_Input_Torque", "Set_Axis_State")]
        assert last[-2:] == [("Set_Input_Torque", (0.0,)), ("Set_Axis_State", (od.AxisState.IDLE,))]
        assert not rig.sent("Estop")  # a stop, not a fault: disarmed, not latched
        assert rig.hw.drive.state == od.AxisState.IDLE and rig.hw.drive.axis_error == 0
        assert rig.hw.motor.torque_setpoint() == 0.0
    finally:
        for b in (rig.hw_bus, rig.svc_bus, rig.spy):
            b.shutdown()


def test_garbage_and_other_nodes_frames_are_ignored_and_counted():
    """Fact: frames of the axis' ids that do not fit (wrong length, a NaN speed) and frames of another
    ODrive node on the bus are never used: the service drives on, each counted where it lands."""
    rig = ODriveRig(odrive_config(), scenario(RUN_30))
    try:
        rig.run_until(lambda: rig.svc.driving, 500)
        inject = can.Bus(interface="virtual", channel=rig.spy.channel_id)
        other = od.CanSimple(NODE + 1)
        bad = [can.Message(arbitration_id=CS.ids["Get_Encoder_Estimates"], data=bytes(5), is_extended_id=False),
               can.Message(arbitration_id=CS.ids["Get_Encoder_Estimates"],
                           data=CS.encode("Get_Encoder_Estimates", 0.0, float("nan")), is_extended_id=False),
               can.Message(arbitration_id=other.ids["Heartbeat"], data=other.encode("Heartbeat", 0x20, 1, 0, 0),
                           is_extended_id=False)]
        for _ in range(20):
            for m in bad:
                inject.send(m)
            rig.step()
        inject.shutdown()
        prof = rig.svc.profile
        assert prof.ignored["wrong_length"] == 20 and prof.ignored["out_of_range"] == 20
        assert rig.svc.rx.totals().get("unknown_id", 0) >= 20  # another node's: not this profile's ids
        assert rig.svc.driving and rig.svc.fault == Fault.NONE
    finally:
        rig.close()


@pytest.mark.parametrize("clock", ["lockstep", "wall"])
def test_restarts_against_an_axis_that_stayed_up_reach_running(clock):
    """Fact: a controller killed while RUNNING (no final frames) and started again, twice, against the
    same axis reaches RUNNING and drives every time. On the wall clock the axis notices each crash: its
    watchdog disarms it (WATCHDOG_TIMER_EXPIRED, latched), and each new controller clears that once at its
    start (CMD_TIMEOUT: the fault its own absence caused), arms it and drives. (Watchdogs widened where a
    loaded 2-core VM stalls both threads of this one process: the fact here is the restart.)"""
    if clock == "lockstep":
        cfg = odrive_config(drivers={"lockstep": {"command_timeout": 0.2}})
    else:
        cfg = odrive_config({"watchdog.lost_time": 0.4, "watchdog.stale_timeout": 0.3},
                            drivers={"motor.watchdog_timeout": 0.5, "clutch.watchdog_timeout": 0.5})
    # the first start and two restarts; the axis' watchdog (0.5 s on the wall clock) expires after each
    hw, lives = restarts(cfg, channel("odrive-restart"), clock, 3, gap=0.6)
    assert [ok for ok, _ in lives] == [True] * 3, [tr for _, tr in lives]
    if clock == "wall":
        latched = [tr for tr in hw.transitions if tr.node == "MotorDriver" and "watchdog" in tr.reason]
        assert len(latched) >= 2
        cleared = [tr for tr in hw.transitions if tr.node == "MotorDriver" and tr.old == "FAULT"]
        assert len(cleared) >= 2


def test_sigterm_stops_hil_run_safely_and_leaves_the_axis_idle(tmp_path, tmp_yaml):
    """Fact: `hil run` against firmware-sim playing the ODrive axis in another process (python-can-remote on
    127.0.0.1), SIGTERM while running -> the torque ramps to zero, exit status 0, and the axis' next heartbeat
    (read from the bus after the exit) shows IDLE with no error: the final Set_Input_Torque(0),
    Set_Axis_State(IDLE) arrived. (The watchdogs far above any VM stall: the fact is the exit.)"""
    from conftest import edited

    cfg_file = tmp_yaml(edited(NAME, service={"watchdog": {"stale_timeout": 9.0, "lost_time": 9.0, "enable_timeout": 9.0}},
                               drivers={"motor.watchdog_timeout": 10.0, "clutch.watchdog_timeout": 10.0}))
    with wall_run(cfg_file, sim_args=("-q",), timeout=30) as run:
        time.sleep(0.3)
        out, err = run.stop(signal.SIGTERM, timeout=20)
        assert run.proc.returncode == 0, err
        assert "state RUNNING -> READY: SIGTERM" in err
        listener = can.Bus(interface="remote", channel=run.url)
        try:
            hb = None
            end = time.monotonic() + 5
            while hb is None and time.monotonic() < end:
                msg = listener.recv(0.5)
                if msg is not None and msg.arbitration_id == CS.ids["Heartbeat"]:
                    hb = CS.decode(msg.arbitration_id, msg.data)[1]
        finally:
            listener.shutdown()
        assert hb is not None and hb[1] == od.AxisState.IDLE and hb[0] == 0, hb


def test_check_config_counts_the_odrive_frames_and_its_node_id_range(monkeypatch):
    """Fact: `hil check-config`'s profile checks see the axis' frames: at 1 kHz the worst-case load of drive.dbc's
    frames (no MotorFb) and CAN Simple's (three 8-byte frames per cycle: the torque command, the estimates and
    the shipped heartbeat; the torques at 10 ms, the event frames, Estop included, at 10 Hz) is 69.1 % of
    1 Mbit/s, within the 70 % a bus with a bought drive's cyclic protocol is held to (the heartbeat at 10 ms: 57.0 %); the
    torques every cycle too are 81.3 %: refused. Node ids are CAN Simple's 0..63."""
    from hil.errors import ConfigError
    from hil.protocol.codec import get_codec
    from hil.protocol.fit import config_problems

    assert config_problems(odrive_config(), get_codec()) == []
    fast = odrive_config(drivers={"motor.odrive.heartbeat_rate": 0.001, "motor.odrive.torques_rate": 0.001})
    problems = config_problems(fast, get_codec())
    assert len(problems) == 1 and "81.3 %" in problems[0] and "odrive" in problems[0], problems
    import hil.protocol.fit as fit

    monkeypatch.setattr(fit, "PROFILE_BUS_LOAD_LIMIT", 0.5)  # the shipped one's figure, by the same sum
    assert "69.1 %" in fit.profile_problems(odrive_config(), get_codec())[0]
    assert "57.0 %" in fit.profile_problems(odrive_config(drivers={"motor.odrive.heartbeat_rate": 0.01}),
                                            get_codec())[0]
    assert odrive_config(drivers={"motor.node_id": 0}).drivers.motor.node_id == 0
    slow = odrive_config({"watchdog.stale_timeout": 0.05}, drivers={"motor.odrive.heartbeat_rate": 0.05})
    assert any("heartbeat_rate = 0.05: must be shorter than service.watchdog.stale_timeout" in ln
               for ln in config_problems(slow, get_codec()))
    with pytest.raises(ConfigError, match="node_id"):
        odrive_config(drivers={"motor.node_id": 64})
    frames = {f.name.split(" ")[0]: f for f in ODriveProfile.frames(odrive_config())}
    assert frames["Set_Input_Torque"].frame_id == 0x02E and frames["Set_Input_Torque"].rate_hz == 1000.0
    assert frames["Get_Encoder_Estimates"].frame_id == 0x029 and frames["Heartbeat"].rate_hz == pytest.approx(1000.0)


def test_a_watchdog_expiring_while_idle_is_cleared_not_a_fault_but_armed_it_is():
    """Fact: ODrive's watchdog runs in IDLE too, the native drive's command timeout only while ENABLED. A heartbeat
    IDLE + WATCHDOG_TIMER_EXPIRED alone after one without an error, while the service asks for no torque, makes
    the profile send Clear_Errors (again each heartbeat period until cleared) and report READY; the same while
    enabling is the fault (CMD_TIMEOUT); a first heartbeat with it (the controller was absent) is CMD_TIMEOUT for
    the service's start reset."""
    def hb(err, state):
        return can.Message(arbitration_id=CS.ids["Heartbeat"], data=CS.encode("Heartbeat", err, state, 0, 0),
                           is_extended_id=False)

    wd, idle = int(od.AxisError.WATCHDOG_TIMER_EXPIRED), int(od.AxisState.IDLE)
    p = ODriveProfile(odrive_config(), 1e-3)
    p.take(hb(wd, idle))
    assert p.drive_state() == (DriverState.FAULT, MotorFault.CMD_TIMEOUT)  # first heard: the start's reset
    p = ODriveProfile(odrive_config(), 1e-3)
    p.write(0, DriverRequest.READY, 0, 0.0)
    p.take(hb(0, idle))
    p.take(hb(wd, idle))
    assert p.drive_state() == (DriverState.READY, MotorFault.NONE) and p.idle_clears == 1
    names = [NAMES[m.arbitration_id] for m in p.write(1, DriverRequest.READY, 0, 0.0)]
    assert names[0] == "Clear_Errors"
    names = [NAMES[m.arbitration_id] for m in p.write(2, DriverRequest.ENABLE, 0, 0.0)]
    assert names[:3] == ["Clear_Errors", "Set_Controller_Mode", "Set_Axis_State"]
    p.take(hb(wd, idle))  # still there while enabling: the fault it is
    assert p.drive_state() == (DriverState.FAULT, MotorFault.CMD_TIMEOUT)
    p.write(3, DriverRequest.READY, 0, 0.0)
    p.take(hb(wd, idle))  # and it stays one: a latched fault is the service's to reset
    assert p.drive_state()[0] == DriverState.FAULT


def test_the_soak_counts_no_drive_fault_after_the_service_exited():
    """Fact: benchmarks/bench_soak.py's trip classifier ignores a driver's fault outside the service's run (before
    its first RUNNING, after its last state change: an ODrive axis' watchdog, which runs in IDLE too, latches
    before a controller's first frame reaches it and after its last), and still counts one while it runs."""
    import importlib.util
    import os

    from conftest import ROOT

    spec = importlib.util.spec_from_file_location("bench_soak", os.path.join(ROOT, "benchmarks", "bench_soak.py"))
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    hil_lines = ["07:43:00.000 hil: state READY -> RUNNING: enable auto",
                 "07:43:12.567 hil: state RUNNING -> READY: duration reached", "07:43:12.700 hil: timing: ..."]
    early = ["07:42:59.900 firmware-sim: t=0.1000 s MotorDriver: READY -> FAULT (fault CMD_TIMEOUT: watchdog: ...)"]
    late = ["07:43:12.667 firmware-sim: t=30.1760 s MotorDriver: READY -> FAULT (fault CMD_TIMEOUT: watchdog: ...)"]
    during = ["07:43:05.000 firmware-sim: t=5.0 s MotorDriver: ENABLED -> FAULT (fault CMD_TIMEOUT: watchdog: ...)"]
    assert bench.trip_events(hil_lines, late) == [] and bench.trip_events(hil_lines, early) == []
    assert [kind for _, _, kind in bench.trip_events(hil_lines, during)] == ["loss"]
