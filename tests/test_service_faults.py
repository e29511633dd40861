"""The service's faults and safe stop, in lockstep on an in-process virtual bus: against the virtual
hardware (firmware_sim, faults injected by its schedule) and against the scripted fake drive."""

from __future__ import annotations

import math
import time

import can
import pytest
from rigs import FakeRig, Rig, channel, config, scenario

from hil.protocol import messages as M
from hil.service.reference import ConstantReference, SupervisorReference
from hil.service.service import Service
from hil.service.state import Fault, State
from hil.service.telemetry import MemoryTelemetry

RUN_30 = {"reference": {"steps": [[0.0, 30.0]]}, "duration": 2.0}


def cmd_index_of_trip(rig) -> int:
    """Index (in the rig's list of sent DriveCmds) of the cycle whose command followed the trip."""
    state = rig.col("state")
    k = next(i for i, s in enumerate(state) if s >= float(State.FAULT))
    return k


@pytest.mark.parametrize("nodes", [("MotorDriver",), ("MotorDriver", "Encoder", "ClutchDriver")])
def test_silent_feedback_zeroes_torque_within_the_staleness_limit_and_one_cycle(nodes):
    """Fact (issue 12.5, the default limits, lockstep): MotorFb silenced (or all feedback: motor driver,
    encoder node, clutch driver) while running -> the DriveCmd torque is exactly 0 within
    watchdog.stale_timeout (80 ms) + one cycle of the last good MotorFb (the 2 ms ramp's second step; all
    silent: ClutchFb, sent every 10 ms, had its last frame earlier and goes stale first), never again non-zero;
    the service latches STALE_FEEDBACK, then SAFE_STOP with the clutch released, and says so in its
    heartbeat."""
    t_loss = 0.3
    faults = [{"kind": "silence", "node": n, "start": t_loss} for n in nodes]
    rig = Rig(config(), scenario({**RUN_30, "faults": faults}))
    try:
        lim = rig.svc.lim
        stale = lim.stale_of("MotorFb")
        rig.step(int(t_loss / 1e-3) - 1)
        assert rig.svc.driving and abs(rig.cmds[-1].tau_m_cmd) > 0.0
        loss_cycle = rig.hw.cycle + 1  # the first cycle whose MotorFb is missing
        rig.step(stale.cycles + 10)
        cycles = list(rig.col("cycle"))
        tau = [c.tau_m_cmd for c in rig.cmds]
        k_loss = cycles.index(loss_cycle)
        assert all(abs(v) > 0 for v in tau[k_loss - 3:k_loss])  # torque flowed before the loss
        zero_at = next(k for k in range(k_loss, len(tau)) if tau[k] == 0.0)
        since_last_good = (cycles[zero_at] - (loss_cycle - 1)) * 1e-3
        assert since_last_good <= stale.seconds + 1e-3 + 1e-9, f"torque zero {since_last_good * 1e3:.0f} ms after"
        if nodes == ("MotorDriver",):  # the limit itself, to the cycle: the trip, then the ramp's 2 cycles
            assert all(abs(v) > 0 for v in tau[k_loss:k_loss + stale.cycles - 1])
            assert cycles[zero_at] - (loss_cycle - 1) == stale.cycles + lim.ramp_cycles - 1
            assert f"MotorFb missing for {stale.seconds * 1e3:.0f} ms" in rig.svc.sm.fault_reason
        assert all(v == 0.0 for v in tau[zero_at:])
        assert rig.svc.fault == Fault.STALE_FEEDBACK
        assert rig.svc.state == State.SAFE_STOP
        assert rig.cmds[-1].clutch_mode == M.ClutchMode.RELEASE and rig.cmds[-1].motor_mode == M.MotorMode.OFF
        assert rig.heartbeats[-1].controller_state == M.ControllerState.SAFE_STOP
        assert rig.heartbeats[-1].controller_fault == M.ControllerFault.STALE_FEEDBACK
    finally:
        rig.close()


