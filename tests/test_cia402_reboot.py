"""A CiA 402 drive that restarts while the service runs (issue 23, docs/drives.md): its boot-up (NMT 0x700 + node,
data 0x00) or its heartbeat showing pre-operational means its PDO mapping, mode and power state are gone. The
service goes to its safe state at once (DRIVER_FAULT, no RPDO: no torque into an unconfigured drive) and the
operator's reset runs the start's SDO/NMT set-up again, then the enable handshake. Lockstep in one process
against the project's virtual CiA 402 drive (a scenario's power cycle of MotorDriver reboots it with the EDS's
values: its mapping lost)."""

from __future__ import annotations

import struct
import time

import can
import numpy as np
from rigs import Listener, Rig, config, scenario, wall_run

from hil.console.view import BusView
from hil.protocol import cia402 as P
from hil.protocol.codec import get_codec
from hil.service.state import Fault, State

CFG = "paper-viscous-cia402"
RUN_30 = {"reference": {"steps": [[0.0, 30.0]]}, "duration": 3.0, "initial": {"w_m": 30.0, "w_f": 30.0}}
NODE = 1
RPDO, SDO_RX, BOOT = 0x200 + NODE, 0x600 + NODE, 0x700 + NODE


def _after(frames: list[can.Message], k: int, cid: int) -> list[can.Message]:
    return [m for m in frames[k:] if m.arbitration_id == cid]


def _reset_sets_it_up_again(rig: Rig, lis: Listener) -> None:
    """The operator's reset: SDO set-up again (the mapping written and read back), NMT Start, the handshake's
    controlwords Shutdown -> Switch on -> Enable operation, the drive in Operation enabled with torque."""
    svc, drive = rig.svc, rig.hw.drive
    k0 = len(lis.read())
    svc.request_reset("test")
    rig.run_until(lambda: svc.driving, limit=1500)
    rig.step(20)
    frames = lis.read()
    sdo = _after(frames, k0, SDO_RX)
    assert len(sdo) >= 20  # 0x1000, 0x6076, 0x6072, the two mappings, 0x6060, 0x6061, 0x6007, 0x1016 ...
    assert any(m.arbitration_id == 0 and bytes(m.data) == bytes((0x01, NODE)) for m in frames[k0:])  # NMT Start
    cws = [struct.unpack("<Hh", m.data)[0] for m in _after(frames, k0, RPDO)]
    firsts = [cw for i, cw in enumerate(cws) if i == 0 or cws[i - 1] != cw]
    assert [cw for cw in firsts if cw in (P.CW_SHUTDOWN, P.CW_SWITCH_ON, P.CW_ENABLE)][:3] == \
        [P.CW_SHUTDOWN, P.CW_SWITCH_ON, P.CW_ENABLE]
    assert svc.fault == Fault.NONE and svc.state == State.RUNNING and not svc.profile.lost
    assert drive.state == P.OE and drive._tpdo is not None and drive._tpdo[2] == [0x6041, 0x606C, 0x6077]
    assert abs(rig.hw.plant.tau_m) > 0.0


