"""The service's fault policy, reset verdict, driver requests and output ramp (hil.service.safety) as
pure functions of one Health snapshot: no bus, no service."""

from __future__ import annotations

import math

import pytest

from rigs import config

from hil.model import Params
from hil.protocol.codec import get_codec
from hil.protocol.messages import ClutchMode, DriverRequest, DriverState, EncoderStatus, MotorMode
from hil.service import safety
from hil.service.monitor import Health
from hil.service.state import Fault, State

DT = 1e-3


def limits(**watchdog):
    cfg = config({f"watchdog.{k}": v for k, v in watchdog.items()})
    return cfg, safety.Limits.from_config(cfg, DT)


def healthy(cycle: int = 10, **changes) -> Health:
    """A snapshot with every check passing, both drivers ENABLED, the encoder OK, all frames fresh."""
    h = Health(cycle, "", "", "", "", False, "", DriverState.ENABLED, DriverState.ENABLED, EncoderStatus.OK, (),
               10.0, 0, 0, 0, cycle, cycle, 0)
    return h._replace(**changes)


def test_limits_are_the_config_in_cycles():
    """Fact: the policy's time limits are the watchdog's seconds as whole control cycles (rounded up), the
    overspeed trip overspeed x motor.speed_max, a reset's speed limit motor.speed_max."""
    cfg, lim = limits(ready_timeout=0.0105, enable_timeout=0.1, overspeed=1.1)
    assert (lim.ready_cycles, lim.enable_cycles) == (11, 100)
    assert lim.w_trip == pytest.approx(1.1 * cfg.motor.speed_max) and lim.w_clear == cfg.motor.speed_max
    assert lim.ramp_cycles == math.ceil(cfg.service.torque_ramp / DT - 1e-9)


def test_default_limits_nest_inside_the_drives_command_timeouts():
    """Fact: with the defaults every controller time limit sits inside the drives' command timeout (the last
    line, 100 ms as moteus): feedback staleness 80 ms + the 2 ms ramp + one period, lost time 95 ms + one
    period; the slower ClutchFb is judged after max(stale_timeout, 3 x its 10 ms period); the E2E window
    is 0.1 s = 100 cycles."""
    cfg = config()
    lim = safety.Limits.from_config(cfg, DT, get_codec(None))
    assert safety.nesting_problems(cfg, get_codec(None)) == []
    assert lim.drive_timeout == 0.1 and lim.lost_time + DT <= lim.drive_timeout
    assert [(s.name, s.cycles) for s in lim.stale] == [("MotorFb", 80), ("EncoderFb", 80), ("ClutchFb", 80),
                                                      ("SupervisorRef", 80)]
    assert all(s.seconds + cfg.service.torque_ramp + DT <= lim.drive_timeout for s in lim.stale)
    assert lim.e2e_window_cycles == 100


@pytest.mark.parametrize("edit, words", [
    ({"service": {"watchdog": {"stale_timeout": 0.099}}},
     "service.watchdog.stale_timeout = 0.099: with service.safe_stop.torque_ramp (0.002 s) and one period (1 ms) "
     "must be inside drivers.motor.watchdog_timeout = 0.1 s"),
    ({"service": {"watchdog": {"lost_time": 0.05, "stale_timeout": 0.03}}, "drivers": {"clutch.watchdog_timeout": 0.04}},
     "service.watchdog.lost_time = 0.05: with one period (1 ms) must be inside drivers.clutch.watchdog_timeout = 0.04 s"),
    ({"can": {"timeouts": {"ClutchFb": 0.2}}},
     "can.timeouts.ClutchFb = 0.2: with service.safe_stop.torque_ramp"),
    ({"can": {"timeout_cycles": 12}},
     "can.timeout_cycles = 12: (ClutchFb stale after 0.12 s) with service.safe_stop.torque_ramp"),
])
def test_a_controller_limit_outside_the_drives_timeout_is_refused_in_one_line(tmp_yaml, edit, words):
    """Fact: a config whose controller limit (a feedback message's staleness with the ramp, lost time) does not
    sit inside the drives' command timeout is refused: `hil check-config` and the service say so in one line
    naming both keys, and `hil run` exits 2 with it before opening a bus."""
    import subprocess
    import sys

    from conftest import ROOT, edited

    from hil.commands.check_config import _problems
    from hil.errors import ConfigError
    from hil.service.reference import ConstantReference
    from hil.service.service import Service

    path = tmp_yaml(edited(**edit))
    lines = _problems(path)
    assert len(lines) == 1 and words in lines[0] and "docs/safety.md" in lines[0], lines
    with pytest.raises(ConfigError, match="must be inside drivers"):
        Service(config(**edit), None, ConstantReference(0.0), clock="lockstep")
    if "lost_time" in words:  # one end-to-end: hil run refuses it in one line, exit 2
        proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", path, "--speed", "0"],
                              capture_output=True, text=True, cwd=ROOT, timeout=60)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and words in proc.stderr, proc.stderr