def test_torque_ramps_to_zero_within_the_configured_time():
    """Fact: with safe_stop.torque_ramp = 10 ms the torque command after a trip falls linearly to exactly 0
    within 10 cycles, never grows, and the clutch goes to its safe state (hold here) at once."""
    cfg = config({"safe_stop.torque_ramp": 0.01}, clutch={"safe_state": "hold"})
    r = FakeRig(cfg, ConstantReference(20.0))
    try:
        r.to_running()
        r.step(20, w_m=5.0, w_f=5.0)
        tau0 = r.fake.cmds[-1].tau_m_cmd
        assert tau0 > 0.5
        n0 = len(r.fake.cmds)
        r.step(1, w_m=5.0, w_f=5.0, encoder_status=M.EncoderStatus.FAULT)
        r.step(12, w_m=5.0, w_f=5.0)
        ramp = [c.tau_m_cmd for c in r.fake.cmds[n0:]]
        assert all(b <= a + 1e-12 for a, b in zip(ramp, ramp[1:]))
        k0 = ramp.index(0.0)
        assert k0 <= 10
        assert ramp[0] == pytest.approx(tau0 * 0.9, abs=2e-3)  # first step of a 10-cycle linear ramp
        assert all(c.clutch_mode == M.ClutchMode.HOLD for c in r.fake.cmds[n0:])
        assert r.svc.fault == Fault.DRIVER_FAULT and r.svc.state == State.SAFE_STOP
    finally:
        r.close()


def test_bad_crc_frame_is_never_used():
    """Fact: a MotorFb with a wrong CRC carrying an absurd speed (600 rad/s, beyond the overspeed trip) is never
    used: no overspeed trip, the telemetry never shows it, the failure is counted; the good frames go on."""
    r = FakeRig(config(), ConstantReference(10.0))
    try:
        r.to_running()
        for k in range(30):
            if k % 3 == 1:
                # the good frame of this cycle is replaced by a corrupted copy with another value
                r.fake.frames(w_m=600.0, w_f=1.0, bad_crc=("MotorFb",))
                r.svc.cycle()
                r.fake.read()
            else:
                r.step(w_m=2.0, w_f=1.0)
        w_m = r.col("w_m")
        assert w_m.max() < 10.0
        assert r.svc.fault != Fault.OVERSPEED
        assert r.svc.rx.stats("MotorFb").crc == 10
        assert r.svc.e2e_failures >= 10
    finally:
        r.close()


def test_e2e_failures_beyond_threshold_trip():
    """Fact: a corrupted MotorFb CRC on every 3rd frame (virtual hardware fault injection; the frame after
    each is refused too, its counter jumps) never makes MotorFb stale but trips E2E once e2e_errors failures
    fall within e2e_window_s; torque ramps to zero."""
    scn = scenario({**RUN_30, "faults": [{"kind": "corrupt_crc", "message": "MotorFb", "every": 3, "start": 0.2}]})
    rig = Rig(config({"watchdog.e2e_errors": 4, "watchdog.e2e_window_s": 0.1}), scn)
    try:
        rig.step(199)
        assert rig.svc.state == State.RUNNING
        rig.step(20)
        assert rig.svc.fault == Fault.E2E
        assert rig.cmds[-1].tau_m_cmd == 0.0
    finally:
        rig.close()


def test_overspeed_trips():
    """Fact: |w_m| above watchdog.overspeed x motor.speed_max trips OVERSPEED in that very cycle."""
    cfg = config()
    trip = cfg.service.watchdog.overspeed * cfg.motor.speed_max
    r = FakeRig(cfg, ConstantReference(10.0))
    try:
        r.to_running()
        r.step(5, w_m=trip - 1.0, w_f=0.0)
        assert r.svc.state == State.RUNNING
        r.step(1, w_m=trip + 1.0, w_f=0.0)
        assert r.svc.fault == Fault.OVERSPEED and r.svc.state in (State.FAULT, State.SAFE_STOP)
    finally:
        r.close()