def test_a_drive_that_reboots_is_left_without_torque_until_a_reset_sets_it_up_again():
    """Fact: the drive power-cycled for 5 ms at 0.3 s while driving (under the 97 ms staleness limit: only its
    boot-up tells) comes back with the EDS's values (no PDO mapped, pre-operational, Switch on disabled); the
    service latches DRIVER_FAULT at its boot-up, sends no RPDO from then on (200 cycles), its torque output 0;
    the operator's reset runs the SDO/NMT set-up and the enable handshake again and the service drives."""
    rig = Rig(config(name=CFG), scenario({**RUN_30, "faults": [
        {"kind": "silence", "node": "MotorDriver", "start": 0.3, "end": 0.305, "restart": True}]}))
    lis = Listener(rig)
    try:
        svc, drive = rig.svc, rig.hw.drive
        rig.step(295)
        assert svc.driving and drive.state == P.OE
        rig.step(20)
        frames = lis.read()
        k_boot = next(i for i, m in enumerate(frames) if m.arbitration_id == BOOT and bytes(m.data) == b"\x00")
        assert svc.fault == Fault.DRIVER_FAULT and svc.profile.lost == "boot-up"
        assert drive._tpdo is None and drive.local.nmt.state == "PRE-OPERATIONAL" and drive.state == P.SOD
        rig.step(200)
        assert _after(lis.read(), k_boot, RPDO) == []  # nothing into its unconfigured mapping
        assert svc.state in (State.FAULT, State.SAFE_STOP) and rig.col("tau_out")[-1] == 0.0
        assert rig.hw.plant.tau_m == 0.0
        _reset_sets_it_up_again(rig, lis)
        # hil monitor's view of the same frames: the restart shown, then the set-up again (its NMT Start heard)
        view = BusView(get_codec(), rig.cfg)
        frames = lis.read()
        for m in frames[:k_boot + 5]:
            view.take(m)
        snap = view.snapshot()
        assert snap["motor_drive"]["restarted"] == "boot-up" and snap["drives"]["motor_state"] == "FAULT"
        for m in frames[k_boot + 5:]:
            view.take(m)
        snap = view.snapshot()
        assert snap["motor_drive"]["restarted"] == "" and snap["drives"]["motor_state"] == "ENABLED"
    finally:
        lis.close()
        rig.close()


def test_a_drives_heartbeat_showing_pre_operational_latches_the_fault_and_a_reset_sets_it_up_again():
    """Fact: a third party's NMT Enter pre-operational to the running drive (its heartbeat producer 0x1017 at
    10 ms, as commissioned): the drive leaves Operation enabled (0x6007: Fault) and its next heartbeat shows
    0x7F; the service latches DRIVER_FAULT, sends it no RPDO, and its reset sets it up again and drives."""
    rig = Rig(config(name=CFG), scenario(RUN_30))
    lis = Listener(rig)
    other = can.Bus(interface="virtual", channel=rig.hw_bus.channel_id)
    try:
        svc, drive = rig.svc, rig.hw.drive
        drive._hb_ms = 10  # 0x1017 as the drive's commissioning left it
        rig.step(300)
        assert svc.driving
        other.send(can.Message(arbitration_id=0, data=bytes((0x80, NODE)), is_extended_id=False))
        rig.step(30)
        frames = lis.read()
        k_hb = next(i for i, m in enumerate(frames) if m.arbitration_id == BOOT and bytes(m.data) == b"\x7f")
        assert svc.fault == Fault.DRIVER_FAULT and svc.profile.lost == "heartbeat pre-operational"
        rig.step(100)
        assert _after(lis.read(), k_hb + 1, RPDO) == [] and rig.col("tau_out")[-1] == 0.0
        _reset_sets_it_up_again(rig, lis)
    finally:
        other.shutdown()
        lis.close()
        rig.close()


def test_a_reset_whose_set_up_fails_is_refused_and_the_drive_stays_without_torque(caplog):
    """Fact: the rebooted drive refuses the set-up again (an SDO abort on 0x6060) -> the reset is refused in one
    line naming the object, the service stays latched, no RPDO is sent; a later reset that succeeds drives."""
    from canopen.sdo import SdoAbortedError

    rig = Rig(config(name=CFG), scenario({**RUN_30, "faults": [
        {"kind": "silence", "node": "MotorDriver", "start": 0.3, "end": 0.305, "restart": True}]}))
    lis = Listener(rig)
    try:
        svc = rig.svc
        rig.step(330)
        assert svc.fault == Fault.DRIVER_FAULT and svc.profile.lost
        drive = rig.hw.drive
        plain = drive._on_write

        def refuse(index, subindex, od, data):
            if index == 0x6060:
                raise SdoAbortedError(0x06090030)
            return plain(index, subindex, od, data)

        drive.local._write_callbacks[drive.local._write_callbacks.index(plain)] = refuse
        k0 = len(lis.read())
        with caplog.at_level("INFO", logger="hil.service"):
            svc.request_reset("test")
            rig.step(100)
        refused = [r.getMessage() for r in caplog.records if "reset refused" in r.getMessage()]
        assert len(refused) == 1 and "0x6060" in refused[0] and "\n" not in refused[0]
        assert svc.state in (State.FAULT, State.SAFE_STOP) and svc.profile.lost == "boot-up"
        assert _after(lis.read(), k0, RPDO) == []
        drive.local._write_callbacks[drive.local._write_callbacks.index(refuse)] = plain
        _reset_sets_it_up_again(rig, lis)
    finally:
        lis.close()
        rig.close()


