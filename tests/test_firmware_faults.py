"""Fault injection from the scenario's `faults:` list: each injected fault is visible on the bus the way
a real driver or a real bus would show it, to a plain python-can + cantools client."""

from __future__ import annotations

import pytest
from conftest import edited
from rigs import rigs

from hil.config import parse_config
from hil.scenario import parse_scenario

DT = 1e-3


@pytest.fixture
def rig():
    yield from rigs()


def scenario(*faults, **extra):
    return parse_scenario({"duration": 1.0, "faults": list(faults), **extra}, source="test")


class Run:
    """Lockstep with the scripted client: enable at cycle 0, then a constant command; every frame the
    client reads is kept with the cycle that sent it."""

    def __init__(self, hw, client, tau=1.0, i=1.0, enable=True):
        self.hw, self.c, self.tau, self.i = hw, client, tau, i
        self.frames: list[tuple[int, str, dict]] = []
        hw.start()
        self._read()
        if enable:
            client.request("READY", "READY")
            client.request("ENABLE", "ENABLE")
        client.command(tau, i)
        hw.step()

    def _read(self):
        k = self.hw.cycle
        for name, sig in self.c.read():
            self.frames.append((k, name, sig))

    def run(self, n, command=True, request=None):
        for _ in range(n):
            self._read()
            if request:
                self.c.request(*request)
                request = None
            if command:
                self.c.command(self.tau, self.i)
            self.hw.step()
        self._read()
        return self

    def of(self, name, lo=0, hi=10**9):
        return [(k, sig) for k, n, sig in self.frames if n == name and lo <= k < hi]


def test_drop_loses_frames_and_the_counter_shows_the_gap(rig):
    """Fact: drop MotorFb in [10 ms, 20 ms): no MotorFb from cycles 10..19; the next one's alive
    counter has moved on by 11 (the lost frames were sent and lost on the bus)."""
    hw, c = rig("paper-viscous", scenario({"kind": "drop", "message": "MotorFb", "start": 0.010, "end": 0.020}))
    r = Run(hw, c).run(30)
    cycles = [k for k, _ in r.of("MotorFb")]
    assert [k for k in range(31) if k not in cycles] == list(range(10, 20))
    by_cycle = dict(r.of("MotorFb"))
    assert (by_cycle[20]["MotorFb_counter"] - by_cycle[9]["MotorFb_counter"]) % 16 == 11
    assert hw.dropped == 10


def test_drop_every_nth_with_probability_is_reproducible(rig):
    """Fact: every: 2 drops every second frame of the window; probability with a seed drops the same
    frames in every run."""
    hw, c = rig("paper-viscous", scenario({"kind": "drop", "message": "EncoderFb", "every": 2, "start": 0.0}))
    r = Run(hw, c).run(20)
    assert len(r.of("EncoderFb")) == 11  # cycles 0..20, frames 2, 4, ... of the window lost
    runs = []
    for _ in range(2):
        hw, c = rig("paper-viscous", scenario({"kind": "drop", "message": "EncoderFb", "probability": 0.3,
                                               "seed": 7}))
        runs.append([k for k, _ in Run(hw, c).run(200).of("EncoderFb")])
    assert runs[0] == runs[1] and 110 < len(runs[0]) < 175


def test_delay_makes_frames_arrive_late_in_order(rig):
    """Fact: delay EncoderFb by 3 ms in [10 ms, 20 ms): nothing arrives in cycles 10..12, then each frame
    arrives three cycles after it was sent, counters still in sequence, none lost."""
    hw, c = rig("paper-viscous", scenario({"kind": "delay", "message": "EncoderFb", "delay": 0.003,
                                           "start": 0.010, "end": 0.020}))
    r = Run(hw, c).run(30)
    got = r.of("EncoderFb")
    cycles = [k for k, _ in got]
    assert not {10, 11, 12} & set(cycles)
    assert [cycles.count(k) for k in (13, 19, 20, 21, 22, 23)] == [1, 1, 1, 1, 4, 1]
    # cycle 22: the frames of 19, 20, 21 (queued behind the delayed ones: no overtaking) and 22
    counters = [sig["EncoderFb_counter"] for _, sig in got]
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))
    assert len(got) == 32  # cycles 0..31: none lost


def test_corrupt_crc_is_caught_by_the_receiver(rig):
    """Fact: corrupt_crc on ClutchFb: the client's profile 2 check fails on exactly the frames of the
    window (ClutchFb every 10 ms: cycles 20, 30, 40)."""
    hw, c = rig("paper-viscous", scenario({"kind": "corrupt_crc", "message": "ClutchFb", "start": 0.015,
                                           "end": 0.045}))
    r = Run(hw, c).run(60)
    assert [n for n, _ in c.crc_failures] == ["ClutchFb"] * 3
    assert [k for k, _ in r.of("ClutchFb")] == [0, 10, 50, 60]