def test_willis_mismatch_trips_after_its_cycles():
    """Fact: w_o off a*w_m + b*w_f by more than willis_tolerance (+2 %) trips WILLIS after willis_cycles
    consecutive cycles, not before; a mismatch within tolerance never trips."""
    cfg = config({"watchdog.willis_cycles": 5, "watchdog.willis_tolerance": 3.0})
    r = FakeRig(cfg, ConstantReference(10.0))
    try:
        r.to_running()
        r.step(50, w_m=20.0, w_f=10.0, w_o=12.5 + 2.5)  # 2.5 rad/s off: within 3 + 2 %
        assert r.svc.state == State.RUNNING
        r.step(4, w_m=20.0, w_f=10.0, w_o=12.5 + 8.0)
        assert r.svc.state == State.RUNNING
        r.step(1, w_m=20.0, w_f=10.0, w_o=12.5 + 8.0)
        assert r.svc.fault == Fault.WILLIS
    finally:
        r.close()


def test_stuck_output_encoder_on_virtual_hardware_is_a_willis_fault():
    """Fact: the output encoder stuck (status OK, speed frozen at 0: a silent failure) while the drive runs at
    30 rad/s is caught by the Willis plausibility check."""
    scn = scenario({**RUN_30, "faults": [{"kind": "stick_encoder", "channel": "w_o", "start": 0.6}]})
    rig = Rig(config(), scn)
    try:
        rig.step(599)
        assert rig.svc.state == State.RUNNING
        rig.step(30)
        assert rig.svc.fault == Fault.WILLIS
    finally:
        rig.close()


def test_reset_only_once_the_cause_is_gone():
    """Fact: after an overspeed trip a reset (SIGUSR1 path: request_reset) is refused while |w_m| is above
    motor.speed_max, accepted once below; the service then returns to RUNNING by itself (enable auto)."""
    cfg = config()
    trip = cfg.service.watchdog.overspeed * cfg.motor.speed_max
    r = FakeRig(cfg, ConstantReference(10.0))
    try:
        r.to_running()
        r.step(1, w_m=trip + 5.0)
        assert r.svc.fault == Fault.OVERSPEED
        r.step(5, w_m=trip - 5.0)  # below the trip but above speed_max: still present
        r.svc.request_reset("test reset")
        r.step(1, w_m=trip - 5.0)
        assert r.svc.state == State.SAFE_STOP and r.svc.fault == Fault.OVERSPEED
        r.svc.request_reset("test reset")
        r.step(1, w_m=10.0)
        assert r.svc.state in (State.INIT, State.READY, State.RUNNING) and r.svc.fault == Fault.NONE
        r.to_running(w_m=10.0)
        assert r.svc.state == State.RUNNING
        reasons = [why for _, _, why in r.svc.sm.transitions]
        assert any("reset: cause gone" in why for why in reasons)
    finally:
        r.close()


def test_driver_fault_reset_sends_fault_reset_and_verifies():
    """Fact: a motor driver FAULT trips DRIVER_FAULT; a reset sends a FAULT_RESET edge to that driver; while
    the driver refuses (its cause present) the reset is refused after reset_timeout and the fault stays
    latched; once the driver clears, the next reset returns the service to RUNNING."""
    r = FakeRig(config({"watchdog.reset_timeout": 0.01}), ConstantReference(10.0))
    try:
        r.to_running()
        r.fake.motor_fault(M.MotorFault.OVERTEMP)
        r.fake.fault_cause_present = True
        r.step(3, w_m=5.0)
        assert r.svc.fault == Fault.DRIVER_FAULT
        r.svc.request_reset("test")
        r.step(15, w_m=5.0)
        assert any(q.motor_request == M.DriverRequest.FAULT_RESET for q in r.fake.requests)
        assert r.svc.state == State.SAFE_STOP and r.svc.fault == Fault.DRIVER_FAULT
        r.fake.fault_cause_present = False
        r.svc.request_reset("test")
        r.step(3, w_m=5.0)
        assert r.fake.st.motor != M.DriverState.FAULT
        r.to_running(w_m=5.0)
        assert r.svc.state == State.RUNNING and r.svc.fault == Fault.NONE
    finally:
        r.close()


