"""Fails safe, measured (issue 12.5, docs/safety.md): with the limits nested inside the drives' command
timeout, a controller frozen while the plant runs on is stopped by the motor driver within that timeout and
latched; the controller, once it runs again, notices, holds the fault, and only a reset drives again. In
lockstep (in process, to the cycle) and on the wall clock (`hil run` SIGSTOP'd against `firmware-sim` in
another process). All feedback silent: tests/test_service_faults.py (the staleness limit + one cycle)."""

from __future__ import annotations

import csv
import re
import signal
import time

from conftest import edited
from rigs import Rig, config, scenario, wall_run

from hil.service.state import Fault, State

RUN_30 = {"reference": {"steps": [[0.0, 30.0]]}, "duration": 5.0}


def test_a_frozen_controller_in_lockstep_is_stopped_by_the_drive_then_held_until_a_reset():
    """Fact (the default limits, lockstep: a frozen controller is one that stops sending while the plant runs
    on): the motor driver latches CMD_TIMEOUT drivers.motor.watchdog_timeout (100 ms) after the last DriveCmd,
    to the period, its delivered torque under 1 % one period later; when the controller runs again it latches
    DRIVER_FAULT, sends torque 0 and stays latched (300 cycles, the drive latched too) until a reset, whose
    FAULT_RESET clears the drive and the service drives again."""
    rig = Rig(config(), scenario(RUN_30))
    try:
        rig.step(300)
        hw, svc = rig.hw, rig.svc
        assert svc.driving and abs(rig.cmds[-1].tau_m_cmd) > 0.1
        t_last = hw.t - hw.period  # the last DriveCmd acted from here (consumed before the last advance)
        tau_before = hw.plant.tau_m
        timeout = hw.drivers.motor.watchdog_timeout
        torque = rig.freeze(round(timeout / hw.period) + 20)  # frozen: the plant runs on, no DriveCmd
        trip = next(tr for tr in hw.transitions if tr.node == "MotorDriver" and tr.new == "FAULT")
        assert "CMD_TIMEOUT" in trip.reason
        assert t_last + timeout - 1e-9 <= trip.t <= t_last + timeout + hw.period + 1e-9
        after = [tau for t, tau in torque if t >= trip.t + hw.period - 1e-9]
        assert after and all(abs(tau) < 0.01 * abs(tau_before) for tau in after)
        rig.step(5)  # the controller runs again
        assert svc.fault == Fault.DRIVER_FAULT and "CMD_TIMEOUT" in svc.sm.fault_reason
        rig.step(300)
        assert svc.state == State.SAFE_STOP and hw.motor.state.name == "FAULT"
        assert all(c.tau_m_cmd == 0.0 for c in rig.cmds[-300:])
        svc.request_reset("test")
        rig.run_until(lambda: svc.driving, limit=1000)
        rig.step(20)
        assert svc.fault == Fault.NONE and hw.motor.state.name == "ENABLED" and abs(rig.cmds[-1].tau_m_cmd) > 0.0
    finally:
        rig.close()


def test_a_sigstopped_hil_run_is_stopped_by_the_drive_and_after_sigcont_held_until_a_reset(tmp_path, tmp_yaml):
    """Fact (wall clock, two processes over python-can-remote): `hil run` frozen by SIGSTOP for 1 s while
    driving -> firmware-sim's motor driver latches CMD_TIMEOUT its watchdog_timeout after the last command (in
    simulated time, to the period; it zeroes the torque); after SIGCONT the service's first cycle is lost time
    (measured after its read, so a stop that fell mid-cycle counts too: else the drive's CMD_TIMEOUT read in
    that cycle would be the first cause): INTERNAL latched, torque 0 from that cycle on and held (0.5 s, no
    RUNNING row), until SIGUSR1: the reset's FAULT_RESET clears the drive and the service is in control again.
    The limits here are nested as docs/safety.md says but above the 400 ms a CI VM stalls both processes by
    itself (staleness and lost time 0.5 s inside the drives' 0.6 s): the stall under test is the 1 s one."""
    cfg = tmp_yaml(edited(service={"watchdog": {"stale_timeout": 0.5, "lost_time": 0.5}},
                          drivers={"motor.watchdog_timeout": 0.6, "clutch.watchdog_timeout": 0.6}))
    csv_path = str(tmp_path / "run.csv")
    with wall_run(cfg, "--telemetry", csv_path, timeout=20) as run:
        proc, lines = run.proc, run.lines
        k = len(run.head) - 1
        time.sleep(0.3)
        proc.send_signal(signal.SIGSTOP)
        time.sleep(1.0)
        proc.send_signal(signal.SIGCONT)
        k = run.wait_for("-> FAULT: INTERNAL: lost time", after=k)
        lag_ms = float(re.search(r"lost time: ([0-9.]+) ms behind", lines[k]).group(1))
        time.sleep(0.5)
        assert not any("-> RUNNING" in ln or "-> INIT" in ln for ln in lines[k:]), "".join(lines[k:])
        proc.send_signal(signal.SIGUSR1)
        run.wait_for("in control", after=k)
        run.stop(signal.SIGTERM, timeout=20)
    sim_err = run.sim_err
    assert proc.returncode == 0, "".join(lines[-20:])
    trips = [ln for ln in sim_err.splitlines() if "MotorDriver: ENABLED -> FAULT" in ln]
    assert len(trips) == 1 and "CMD_TIMEOUT" in trips[0], sim_err[-2000:]
    silent_ms = float(re.search(r"no valid DriveCmd for ([0-9.]+) ms", trips[0]).group(1))
    assert 600.0 - 1e-6 <= silent_ms <= 601.0 + 1e-6
    assert any("MotorDriver: FAULT -> DISABLED (FAULT_RESET, CMD_TIMEOUT cleared)" in ln for ln in sim_err.splitlines())
    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    state = [float(r["state"]) for r in rows]
    tau = [float(r["tau_out"]) for r in rows]
    fault = [float(r["fault"]) for r in rows]
    k_fault = next(i for i, s in enumerate(state) if s >= float(State.FAULT))
    assert fault[k_fault] == float(Fault.INTERNAL) and lag_ms >= 950.0  # the stop, wherever in the cycle it fell
    k_again = next(i for i in range(k_fault, len(state)) if state[i] == float(State.RUNNING))
    t = [float(r["t"]) for r in rows]
    # held 0.5 s (by the cycles' own time: a loaded VM's late wake-ups skip cycles, so fewer rows), then reset
    assert all(v == 0.0 for v in tau[k_fault:k_again]) and t[k_again] - t[k_fault] >= 0.4
    assert any(v != 0.0 for v in tau[k_again:])
