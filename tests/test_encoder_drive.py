"""The encoder drive (drivers.encoder_drive, issue 23's "a second drive's encoder" for w_f or w_o): a second
ODrive axis or CiA 402 drive that drives nothing and whose encoder gives one of the Feedback's speeds, against
the virtual hardware (firmware_sim.profiles.EncoderDriveSim) in lockstep on an in-process virtual bus; the
frames on the bus read with the CAN Simple codec and CiA 301's COB-IDs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import edited
from rigs import Rig, config, scenario

from hil.config import parse_config
from hil.errors import ConfigError
from hil.protocol import odrive as od
from hil.protocol.codec import get_codec
from hil.protocol.fit import config_problems
from hil.protocol.messages import EncoderFb
from hil.service.state import Fault, State

TWO_AXIS = "paper-viscous-odrive-2axis"
STEPS = {"reference": {"steps": [[0.0, 30.0], [0.6, 60.0]]}, "duration": 1.2}
CYCLES = 1200
SETTLED = 300  # cycles: the start (INIT, READY, enable) and the first step's rise left out of the RMS error
# a CiA 402 encoder drive on node 3 (its TPDO1 0x183, cia402_enc): the SYNC shared with a CiA 402 motor drive (0x0FF), and
# the EncoderFb's staleness limit lost_time + two periods (its speed needs the controller's SYNC)
CIA402_CAN = {"timeouts": {"MotorFb": 0.097, "EncoderFb": 0.097}}


def cia402_enc(shaft: str, node_id: int = 3) -> dict:
    """drivers: edits for a CiA 402 encoder drive giving ``shaft`` (a fresh dict: config() edits in place)."""
    return {"encoder_drive": {"protocol": "cia402", "node_id": node_id, "cia402": {"sync_cob_id": 0x0FF}},
            "speeds." + shaft: "encoder_drive"}


class SpyRig(Rig):
    """The shared rig, stamped: every frame the spy sees with the service cycle it came in (``bus_frames``)."""

    def __init__(self, *a, **kw):
        super().__init__(*a, stamped=True, **kw)

    @property
    def bus_frames(self) -> list[tuple[int, bytes, int]]:
        return self.seen


def _rms(rig: Rig) -> float:
    w, ref = np.asarray(rig.col("w_o")), np.asarray(rig.col("w_ref"))
    return float(np.sqrt(np.mean((w[SETTLED:] - ref[SETTLED:]) ** 2)))


def _run(cfg, broken_node_channel: str | None = None, cls=Rig) -> Rig:
    """A closed-loop run of STEPS; ``broken_node_channel``: the encoder node's w_f or w_o sent as 0 rad/s."""
    rig = cls(cfg, scenario(STEPS))
    if broken_node_channel is not None:
        enc, good = rig.hw.encoder, rig.hw.encoder.feedback

        def broken() -> EncoderFb:
            fb = good()
            return EncoderFb(fb.encoder_status, 0.0 if broken_node_channel == "w_f" else fb.w_f,
                             0.0 if broken_node_channel == "w_o" else fb.w_o)

        enc.feedback = broken
    try:
        rig.step(CYCLES)
        rig.end = (rig.svc.state, rig.svc.fault, rig.svc.sm.fault_reason)  # before the close's stop
    finally:
        rig.close()
    return rig


@pytest.fixture(scope="module")
def one_axis() -> float:
    """The shipped one-axis ODrive config's RMS tracking error of STEPS (w_o from the encoder node)."""
    rig = _run(config(name="paper-viscous-odrive"))
    assert rig.end[:2] == (State.RUNNING, Fault.NONE)
    return _rms(rig)