def test_virtual_driver_fault_window_reset_refused_then_accepted():
    """Fact: an injected motor driver fault (virtual hardware, window 0.3-0.5 s) trips DRIVER_FAULT; a reset
    inside the window is refused (the driver refuses its FAULT_RESET), one after it is accepted and the
    drive runs again."""
    scn = scenario({**RUN_30, "faults": [{"kind": "driver_fault", "node": "MotorDriver", "fault": "OVERTEMP",
                                          "start": 0.3, "end": 0.5}]})
    rig = Rig(config(), scn)
    try:
        rig.step(320)
        assert rig.svc.fault == Fault.DRIVER_FAULT
        rig.svc.request_reset("test")
        rig.step(150)
        assert rig.svc.fault == Fault.DRIVER_FAULT
        rig.step(60)  # past the window
        rig.svc.request_reset("test")
        rig.run_until(lambda: rig.svc.driving, 300)
        assert rig.svc.fault == Fault.NONE
    finally:
        rig.close()


def test_lost_sync_in_lockstep_ends_in_the_safe_state():
    """Fact: in lockstep, no Sync for lockstep_timeout (the time master is gone) -> BUS fault, SAFE_STOP at once,
    the last DriveCmd has zero torque, motor OFF and the clutch in its safe state."""
    rig = Rig(config({"watchdog.lockstep_timeout": 0.05}), scenario(RUN_30))
    try:
        rig.step(200)
        assert rig.svc.driving
        # the time master stops: the hardware is not advanced any more (its last Sync is taken first)
        assert rig.svc.cycle() is True
        rig.hw.poll()
        t_end = time.perf_counter() + 2.0  # ends at SAFE_STOP (after 0.05 s); room for a VM stall
        while time.perf_counter() < t_end and rig.svc.state != State.SAFE_STOP:
            assert rig.svc.cycle() is False
            time.sleep(0.005)
        rig._spy()
        assert rig.svc.state == State.SAFE_STOP and rig.svc.fault == Fault.BUS
        last = rig.cmds[-1]
        assert last.tau_m_cmd == 0.0 and last.motor_mode == M.MotorMode.OFF
        assert last.clutch_mode == M.ClutchMode.RELEASE
        assert rig.heartbeats[-1].controller_fault == M.ControllerFault.BUS
    finally:
        rig.close()


def test_lockstep_run_loop_lost_sync_ends_safe():
    """Fact: the blocking lockstep loop (Service.run, as across processes) trips BUS and commands the safe
    state when the time master falls silent, without waiting for a Sync that never comes."""
    scn = scenario({**RUN_30, "faults": [{"kind": "silence", "node": "TimeMaster", "start": 0.1}]})
    from threading import Thread

    cfg = config({"watchdog.lockstep_timeout": 0.1})
    rig = Rig(cfg, scn)
    stop_hw = []

    def hardware():
        # the time master steps whenever a DriveCmd came (run_lockstep's rule), until it is silenced
        from firmware_sim.runtime import StopFlag as HwStop, run_lockstep

        flag = HwStop()
        stop_hw.append(flag)
        run_lockstep(rig.hw, stop=flag, command_timeout=0.05, cycles=400)

    try:
        th = Thread(target=hardware, daemon=True)
        from hil.service.service import StopFlag

        stop = StopFlag()
        # run until the fault is latched, then stop
        import threading

        def watcher():
            t_end = time.perf_counter() + 5.0
            while time.perf_counter() < t_end and rig.svc.state != State.SAFE_STOP:
                time.sleep(0.01)
            stop.set("test done")

        th.start()
        threading.Thread(target=watcher, daemon=True).start()
        summary = rig.svc.run(stop)
        stop_hw[0].set()
        th.join(2.0)
        rig._spy()
        assert summary.fault == "BUS"
        assert rig.cmds[-1].tau_m_cmd == 0.0 and rig.cmds[-1].motor_mode == M.MotorMode.OFF
    finally:
        rig.close()


