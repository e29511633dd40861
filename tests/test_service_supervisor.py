"""SupervisorRef's rules (docs/wire-contract.md, "SupervisorRef"): obeyed only with `--supervisor`; its
timeout and reset rules, in lockstep against the scripted fake drive."""

from __future__ import annotations

import can
from rigs import FakeRig, config

from hil.protocol import messages as M
from hil.service.reference import ConstantReference, SupervisorReference
from hil.service.state import Fault, State

R = M.SupervisorRequest


def _sup(r: FakeRig):
    return r.fake.codec.endpoint("Supervisor")


def _send(r: FakeRig, sup, request, w=0.0):
    r.fake.bus.send(sup.encode(M.SupervisorRef(request, w)))


def test_without_supervisor_its_frames_are_ignored_and_counted():
    """Fact: a service started without --supervisor (a constant reference) ignores SupervisorRef from any node:
    STOP does not stop it, a FAULT_RESET edge does not clear a latched STALE_FEEDBACK, a bad-CRC SupervisorRef is
    no E2E failure of the service; every such frame is counted (link.supervisor_ignored)."""
    r = FakeRig(config(), ConstantReference(10.0))
    sup = _sup(r)
    try:
        r.to_running()
        for _ in range(20):
            _send(r, sup, R.STOP)
            r.step(1)
        assert r.svc.driving and r.svc.state == State.RUNNING
        r.step(r.svc.lim.stale_of("MotorFb").cycles + 1, motor=False)  # MotorFb lost: STALE_FEEDBACK latches
        assert r.svc.fault == Fault.STALE_FEEDBACK
        r.step(5)  # the cause is gone: a reset would now be accepted
        for req in (R.NONE, R.FAULT_RESET, R.NONE, R.FAULT_RESET, R.RUN):
            _send(r, sup, req)
            r.step(1)
        assert r.svc.fault == Fault.STALE_FEEDBACK and r.svc.state == State.SAFE_STOP
        bad = sup.encode(M.SupervisorRef(R.FAULT_RESET, 0.0))
        bad = can.Message(arbitration_id=bad.arbitration_id, is_extended_id=False,
                          data=bytes([bad.data[0] ^ 0x5A]) + bytes(bad.data[1:]))
        e2e_before = r.svc.e2e_failures
        r.fake.bus.send(bad)
        r.step(1)
        assert r.svc.e2e_failures == e2e_before
        assert r.svc.link.supervisor_ignored == 26
        assert r.svc.rx.stats("SupervisorRef").received == 0  # never even checked
    finally:
        r.close()


def test_watched_supervisor_is_not_waited_for_and_its_silence_is_no_fault_while_stopped():
    """Fact: with --supervisor (watch) INIT goes READY without any SupervisorRef (it is not feedback) and READY
    stays fault-free however long the supervisor is silent (past ready_timeout 2 s); a RUN request runs; after a
    STOP the supervisor going quiet is still no fault."""
    r = FakeRig(config(), SupervisorReference())
    sup = _sup(r)
    try:
        r.step(2500)  # 2.5 s, past ready_timeout, not one SupervisorRef
        assert r.svc.state == State.READY and r.svc.fault == Fault.NONE
        for _ in range(20):
            _send(r, sup, R.RUN, 15.0)
            r.step(1)
        assert r.svc.driving
        for _ in range(5):
            _send(r, sup, R.STOP)
            r.step(1)
        assert r.svc.state == State.READY
        r.step(500)
        assert r.svc.state == State.READY and r.svc.fault == Fault.NONE
        assert all(c.tau_m_cmd == 0.0 for c in r.fake.cmds[-400:])
    finally:
        r.close()


def test_watched_supervisor_silent_while_running_stops_safely_and_a_reset_needs_no_supervisor():
    """Fact: a watched supervisor silent while running (80 ms: the longer of watchdog.stale_timeout and
    can.timeout_cycles x its 10 ms) latches
    STALE_FEEDBACK naming the supervisor; the torque ramps to exactly 0 and the service reaches SAFE_STOP. A reset
    is accepted with the supervisor still silent (a stopped drive does not need it), the drive then stays READY
    (no run on a silent supervisor, however enable auto wants to run) and runs again on the supervisor's RUN."""
    r = FakeRig(config(), SupervisorReference())
    sup = _sup(r)
    try:
        for _ in range(40):
            _send(r, sup, R.RUN, 15.0)
            r.step(1)
        assert r.svc.driving and r.fake.cmds[-1].tau_m_cmd != 0.0
        r.step(r.svc.lim.stale_of("SupervisorRef").cycles + 10)
        assert r.svc.fault == Fault.STALE_FEEDBACK and "supervisor silent while running" in r.svc.sm.fault_reason
        assert r.svc.state == State.SAFE_STOP and r.fake.cmds[-1].tau_m_cmd == 0.0
        r.svc.request_reset("test reset")
        r.step(300)
        assert r.svc.fault == Fault.NONE and r.svc.state == State.READY
        assert all(c.tau_m_cmd == 0.0 for c in r.fake.cmds[-290:])
        for _ in range(30):
            _send(r, sup, R.RUN, 15.0)
            r.step(1)
        assert r.svc.driving
    finally:
        r.close()


def test_hold_supervisor_one_shot_commands():
    """Fact: with --supervisor hold a one-shot RUN (a few frames, then silence) keeps the drive running on that
    reference; a one-shot STOP stops it; after a silence longer than its timeout a repeated one-shot request is a
    new edge: a FAULT_RESET refused while the cause was present is accepted the second time."""
    r = FakeRig(config(), SupervisorReference(hold=True))
    sup = _sup(r)

    def one_shot(req, w=0.0):
        for _ in range(3):
            _send(r, sup, req, w)
            r.step(1)
        r.step(r.svc.lim.stale_of("SupervisorRef").cycles + 10)  # silent longer than its timeout (80 ms)

    try:
        r.step(20)
        one_shot(R.RUN, 12.0)
        r.step(300)
        assert r.svc.driving and r.col("w_ref")[-1] == 12.0
        one_shot(R.STOP)
        assert r.svc.state == State.READY and r.fake.cmds[-1].tau_m_cmd == 0.0
        one_shot(R.RUN, 12.0)
        assert r.svc.driving
        r.step(r.svc.lim.stale_of("MotorFb").cycles + 1, motor=False)
        assert r.svc.fault == Fault.STALE_FEEDBACK
        for _ in range(3):  # FAULT_RESET while MotorFb is still missing: refused
            _send(r, sup, R.FAULT_RESET)
            r.step(1, motor=False)
        assert r.svc.fault == Fault.STALE_FEEDBACK
        r.step(r.svc.lim.stale_of("SupervisorRef").cycles + 10)  # silent longer than its timeout
        one_shot(R.FAULT_RESET)  # the same request again, after a silence: an edge, accepted
        assert r.svc.fault == Fault.NONE
    finally:
        r.close()