def test_w_o_from_an_odrive_encoder_axis_tracks_as_the_one_axis_config_and_is_that_axis_speed(one_axis):
    """Fact: with w_o from the second axis' Get_Encoder_Estimates (the same encoder model and cpr as the encoder
    node's, float32 turns/s instead of EncoderFb's fixed-point steps) the loop tracks STEPS as the one-axis
    config does (RMS error within 1 %: 4.72 rad/s both, both RUNNING without a fault), and the speed is that
    axis': the encoder node's w_o sent as 0 rad/s changes nothing (the one-axis config trips WILLIS on it)."""
    rig = _run(config(name=TWO_AXIS), broken_node_channel="w_o", cls=SpyRig)
    assert rig.end[:2] == (State.RUNNING, Fault.NONE), rig.end
    assert _rms(rig) == pytest.approx(one_axis, rel=0.01)
    assert rig.svc.link.route[EncoderFb].__self__.joined >= CYCLES - 5  # one joined EncoderFb a cycle
    native = _run(config(name="paper-viscous-odrive"), broken_node_channel="w_o")
    assert native.end[1] == Fault.WILLIS
    # the axis never got a frame: nothing with its ids but its own Heartbeat and Get_Encoder_Estimates
    cs = od.CanSimple(3)
    own = {cs.ids["Heartbeat"], cs.ids["Get_Encoder_Estimates"]}
    ids = {aid for aid, _, _ in rig.bus_frames if aid >> 5 == 3}
    assert ids == own
    assert rig.hw.enc_drive.node.frames_in == 0 and rig.hw.enc_drive.node.state == od.AxisState.IDLE
    assert all(t.new != "ENABLED" for t in rig.hw.enc_drive.core.transitions)


@pytest.mark.parametrize("motor", ["paper-viscous-cia402", "paper-viscous"])
def test_w_f_from_a_cia402_encoder_drive_tracks_and_the_drive_is_never_enabled(motor, one_axis):
    """Fact: w_f from a second CiA 402 drive's TPDO1 (0x606C in 0.001 rpm): the loop tracks STEPS as the
    one-axis ODrive config does (RMS within 1 %) and not with the encoder node's broken w_f; beside a CiA 402
    motor drive one SYNC a cycle serves both nodes, beside the native drive the encoder drive's role sends its
    own; the drive never gets an RPDO (no controlword, no torque: every RPDO disabled by SDO at start), its SDO
    traffic is the start's only, and it never leaves Switch on disabled."""
    cfg = config(name=motor, can=CIA402_CAN, drivers=cia402_enc("w_f"))
    rig = _run(cfg, broken_node_channel="w_f", cls=SpyRig)
    assert rig.end[:2] == (State.RUNNING, Fault.NONE), rig.end
    assert _rms(rig) == pytest.approx(one_axis, rel=0.01)
    to_node = [(aid, c) for aid, _, c in rig.bus_frames if aid in (0x203, 0x303, 0x403, 0x503)]
    assert to_node == []
    sdo = [c for aid, _, c in rig.bus_frames if aid in (0x603, 0x583)]
    assert sdo and max(sdo) < 1  # before the first cycle
    syncs = [c for aid, data, c in rig.bus_frames if aid == 0x0FF and 10 <= c < CYCLES - 10]  # (not the final's)
    assert syncs == list(range(10, CYCLES - 10))  # one SYNC a cycle, whoever sends it
    drive = rig.hw.enc_drive.node
    assert drive.transitions == [] and drive.state == 1  # SWITCH ON DISABLED throughout
    assert drive.local.nmt.state == "OPERATIONAL"


