"""Rigs for the service tests: the virtual hardware (firmware_sim) in lockstep on an in-process virtual bus,
and a scripted fake drive written with nothing but python-can and the codec (so a test can put any
value, any state and any broken frame on the bus, cycle by cycle). The facts checked here are the
rigs' own."""

from __future__ import annotations

import logging
import math
import uuid
from dataclasses import dataclass, replace

import can
import pytest
from conftest import edited, scenario_path

from hil.config import parse_config
from hil.protocol import messages as M
from hil.protocol.codec import get_codec
from hil.scenario import load_scenario, parse_scenario
from hil.service.reference import ConstantReference, ScenarioReference
from hil.service.service import Service
from hil.service.telemetry import MemoryTelemetry

DT = 1e-3


def channel(tag: str = "svc") -> str:
    return f"{tag}-{uuid.uuid4().hex[:8]}"


def config(service: dict | None = None, name: str = "paper-viscous", **sections):
    """A shipped config with `service:` keys (dotted: 'watchdog.stale_cycles') and other sections edited."""
    sections = dict(sections)
    if service:
        sections["service"] = service
    return parse_config(edited(name, **sections), source=f"{name}.yaml")


def scenario(data: dict | str):
    if isinstance(data, str):
        return load_scenario(scenario_path(data))
    base = {"name": "test", "duration": 1.0, "reference": 0.0, "load": 0.0}
    base.update(data)
    return parse_scenario(base, source="test-scenario")


class Rig:
    """Service + VirtualHardware in lockstep in one process (the bench's arrangement)."""

    def __init__(self, cfg, scn=None, reference=None, strategy=None, **service_kwargs):
        from firmware_sim.hardware import VirtualHardware
        from firmware_sim.transport import open_bus

        ch = channel("rig")
        self.cfg = cfg
        self.hw_bus = open_bus(cfg.can, interface="virtual", channel=ch, fast_virtual=True)
        self.svc_bus = can.Bus(interface="virtual", channel=ch)
        self.spy = can.Bus(interface="virtual", channel=ch)  # sees every frame on the bus
        self.hw = VirtualHardware(cfg, self.hw_bus, scn)
        self.tel = MemoryTelemetry()
        ref = reference if reference is not None else (ScenarioReference(scn) if scn is not None
                                                       else ConstantReference(0.0))
        self.svc = Service(cfg, self.svc_bus, ref, strategy=strategy, clock="lockstep", telemetry=self.tel,
                           **service_kwargs)
        self.rx = get_codec().receiver()  # a monitor: decodes everything the spy sees
        self.cmds: list[M.DriveCmd] = []  # every DriveCmd the service sent, in order
        self.requests: list[M.StateRequest] = []
        self.heartbeats: list[M.CtrlHeartbeat] = []
        self.svc.start()
        self.hw.start()

    def _spy(self) -> None:
        while True:
            msg = self.spy.recv(0)
            if msg is None:
                return
            p = self.rx.check(msg)
            if isinstance(p, M.DriveCmd):
                self.cmds.append(p)
            elif isinstance(p, M.StateRequest):
                self.requests.append(p)
            elif isinstance(p, M.CtrlHeartbeat):
                self.heartbeats.append(p)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.svc.cycle()
            self.hw.poll()
            self.hw.advance()
        self._spy()

    def run_until(self, cond, limit: int = 5000) -> int:
        for k in range(limit):
            if cond():
                return k
            self.step()
        raise AssertionError(f"condition not reached within {limit} cycles (state {self.svc.state.name})")

    def col(self, name: str):
        return self.tel.columns_dict()[name]

    def close(self) -> None:
        self.svc.close("test end")
        self._spy()
        for b in (self.hw_bus, self.svc_bus, self.spy):
            b.shutdown()


@dataclass
class FakeState:
    motor: M.DriverState = M.DriverState.DISABLED
    clutch: M.DriverState = M.DriverState.DISABLED
    motor_fault: M.MotorFault = M.MotorFault.NONE


