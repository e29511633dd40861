"""The CiA 402 motor drive profile (issue 23, docs/drives.md): the controller's side (hil.protocol.cia402) against
the project's virtual CiA 402 drive (firmware_sim.cia402), in lockstep in one process on a virtual bus (the
frames as a CAN bus carries them), plus the same drive under canopen's own master-side BaseNode402.

Every test states the protocol or safety fact it holds; the limits are the config's defaults (staleness 80 ms,
the drive's heartbeat consumer drivers.motor.watchdog_timeout 100 ms on a 4 ms controller heartbeat)."""

from __future__ import annotations

import struct
import threading
import time

import can
import pytest
from rigs import Listener, Rig, channel, config, scenario, wall_run

from hil.protocol import cia402 as P
from hil.protocol import messages as M
from hil.service.state import Fault, State

CFG = "paper-viscous-cia402"
RUN_30 = {"reference": {"steps": [[0.0, 30.0]]}, "duration": 3.0, "initial": {"w_m": 30.0, "w_f": 30.0}}


class Spy(Listener):
    """Every CiA 402 frame on the rig's bus (a listener of its own on the channel)."""

    def rpdos(self, node: int = 1) -> list[tuple[int, int]]:
        """(controlword, target torque per mille) of every RPDO1 seen."""
        return [struct.unpack("<Hh", m.data) for m in self.read() if m.arbitration_id == 0x200 + node]


def cia402_rig(scn: dict | None = None, **sections) -> Rig:
    return Rig(config(name=CFG, **sections), scenario({**RUN_30, **(scn or {})}))


def test_the_shipped_config_is_native_physics_with_a_cia402_motor_and_its_frames_clear_of_drive_dbc():
    """Fact: paper-viscous-cia402 is paper-viscous with only drivers.motor changed (the tuning fingerprints hold)
    and the Willis tolerance widened by the skew of w_m's SYNC sample against the encoder node's (one period), the
    motor feedback's staleness limit lost_time + two periods (a controller's stall is a gap in its TPDOs);
    its CANopen ids collide with none of drive.dbc's (SYNC moved off 0x080, drive.dbc's Sync), its node ids are
    unique, lost_time + the heartbeat period within the drive's consumer time, and the worst-case bus load of
    every frame on the bus (drive.dbc without MotorFb and Sync, plus SYNC, RPDO1, TPDO1, heartbeat: 56.9 % at
    1 kHz, 72.3 % at 1.3 kHz: the slower frames do not scale) is held to the 70 % of a cyclic synchronous bus."""
    import dataclasses

    from hil.commands.check_config import _problems
    from hil.config import load_config
    from hil.protocol.codec import get_codec
    from hil.protocol.fit import profile_problems

    a, b = load_config(config_path("paper-viscous")), load_config(config_path(CFG))
    for sec in ("gear", "inertia", "friction", "motor", "clutch", "simulation", "control"):
        assert getattr(a, sec) == getattr(b, sec), sec
    # the motor feedback's staleness: lost_time + two periods (no TPDO without the controller's own SYNC)
    assert dataclasses.replace(b.can, timeouts=()) == a.can and b.can.timeouts == (("MotorFb", 0.097),)
    assert b.can.timeouts[0][1] == pytest.approx(b.service.watchdog.lost_time + 2 * b.service.period)
    # the one service key: the Willis tolerance widened by one period of w_m's sampling skew at full acceleration
    wd = dataclasses.replace(b.service.watchdog, willis_tolerance=a.service.watchdog.willis_tolerance)
    assert dataclasses.replace(b.service, watchdog=wd) == a.service
    assert b.service.watchdog.willis_tolerance >= 5.0 + 2 * b.gear.a * 17400.0 * b.service.period  # docs/safety.md
    assert dataclasses.replace(b.drivers.motor, protocol="native", cia402=a.drivers.motor.cia402) == a.drivers.motor
    assert profile_problems(b, get_codec()) == [] and _problems(config_path(CFG)) == []
    fast = config(name=CFG, service={"rate_hz": 1300})
    assert profile_problems(fast, get_codec()) == [
        "service.rate_hz = 1300: worst-case bus load 72.5 % of 1000 kbit/s with the cia402 drive's frames exceeds "
        "70 % (hil.protocol.busload.PROFILE_BUS_LOAD_LIMIT)"]
    # the default SYNC (0x80) collides with drive.dbc's Sync where that runs (lockstep), and node ids must differ
    bad = config(name=CFG, service={"clock": "lockstep"}, drivers={"motor.cia402.sync_cob_id": 0x80,
                                                                    "motor.cia402.master_node_id": 1})
    lines = profile_problems(bad, get_codec())
    assert any("CANopen SYNC id 0x080 collides with drive.dbc Sync" in ln for ln in lines), lines
    assert any("drivers.motor.cia402.master_node_id = 1: node id already taken by drivers.motor.node_id" in ln
               for ln in lines), lines
    # the heartbeat consumer nests inside the service's lost time as the native command timeout does
    slow = config(name=CFG, drivers={"motor.cia402.heartbeat_period": 0.01})
    assert profile_problems(slow, get_codec()) == [
        "drivers.motor.cia402.heartbeat_period = 0.01: service.watchdog.lost_time 0.095 + the heartbeat period = "
        "0.105 s exceeds the drive's heartbeat consumer time drivers.motor.watchdog_timeout 0.1 s (a stall the "
        "service rides through would trip the drive; docs/safety.md)"]
    # node 16's TPDO1 is drive.dbc's EncoderFb (0x190)
    lines = profile_problems(config(name=CFG, drivers={"motor.node_id": 16}), get_codec())
    assert any("TPDO1 (node 16) id 0x190 collides with drive.dbc EncoderFb" in ln for ln in lines), lines