def test_a_silenced_odrive_encoder_axis_zeroes_torque_within_the_staleness_limit_and_one_cycle():
    """Fact: the encoder axis silenced while running (no estimates, no heartbeat) -> no EncoderFb is handed on
    (its pair is missing), so the EncoderFb goes stale as the encoder node's silence would: the torque command
    is exactly 0 within the EncoderFb's staleness limit + one cycle of the last good estimate, STALE_FEEDBACK."""
    t_loss = 0.5
    rig = Rig(config(name=TWO_AXIS), scenario({**STEPS, "faults": [{"kind": "silence", "node": "EncoderDrive",
                                                                     "start": t_loss}]}))
    try:
        stale = rig.svc.lim.stale_of("EncoderFb")
        rig.step(int(t_loss / 1e-3) - 1)
        assert rig.svc.driving and abs(rig.cmds[-1].tau_m_cmd) > 0.0
        loss_cycle = rig.hw.cycle + 1
        rig.step(stale.cycles + 10)
        cycles, tau = list(rig.col("cycle")), list(rig.col("tau_out"))
        k_loss = cycles.index(loss_cycle)
        zero_at = next(k for k in range(k_loss, len(tau)) if tau[k] == 0.0)
        assert (cycles[zero_at] - (loss_cycle - 1)) * 1e-3 <= stale.seconds + 1e-3 + 1e-9
        assert all(v == 0.0 for v in tau[zero_at:])
        assert rig.svc.fault == Fault.STALE_FEEDBACK and "EncoderFb" in rig.svc.sm.fault_reason
        assert rig.svc.state == State.SAFE_STOP
    finally:
        rig.close()


def test_an_axis_error_of_the_encoder_axis_is_the_encoders_fault():
    """Fact: an error of the encoder axis (an injected DRV_FAULT: Heartbeat Axis_Error != 0) makes its speed
    unusable: the joined EncoderFb carries encoder_status FAULT, the encoder node's own fault path: DRIVER_FAULT,
    the torque ramped to 0."""
    from hil.protocol.messages import MotorFault

    rig = Rig(config(name=TWO_AXIS), scenario(STEPS))
    try:
        rig.run_until(lambda: rig.svc.driving, 600)
        rig.step(50)
        rig.hw.enc_drive.core._trip(MotorFault.INTERNAL, "test", rig.hw.t)
        rig.run_until(lambda: rig.svc.fault != Fault.NONE, 100)
        assert rig.svc.fault == Fault.DRIVER_FAULT and "Encoder FAULT" in rig.svc.sm.fault_reason
        rig.step(rig.svc.lim.ramp_cycles + 2)
        assert rig.cmds[-1].tau_m_cmd == 0.0
    finally:
        rig.close()


def test_the_two_axis_config_passes_check_config_and_the_encoder_drive_rules_are_one_line_each():
    """Fact: configs/paper-viscous-odrive-2axis.yaml passes check-config: the second axis' estimates every cycle
    and both heartbeats and the torque report at 20 ms are 69.8 % of 1 Mbit/s (the 70 % of a cyclic bus); the
    one-axis config's 1 ms heartbeat with them is refused. Node ids are unique across the motor drive, the
    encoder drive and the controller's CANopen id; an ODrive encoder axis' 32 ids miss drive.dbc's; the speeds
    name the drive at most once and only with its section, each rule one line naming its key."""
    codec = get_codec()
    assert config_problems(config(name=TWO_AXIS), codec) == []
    fast = config(name=TWO_AXIS, drivers={"motor.odrive.heartbeat_rate": 0.001})
    assert [ln for ln in config_problems(fast, codec) if "bus load" in ln and "and the encoder drive's" in ln]
    same = config(name=TWO_AXIS, drivers={"encoder_drive.node_id": 1})
    assert "drivers.encoder_drive.node_id = 1: node id already taken by drivers.motor.node_id" in \
        " ".join(config_problems(same, codec))
    in_dbc = config(name=TWO_AXIS, drivers={"encoder_drive.node_id": 2})
    assert any(ln.startswith("drivers.encoder_drive.node_id = 2: drive.dbc's StateRequest (0x040)")
               for ln in config_problems(in_dbc, codec))
    master = config(name="paper-viscous-cia402", can=CIA402_CAN, drivers=cia402_enc("w_o", node_id=127))
    assert any("drivers.encoder_drive.node_id = 127: node id already taken by drivers.motor.cia402.master_node_id"
               in ln for ln in config_problems(master, codec))
    slow = config(name="paper-viscous-cia402", drivers=cia402_enc("w_o"))
    assert any(ln.startswith("can.timeouts.EncoderFb = 0.08: with a CiA 402 encoder drive")
               for ln in config_problems(slow, codec))
    for drivers, key in (({"speeds.w_f": "encoder_drive"}, "drivers.speeds.w_o = 'encoder_drive': w_f names it too"),
                         ({"speeds.w_o": "encoder"}, "drivers.encoder_drive.protocol = 'odrive': no speed names"),
                         ({"encoder_drive.protocol": "native"}, "drivers.encoder_drive.protocol = 'native': must be one of"),
                         ({"encoder_drive.odrive.torques_rate": 0.01}, "drivers.encoder_drive.odrive.torques_rate = 0.01")):
        with pytest.raises(ConfigError) as exc:
            config(name=TWO_AXIS, drivers=drivers)
        lines = exc.value.problems
        assert len(lines) == 1 and key in lines[0], lines
    data = edited(TWO_AXIS)
    del data["drivers"]["encoder_drive"]
    with pytest.raises(ConfigError) as exc:
        parse_config(data, source="x.yaml")
    assert exc.value.problems == ["x.yaml: drivers.speeds.w_o = 'encoder_drive': no drivers.encoder_drive section "
                                  "(its protocol and node_id)"]