def test_freeze_counter_repeats_the_alive_counter(rig):
    """Fact: freeze_counter on MotorFb: frames keep coming with a valid CRC and the same counter for the
    whole window; afterwards the counter moves on by one."""
    hw, c = rig("paper-viscous", scenario({"kind": "freeze_counter", "message": "MotorFb", "start": 0.005,
                                           "end": 0.015}))
    r = Run(hw, c).run(20)
    counters = {k: sig["MotorFb_counter"] for k, sig in r.of("MotorFb")}
    assert len({counters[k] for k in range(5, 15)}) == 1
    assert counters[15] == (counters[14] + 1) % 16
    assert c.crc_failures == []


def test_stuck_encoder_reads_zero_speed_with_status_ok(rig):
    """Fact: stick_encoder w_f: the flywheel spins but EncoderFb reports w_f = 0 with status OK (a silent
    failure, for the controller's Willis check); afterwards the estimate is right again."""
    hw, c = rig("paper-viscous", scenario({"kind": "stick_encoder", "channel": "w_f", "start": 0.3,
                                           "end": 0.4}))
    r = Run(hw, c, tau=2.0, i=3.0).run(300)
    assert hw.plant.w_f > 20.0
    inside = r.of("EncoderFb", 302, 400)
    assert all(sig["w_f"] == 0.0 and sig["encoder_status"] == "OK" for _, sig in inside)
    r.run(102)
    k, last = r.of("EncoderFb")[-1]
    assert last["w_f"] == pytest.approx(hw.plant.w_f, abs=1.6)


def test_lost_encoder_signal_is_sna_and_a_fault(rig):
    """Fact: lose_encoder w_o: EncoderFb w_o is SNA and encoder_status FAULT, w_f still valid; lose_encoder
    w_m: the motor driver latches ENCODER, reports w_m SNA and stops the torque."""
    hw, c = rig("paper-viscous", scenario({"kind": "lose_encoder", "channel": "w_o", "start": 0.02, "end": 0.03},
                                          {"kind": "lose_encoder", "channel": "w_m", "start": 0.05}))
    r = Run(hw, c).run(60)
    inside = r.of("EncoderFb", 20, 30)
    assert inside and all(sig["w_o"] == "SNA" and sig["encoder_status"] == "FAULT" for _, sig in inside)
    assert all(isinstance(sig["w_f"], float) for _, sig in inside)
    assert all(sig["encoder_status"] == "OK" for _, sig in r.of("EncoderFb", 30, 50))
    after = r.of("MotorFb", 50, 61)
    assert all(sig["motor_state"] == "FAULT" and sig["motor_fault"] == "ENCODER" and sig["w_m"] == "SNA"
               for _, sig in after)
    assert abs(hw.plant.tau_m) < 1e-3


def test_silenced_node_sends_nothing(rig):
    """Fact: silence ClutchDriver (mute): no ClutchFb in the window, the driver kept working (ENABLED,
    current flowing) and its counter continues; silence TimeMaster: no Sync in its window."""
    hw, c = rig("paper-viscous", scenario({"kind": "silence", "node": "ClutchDriver", "start": 0.005, "end": 0.035},
                                          {"kind": "silence", "node": "TimeMaster", "start": 0.040, "end": 0.043}))
    r = Run(hw, c).run(50)
    assert [k for k, _ in r.of("ClutchFb")] == [0, 40, 50]
    assert r.of("ClutchFb")[1][1]["clutch_state"] == "ENABLED" and r.of("ClutchFb")[1][1]["i_clutch"] > 0.1
    assert [k for k, _ in r.of("Sync", 38, 46)] == [38, 39, 43, 44, 45]


def test_node_restart_comes_back_disabled(rig):
    """Fact: silence MotorDriver with restart: the motor loses power (no frames, no torque); at the
    window's end it boots DISABLED with its alive counter from 0, until the controller enables it again."""
    hw, c = rig("paper-viscous", scenario({"kind": "silence", "node": "MotorDriver", "restart": True,
                                           "start": 0.020, "end": 0.040}))
    r = Run(hw, c, tau=2.0).run(30)
    assert abs(hw.plant.tau_m) < 1e-3  # no power, no torque
    r.run(12)
    fbs = r.of("MotorFb")
    assert [k for k, _ in fbs if 20 <= k < 40] == []
    first = dict(fbs)[40]
    assert first["motor_state"] == "DISABLED" and first["MotorFb_counter"] == 0
    assert first["w_m"] == "SNA"  # no speed history right after boot
    assert any(tr.node == "MotorDriver" and tr.new == "DISABLED" and tr.reason == "boot" for tr in hw.transitions)


