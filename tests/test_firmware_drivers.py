"""The drivers' firmware as seen on the bus by a scripted client: enable sequence, torque and current
tracking with the configured lags, command watchdogs that latch, and resets that clear only once the
cause is gone."""

from __future__ import annotations

import math

import pytest
from conftest import edited
from rigs import latest, of, rigs

from hil.config import parse_config

DT = 1e-3


@pytest.fixture
def rig():
    yield from rigs()


def cycle(hw, c, tau=None, i=0.0, request=None, clutch_mode="CURRENT", motor_mode="TORQUE"):
    """One lockstep cycle: the client reads the cycle's frames, answers, the hardware steps.
    Returns the frames the client read (those of the cycle before the step)."""
    frames = c.read()
    if request is not None:
        c.request(*request)
    if tau is not None:
        c.command(tau, i, motor_mode=motor_mode, clutch_mode=clutch_mode)
    hw.step()
    return frames


def enable(hw, c):
    """READY then ENABLE in one cycle (CiA 402 allows both requests back to back)."""
    hw.start()
    c.read()
    c.request("READY", "READY")
    c.request("ENABLE", "ENABLE")
    c.command(0.0, 0.0)
    hw.step()


def test_enable_sequence(rig):
    """Fact: the drivers start DISABLED; ENABLE straight from DISABLED is refused; READY then ENABLE
    reaches ENABLED; torque flows only in ENABLED; DISABLE drops to DISABLED with zero torque."""
    hw, c = rig()
    hw.start()
    assert latest(c.read(), "MotorFb")["motor_state"] == "DISABLED"
    cycle(hw, c, 1.0, 0.5, request=("ENABLE", "ENABLE"))
    f = cycle(hw, c, 1.0, 0.5)
    fb = latest(f, "MotorFb")
    assert fb["motor_state"] == "DISABLED" and fb["tau_m"] == 0.0
    assert any("ENABLE refused" in tr.reason for tr in hw.transitions if tr.node == "MotorDriver")
    cycle(hw, c, 1.0, 0.5, request=("READY", "READY"))
    fb = latest(cycle(hw, c, 1.0, 0.5), "MotorFb")
    assert fb["motor_state"] == "READY" and fb["tau_m"] == 0.0
    cycle(hw, c, 1.0, 0.5, request=("ENABLE", "ENABLE"))
    frames = []
    for _ in range(12):
        frames += cycle(hw, c, 1.0, 0.5)
    fb = latest(frames, "MotorFb")
    assert fb["motor_state"] == "ENABLED" and fb["tau_m"] == pytest.approx(1.0, abs=1e-3)
    cl = latest(frames, "ClutchFb")
    assert cl["clutch_state"] == "ENABLED" and cl["i_clutch"] > 0.1
    cycle(hw, c, 1.0, 0.5, request=("DISABLE", "DISABLE"))
    frames = []
    for _ in range(12):
        frames += cycle(hw, c, 1.0, 0.5)
    fb = latest(frames, "MotorFb")
    assert fb["motor_state"] == "DISABLED" and abs(fb["tau_m"]) < 1e-3
    assert latest(frames, "ClutchFb")["clutch_state"] == "DISABLED"
    assert [tr.new for tr in hw.transitions if tr.node == "MotorDriver" and tr.old != tr.new] == \
        ["READY", "ENABLED", "DISABLED"]


def test_torque_follows_the_command_through_the_current_loop_lag(rig):
    """Fact: a torque step reaches the command as 1 - exp(-t / current_loop_tau) (within the DBC's
    1 mN m); a command above torque_max delivers at most torque_max, and above base speed
    power_max / w_m (the motor's torque and power limits)."""
    tau_i = 0.004
    cfg = parse_config(edited(motor={"current_loop_tau": tau_i}))
    hw, c = rig(cfg)
    enable(hw, c)
    cmd = 2.0
    delivered = []
    for _ in range(20):
        f = cycle(hw, c, cmd)
        delivered.append(latest(f, "MotorFb")["tau_m"])
    # frame k of this loop reports the torque after k periods of the command (k = 0: the step itself)
    for k, tau in enumerate(delivered):
        assert tau == pytest.approx(cmd * (1 - math.exp(-k * DT / tau_i)), abs=1.5e-3), k
    for _ in range(30):
        f = cycle(hw, c, 20.0)  # far above torque_max; by now the rotor runs above base speed
        fb = latest(f, "MotorFb")
        limit = min(cfg.motor.torque_max, cfg.motor.power_max / abs(hw.motor.w or 1e-9))
        assert fb["tau_m"] <= cfg.motor.torque_max + 1e-3
        if fb["w_m"] > 0 and hw.cycle > 20 + 12:
            # torque and power limits (the rotor accelerates within the period: allow its speed gain)
            assert fb["tau_m"] == pytest.approx(limit, rel=0.03)