def config_path(name: str) -> str:
    from conftest import config_path as cp

    return cp(name)


def test_start_sets_the_drive_up_by_sdo_and_the_enable_handshake_walks_the_power_state_machine():
    """Fact (CiA 402 / 301): at start the controller maps, by SDO, RPDO1 to 0x6040 + 0x6071 and TPDO1 to 0x6041 +
    0x606C + 0x6077, both synchronous (type 1), sets 0x6060 = 10 (0x6061 shows 10), 0x6007 = 1, the heartbeat
    consumer 0x1016:1 = node 127, 100 ms, and 0x1005 to the config's SYNC id, then NMT operational. The enable is
    the controlword sequence Shutdown (0x06) -> Switch on (0x07) -> Enable operation (0x0F), one transition per
    SYNC; torque is commanded only once the statusword shows Operation enabled."""
    rig = cia402_rig()
    spy = Spy(rig)
    try:
        drive = rig.hw.drive
        get = drive.local.get_data
        u32 = lambda i, s: struct.unpack("<I", get(i, s))[0]  # noqa: E731
        assert [u32(0x1600, s) for s in (1, 2)] == [0x60400010, 0x60710010] and get(0x1600, 0)[0] == 2
        assert [u32(0x1A00, s) for s in (1, 2, 3)] == [0x60410010, 0x606C0020, 0x60770010] and get(0x1A00, 0)[0] == 3
        assert get(0x1400, 2)[0] == 1 and get(0x1800, 2)[0] == 1
        assert u32(0x1400, 1) == 0x201 and u32(0x1800, 1) == 0x181  # valid (bit 31 clear)
        assert drive.mode == 10 and get(0x6061, 0) == b"\x0a"
        assert struct.unpack("<h", get(0x6007, 0))[0] == 1
        assert u32(0x1016, 1) == (127 << 16) | 100
        assert u32(0x1005, 0) == 0x0FF
        assert drive.local.nmt.state == "OPERATIONAL"
        rig.run_until(lambda: rig.svc.driving, limit=200)
        rig.step(20)
        names = [(old, new) for _, old, new, _ in drive.transitions]
        assert names[:3] == [("SWITCH ON DISABLED", "READY TO SWITCH ON"), ("READY TO SWITCH ON", "SWITCHED ON"),
                             ("SWITCHED ON", "OPERATION ENABLED")]
        cws = [cw for cw, _ in spy.rpdos()]
        firsts = [cws.index(c) for c in (0x06, 0x07, 0x0F)]
        assert firsts == sorted(firsts)
        k_oe = next(k for k, (cw, _) in enumerate(spy.rpdos()) if cw == 0x0F)
        assert all(tq == 0 for _, tq in spy.rpdos()[:k_oe + 1])  # no torque before Operation enabled was asked
        assert any(tq != 0 for _, tq in spy.rpdos()[k_oe:])
        t_oe = next(t for t, _, new, _ in drive.transitions if new == "OPERATION ENABLED")
        tau = rig.col("tau_out")
        t = rig.col("t")
        assert all(v == 0.0 for v, tt in zip(tau, t) if tt <= t_oe)
        assert rig.svc.state == State.RUNNING and rig.hw.motor.state == M.DriverState.ENABLED
        assert abs(rig.hw.plant.tau_m) > 0.0
    finally:
        spy.close()
        rig.close()


