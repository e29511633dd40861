"""The facts that make the test rigs (tests/rigs.py) fair judges: the scripted fake drive's frames pass the
controller's own checks, the virtual-hardware rig reaches RUNNING and tracks, the config helper reaches the
ServiceConfig; every frame the simulator sends passes cantools' own E2E profile 2 check and the scripted
third-party client's frames are accepted by the simulator."""

from __future__ import annotations

import math
from dataclasses import replace

import can
import pytest
from rigs import DT, FakeRig, Rig, ScriptedClient, config, fresh_channel, scenario

from hil.protocol import messages as M


def test_fake_drive_frames_pass_the_controllers_checks():
    """Fact: every frame of the scripted fake drive is accepted by the service's own Receiver, and the fake's
    drivers follow READY then ENABLE like the CiA 402-like firmware."""
    cfg = config()
    r = FakeRig(cfg)
    try:
        r.to_running()
        assert r.svc.rx.totals()["crc"] == 0 and r.svc.e2e_failures == 0
        assert r.fake.st.motor == M.DriverState.ENABLED and r.fake.st.clutch == M.DriverState.ENABLED
    finally:
        r.close()


def test_virtual_hardware_rig_reaches_running_and_tracks():
    """Fact: against the virtual hardware the service goes INIT -> READY -> RUNNING by itself (enable auto)
    and tracks a 30 rad/s step to within a few rad/s (encoder quantisation 1.5 rad/s)."""
    cfg = config()
    rig = Rig(cfg, scenario("step"))
    try:
        rig.step(800)
        names = [(a, b) for a, b, _ in rig.svc.sm.transitions]
        assert names[:2] == [(M.ControllerState.INIT, M.ControllerState.READY),
                             (M.ControllerState.READY, M.ControllerState.RUNNING)]
        w_o = rig.col("w_o")
        assert abs(w_o[-100:].mean() - 30.0) < 3.0
        assert rig.svc.fault == M.ControllerFault.NONE
    finally:
        rig.close()


def test_scripted_config_helper_applies_service_keys():
    """Fact: the test helper's dotted service keys reach the ServiceConfig."""
    cfg = config({"watchdog.stale_timeout": 0.007, "safe_stop.torque_ramp": 0.0})
    assert cfg.service.watchdog.stale_timeout == 0.007 and cfg.service.torque_ramp == 0.0
    assert math.isclose(cfg.service.period, DT)
    assert replace(cfg.service, rate_hz=500.0).period == pytest.approx(2e-3)


def _rig(cfg_name: str = "paper-viscous"):
    from conftest import config_path
    from firmware_sim.hardware import VirtualHardware
    from hil.config import load_config

    ch = fresh_channel()
    hw_bus = can.Bus(interface="virtual", channel=ch)
    client = ScriptedClient(can.Bus(interface="virtual", channel=ch))
    cfg = load_config(config_path(cfg_name))
    return VirtualHardware(cfg, hw_bus), client, hw_bus


def test_every_simulator_frame_passes_cantools_profile2_check():
    """Fact: MotorFb, EncoderFb, ClutchFb and Sync from the simulator carry a CRC and counter that
    cantools' own AUTOSAR profile 2 computes, counters advancing by one per frame of each message."""
    hw, client, hw_bus = _rig()
    try:
        hw.start()
        for _ in range(40):
            client.read()
            client.command(0.0, 0.0)
            hw.step()
        client.read()
        assert client.crc_failures == []
        names = {n for n, _, _ in client.frames}
        assert names == {"MotorFb", "EncoderFb", "ClutchFb", "Sync"}
        for name in names:
            counters = [sig[f"{name}_counter"] for n, sig, _ in client.frames if n == name]
            assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:])), name
    finally:
        hw_bus.shutdown()
        client.bus.shutdown()


def test_client_frames_are_accepted_by_the_simulator():
    """Fact: frames built by plain cantools + profile 2 are accepted by the drivers (no E2E failure),
    so the simulator and a third-party tool agree on the wire format."""
    hw, client, hw_bus = _rig()
    try:
        hw.start()
        client.request("READY", "READY")
        client.command(0.0, 0.0)
        hw.step()
        assert hw.rx.totals() == {k: 0 for k in hw.rx.totals()}
        assert hw.commands == 1
        assert hw.motor.state.name == "READY" and hw.clutch.state.name == "READY"
    finally:
        hw_bus.shutdown()
        client.bus.shutdown()
