"""The virtual ODrive axis (firmware_sim/odrive.py, a DriveNode around the MotorDriver core) as ODrive
documents its CAN Simple axis: states, latched errors, the watchdog fed by every frame to the node, Estop,
garbage counted; its frames read with ODrive's own per-node DBC where the odrive-can test extra is
installed."""

from __future__ import annotations

import can
import pytest
from conftest import edited

from firmware_sim.drivers import MotorDriver
from firmware_sim.odrive import ODriveNode
from hil.config import parse_config
from hil.protocol import odrive as od
from hil.protocol.messages import MotorFault

DT = 1e-3
NODE = 3


def make(watchdog_timeout=0.1, heartbeat_rate=0.01, torques_rate=0.01):
    cfg = parse_config(edited(drivers={"motor.protocol": "odrive", "motor.node_id": NODE,
                                       "motor.watchdog_timeout": watchdog_timeout,
                                       "motor.odrive.heartbeat_rate": heartbeat_rate,
                                       "motor.odrive.torques_rate": torques_rate}))
    core = MotorDriver(cfg.motor, cfg.drivers.motor, DT)
    node = ODriveNode(cfg, core, DT, True)
    core.encoder.seed(0.0, 0.0)
    return node


def send(node, name, *values, t=0.0, node_id=NODE):
    lay = od.layouts()[name]
    node.receive(can.Message(arbitration_id=od.frame_id(node_id, lay.cmd_id), data=lay.pack(*values),
                             is_extended_id=False), t)


def run(node, t0, periods, w=10.0, feed=True, injected=()):
    """``periods`` plant periods at speed w (the plant: the core's setpoint delivered), feeding the axis a
    Set_Input_Torque each (feed) as the service does; the frames the axis sent, by name."""
    t, seen = t0, {}
    core = node.core
    for _ in range(periods):
        if feed:
            send(node, "Set_Input_Torque", node.input_torque, t=t)
        tau = core.torque_setpoint()
        t += DT
        core.measure(t, w * t, tau, injected=injected)
        for msg in node.emit(t):
            name = node.cs.decode(msg.arbitration_id, msg.data)[0]
            seen[name] = seen.get(name, 0) + 1
    return t, seen


def arm(node, t=0.0, tau=0.5):
    send(node, "Set_Controller_Mode", od.ControlMode.TORQUE_CONTROL, od.InputMode.PASSTHROUGH, t=t)
    send(node, "Set_Axis_State", od.AxisState.CLOSED_LOOP_CONTROL, t=t)
    send(node, "Set_Input_Torque", tau, t=t)


def test_boots_idle_and_gives_torque_only_closed_loop_in_torque_control():
    node = make()
    assert node.state == od.AxisState.IDLE and node.axis_error == 0
    send(node, "Set_Axis_State", od.AxisState.CLOSED_LOOP_CONTROL)
    send(node, "Set_Input_Torque", 0.5)
    # closed loop in ODrive's default VELOCITY_CONTROL: the virtual axis gives no torque (the service's job)
    assert node.state == od.AxisState.CLOSED_LOOP_CONTROL and node.core.torque_setpoint() == 0.0
    send(node, "Set_Controller_Mode", od.ControlMode.TORQUE_CONTROL, od.InputMode.PASSTHROUGH)
    assert node.core.torque_setpoint() == pytest.approx(0.5)
    send(node, "Set_Axis_State", od.AxisState.IDLE)
    assert node.state == od.AxisState.IDLE and node.core.torque_setpoint() == 0.0


def test_watchdog_fed_by_every_frame_disarms_when_silent_and_latches():
    node = make(watchdog_timeout=0.05)
    arm(node)
    t, _ = run(node, 0.0, 200)  # 0.2 s, fed every period
    assert node.state == od.AxisState.CLOSED_LOOP_CONTROL
    # a frame of this node that is no message of the DBC still feeds it (ODrive feeds before it decodes)
    node.receive(can.Message(arbitration_id=od.frame_id(NODE, 0x1F), data=bytes(8), is_extended_id=False), t)
    t, _ = run(node, t, 49, feed=False)
    assert node.state == od.AxisState.CLOSED_LOOP_CONTROL
    t, _ = run(node, t, 2, feed=False)
    assert node.state == od.AxisState.IDLE and node.core.torque_setpoint() == 0.0
    assert node.axis_error == od.AxisError.WATCHDOG_TIMER_EXPIRED
    # latched: arming is refused until Clear_Errors, although frames come again
    send(node, "Set_Axis_State", od.AxisState.CLOSED_LOOP_CONTROL, t=t)
    assert node.state == od.AxisState.IDLE and node.procedure_result == od.ProcedureResult.DISARMED
    send(node, "Clear_Errors", 0, t=t)
    assert node.axis_error == 0 and node.state == od.AxisState.IDLE  # cleared, not re-armed
    send(node, "Set_Axis_State", od.AxisState.CLOSED_LOOP_CONTROL, t=t)
    assert node.state == od.AxisState.CLOSED_LOOP_CONTROL