def test_lost_tpdo_zeroes_the_torque_within_the_staleness_limit_and_one_cycle():
    """Fact: the drive silenced while running (its TPDO stops) -> the commanded torque (telemetry tau_out and the
    RPDO's target torque) is exactly 0 within watchdog.stale_timeout (80 ms) + one cycle of the last TPDO,
    STALE_FEEDBACK latched, the RPDO never carries torque again."""
    t_loss = 0.3
    rig = cia402_rig({"faults": [{"kind": "silence", "node": "MotorDriver", "start": t_loss}]})
    spy = Spy(rig)
    try:
        stale = rig.svc.lim.stale_of("MotorFb")
        rig.step(int(t_loss / 1e-3) - 1)
        assert rig.svc.driving
        loss_cycle = rig.hw.cycle + 1
        rig.step(stale.cycles + 20)
        cycles = list(rig.col("cycle"))
        tau = list(rig.col("tau_out"))
        k_loss = cycles.index(loss_cycle)
        assert all(abs(v) > 0 for v in tau[k_loss - 3:k_loss])
        zero_at = next(k for k in range(k_loss, len(tau)) if tau[k] == 0.0)
        assert (cycles[zero_at] - (loss_cycle - 1)) * 1e-3 <= stale.seconds + 1e-3 + 1e-9
        assert all(v == 0.0 for v in tau[zero_at:])
        assert rig.svc.fault == Fault.STALE_FEEDBACK
        rp = spy.rpdos()
        assert all(tq == 0 for _, tq in rp[-(len(tau) - zero_at):])
    finally:
        spy.close()
        rig.close()


def test_a_frozen_controller_is_stopped_by_the_drives_heartbeat_consumer_then_held_until_a_reset():
    """Fact (0x1016 + 0x6007 = 1): the controller frozen (no heartbeat, no SYNC) -> the drive goes to Fault with
    EMCY 0x8130 within the consumer time (100 ms) + one period of the last heartbeat, its torque under 1 % one
    period later;
    the controller running again latches DRIVER_FAULT (CMD_TIMEOUT), the telemetry's motor_error is 0x8130, torque
    stays 0 until a reset, whose controlword bit-7 edge clears the drive, and the service drives again."""
    rig = cia402_rig()
    spy = Spy(rig)
    try:
        rig.step(300)
        svc, hw, drive = rig.svc, rig.hw, rig.hw.drive
        assert svc.driving
        hb = [m for m in spy.read() if m.arbitration_id == 0x77F]
        assert hb and all(m.data == b"\x05" for m in hb)
        t_hb = drive._hb_last
        tau_before = hw.plant.tau_m
        torque = rig.freeze(130)
        t_f, _, _, why = next(tr for tr in drive.transitions if tr[2] == "FAULT")
        assert "heartbeat of node 127 missing" in why
        assert t_hb + 0.1 - 1e-9 <= t_f <= t_hb + 0.1 + hw.period + 1e-9
        assert P.EMCY_OF_FAULT[M.MotorFault.CMD_TIMEOUT] == 0x8130 and 0x8130 in drive.sent_emcy
        after = [tau for t, tau in torque if t >= t_f + hw.period - 1e-9]  # the current loop's lag: 1 % a period on
        assert after and all(abs(tau) < 0.01 * abs(tau_before) for tau in after)
        rig.step(5)
        assert svc.fault == Fault.DRIVER_FAULT and "CMD_TIMEOUT" in svc.sm.fault_reason
        assert rig.col("motor_error")[-1] == 0x8130 and svc.profile.error_code == 0x8130
        rig.step(200)
        assert svc.state == State.SAFE_STOP and drive.state == P.F
        assert all(v == 0.0 for v in rig.col("tau_out")[-200:])
        n0 = len(spy.rpdos())
        svc.request_reset("test")
        rig.run_until(lambda: svc.driving, limit=1000)
        rig.step(20)
        cws = [cw for cw, _ in spy.rpdos()]
        k = next(i for i in range(n0, len(cws)) if cws[i] & 0x80)
        assert not cws[k - 1] & 0x80  # the bit-7 edge
        assert svc.fault == Fault.NONE and drive.state == P.OE and abs(hw.plant.tau_m) > 0.0
        assert rig.col("motor_error")[-1] == 0.0
    finally:
        spy.close()
        rig.close()