def test_clutch_current_follows_setpoint_with_coil_lag_and_slew(rig):
    """Fact: the coil current rises no faster than coil_slew and settles at the setpoint, clipped to
    current_max (ClutchFb every 10 ms)."""
    hw, c = rig()
    enable(hw, c)
    cfg = hw.cfg
    readings = []
    for _ in range(200):
        f = cycle(hw, c, 0.0, 10.0)
        cl = latest(f, "ClutchFb")
        if cl is not None:
            readings.append((hw.cycle - 1, cl["i_clutch"]))
    slope = max((b[1] - a[1]) / ((b[0] - a[0]) * DT) for a, b in zip(readings, readings[1:]))
    assert slope <= cfg.clutch.coil_slew * 1.001
    assert readings[-1][1] == pytest.approx(cfg.clutch.current_max, abs=1e-3)


def test_motor_watchdog_zeroes_torque_within_its_timeout_and_latches(rig):
    """Fact: once DriveCmd stops, the motor driver reports FAULT / CMD_TIMEOUT at the configured
    timeout (drivers.motor.watchdog_timeout, 100 ms) after the last command, its torque is below 1 % one
    period later (current loop), and it stays in FAULT when the commands come back."""
    hw, c = rig()
    enable(hw, c)
    for _ in range(10):
        cycle(hw, c, 2.0)
    last_cmd_t = hw.t - DT  # the last command was consumed before the step that ended at hw.t
    timeout = hw.drivers.motor.watchdog_timeout
    tripped_at = None
    torque_after = None
    for _ in range(round(timeout / DT) + 20):
        f = cycle(hw, c)  # no command
        fb = latest(f, "MotorFb")
        t_frame = hw.t - DT
        if fb["motor_state"] == "FAULT" and tripped_at is None:
            tripped_at = t_frame
            assert fb["motor_fault"] == "CMD_TIMEOUT"
        elif tripped_at is not None and torque_after is None:
            torque_after = fb["tau_m"]
    assert tripped_at == pytest.approx(last_cmd_t + timeout, abs=1e-9 + DT)
    assert tripped_at <= last_cmd_t + timeout + 1e-9
    assert abs(torque_after) < 0.01 * 2.0
    for _ in range(10):
        f = cycle(hw, c, 2.0)
    fb = latest(f, "MotorFb")
    assert fb["motor_state"] == "FAULT" and fb["motor_fault"] == "CMD_TIMEOUT" and abs(fb["tau_m"]) < 1e-3


@pytest.mark.parametrize("reaction", ["release", "hold"])
def test_clutch_watchdog_takes_the_configured_safe_reaction(rig, reaction):
    """Fact: the clutch driver latches CMD_TIMEOUT after its own timeout and then releases the coil or
    holds the present current, as drivers.clutch.safe_reaction says."""
    cfg = parse_config(edited(drivers={"clutch.safe_reaction": reaction}))
    hw, c = rig(cfg)
    enable(hw, c)
    for _ in range(100):
        cycle(hw, c, 0.0, 1.5)
    frames = []
    for _ in range(200):
        frames += cycle(hw, c)
    cl = of(frames, "ClutchFb")
    faulted = [x for x in cl if x["clutch_state"] == "FAULT"]
    assert faulted and all(x["clutch_fault"] == "CMD_TIMEOUT" for x in faulted)
    trip = next(tr for tr in hw.transitions if tr.node == "ClutchDriver" and tr.new == "FAULT")
    assert trip.t == pytest.approx(100 * DT + 1 * DT + hw.drivers.clutch.watchdog_timeout - DT, abs=DT + 1e-9)
    if reaction == "release":
        assert faulted[-1]["i_clutch"] < 1e-3
    else:
        assert faulted[-1]["i_clutch"] == pytest.approx(1.5, abs=2e-3)