def _backstop(after: float = 20.0):
    """A stop flag a timer sets after ``after`` s: a run that would never end fails its test instead of
    hanging the suite (the reason "backstop" is never the one a test expects)."""
    import threading

    from hil.service.loops import StopFlag

    flag = StopFlag()
    timer = threading.Timer(after, flag.set, args=("backstop",))
    timer.daemon = True
    timer.start()
    return flag


def test_lockstep_run_without_a_time_master_ends_after_time_master_timeout():
    """Fact: a lockstep run with no time master on the bus (no Sync ever) latches STALE_FEEDBACK in SAFE_STOP at
    ready_timeout and ends by itself at time_master_timeout wall seconds, its reason naming the key, although
    its duration (30 s of service time) never began: a duration cannot hold a run without a clock open."""
    cfg = config({"watchdog.ready_timeout": 0.1, "watchdog.lockstep_timeout": 0.1,
                  "watchdog.time_master_timeout": 0.3})
    bus = can.Bus(interface="virtual", channel=channel("no-master"))
    try:
        svc = Service(cfg, bus, ConstantReference(10.0), clock="lockstep", telemetry=MemoryTelemetry())
        t0 = time.perf_counter()
        summary = svc.run(_backstop(), duration=30.0)
        wall = time.perf_counter() - t0
    finally:
        bus.shutdown()
    assert summary.cycles == 0 and summary.state == "SAFE_STOP" and summary.fault == "STALE_FEEDBACK"
    assert summary.reason.startswith("time master lost: no Sync for ") and "since the start" in summary.reason
    assert "service.watchdog.time_master_timeout 0.3 s" in summary.reason
    assert 0.3 <= wall < 0.3 + 2.0  # ends at the timeout; room for a VM stall, never the 30 s


def test_lockstep_run_whose_time_master_falls_silent_while_running_ends_in_the_safe_state():
    """Fact: the blocking lockstep loop whose time master falls silent while RUNNING trips BUS at
    lockstep_timeout, commands zero torque, motor OFF and the clutch's safe state, and ends by itself at
    time_master_timeout (its reason names the last Sync's cycle), inside a 30 s duration that could not
    elapse; every cycle run has its telemetry row."""
    from threading import Thread

    from firmware_sim.runtime import StopFlag as HwStop, run_lockstep

    scn = scenario({**RUN_30, "faults": [{"kind": "silence", "node": "TimeMaster", "start": 0.3}]})
    cfg = config({"watchdog.lockstep_timeout": 0.1, "watchdog.ready_timeout": 0.2,
                  "watchdog.time_master_timeout": 0.4})
    rig = Rig(cfg, scn)
    flag = HwStop()
    th = Thread(target=run_lockstep, args=(rig.hw,), kwargs={"stop": flag, "command_timeout": 0.05, "cycles": 1000},
                daemon=True)
    try:
        th.start()
        summary = rig.svc.run(_backstop(), duration=30.0)
        flag.set()
        th.join(2.0)
        rig._spy()
        assert summary.fault == "BUS" and summary.state == "SAFE_STOP" and summary.run_state == "SAFE_STOP"
        assert any(a == "RUNNING" and b == "FAULT" and "no Sync" in r for a, b, r in summary.transitions)
        assert summary.reason.startswith("time master lost: no Sync for ") and "since cycle " in summary.reason
        last = rig.cmds[-1]
        assert last.tau_m_cmd == 0.0 and last.motor_mode == M.MotorMode.OFF
        assert last.clutch_mode == M.ClutchMode.RELEASE
        assert summary.telemetry_rows == summary.cycles == len(rig.col("t")) > 250
    finally:
        flag.set()
        rig.close()