def test_a_drive_fault_is_latched_with_its_emcy_code_and_reset_once_gone():
    """Fact: an injected OVERCURRENT at the drive (0.3-0.6 s) -> statusword Fault, EMCY 0x2310 (0x603F), the
    service's DRIVER_FAULT naming OVERCURRENT, torque 0; a reset while the cause lasts is refused by the drive
    (it stays in Fault); after the window the reset clears it and the service drives again."""
    rig = cia402_rig({"faults": [{"kind": "driver_fault", "node": "MotorDriver", "fault": "OVERCURRENT",
                                  "start": 0.3, "end": 0.6}]})
    try:
        svc, drive = rig.svc, rig.hw.drive
        rig.step(340)
        assert svc.fault == Fault.DRIVER_FAULT and "OVERCURRENT" in svc.sm.fault_reason
        assert drive.state == P.F and drive.error_code == 0x2310 and 0x2310 in drive.sent_emcy
        assert svc.profile.error_code == 0x2310 and rig.col("motor_error")[-1] == 0x2310
        svc.request_reset("test, cause present")
        rig.step(100)
        assert svc.state in (State.FAULT, State.SAFE_STOP) and drive.state == P.F
        assert any("fault reset refused" in why for _, _, _, why in drive.transitions)
        rig.step(200)  # past 0.6 s
        svc.request_reset("test, cause gone")
        rig.run_until(lambda: svc.driving, limit=1000)
        assert svc.fault == Fault.NONE and drive.state == P.OE and drive.error_code == 0
        assert drive.sent_emcy[-1] == 0  # EMCY error reset
    finally:
        rig.close()


def test_a_restarted_controller_takes_over_a_drive_that_stayed_up():
    """Fact: the controller dies while driving (no final frames); the drive, still up, times out on the missing
    heartbeat (Fault, 0x8130); a new controller's start sets it up again by SDO (NMT pre-operational ->
    operational), its one start FAULT_RESET clears the CMD_TIMEOUT its predecessor's absence latched, and it
    drives - three times in a row."""
    from hil.service.reference import ScenarioReference
    from hil.service.service import Service
    from hil.service.telemetry import MemoryTelemetry

    rig = cia402_rig({"duration": 10.0})
    try:
        rig.run_until(lambda: rig.svc.driving, limit=300)
        for k in range(3):
            rig.freeze(150)  # the old controller is gone: the drive's consumer trips
            assert rig.hw.drive.state == P.F and rig.hw.drive.error_code == 0x8130
            rig.svc = Service(rig.cfg, rig.svc_bus, ScenarioReference(scenario({**RUN_30, "duration": 10.0})),
                              clock="lockstep", telemetry=MemoryTelemetry())
            rig.svc.peer = rig.hw.poll
            rig.svc.start()
            rig.run_until(lambda: rig.svc.driving, limit=1000)
            rig.step(50)
            assert rig.svc.fault == Fault.NONE and rig.hw.drive.state == P.OE, k
    finally:
        rig.close()