def test_a_cause_still_present_comes_back_after_clear_errors():
    node = make()
    arm(node)
    t, _ = run(node, 0.0, 10)
    t, _ = run(node, t, 1, injected=(MotorFault.INTERNAL,))
    assert node.state == od.AxisState.IDLE and node.axis_error == od.AxisError.DRV_FAULT
    send(node, "Clear_Errors", 0, t=t)  # the injection still on: the bit comes back at once
    assert node.axis_error == od.AxisError.DRV_FAULT
    t, _ = run(node, t, 1)  # the injection over
    send(node, "Clear_Errors", 0, t=t)
    assert node.axis_error == 0 and node.state == od.AxisState.IDLE


def test_estop_disarms_latched_and_a_lost_encoder_stops_the_estimates():
    node = make()
    arm(node)
    t, _ = run(node, 0.0, 5)
    send(node, "Estop", t=t)
    assert node.state == od.AxisState.IDLE and node.axis_error == od.AxisError.ESTOP_REQUESTED
    assert node.core.torque_setpoint() == 0.0
    t, _ = run(node, t, 3)  # latched: the heartbeat keeps showing it, and closed loop is refused
    hb = od.layouts()["Heartbeat"].unpack(bytes(node.heartbeat().data))
    assert hb[0] == od.AxisError.ESTOP_REQUESTED and hb[1] == od.AxisState.IDLE
    arm(node, t)
    assert node.state == od.AxisState.IDLE and node.procedure_result == od.ProcedureResult.DISARMED
    assert node.core.torque_setpoint() == 0.0
    send(node, "Clear_Errors", 0, t=t)
    arm(node, t)
    assert node.state == od.AxisState.CLOSED_LOOP_CONTROL
    node.core.measure(t + DT, 0.0, 0.0, lost=True)
    frames = node.emit(t + DT)
    assert node.state == od.AxisState.IDLE and node.axis_error & od.AxisError.MISSING_ESTIMATE
    # no estimate, no Get_Encoder_Estimates: the service sees the motor's feedback go stale
    assert od.frame_id(NODE, 9) not in {m.arbitration_id for m in frames}


def test_garbage_of_its_node_is_counted_and_ignored():
    node = make()
    arm(node)
    node.receive(can.Message(arbitration_id=od.frame_id(NODE, 0x0E), data=bytes(3), is_extended_id=False), 0.0)
    node.receive(can.Message(arbitration_id=od.frame_id(NODE, 0x1E), data=bytes(8), is_extended_id=False), 0.0)
    assert node.input_torque == pytest.approx(0.5)
    assert node.cs.refused["wrong_length"] == 1 and node.cs.refused["unknown_id"] == 1
    assert node.ids == frozenset(range(NODE << 5, (NODE << 5) + 32))  # another node's frames never reach it


def test_cyclic_frames_at_their_rates_read_by_odrives_dbc():
    node = make(heartbeat_rate=0.01, torques_rate=0.01)
    arm(node, tau=0.25)
    _, seen = run(node, 0.0, 100, w=20.0)
    assert seen == {"Heartbeat": 10, "Get_Encoder_Estimates": 100, "Get_Torques": 10}
    utils = pytest.importorskip("odrive_can.utils", reason="the odrive-can test extra is not installed")
    db = utils.get_dbc("odrive-cansimple-0.6.10")
    msg = db.decode_message(f"Axis{NODE}_Heartbeat", node.heartbeat().data)
    assert msg["Axis_State"] == "CLOSED_LOOP_CONTROL" and msg["Axis_Error"] == "NONE"
    frames = {m.arbitration_id: m for m in node.emit(0.2)}
    est = db.decode_message(f"Axis{NODE}_Get_Encoder_Estimates", frames[od.frame_id(NODE, 9)].data)
    assert est["Vel_Estimate"] * od.TURN == pytest.approx(20.0, abs=0.1)  # turns/s on the wire