def test_lost_time_and_a_failing_bus_come_first():
    """Fact: a wall-clock wake-up later than lost_time is INTERNAL, torque off at once (immediate); sends
    failing 3 cycles in a row are BUS; lockstep (no lateness) and two failing cycles are not faults."""
    _, lim = limits(lost_time=0.01)
    trip = safety.time_and_bus(0.0125, 7, False, 0, lim)
    assert trip.fault == Fault.INTERNAL and trip.immediate and "12.5 ms behind the deadline" in trip.reason
    assert "7 overruns" in trip.reason
    assert safety.time_and_bus(None, 0, True, 2, lim) is None
    assert safety.time_and_bus(0.009, 0, True, 3, lim) == safety.Trip(Fault.BUS, "CAN send failing for 3 cycles")


def test_init_waits_for_readiness_then_names_what_was_missing():
    """Fact: INIT goes READY once nothing is missing; it waits ready_timeout, then trips DRIVER_FAULT for a
    driver in FAULT or a value not available and STALE_FEEDBACK for a message not heard; E2E trips at once."""
    _, lim = limits(ready_timeout=0.005)
    assert safety.init_check(healthy(), 0, lim) is True
    waiting = healthy(not_ready="not heard from ClutchFb")
    assert safety.init_check(waiting, lim.ready_cycles - 1, lim) is False
    trip = safety.init_check(waiting, lim.ready_cycles, lim)
    assert trip.fault == Fault.STALE_FEEDBACK and "within ready_timeout 0.005 s: not heard from ClutchFb" in trip.reason
    faulted = healthy(not_ready="MotorDriver FAULT (OVERSPEED)")
    assert safety.init_check(faulted, lim.ready_cycles, lim).fault == Fault.DRIVER_FAULT
    assert safety.init_check(healthy(e2e="5 bad frames"), 0, lim).fault == Fault.E2E


def test_running_checks_in_their_order():
    """Fact: in READY / RUNNING the E2E window trips before staleness (bad frames also make a message
    stale), staleness before the drivers, the drivers before overspeed, overspeed before Willis."""
    _, lim = limits()
    en = safety.Enabling()
    h = healthy(e2e="e", stale="s", driver="d", w_m=2 * lim.w_trip, willis="w")
    order = []
    for clear in ("e2e", "stale", "driver", "w_m", "willis"):
        trip = safety.drive_check(State.RUNNING, h, 10, en, lim)
        order.append(trip.fault if trip else None)
        h = h._replace(**{clear: 0.0 if clear == "w_m" else ""})
    assert order == [Fault.E2E, Fault.STALE_FEEDBACK, Fault.DRIVER_FAULT, Fault.OVERSPEED, Fault.WILLIS]
    assert safety.drive_check(State.RUNNING, h, 10, en, lim) is None


def test_drivers_must_enable_in_time_and_stay_enabled():
    """Fact: after RUNNING is entered the motor driver has enable_timeout to report ENABLED; once running,
    the motor leaving ENABLED trips at once, the clutch not ENABLED after its deadline; in READY a
    driver dropping to DISABLED trips."""
    _, lim = limits(enable_timeout=0.01)
    ready = healthy(motor_state=DriverState.READY, clutch_state=DriverState.READY)
    en = safety.Enabling(True, 20, 20)
    assert safety.drive_check(State.RUNNING, ready, 19, en, lim) is None
    trip = safety.drive_check(State.RUNNING, ready, 20, en, lim)
    assert trip.fault == Fault.DRIVER_FAULT and "not ENABLED within enable_timeout 0.01 s (READY)" in trip.reason
    running = safety.Enabling(False, 20, 20)
    assert "left ENABLED (READY)" in safety.drive_check(State.RUNNING, ready, 5, running, lim).reason
    clutch_late = healthy(clutch_state=DriverState.READY)
    assert safety.drive_check(State.RUNNING, clutch_late, 19, running, lim) is None
    assert "ClutchDriver not ENABLED" in safety.drive_check(State.RUNNING, clutch_late, 20, running, lim).reason
    dropped = healthy(motor_state=DriverState.DISABLED)
    assert "dropped to DISABLED" in safety.drive_check(State.READY, dropped, 5, running, lim).reason