def test_injected_driver_fault_latches_until_its_window_ends(rig):
    """Fact: driver_fault MotorDriver OVERCURRENT: MotorFb shows FAULT / OVERCURRENT and the torque
    drops; a reset inside the window is refused, a reset after it returns to DISABLED."""
    hw, c = rig("paper-viscous", scenario({"kind": "driver_fault", "node": "MotorDriver", "fault": "OVERCURRENT",
                                           "start": 0.010, "end": 0.030}))
    r = Run(hw, c, tau=2.0).run(15)
    _, fb = r.of("MotorFb")[-1]
    assert fb["motor_state"] == "FAULT" and fb["motor_fault"] == "OVERCURRENT" and fb["tau_m"] < 0.05
    r.run(2, request=("FAULT_RESET", "NONE"))
    assert hw.motor.state.name == "FAULT"
    r.run(20, request=("NONE", "NONE"))
    r.run(2, request=("FAULT_RESET", "NONE"))
    assert r.of("MotorFb")[-1][1]["motor_state"] == "DISABLED"


def test_open_coil_collapses_the_current_and_latches_open_coil(rig):
    """Fact: open_coil: ClutchFb shows the coil current at 0 although 1 A is commanded, and after
    open_coil_time (20 ms) the clutch driver latches OPEN_COIL; the reset is refused while the coil is
    open and accepted once it is connected again."""
    hw, c = rig("paper-viscous", scenario({"kind": "open_coil", "start": 0.1, "end": 0.3}))
    r = Run(hw, c, tau=0.0, i=1.0).run(135)
    cl = r.of("ClutchFb", 110, 140)
    assert all(sig["i_clutch"] == 0.0 for _, sig in cl)
    trip = next(tr for tr in hw.transitions if tr.node == "ClutchDriver" and tr.new == "FAULT")
    assert trip.fault == "OPEN_COIL" and trip.t == pytest.approx(0.1 + 0.020, abs=1.5 * DT)
    assert r.of("ClutchFb")[-1][1]["clutch_fault"] == "OPEN_COIL"
    r.run(2, request=("NONE", "FAULT_RESET"))
    assert hw.clutch.state.name == "FAULT"
    r.run(200, request=("NONE", "NONE"))
    r.run(2, request=("NONE", "FAULT_RESET"))
    assert hw.clutch.state.name == "DISABLED"


def test_dropped_commands_trip_the_watchdog(rig):
    """Fact: drop DriveCmd (on the way to the drivers) for 120 ms: the motor driver latches CMD_TIMEOUT
    drivers.motor.watchdog_timeout (100 ms) after the last command that got through."""
    hw, c = rig("paper-viscous", scenario({"kind": "drop", "message": "DriveCmd", "start": 0.010, "end": 0.130}))
    r = Run(hw, c).run(135)
    trip = next(tr for tr in hw.transitions if tr.node == "MotorDriver" and tr.new == "FAULT")
    timeout = hw.drivers.motor.watchdog_timeout
    assert trip.fault == "CMD_TIMEOUT" and trip.t == pytest.approx(0.009 + timeout, abs=1e-9)
    assert r.of("MotorFb")[-1][1]["motor_fault"] == "CMD_TIMEOUT"


@pytest.mark.parametrize("kind, failure", [("corrupt_crc", "crc"), ("freeze_counter", "counter_repeat")])
def test_bad_command_frames_make_an_e2e_fault(rig, kind, failure):
    """Fact: DriveCmd with a wrong CRC or a frozen counter is never used: the drivers count the E2E
    failures and latch E2E after e2e_errors (5) of them, before the command watchdog would (a frozen
    counter: the window's first frame is still good, the repeats are the failures)."""
    hw, c = rig("paper-viscous", scenario({"kind": kind, "message": "DriveCmd", "start": 0.010}))
    r = Run(hw, c).run(20)
    trip = next(tr for tr in hw.transitions if tr.node == "MotorDriver" and tr.new == "FAULT")
    assert trip.fault == "E2E"
    n_bad = hw.rx.totals()[failure]
    assert n_bad >= 5
    assert trip.t <= 0.010 + (5 if kind == "corrupt_crc" else 6) * DT + 1e-9
    assert r.of("MotorFb")[-1][1]["motor_fault"] == "E2E"


def test_delayed_commands_act_late(rig):
    """Fact: delay DriveCmd by 5 ms: a torque step reaches the motor five periods later than without."""
    def first_torque(faults):
        hw, c = rig("paper-viscous", scenario(*faults))
        r = Run(hw, c, tau=0.0).run(10)
        r.tau = 1.0
        r.run(20)
        return next(k for k, sig in r.of("MotorFb") if sig["tau_m"] > 0.5)

    plain = first_torque([])
    late = first_torque([{"kind": "delay", "message": "DriveCmd", "delay": 0.005, "start": 0.0}])
    assert late - plain == 5


def test_overspeed_physical_trip_is_reported(rig):
    """Fact: a config with a low overspeed trip and an overhauling load: the rotor is driven beyond the
    trip by the load, MotorFb reports FAULT / OVERSPEED."""
    cfg = parse_config(edited(drivers={"motor.overspeed": 1.02}, motor={"speed_max": 60.0}))
    hw, c = rig(cfg, scenario(load=-2.0))
    r = Run(hw, c, tau=0.0, i=3.0).run(800)
    fb = r.of("MotorFb")[-1][1]
    assert fb["motor_state"] == "FAULT" and fb["motor_fault"] == "OVERSPEED"