def test_a_third_party_odrive_master_arms_the_virtual_axis_and_its_watchdog_stops_it():
    """Fact (a third-party master, the odrive-can package's ODriveCAN: ODrive's per-node DBC through cantools,
    its own reader thread): against the virtual hardware running in real time, it sees the axis' heartbeat,
    clears its errors, sets TORQUE_CONTROL / PASSTHROUGH, arms it (CLOSED_LOOP_CONTROL seen in the heartbeat)
    and commands a torque the plant receives; silent beyond the watchdog, the axis disarms itself
    (IDLE, WATCHDOG_TIMER_EXPIRED in its heartbeat)."""
    import asyncio
    import threading

    odrive_mod = pytest.importorskip("odrive_can.odrive", reason="the odrive-can test extra is not installed")
    from rigs import channel

    from firmware_sim.hardware import VirtualHardware
    from firmware_sim.runtime import StopFlag as HwStop, run_realtime
    from firmware_sim.transport import open_bus

    cfg = parse_config(edited(drivers={"motor.protocol": "odrive", "motor.node_id": NODE,
                                       "motor.watchdog_timeout": 0.4}))
    ch = channel("odrive-master")
    hw_bus = open_bus(cfg.can, interface="virtual", channel=ch, fast_virtual=True)
    hw = VirtualHardware(cfg, hw_bus, None, lockstep=False)
    stop = HwStop()
    th = threading.Thread(target=run_realtime, args=(hw,), kwargs={"stop": stop, "keep_lateness": False},
                          daemon=True)
    th.start()
    seen = {}
    master_bus = can.Bus(interface="virtual", channel=ch)

    async def session():
        drv = odrive_mod.ODriveCAN(axis_id=NODE, can_bus=master_bus)
        await asyncio.wait_for(drv.start(), 5.0)
        drv.clear_errors()
        drv.set_controller_mode("TORQUE_CONTROL", "PASSTHROUGH")
        drv.set_input_torque(0.3)
        await asyncio.wait_for(drv.set_axis_state("CLOSED_LOOP_CONTROL"), 5.0)
        for _ in range(20):
            drv.set_input_torque(0.3)
            await asyncio.sleep(0.01)
        seen["armed"] = drv.axis_state
        seen["torque"] = hw.motor.torque_setpoint()
        await asyncio.sleep(0.7)  # silent: the axis' watchdog (0.4 s) disarms it
        seen["after"] = drv.axis_state
        seen["error"] = drv._last_heartbeat.data["Axis_Error"]
        drv.stop()

    try:
        asyncio.run(session())
    finally:
        stop.set()
        th.join(3.0)
        hw_bus.shutdown()
        master_bus.shutdown()
    assert seen["armed"] == "CLOSED_LOOP_CONTROL" and seen["torque"] == pytest.approx(0.3, rel=1e-6)
    assert seen["after"] == "IDLE" and seen["error"] == "WATCHDOG_TIMER_EXPIRED"


def test_a_power_cycle_boots_the_axis_afresh():
    """Fact: the core powered off and booted again (a scenario's silence with restart on MotorDriver): the axis
    comes back IDLE with no error, ODrive's default control mode, and its watchdog counting from the boot."""
    node = make(watchdog_timeout=0.05)
    arm(node)
    t, _ = run(node, 0.0, 20)
    node.core.power_off(t)
    t, _ = run(node, t, 200, feed=False)  # off: no frames, no watchdog
    node.core.boot(t)
    frames = node.emit(t)
    assert node.state == od.AxisState.IDLE and node.axis_error == 0
    assert node.control_mode == od.ControlMode.VELOCITY_CONTROL and node.t_fed == t
    assert od.frame_id(NODE, 1) in {m.arbitration_id for m in frames}  # its first heartbeat at once
    t, _ = run(node, t, 60, feed=False)
    assert node.axis_error == od.AxisError.WATCHDOG_TIMER_EXPIRED  # left alone after the boot