def test_lockstep_silence_is_lost_time():
    """Fact: in lockstep no Sync for lockstep_timeout wall seconds is BUS and no first Sync within
    ready_timeout is STALE_FEEDBACK, both with the torque off at once."""
    _, lim = limits(lockstep_timeout=0.5, ready_timeout=2.0)
    assert safety.lockstep_silence(7, 0.49, lim) is None
    trip = safety.lockstep_silence(7, 0.5, lim)
    assert trip.fault == Fault.BUS and trip.immediate and "after cycle 7" in trip.reason
    assert safety.lockstep_silence(None, 1.9, lim) is None
    assert safety.lockstep_silence(None, 2.0, lim).fault == Fault.STALE_FEEDBACK


def test_a_reset_waits_for_its_causes_and_the_drivers():
    """Fact: a reset is refused while any cause is present (staleness, E2E, |w_m| above speed_max, the
    Willis residual, an encoder FAULT, no Sync, a failing send); its FAULT_RESET is verified on driver frames
    that came after it was sent, or refused after reset_timeout."""
    _, lim = limits(reset_timeout=0.005)
    assert safety.present_causes(healthy(), lim, no_sync=False, failing=False) == ""
    causes = safety.present_causes(healthy(stale="MotorFb missing", w_m=1.01 * lim.w_clear, willis_off=True,
                                           encoder_status=EncoderStatus.FAULT), lim, no_sync=True, failing=True)
    for part in ("MotorFb missing", "above motor.speed_max", "Willis", "Encoder FAULT", "no Sync", "send failing"):
        assert part in causes
    faulted = healthy(in_fault=("MotorDriver",), driver="MotorDriver FAULT (E2E)", fresh_motor=12, fresh_clutch=12)
    assert safety.reset_verification(faulted, 13, 11, 16, lim) is None
    assert "MotorDriver FAULT (E2E) after FAULT_RESET (reset_timeout 0.005 s)" == \
        safety.reset_verification(faulted, 16, 11, 16, lim)
    cleared = healthy(fresh_motor=12, fresh_clutch=12)
    assert safety.reset_verification(cleared, 13, 11, 16, lim) == ""
    assert safety.reset_verification(cleared, 13, 12, 16, lim) is None  # frames not newer than the request


def test_driver_requests_follow_the_state():
    """Fact: RUNNING asks both drivers ENABLE; otherwise READY, except the motor while its torque still ramps
    down and a clutch holding its safe state (not in INIT); a reset's FAULT_RESET goes to the faulted one."""
    E, R, F = DriverRequest.ENABLE, DriverRequest.READY, DriverRequest.FAULT_RESET
    h = healthy()
    assert safety.driver_requests(State.RUNNING, h, 1.0, False, False) == (E, E)
    assert safety.driver_requests(State.FAULT, h, 1.0, False, False) == (E, R)
    assert safety.driver_requests(State.FAULT, h, 0.0, True, False) == (R, E)
    assert safety.driver_requests(State.INIT, h, 0.0, True, False) == (R, R)
    faulted = h._replace(in_fault=("ClutchDriver",))
    assert safety.driver_requests(State.SAFE_STOP, faulted, 0.0, False, True) == (R, F)


def test_output_limit_ramp_and_safe_clutch():
    """Fact: the torque sent is the demand within min(torque_max, power_max / |w_m|); a non-finite command
    is refused; a stop ramps |tau| to zero linearly in ramp_cycles cycles (at once when immediate); the
    clutch's safe state holds the current it had or releases it."""
    cfg, lim = limits()
    p = Params.from_config(cfg)
    fast = 2 * p.P_max / p.tau_max
    assert safety.limited_torque(p, 1e9, 0.5, fast) == pytest.approx(p.tau_max / 2)
    assert safety.limited_torque(p, -1e9, 0.5, 0.0) == -p.tau_max
    with pytest.raises(ValueError, match="non-finite command"):
        safety.limited_torque(p, 1.0, math.nan, 0.0)
    tau, step = safety.ramp_step(-3.0, 4, immediate=False)
    seq = [tau]
    for _ in range(4):
        seq.append(safety.ramped(seq[-1], step))
    assert seq == pytest.approx([-3.0, -2.25, -1.5, -0.75, 0.0]) and seq[-1] == 0.0
    assert safety.ramp_step(-3.0, 4, immediate=True) == (0.0, 0.0) == safety.ramp_step(5.0, 0, False)
    assert safety.safe_outputs(0.5, True, 0.7) == (MotorMode.TORQUE, ClutchMode.HOLD, 0.7)
    assert safety.safe_outputs(0.0, False, 0.7) == (MotorMode.OFF, ClutchMode.RELEASE, 0.0)