def test_supervisor_reference_run_stop_and_reset_edge():
    """Fact: with the supervisor as reference source (its frame watched like feedback) the service waits in
    READY for a RUN request, then tracks its w_ref; STOP ramps to zero and returns to READY; a FAULT_RESET
    edge resets a latched fault once the cause is gone."""
    r = FakeRig(config({"enable": "command"}), SupervisorReference())
    sup = r.fake.codec.endpoint("Supervisor")
    request = [M.SupervisorRequest.NONE, 0.0]

    def step(n=1, **frames):
        for _ in range(n):
            r.fake.bus.send(sup.encode(M.SupervisorRef(request[0], request[1])))
            r.step(1, **frames)

    try:
        step(20)
        assert r.svc.state == State.READY  # enable command: waits
        request[:] = [M.SupervisorRequest.RUN, 25.0]
        for _ in range(20):
            step()
        assert r.svc.driving
        assert r.col("w_ref")[-1] == pytest.approx(25.0, abs=0.02)
        assert r.fake.cmds[-1].tau_m_cmd > 0
        request[:] = [M.SupervisorRequest.STOP, 0.0]
        step(5)
        assert r.svc.state == State.READY and r.fake.cmds[-1].tau_m_cmd == 0.0
        request[:] = [M.SupervisorRequest.RUN, 25.0]
        step(10)
        assert r.svc.driving
        step(1, w_m=600.0)
        assert r.svc.fault == Fault.OVERSPEED
        step(3)
        request[:] = [M.SupervisorRequest.FAULT_RESET, 0.0]
        step(2)
        assert r.svc.fault == Fault.NONE
        request[:] = [M.SupervisorRequest.RUN, 25.0]
        step(10)
        assert r.svc.driving
    finally:
        r.close()


def test_supervisor_reference_stale_trips():
    """Fact: when the supervisor is the reference source its SupervisorRef is watched: frames stopping while
    running trip STALE_FEEDBACK after the longer of watchdog.stale_timeout and can.timeout_cycles of its 10 ms
    period (80 ms by default)."""
    ref = SupervisorReference()
    r = FakeRig(config(), ref)
    sup = r.fake.codec.endpoint("Supervisor")
    try:
        for _ in range(30):
            r.fake.bus.send(sup.encode(M.SupervisorRef(M.SupervisorRequest.RUN, 10.0)))
            r.step(1)
        assert r.svc.driving
        limit = r.svc.lim.stale_of("SupervisorRef").cycles
        assert limit == 80
        r.step(limit - 1)
        assert r.svc.state == State.RUNNING
        r.step(2)
        assert r.svc.fault == Fault.STALE_FEEDBACK
        assert "SupervisorRef" in r.svc.sm.fault_reason
    finally:
        r.close()


def test_enable_command_waits_for_a_run_request():
    """Fact: with service.enable = command the service stays READY (torque off) until a run request."""
    r = FakeRig(config({"enable": "command"}), ConstantReference(10.0))
    try:
        r.step(30)
        assert r.svc.state == State.READY and all(c.tau_m_cmd == 0.0 for c in r.fake.cmds)
        r.svc.request_run("test")
        r.to_running()
        r.step(2)
        assert r.fake.cmds[-1].tau_m_cmd > 0.0
    finally:
        r.close()


def test_strategy_exception_is_an_internal_fault():
    """Fact: a strategy raising inside update latches INTERNAL and ramps to zero: the loop goes on."""
    r = FakeRig(config(), ConstantReference(10.0))
    try:
        r.to_running()

        def boom(*a, **k):
            raise RuntimeError("solver exploded")

        r.svc.strategy.update = boom
        r.step(5)
        assert r.svc.fault == Fault.INTERNAL and r.fake.cmds[-1].tau_m_cmd == 0.0
        assert "solver exploded" in r.svc.sm.fault_reason
    finally:
        r.close()