def test_without_the_section_nothing_changes():
    """Fact: no drivers.encoder_drive, default speeds: no encoder drive on either side, the EncoderFb's own route
    into the monitor (no join), and the frames on the bus are the one-axis config's own ids only (drive.dbc's
    and the motor axis' node 1: 0x020..0x03F)."""
    cfg = config(name="paper-viscous-odrive")
    assert cfg.drivers.encoder_drive is None
    rig = _run(cfg, cls=SpyRig)
    assert rig.hw.enc_drive is None and rig.svc.encoder_drive is None and rig.svc.link.encoder_drive is None
    assert rig.svc.link.route[EncoderFb] == rig.svc.mon.take_encoder
    dbc = {s.frame_id for s in get_codec().messages.values()}
    assert {aid for aid, _, _ in rig.bus_frames} - dbc <= set(range(0x20, 0x40))
    assert math.isfinite(_rms(rig))


def test_a_cia402_encoder_drive_that_reboots_is_a_driver_fault_until_a_reset_sets_it_up_again():
    """Fact: the CiA 402 encoder drive power-cycled for 5 ms while running (under the EncoderFb's 97 ms limit:
    only its boot-up tells) comes back pre-operational with no PDO mapped: the service latches DRIVER_FAULT at
    its boot-up (its TPDOs no longer trusted) and the operator's reset runs the encoder-only set-up again (SDO:
    every RPDO disabled, TPDO1 mapped, NMT operational) and drives again; the drive never left Switch on
    disabled and never got an RPDO."""
    cfg = config(name="paper-viscous-cia402", can=CIA402_CAN, drivers=cia402_enc("w_o"))
    rig = SpyRig(cfg, scenario({**STEPS, "duration": 3.0, "faults": [
        {"kind": "silence", "node": "EncoderDrive", "start": 0.4, "end": 0.405, "restart": True}]}))
    try:
        rig.run_until(lambda: rig.svc.fault != Fault.NONE, 800)
        assert rig.svc.fault == Fault.DRIVER_FAULT and "Encoder FAULT" in rig.svc.sm.fault_reason
        assert rig.svc.encoder_drive.lost and 400 <= rig.svc.cycle_no <= 410
        k0 = len(rig.bus_frames)
        rig.step(50)
        rig.svc.request_reset("test")
        rig.run_until(lambda: rig.svc.driving, 1500)
        rig.step(20)
        assert rig.svc.fault == Fault.NONE and not rig.svc.encoder_drive.lost
        after = rig.bus_frames[k0:]
        assert len([1 for aid, _, _ in after if aid == 0x603]) >= 8  # the set-up's SDO requests again
        assert (0x000, bytes((0x01, 3))) in {(aid, d) for aid, d, _ in after}  # NMT Start of node 3
        assert not [1 for aid, _, _ in rig.bus_frames if aid == 0x203]  # never an RPDO
        drive = rig.hw.enc_drive.node
        assert drive.transitions == [] and drive._tpdo is not None and drive._tpdo[2] == [0x6041, 0x606C]
    finally:
        rig.close()