class FakeDrive:
    """A scripted motor driver + clutch driver + encoder node + time master: python-can and codec calls only.

    Each ``frames(...)`` call sends one lockstep cycle: MotorFb, EncoderFb, ClutchFb (every cycle here, or
    as told) and Sync; the drivers follow StateRequest like CiA 402 (READY, ENABLE, FAULT_RESET edge)."""

    def __init__(self, cfg, ch: str):
        self.codec = get_codec()
        self.ep = self.codec.endpoint("MotorDriver", "ClutchDriver", "Encoder", "TimeMaster")
        self.bus = can.Bus(interface="virtual", channel=ch)
        self.cfg = cfg
        self.a, self.b = cfg.gear.a, cfg.gear.b
        self.st = FakeState()
        self.cycle = 0
        self.cmds: list[M.DriveCmd] = []
        self.requests: list[M.StateRequest] = []
        self.heartbeats: list[M.CtrlHeartbeat] = []
        self._last_req = (M.DriverRequest.NONE, M.DriverRequest.NONE)
        self.fault_cause_present = False

    def read(self) -> None:
        while True:
            msg = self.bus.recv(0)
            if msg is None:
                return
            p = self.ep.check(msg)
            if isinstance(p, M.DriveCmd):
                self.cmds.append(p)
            elif isinstance(p, M.StateRequest):
                self.requests.append(p)
                self._request(p)
            elif isinstance(p, M.CtrlHeartbeat):
                self.heartbeats.append(p)

    def _request(self, p: M.StateRequest) -> None:
        R, S = M.DriverRequest, M.DriverState
        prev_m, prev_c = self._last_req
        self._last_req = (p.motor_request, p.clutch_request)
        for who, req, prev in (("motor", p.motor_request, prev_m), ("clutch", p.clutch_request, prev_c)):
            s = getattr(self.st, who)
            if req == R.FAULT_RESET:
                if prev != R.FAULT_RESET and s == S.FAULT and not self.fault_cause_present:
                    setattr(self.st, who, S.DISABLED)
                    if who == "motor":
                        self.st.motor_fault = M.MotorFault.NONE
                continue
            if s == S.FAULT or req == R.NONE:
                continue
            if req == R.DISABLE:
                setattr(self.st, who, S.DISABLED)
            elif req == R.READY:
                setattr(self.st, who, S.READY)
            elif req == R.ENABLE and s in (S.READY, S.ENABLED):
                setattr(self.st, who, S.ENABLED)

    def motor_fault(self, code: M.MotorFault) -> None:
        self.st.motor = M.DriverState.FAULT
        self.st.motor_fault = code

    def frame(self, payload) -> can.Message:
        return self.ep.encode(payload)

    def send(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def frames(self, w_m: float = 0.0, w_f: float = 0.0, w_o: float | None = None, tau_m: float | None = None,
               i_clutch: float = 0.0, motor: bool = True, encoder: bool = True, clutch: bool = True,
               sync: bool = True, bad_crc: tuple[str, ...] = (), encoder_status=M.EncoderStatus.OK) -> None:
        """Send one cycle's frames (w_o default: Willis of w_m, w_f; tau_m default: the last command's)."""
        if w_o is None:
            w_o = self.a * w_m + self.b * w_f
        if tau_m is None:
            last = self.cmds[-1] if self.cmds else None
            on = last is not None and self.st.motor == M.DriverState.ENABLED and last.motor_mode == M.MotorMode.TORQUE
            tau_m = last.tau_m_cmd if on else 0.0
        out = []
        fault = self.st.motor_fault if self.st.motor == M.DriverState.FAULT else M.MotorFault.NONE
        if motor:
            out.append(("MotorFb", M.MotorFb(self.st.motor, w_m, tau_m, fault)))
        if encoder:
            out.append(("EncoderFb", M.EncoderFb(encoder_status, w_f, w_o)))
        if clutch:
            out.append(("ClutchFb", M.ClutchFb(self.st.clutch, i_clutch, M.ClutchFault.NONE)))
        if sync:
            out.append(("Sync", M.Sync(self.cycle % M.SYNC_CYCLE_MODULO)))
        for name, payload in out:
            msg = self.ep.encode(payload)
            if name in bad_crc:
                data = bytearray(msg.data)
                data[0] ^= 0x5A
                msg = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=bytes(data),
                                  check=False)
            self.bus.send(msg)
        self.cycle += 1

    def close(self) -> None:
        self.bus.shutdown()


class FakeRig:
    """Service in lockstep against the scripted FakeDrive."""

    def __init__(self, cfg, reference=None, telemetry=None, **kwargs):
        ch = channel("fake")
        self.cfg = cfg
        self.fake = FakeDrive(cfg, ch)
        self.bus = can.Bus(interface="virtual", channel=ch)
        self.tel = telemetry if telemetry is not None else MemoryTelemetry()
        kwargs.setdefault("clock", "lockstep")
        self.svc = Service(cfg, self.bus, reference if reference is not None else ConstantReference(0.0),
                           telemetry=self.tel, **kwargs)
        self.svc.start()

    def step(self, n: int = 1, **frames) -> None:
        for _ in range(n):
            self.fake.frames(**frames)
            self.svc.cycle()
            self.fake.read()

    def to_running(self, limit: int = 50, **frames) -> None:
        for _ in range(limit):
            if self.svc.driving:
                return
            self.step(**frames)
        raise AssertionError(f"not driving after {limit} cycles: {self.svc.state.name}")

    def col(self, name: str):
        return self.tel.columns_dict()[name]

    def close(self) -> None:
        self.svc.close("test end")
        self.fake.close()
        self.bus.shutdown()


@pytest.fixture
def quiet_logs(caplog):
    caplog.set_level(logging.INFO, logger="hil.service")
    return caplog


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
    cfg = config({"watchdog.stale_cycles": 7, "safe_stop.torque_ramp": 0.0})
    assert cfg.service.watchdog.stale_cycles == 7 and cfg.service.torque_ramp == 0.0
    assert math.isclose(cfg.service.period, DT)
    assert replace(cfg.service, rate_hz=500.0).period == pytest.approx(2e-3)
