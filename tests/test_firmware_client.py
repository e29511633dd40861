"""A scripted controller made of plain python-can + cantools calls (no hil.protocol, no hil.service),
used by the firmware tests to drive the virtual hardware as any third-party tool would; and the facts
that make it a fair judge: every frame the simulator sends passes cantools' own E2E profile 2 check.
"""

from __future__ import annotations

import itertools
import os

import can
import cantools
from cantools.autosar.end_to_end import compute_profile2_crc

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DBC = os.path.join(ROOT, "dbc", "drive.dbc")
_DB = None
_CHANNELS = itertools.count()


def database():
    global _DB
    if _DB is None:
        _DB = cantools.database.load_file(DBC)
    return _DB


def fresh_channel(tag: str = "fw") -> str:
    return f"{tag}-test-{os.getpid()}-{next(_CHANNELS)}"


class ScriptedClient:
    """The controller's end of drive.dbc: encodes with cantools, protects with profile 2 (CRC8-H2F over
    bytes 1..n-1 and the data id E2EDataID + counter), checks and decodes what it receives."""

    def __init__(self, bus: can.BusABC):
        self.db = database()
        self.bus = bus
        self.counters: dict[str, int] = {}
        self.frames: list[tuple[str, dict, can.Message]] = []  # everything received
        self.crc_failures: list[tuple[str, int]] = []  # (message, counter)

    def data_id(self, name: str, counter: int) -> int:
        msg = self.db.get_message_by_name(name)
        return msg.dbc.attributes["E2EDataID"].value + counter

    def frame(self, name: str, counter: int | None = None, **signals) -> can.Message:
        msg = self.db.get_message_by_name(name)
        if counter is None:
            counter = self.counters.get(name, 0)
            self.counters[name] = (counter + 1) % 16
        values = {s.name: 0 for s in msg.signals}
        values.update(signals)
        values[f"{name}_counter"] = counter
        values[f"{name}_crc"] = 0
        data = bytearray(msg.encode(values))
        data[0] = compute_profile2_crc(bytes(data), self.data_id(name, counter))
        return can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=bytes(data))

    def send(self, name: str, **signals) -> can.Message:
        m = self.frame(name, **signals)
        self.bus.send(m)
        return m

    def command(self, tau: float = 0.0, i: float = 0.0, motor_mode: str = "TORQUE", clutch_mode: str = "CURRENT"):
        return self.send("DriveCmd", motor_mode=motor_mode, clutch_mode=clutch_mode, tau_m_cmd=tau, i_clutch_cmd=i)

    def request(self, motor: str = "NONE", clutch: str = "NONE"):
        return self.send("StateRequest", motor_request=motor, clutch_request=clutch)

    def read(self) -> list[tuple[str, dict]]:
        """Drain the bus; CRC-check (cantools) and decode each frame (enum values as their names)."""
        out = []
        while True:
            m = self.bus.recv(0)
            if m is None:
                return out
            got = self.check(m)
            if got is not None:
                out.append(got)

    def check(self, m: can.Message) -> tuple[str, dict] | None:
        """(message name, signals) of one frame, None (counted) if its profile 2 CRC is wrong."""
        msg = self.db.get_message_by_frame_id(m.arbitration_id)
        counter = m.data[1] & 0x0F
        if compute_profile2_crc(bytes(m.data), self.data_id(msg.name, counter)) != m.data[0]:
            self.crc_failures.append((msg.name, counter))
            return None
        sig = msg.decode(m.data, decode_choices=True)
        sig = {k: (str(v) if not isinstance(v, (int, float)) else v) for k, v in sig.items()}
        self.frames.append((msg.name, sig, m))
        return msg.name, sig


def latest(frames: list[tuple[str, dict]], name: str) -> dict | None:
    for n, sig in reversed(frames):
        if n == name:
            return sig
    return None


def of(frames: list[tuple[str, dict]], name: str) -> list[dict]:
    return [sig for n, sig in frames if n == name]


# ----------------------------------------------------------------------------------------------------


def _rig(cfg_name: str = "paper-viscous"):
    from firmware_sim.hardware import VirtualHardware
    from hil.config import load_config

    ch = fresh_channel()
    hw_bus = can.Bus(interface="virtual", channel=ch)
    client = ScriptedClient(can.Bus(interface="virtual", channel=ch))
    cfg = load_config(os.path.join(ROOT, "configs", f"{cfg_name}.yaml"))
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


def rigs():
    """Generator behind each firmware test module's ``rig`` fixture: yields make(cfg, scenario, **kw)
    -> (hardware, client) on a fresh virtual channel; shuts the buses down afterwards."""
    made = []

    def make(cfg_or_name="paper-viscous", scenario=None, **kw):
        from firmware_sim.hardware import VirtualHardware
        from hil.config import Config, load_config

        cfg = cfg_or_name if isinstance(cfg_or_name, Config) else load_config(
            os.path.join(ROOT, "configs", f"{cfg_or_name}.yaml"))
        ch = fresh_channel()
        hw_bus = can.Bus(interface="virtual", channel=ch)
        client = ScriptedClient(can.Bus(interface="virtual", channel=ch))
        hw = VirtualHardware(cfg, hw_bus, scenario, **kw)
        made.append((hw_bus, client.bus))
        return hw, client

    yield make
    for a, b in made:
        a.shutdown()
        b.shutdown()