def test_garbage_and_wrong_node_frames_are_ignored_and_counted():
    """Fact: a TPDO1 of the wrong length (7 bytes) is ignored and counted by the controller's profile, a TPDO1 of
    another node (0x182) is an unknown id to the controller (counted by its receiver, as the other frames not
    addressed to it), an RPDO of the wrong length is ignored by the drive with EMCY 0x8210 (once within its
    inhibit time), a SYNC with data is no SYNC to it; an EMCY flood is logged once and kept bounded, stray SDO
    answers after the start are dropped and counted: none stops the drive."""
    rig = cia402_rig()
    inj = can.Bus(interface="virtual", channel=rig.hw_bus.channel_id)
    try:
        rig.run_until(lambda: rig.svc.driving, limit=300)
        before = rig.svc.rx.totals().get("unknown_id", 0)
        for _ in range(5):
            inj.send(can.Message(arbitration_id=0x181, data=b"\x27\x02\x00\x00\x00\x00\x00", is_extended_id=False))
            inj.send(can.Message(arbitration_id=0x182, data=bytes(8), is_extended_id=False))
            inj.send(can.Message(arbitration_id=0x201, data=b"\x0f\x00\x10", is_extended_id=False))
            inj.send(can.Message(arbitration_id=0x0FF, data=b"\x01", is_extended_id=False))
            rig.step(2)
        for _ in range(300):  # an EMCY flood (the drive not in Fault) and stray SDO answers after the start
            inj.send(can.Message(arbitration_id=0x81, data=b"\x00\x10\x01\x00\x00\x00\x00\x00", is_extended_id=False))
        for _ in range(5):
            inj.send(can.Message(arbitration_id=0x581, data=b"\x60\x00\x10\x00\x00\x00\x00\x00", is_extended_id=False))
        rig.step(50)
        prof = rig.svc.profile
        assert prof.ignored["SDO outside the start"] == 5
        assert prof.ignored["EMCY repeated"] == 299
        assert len(prof.node.emcy.log) <= 100 and len(prof.emcy) <= 100  # bounded memory
        assert prof.error_code == 0  # an EMCY without the statusword's Fault is no fault: cleared by the next TPDO
        assert rig.svc.profile.ignored["TPDO1 length"] == 5
        assert rig.svc.rx.totals().get("unknown_id", 0) - before == 15  # node 2's TPDO, and the RPDO / SYNC too
        # the drive: each ignored, one EMCY 0x8210 for the five bad RPDOs (10 ms apart: within its 100 ms inhibit)
        assert rig.hw.drive.ignored == 10 and rig.hw.drive.sent_emcy.count(0x8210) == 1
        assert rig.svc.driving and rig.svc.fault == Fault.NONE and rig.hw.drive.state == P.OE
    finally:
        inj.shutdown()
        rig.close()


def test_the_final_frames_are_quick_stop_then_disable_voltage():
    """Fact: the service's close (a SIGTERM's path: `hil run` closes the service) from Operation enabled sends
    RPDO Quick stop (0x02) then Disable voltage (0x00), each with torque 0 and its SYNC: the drive passes Quick
    stop active to Switch on disabled, torque 0; the heartbeat stopping then is reported (EMCY 0x8130, error reset)
    without a fault: 0x6007 acts on a drive in operation only."""
    rig = cia402_rig()
    spy = Spy(rig)
    try:
        rig.run_until(lambda: rig.svc.driving, limit=300)
        rig.step(10)
        spy.read()
        n0 = len(spy.frames)
        rig.svc.close("SIGTERM")
        rig.hw.poll()
        rig.hw.advance()
        tail = [(m.arbitration_id, bytes(m.data)) for m in spy.read()[n0:] if m.arbitration_id in (0x201, 0x0FF)]
        rp = [struct.unpack("<Hh", d) for i, d in tail if i == 0x201]
        assert rp[-2:] == [(0x02, 0), (0x00, 0)]
        assert [i for i, _ in tail][-4:] == [0x201, 0x0FF, 0x201, 0x0FF]
        names = [new for _, _, new, _ in rig.hw.drive.transitions]
        assert names[-2:] == ["QUICK STOP ACTIVE", "SWITCH ON DISABLED"]
        assert rig.hw.plant.tau_m == pytest.approx(0.0, abs=1e-3)
        rig.freeze(150)  # the controller gone after disabling the drive: the heartbeat event, no fault
        assert rig.hw.drive.state == P.SOD and rig.hw.drive.sent_emcy[-2:] == [0x8130, 0]
    finally:
        spy.close()
        rig.hw_bus.shutdown()
        rig.svc_bus.shutdown()
        rig.spy.shutdown()