def test_canopens_own_remote_node_sees_the_encoder_only_set_up():
    """Fact (a third-party master's view): after the service's start against the virtual CiA 402 encoder drive,
    canopen's RemoteNode (its own SDO client, reading the drive's object dictionary over the bus) finds every
    RPDO disabled, TPDO1 = 0x6041 + 0x606C, synchronous (transmission type 1) and valid, the heartbeat consumer
    0x1016:1 off, the SYNC COB-ID the config's, and the statusword SWITCH ON DISABLED (0x6041 & 0x4F = 0x40)."""
    import threading

    import canopen

    from hil.protocol.cia402 import shipped_eds

    cfg = config(name="paper-viscous-cia402", can=CIA402_CAN, drivers=cia402_enc("w_o"))
    rig = Rig(cfg, scenario(STEPS))
    rig.step(20)
    stop = threading.Event()

    def serve() -> None:  # the hardware answers SDO as frames come (nothing else steps meanwhile)
        while not stop.is_set():
            rig.hw.poll()
            stop.wait(0.0005)

    th = threading.Thread(target=serve, daemon=True)
    net = canopen.Network()
    net.connect(interface="virtual", channel=rig.spy.channel_id)  # the rig's bus
    try:
        th.start()
        node = canopen.RemoteNode(3, shipped_eds())
        net.add_node(node)
        node.rpdo.read()
        node.tpdo.read()
        assert [m.enabled for m in node.rpdo.map.values()] == [False] * len(node.rpdo.map)
        t1 = node.tpdo[1]
        assert [v.index for v in t1.map] == [0x6041, 0x606C] and t1.trans_type == 1 and t1.enabled
        assert all(not m.enabled for k, m in node.tpdo.map.items() if k != 1)
        assert node.sdo[0x1016][1].raw == 0
        assert node.sdo[0x1005].raw & 0x7FF == 0x0FF
        assert node.sdo[0x6041].raw & 0x4F == 0x40
    finally:
        stop.set()
        th.join(2)
        net.disconnect()
        rig.close()


def test_a_rebooted_odrive_encoder_axis_needs_nothing_but_the_reset_of_its_silence():
    """Fact: the encoder axis powered off for 200 ms (longer than the EncoderFb's 80 ms limit): STALE_FEEDBACK
    from its silence; it boots IDLE with no error and streams again (the profile notes the heartbeat back after
    the silence), and the operator's reset drives again: an encoder axis has no set-up to lose."""
    rig = Rig(config(name=TWO_AXIS), scenario({**STEPS, "duration": 3.0, "faults": [
        {"kind": "silence", "node": "EncoderDrive", "start": 0.4, "end": 0.6, "restart": True}]}))
    try:
        rig.run_until(lambda: rig.svc.fault != Fault.NONE, 800)
        assert rig.svc.fault == Fault.STALE_FEEDBACK and "EncoderFb" in rig.svc.sm.fault_reason
        rig.step(300)
        rig.svc.request_reset("test")
        rig.run_until(lambda: rig.svc.driving, 1500)
        rig.step(100)
        assert rig.svc.state == State.RUNNING and rig.svc.fault == Fault.NONE
        assert rig.svc.encoder_drive.profile.resumed == 1 and rig.hw.enc_drive.node.state == od.AxisState.IDLE
    finally:
        rig.close()