def test_lockstep_runs_are_identical():
    """Fact: two lockstep runs of the same scenario give bit-identical telemetry (timing columns aside)."""
    scn = scenario("load-step")
    cols = ("w_m", "w_f", "w_o", "tau_cmd", "tau_m", "i_cmd", "i_clutch", "T_c", "E", "state")
    out = []
    for _ in range(2):
        rig = Rig(config(), scn)
        try:
            rig.step(400)
            out.append({c: rig.col(c).copy() for c in cols})
        finally:
            rig.close()
    for c in cols:
        assert (out[0][c] == out[1][c]).all() or (math.isnan(out[0][c]).all() and math.isnan(out[1][c]).all()), c


def test_open_loop_scenario_bypasses_the_strategy():
    """Fact: an open-loop scenario drives the motor torque and the clutch coupling directly through CAN: the
    torque command is the scenario's, the coil current the clutch map's inverse of its coupling."""
    scn = scenario("fig3-5")
    rig = Rig(config(), scn)
    try:
        rig.step(300)
        d = rig.tel.columns_dict()
        running = d["state"] == float(State.RUNNING)
        assert running.sum() > 250
        k = int(max(i for i in range(len(running)) if running[i]))
        assert rig.cmds[k].tau_m_cmd == pytest.approx(1.0, abs=1e-3)
        assert d["i_cmd"][k] == pytest.approx(rig.svc.cmap.for_coupling(0.05, 0.0), abs=1e-3)
    finally:
        rig.close()


def test_telemetry_is_flushed_on_a_fault(tmp_path):
    """Fact: streamed CSV telemetry is on disk up to the cycle of a trip at the moment the fault latches (the
    transition flushes it), even with a flush interval longer than the run."""
    from hil.analysis.telemetry import read_csv
    from hil.service.telemetry import CsvTelemetry

    path = str(tmp_path / "t.csv")
    r = FakeRig(config(), ConstantReference(10.0), telemetry=CsvTelemetry(path, flush_rows=100_000))
    try:
        r.to_running()
        r.step(20, w_m=5.0, w_f=5.0)
        r.step(1, w_m=600.0)  # overspeed: trips this cycle
        tel = read_csv(path)
        assert len(tel["t"]) == r.svc.cycles_run - 1  # every row before the trip cycle's own row
        assert tel["state"][-1] == float(State.RUNNING)
    finally:
        r.close()
    assert len(read_csv(path)["t"]) == r.svc.cycles_run


def test_raw_can_log_records_both_directions(tmp_path):
    """Fact: with a CAN recorder the service writes every frame it received and sent (decodable with the
    project's checks: no failures)."""
    from hil.protocol.recording import CanRecorder, decode_log

    path = str(tmp_path / "run.log")
    rec = CanRecorder(path)
    rig = Rig(config(), scenario(RUN_30), can_log=rec)
    try:
        rig.step(50)
    finally:
        rig.close()
    frames = list(decode_log(path))
    names = {f.name for f in frames}
    assert {"MotorFb", "EncoderFb", "ClutchFb", "Sync", "DriveCmd", "StateRequest", "CtrlHeartbeat"} <= names
    assert sum(1 for f in frames if f.name == "DriveCmd") >= 50
    assert all(f.failure is None for f in frames if f.name in ("MotorFb", "DriveCmd"))


def test_wall_clock_sync_option_sends_one_sync_per_cycle():
    """Fact: with service.sync the wall-clock service starts each cycle with a Sync carrying its cycle number."""
    from hil.clock import Tick

    r = FakeRig(config({"sync": True}), ConstantReference(0.0), clock="wall")
    try:
        ep = r.fake.ep
        for k in range(5):
            r.fake.frames(sync=False)
            r.svc.cycle(Tick(k, k * 1e-3, 0.0, 0))
        seen = []
        while True:
            msg = r.fake.bus.recv(0)
            if msg is None:
                break
            p = ep.check(msg)
            if isinstance(p, M.Sync):
                seen.append(p.cycle)
        assert seen == [0, 1, 2, 3, 4]
    finally:
        r.close()