def test_the_virtual_drive_behaves_as_a_cia402_drive_for_canopens_own_master():
    """Fact (a third-party master): canopen's BaseNode402 on the bus (its own SDO client, PDO maps, NMT, SYNC
    producer, in its own threads) maps the virtual drive's PDOs by SDO, selects mode 10 (0x6061 confirms), walks it
    to OPERATION ENABLED by its controlword table, drives the motor by the target torque in a synchronous RPDO,
    reads the speed from the synchronous TPDO, and switches it back off; a mapping entry written while the PDO is
    valid is refused with abort 0x08000022, an object that cannot be mapped with 0x06040041."""
    import canopen

    from firmware_sim.hardware import VirtualHardware
    from firmware_sim.runtime import StopFlag, run_realtime
    from firmware_sim.transport import open_bus
    from hil.protocol.cia402 import eds_path

    cfg = config(name=CFG, drivers={"motor.cia402.sync_cob_id": 0x80})  # the master's default SYNC id
    ch = channel("cia402-master")
    hw_bus = open_bus(cfg.can, interface="virtual", channel=ch, fast_virtual=True)
    hw = VirtualHardware(cfg, hw_bus, scenario({"duration": 30.0}), lockstep=False)
    stop = StopFlag()
    th = threading.Thread(target=run_realtime, args=(hw,), kwargs={"stop": stop, "keep_lateness": False},
                          daemon=True)
    th.start()
    net = canopen.Network()
    net.connect(interface="virtual", channel=ch)
    node = canopen.BaseNode402(1, eds_path(cfg))
    net.add_node(node)
    try:
        node.nmt.state = "PRE-OPERATIONAL"
        node.tpdo.read()
        node.rpdo.read()
        with pytest.raises(canopen.SdoAbortedError) as exc:  # TPDO1 is valid: its mapping may not change
            node.sdo[0x1A00][1].raw = 0x60410010
        assert exc.value.code == 0x08000022
        t1 = node.tpdo[1]
        t1.clear()
        for name in ("Statusword", "Velocity actual value", "Modes of operation display"):
            t1.add_variable(name)
        t1.trans_type = 1
        t1.enabled = True
        r1 = node.rpdo[1]
        r1.clear()
        r1.add_variable("Controlword")
        r1.add_variable("Target torque")
        r1.trans_type = 1
        r1.enabled = True
        node.tpdo.save()
        node.rpdo.save()
        node.sdo[0x1400][1].raw = 0x80000201  # RPDO1 invalid, its count 0: now its entries may change ...
        node.sdo[0x1600][0].raw = 0
        with pytest.raises(canopen.SdoAbortedError) as exc:  # ... but not to 0x1005, which is not mappable
            node.sdo[0x1600][1].raw = 0x10050020
        assert exc.value.code == 0x06040041
        node.rpdo.save()  # the mapping back, RPDO1 valid
        node.setup_402_state_machine()
        net.sync.start(0.002)
        r1["Target torque"].raw = 0
        r1.start(0.002)  # BaseNode402 sends no synchronous RPDO by itself
        node.nmt.state = "OPERATIONAL"
        time.sleep(0.05)
        node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
        assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE" and hw.drive.mode == 10
        node.state = "OPERATION ENABLED"
        assert node.state == "OPERATION ENABLED" and hw.motor.state == M.DriverState.ENABLED
        w0 = hw.plant.w_m
        r1["Target torque"].raw = 100  # 10 % of the rated torque
        r1.update()
        time.sleep(0.3)
        assert hw.plant.w_m > w0 + 1.0  # the motor ran up
        node.check_statusword()
        vel = t1["Velocity actual value"].raw * cfg.drivers.motor.cia402.velocity_unit
        assert vel == pytest.approx(hw.motor.w, abs=30.0)  # the TPDO's speed (sampled a few ms earlier)
        r1["Target torque"].raw = 0
        r1.update()
        node.state = "SWITCH ON DISABLED"
        assert node.state == "SWITCH ON DISABLED" and hw.motor.state == M.DriverState.DISABLED
    finally:
        r1.stop()
        net.sync.stop()
        net.disconnect()
        stop.set()
        th.join(5)
        hw_bus.shutdown()


