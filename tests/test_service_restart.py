"""A controller that restarts against drives that stayed up (issue 13 items 2-4): the drivers resynchronise
to its counters, a CMD_TIMEOUT its absence latched is reset once at its start, a lockstep service joins a
simulator that already ran, and its duration counts from its own start. In process: the virtual hardware's
own loops (firmware_sim.runtime) in a thread, each controller "life" a Service on its own bus that dies
without its final frames."""

from __future__ import annotations

import time

import can
from rigs import channel, config, hardware_thread, restarts

from hil.protocol.messages import DriverState
from hil.service.reference import ConstantReference
from hil.service.service import Service, StopFlag


def _three_restarts(cfg, clock: str) -> None:
    # the first start and three restarts, each crashed controller silent longer than can.e2e_resync_after (0.5 s)
    hw, lives = restarts(cfg, channel("restart"), clock, 4, gap=0.6)
    assert [ok for ok, _ in lives] == [True] * 4, [tr for _, tr in lives]
    # the drivers took each restarted controller's counters as a new reference: never a counter_jump
    for name in ("DriveCmd", "StateRequest"):
        st = hw.rx.stats(name)
        assert st.counter_jump == 0 and st.counter_repeat == 0, (name, st)
    assert hw.rx.resyncs >= 3
    return hw


def test_three_restarts_against_drives_that_stayed_up_reach_running_in_lockstep():
    """Fact: in lockstep, a controller killed while RUNNING and started again (3 times) against the same
    virtual drivers reaches RUNNING and drives every time: its first StateRequest and DriveCmd (counter 0)
    come after more than e2e_resync_after of silence and are the drivers' new counter reference (was: a
    counter_jump, the ENABLE request lost, enable_timeout -> DRIVER_FAULT in 3 of 3)."""
    _three_restarts(config(drivers={"lockstep": {"command_timeout": 0.2}}), "lockstep")


def test_three_restarts_on_the_wall_clock_reset_the_command_timeout_their_absence_latched():
    """Fact: on the wall clock the drives notice a killed controller: CMD_TIMEOUT latches within their
    watchdog. The restarted controller, in its first INIT, sends that driver one FAULT_RESET (CMD_TIMEOUT is
    the fault a controller's absence causes, and its start ends it), then READY, ENABLE: RUNNING in 3 of 3.
    (Watchdogs widened where a loaded 2-core VM stalls both threads of this one process: the fact here is
    the restart, not the timing.)"""
    cfg = config({"watchdog.lost_time": 0.4, "watchdog.stale_timeout": 0.3},
                 drivers={"motor": {"watchdog_timeout": 0.5}, "clutch": {"watchdog_timeout": 0.5}})
    hw = _three_restarts(cfg, "wall")
    latched = [tr for tr in hw.transitions if tr.node == "MotorDriver" and "CMD_TIMEOUT" in tr.reason]
    assert len(latched) >= 3  # every crash latched it ...
    resets = [tr for tr in hw.transitions if tr.node == "MotorDriver" and tr.old == DriverState.FAULT.name
              and tr.new == DriverState.DISABLED.name]
    assert len(resets) >= 3  # ... and every restart reset it


def test_a_latched_fault_other_than_cmd_timeout_is_not_reset_at_the_start():
    """Fact: the start's FAULT_RESET is for CMD_TIMEOUT only: a driver latched in OVERSPEED (a fault of the
    drive, not of the controller's absence) stays in FAULT until an operator's reset."""
    from hil.protocol.messages import ClutchFault, MotorFault
    from hil.service import safety

    F, R = DriverState.FAULT, DriverState.READY
    assert safety.start_resets((F, MotorFault.CMD_TIMEOUT), (R, ClutchFault.NONE)) == ("MotorDriver",)
    assert safety.start_resets((F, MotorFault.OVERSPEED), (F, ClutchFault.CMD_TIMEOUT)) == ("ClutchDriver",)
    assert safety.start_resets((F, MotorFault.E2E), (F, ClutchFault.OVERTEMP)) == ()
    assert safety.start_resets(None, None) == ()


def test_lockstep_against_a_simulator_that_already_ran_runs_its_whole_duration():
    """Fact: a lockstep service started against a simulator that already ran 3 s alone (it steps once per
    drivers.lockstep.command_timeout without a controller, longer than lockstep_timeout) does not fault
    BUS in INIT, reaches RUNNING, and --duration 0.3 counts from its own first cycle: about 300 cycles
    run (was: the simulator's t = 3 s > 0.3 s, 1 cycle, 'duration reached' in INIT)."""
    cfg = config()
    ch = channel("joined")
    hw, bus, hw_stop, th = hardware_thread(cfg, ch, lockstep=True)
    hw.run(3000)  # 3 s of simulated time before any controller
    th.start()
    time.sleep(0.3)  # the simulator waits in its command_timeout for a controller
    svc_bus = can.Bus(interface="virtual", channel=ch)
    try:
        svc = Service(cfg, svc_bus, ConstantReference(10.0), clock="lockstep")
        summary = svc.run(StopFlag(), duration=0.3)
    finally:
        hw_stop.set()
        th.join(3.0)
        bus.shutdown()
        svc_bus.shutdown()
    assert summary.fault == "NONE", summary.transitions
    assert ("READY", "RUNNING", "enable auto") in summary.transitions
    assert 300 <= summary.cycles <= 310 and summary.t > 3.2
    assert summary.reason.startswith("duration reached (0.3 s since the first cycle")


def test_the_summary_reports_the_state_the_log_ended_in():
    """Fact: a service closed while RUNNING logs RUNNING -> READY (close() stops it: torque off, drivers
    disabled) and its summary says final state READY, the state of that last transition (was: RUNNING)."""
    from rigs import Rig

    rig = Rig(config(), reference=ConstantReference(10.0))
    try:
        rig.run_until(lambda: rig.svc.driving)
        rig.step(20)
        summary = rig.svc.close("test end")
    finally:
        rig.close()
    assert summary.transitions[-1][:2] == ("RUNNING", "READY")
    assert summary.state == "READY" and "final state READY" in summary.line()
    assert summary.run_state == "RUNNING"  # what the bench reports: the run was still running at its end


def test_lockstep_silence_before_the_time_master_answered_is_judged_against_ready_timeout():
    """Fact: until the time master has stepped on the service's commands (fewer than two cycles run), a
    quiet master is a BUS fault only after ready_timeout (2 s; a simulator without a controller steps every
    command_timeout, 1 s); once it has answered, lockstep_timeout (0.5 s) applies again."""
    from hil.service import safety
    from hil.service.state import Fault

    lim = safety.Limits.from_config(config(), 1e-3)
    assert safety.lockstep_silence(7, 1.5, lim, answered=False) is None
    assert safety.lockstep_silence(7, 2.0, lim, answered=False).fault == Fault.BUS
    assert safety.lockstep_silence(7, 0.5, lim, answered=True).fault == Fault.BUS