def test_hil_run_sets_a_rebooted_firmware_sim_drive_up_again_on_sigusr1(tmp_path, tmp_yaml):
    """Fact (wall clock, two processes over python-can-remote): the firmware-sim process' CiA 402 drive power-cycled
    for 5 ms while `hil run` drives -> its boot-up latches DRIVER_FAULT, the telemetry's torque output goes to 0
    and stays 0 while latched; SIGUSR1 (the operator's reset) sets the drive up again by SDO/NMT (its log line),
    the reset is verified and the service drives again (RUNNING rows with torque after it; the drive in
    Operation enabled again); SIGTERM then exits 0. (This is where a reset_timeout counted from before the
    blocking set-up refused every reset.)"""
    import signal

    from conftest import edited

    from hil.analysis.telemetry import read_csv

    # the watchdogs far above a shared VM's stalls (as the SIGTERM test's): this test is about the restart
    cfg_file = tmp_yaml(edited(CFG, service={"watchdog": {"stale_timeout": 9.0, "lost_time": 9.0,
                                                          "enable_timeout": 9.0, "willis_tolerance": 200.0}},
                               drivers={"motor.watchdog_timeout": 10.0, "clutch.watchdog_timeout": 10.0}))
    scn = tmp_yaml({"name": "reboot", "duration": 60.0, "reference": 0.0, "load": 0.0, "faults": [
        {"kind": "silence", "node": "MotorDriver", "start": 1.5, "end": 1.505, "restart": True}]}, "reboot.yaml")
    csv_path = str(tmp_path / "run.csv")
    with wall_run(cfg_file, "--telemetry", csv_path, sim_args=("--scenario", scn), timeout=30) as run:
        k = run.wait_for("boot-up while running", 30, after=len(run.head))
        time.sleep(0.3)
        run.proc.send_signal(signal.SIGUSR1)
        k = run.wait_for("set up again after its boot-up", 20, after=k + 1)
        k = run.wait_for("in control", 20, after=k + 1)
        text = "".join(run.lines[:k + 1])
        time.sleep(0.3)
        out, err = run.stop(signal.SIGTERM, timeout=20)
    proc, sim_err = run.proc, run.sim_err
    assert proc.returncode == 0, err
    assert "DRIVER_FAULT" in text and "reset refused" not in text
    tel = read_csv(csv_path)
    running = tel["state"] == float(State.RUNNING)
    k_fault = int(np.argmax(~running & (np.arange(len(running)) > int(np.argmax(running)))))
    k_back = k_fault + int(np.argmax(running[k_fault:]))
    assert k_back > k_fault and running[k_back:].sum() >= 10
    latched = slice(k_fault + int(np.ceil(0.2 / 1e-3)), k_back)  # after the fault's ramp (at most 0.2 s)
    assert (tel["tau_out"][latched] == 0.0).all() and np.abs(tel["tau_out"][k_back:]).max() > 0.0
    after_boot = sim_err.split("boot", 1)[1] if "boot" in sim_err else sim_err
    assert "OPERATION ENABLED" in after_boot, sim_err[-3000:]