def test_sigterm_stops_hil_run_against_a_cia402_firmware_sim_process_safely(tmp_path, tmp_yaml):
    """Fact (wall clock, two processes over python-can-remote): `hil run` sets the CiA 402 drive of a firmware-sim
    process up by SDO, enables it and drives; SIGTERM -> the torque ramps to zero, the final RPDOs take the drive
    Operation enabled -> Switched on (the ramp's end) or Quick stop -> Switch on disabled, exit status 0, the
    telemetry's last row torque 0 and not RUNNING; the drive's log shows no fault."""
    import signal

    from conftest import edited

    from hil.analysis.telemetry import read_csv

    # the watchdogs far above a shared VM's stalls (and the Willis check above the skew such a stall puts between
    # the drive's SYNC sample and the encoder node's): this test is about the start and the exit path
    cfg_file = tmp_yaml(edited(CFG, service={"watchdog": {"stale_timeout": 9.0, "lost_time": 9.0,
                                                          "enable_timeout": 9.0, "willis_tolerance": 200.0}},
                               drivers={"motor.watchdog_timeout": 10.0, "clutch.watchdog_timeout": 10.0}))
    csv_path = str(tmp_path / "run.csv")
    with wall_run(cfg_file, "--telemetry", csv_path, timeout=30) as run:
        assert any("CiA 402 drive node 1: rated torque 7.2 N m" in ln for ln in run.head), "".join(run.head)
        time.sleep(0.4)
        out, err = run.stop(signal.SIGTERM, timeout=20)
    proc, sim_err = run.proc, run.sim_err
    assert proc.returncode == 0, err
    assert "ended: SIGTERM" in out
    tel = read_csv(csv_path)
    assert tel["tau_out"][-1] == 0.0 and tel["state"][-1] != float(State.RUNNING)
    assert (tel["state"] == float(State.RUNNING)).sum() >= 10
    assert (tel["motor_error"] == 0.0).all()
    assert "OPERATION ENABLED" in sim_err and "FAULT" not in sim_err.split("OPERATION ENABLED", 1)[1], sim_err[-3000:]
    stops = ("OPERATION ENABLED -> SWITCHED ON (controlword Disable operation)",
             "QUICK STOP ACTIVE -> SWITCH ON DISABLED")
    assert any(s in sim_err for s in stops), sim_err[-3000:]


@pytest.mark.parametrize("option, code", [("disable_voltage", 2), ("quick_stop", 3)])
def test_the_abort_connection_options_other_than_fault_stop_the_torque_without_latching(option, code):
    """Fact (0x6007 = 2 disable voltage, 3 quick stop): the controller frozen -> the drive leaves Operation enabled
    for Switch on disabled (a quick stop through Quick stop active) within the consumer time + one period of the last
    heartbeat, EMCY 0x8130 sent, its torque under 1 % one period later, no Fault latched; the controller running
    again sees the drive no longer enabled while it drives and stops (a latched fault of its own)."""
    rig = cia402_rig(drivers={"motor.cia402.abort_connection": option})
    try:
        rig.step(300)
        svc, hw, drive = rig.svc, rig.hw, rig.hw.drive
        assert svc.driving and struct.unpack("<h", drive.local.get_data(0x6007, 0))[0] == code
        t_hb, tau_before = drive._hb_last, hw.plant.tau_m
        torque = rig.freeze(130)
        t_off, _, new, why = next(tr for tr in drive.transitions if tr[0] > t_hb and tr[1] == "OPERATION ENABLED")
        assert "heartbeat of node 127 missing" in why and t_off <= t_hb + 0.1 + hw.period + 1e-9
        assert new == ("SWITCH ON DISABLED" if option == "disable_voltage" else "QUICK STOP ACTIVE")
        assert drive.state == P.SOD and 0x8130 in drive.sent_emcy and drive.error_code == 0
        after = [tau for t, tau in torque if t >= t_off + hw.period - 1e-9]
        assert after and all(abs(tau) < 0.01 * abs(tau_before) for tau in after)
        rig.step(10)
        assert svc.state in (State.FAULT, State.SAFE_STOP) and not svc.driving
        assert all(v == 0.0 for v in rig.col("tau_out")[-3:])
    finally:
        rig.close()