def test_reset_clears_only_once_the_cause_is_gone(rig):
    """Fact: a FAULT_RESET while commands are still missing is refused (stays FAULT); once DriveCmd
    flows again a FAULT_RESET edge returns to DISABLED; a held FAULT_RESET (no edge) does nothing."""
    hw, c = rig()
    enable(hw, c)
    for _ in range(5):
        cycle(hw, c, 1.0)
    n = round(max(hw.drivers.motor.watchdog_timeout, hw.drivers.clutch.watchdog_timeout) / DT) + 10
    for _ in range(n):
        cycle(hw, c)  # both watchdogs trip (100 ms each)
    assert hw.motor.state.name == "FAULT" and hw.clutch.state.name == "FAULT"
    cycle(hw, c, request=("FAULT_RESET", "FAULT_RESET"))  # no command: cause present
    f = cycle(hw, c)
    assert latest(f, "MotorFb")["motor_state"] == "FAULT"
    assert any("FAULT_RESET refused" in tr.reason for tr in hw.transitions if tr.node == "MotorDriver")
    for _ in range(3):
        cycle(hw, c, 0.0)  # commands again, FAULT_RESET still held: no new edge
    assert hw.motor.state.name == "FAULT"
    cycle(hw, c, 0.0, request=("NONE", "NONE"))
    cycle(hw, c, 0.0, request=("FAULT_RESET", "FAULT_RESET"))
    f = cycle(hw, c, 0.0)
    fb = latest(f, "MotorFb")
    assert fb["motor_state"] == "DISABLED" and fb["motor_fault"] == "NONE"
    assert hw.clutch.state.name == "DISABLED"


def test_overspeed_trips_and_resets_only_below_the_limit(rig):
    """Fact: a rotor spun beyond overspeed x speed_max (here by the scenario's initial speed) latches
    OVERSPEED with the bridge off; the reset is refused while the speed estimate is above the trip and
    accepted once friction has slowed it."""
    from hil.scenario import parse_scenario

    cfg = parse_config(edited(drivers={"motor.overspeed": 1.01}))
    w_trip = 1.01 * cfg.motor.speed_max
    scn = parse_scenario({"duration": 1.0, "initial": {"w_m": w_trip + 8.0, "w_f": w_trip + 8.0},
                          "load": 1.5})
    hw, c = rig(cfg, scn)
    hw.start()
    fb = latest(c.read(), "MotorFb")
    assert fb["motor_state"] == "FAULT" and fb["motor_fault"] == "OVERSPEED"
    assert fb["w_m"] > w_trip
    cycle(hw, c, 0.0, request=("FAULT_RESET", "NONE"))
    assert hw.motor.state.name == "FAULT"
    cycle(hw, c, 0.0, request=("NONE", "NONE"))
    k = 0
    while hw.motor.w > w_trip - 2.0:
        cycle(hw, c, 0.0)
        k += 1
        assert k < 5000, "the load did not slow the drive"
    cycle(hw, c, 0.0, request=("FAULT_RESET", "NONE"))
    assert latest(cycle(hw, c, 0.0), "MotorFb")["motor_state"] == "DISABLED"


def test_overtemperature_of_the_coil(rig):
    """Fact: with coil heating modelled, a coil held at current_max beyond its rating heats up, the
    driver latches OVERTEMP and releases, and a reset is refused until it has cooled below
    limit - hysteresis."""
    cfg = parse_config(edited(drivers={"clutch.thermal": {"time_constant": 0.2, "rise_rated": 120.0,
                                                          "limit": 100.0, "hysteresis": 10.0}}))
    hw, c = rig(cfg)
    enable(hw, c)
    for _ in range(1000):
        cycle(hw, c, 0.0, 3.0)
        if hw.clutch.state.name == "FAULT":
            break
    assert hw.clutch.fault.name == "OVERTEMP"
    assert hw.clutch.current_setpoint() == 0.0
    cycle(hw, c, 0.0, request=("NONE", "FAULT_RESET"))
    assert hw.clutch.state.name == "FAULT"
    cycle(hw, c, 0.0, request=("NONE", "NONE"))
    while hw.clutch.temperature > 90.0:
        cycle(hw, c, 0.0)
    cycle(hw, c, 0.0, request=("NONE", "FAULT_RESET"))
    assert hw.clutch.state.name == "DISABLED"


def test_speed_limit_folds_torque_back(rig):
    """Fact: torque that would drive the rotor beyond speed_max folds back to zero (braking torque
    stays available): the speed settles at speed_max without an overspeed trip."""
    from hil.scenario import parse_scenario

    scn = parse_scenario({"duration": 1.0, "initial": {"w_m": 500.0, "w_f": 500.0}})
    hw, c = rig("paper-viscous", scn)
    enable(hw, c)
    for _ in range(1500):
        f = cycle(hw, c, 7.0, 3.0)
    fb = latest(f, "MotorFb")
    assert fb["motor_state"] == "ENABLED"
    assert hw.cfg.motor.speed_max * 0.94 < fb["w_m"] <= hw.cfg.motor.speed_max + 2.0
    assert fb["tau_m"] < 7.0
