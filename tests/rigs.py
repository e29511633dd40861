"""The test rigs, shared by the test modules (none of them imports another test module):

* the service's: ``Rig`` (the controller service and the virtual hardware, firmware_sim, in lockstep on an
  in-process virtual bus) and ``FakeRig`` (a scripted fake drive written with nothing but python-can and
  the codec, so a test can put any value, any state and any broken frame on the bus, cycle by cycle);
  ``config``, ``scenario``, ``channel`` helpers;
* the firmware's: ``ScriptedClient`` (a controller made of plain python-can + cantools calls, no
  hil.protocol, no hil.service: the virtual hardware driven as any third-party tool would) and ``rigs()``
  behind each firmware test module's ``rig`` fixture; ``latest``, ``of`` over its received frames;
* what the machine offers: ``socketcan_available``, ``tcp_listening`` (skip conditions);
* ``notify_listener``: a fake systemd notify socket (sd_notify READY, WATCHDOG, STOPPING);
* the wall clock's: ``wall_run`` (`hil run` against a `firmware-sim` process, every process ended however the
  test ends); ``crashing_life`` (a controller dying while RUNNING, no final frames) and ``restarts`` of it.

The facts that make the rigs fair judges are checked in tests/test_rigs.py.
"""


from __future__ import annotations

import itertools
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass, field

import can
import cantools
from cantools.autosar.end_to_end import compute_profile2_crc
from conftest import ROOT, edited, scenario_path

from hil.config import parse_config
from hil.protocol import messages as M
from hil.protocol.codec import get_codec
from hil.scenario import load_scenario, parse_scenario
from hil.service.reference import ConstantReference, ScenarioReference
from hil.service.service import Service, StopFlag
from hil.service.telemetry import MemoryTelemetry

DT = 1e-3
ENV = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}  # for child processes
DBC = os.path.join(ROOT, "dbc", "drive.dbc")
_DB = None
_CHANNELS = itertools.count()


def channel(tag: str = "svc") -> str:
    return f"{tag}-{uuid.uuid4().hex[:8]}"


def config(service: dict | None = None, name: str = "paper-viscous", **sections):
    """A shipped config with `service:` keys (dotted: 'watchdog.stale_timeout') and other sections edited."""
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

    def __init__(self, cfg, scn=None, reference=None, strategy=None, *, stamped: bool = False, **service_kwargs):
        """``stamped``: the spy read after every cycle, so each frame of ``seen`` carries the cycle it was sent
        in or answered after (otherwise at the end of each ``step``)."""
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
        self.stamped = stamped
        self.seen: list[tuple[int, bytes, int]] = []  # every frame the spy saw: (id, data, the service's cycle)
        self.svc.peer = self.hw.poll  # a motor drive profile's start (SDO, NMT) answered in this process
        self.svc.start()
        self.hw.start()

    def _spy(self) -> None:
        while True:
            msg = self.spy.recv(0)
            if msg is None:
                return
            self.seen.append((msg.arbitration_id, bytes(msg.data), self.svc.cycle_no))
            self._keep(msg)

    def _keep(self, msg) -> None:
        """A drive.dbc frame the spy saw, decoded and kept by kind (DriveCmd, StateRequest, CtrlHeartbeat)."""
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
            if self.stamped:
                self._spy()
        self._spy()

    def run_until(self, cond, limit: int = 5000) -> int:
        for k in range(limit):
            if cond():
                return k
            self.step()
        raise AssertionError(f"condition not reached within {limit} cycles (state {self.svc.state.name})")

    def col(self, name: str):
        return self.tel.columns_dict()[name]

    def freeze(self, cycles: int) -> list[tuple[float, float]]:
        """The controller frozen ``cycles`` periods (the plant, the drives run on): (t, delivered tau_m) each."""
        out = []
        for _ in range(cycles):
            self.hw.poll()
            self.hw.advance()
            out.append((self.hw.t, self.hw.plant.tau_m))
        return out

    def close(self) -> None:
        self.svc.close("test end")
        self._spy()
        for b in (self.hw_bus, self.svc_bus, self.spy):
            b.shutdown()


class Listener:
    """Every frame on a rig's bus, in order (a listener of its own on the rig's channel)."""

    def __init__(self, rig: Rig):
        self.bus = can.Bus(interface="virtual", channel=rig.hw_bus.channel_id)
        self.frames: list[can.Message] = []

    def read(self) -> list[can.Message]:
        while (m := self.bus.recv(0)) is not None:
            self.frames.append(m)
        return self.frames

    def close(self) -> None:
        self.bus.shutdown()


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


# --- the firmware's rig: a third-party controller ----------------------------------------------------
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


# --- what the machine offers ------------------------------------------------------------------------------
def socketcan_available(channel: str = "vcan0") -> bool:
    """True if this kernel has SocketCAN and ``channel`` exists (no broadcast, no detection scan)."""
    if not hasattr(socket, "AF_CAN") or not hasattr(socket, "CAN_RAW"):
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((channel,))
        return True
    except OSError:
        return False


def tcp_listening(host: str, port: int, timeout: float = 0.2) -> bool:
    """True if something accepts TCP connections at host:port (e.g. a socketcand daemon)."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def notify_listener(addr: str):
    """A fake systemd notify socket at ``addr``, read in a thread while the service runs (a unix datagram queue
    holds only net.unix.max_dgram_qlen, 10 here, unread messages; the rest would be refused). Returns
    ``stop()``: closes it and gives the messages received, in order."""
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(addr)
    srv.settimeout(0.2)
    got: list[str] = []
    done = threading.Event()

    def listen():
        while not done.is_set():
            try:
                got.append(srv.recv(512).decode())
            except socket.timeout:
                pass

    th = threading.Thread(target=listen, daemon=True)
    th.start()

    def stop():
        done.set()
        th.join(2.0)
        srv.close()
        return got

    return stop


# --- the wall clock's: processes and controller lives -----------------------------------------------------
def _drain(stream, into: list[str]) -> None:
    for line in stream:
        into.append(line)


@dataclass
class WallRun:
    """`hil run` against a firmware-sim process (``wall_run``): ``lines``, its stderr as it comes (reader threads
    drain both pipes); ``head``, those up to the ready line; ``sim_err``, the firmware-sim's, after the block."""

    proc: subprocess.Popen | None
    url: str
    lines: list[str] = field(default_factory=list)
    head: list[str] = field(default_factory=list)
    sim_err: str = ""
    _out: list[str] = field(default_factory=list)
    _threads: list[threading.Thread] = field(default_factory=list)

    def wait_for(self, text: str, timeout: float = 20.0, after: int = 0) -> int:
        """The index of the first stderr line from ``after`` on holding ``text``; AssertionError (the last
        lines shown) after ``timeout`` s, or as soon as the process closed its stderr without one."""
        end, k = time.monotonic() + timeout, after
        while True:
            done = not self._threads[0].is_alive()  # read before scanning: no line is missed at the end
            n = len(self.lines)
            for i in range(k, n):
                if text in self.lines[i]:
                    return i
            k = max(k, n)
            if done or time.monotonic() >= end:
                raise AssertionError(f"no {text!r} within {timeout:g} s{' (stderr closed)' if done else ''}:\n"
                                     + "".join(self.lines)[-3000:])
            time.sleep(0.02)

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 20.0) -> tuple[str, str]:
        """Send ``sig``, wait ``timeout`` s for the exit (else subprocess.TimeoutExpired): all its stdout, stderr."""
        self.proc.send_signal(sig)
        self.proc.wait(timeout=timeout)
        for th in self._threads:
            th.join(10)
        return "".join(self._out), "".join(self.lines)


@contextmanager
def wall_run(cfg_file: str, *run_args: str, sim_args: tuple[str, ...] = (), ready: str | None = "in control",
             timeout: float = 30.0):
    """`firmware-sim --config cfg_file *sim_args --serve-remote 0 --clock realtime --forever` (started from this
    interpreter, up once it printed its ready line), then `hil run --config cfg_file --speed 20 --interface
    remote --channel URL *run_args` against it; yields a ``WallRun`` once `hil run` printed ``ready`` (within
    ``timeout`` s, else AssertionError; None: at once). On leaving, however: `hil run` killed if still running,
    the firmware-sim stopped (SIGTERM, 20 s) and its stderr kept in ``sim_err``."""
    from hil.bench.firmware_process import start_firmware_sim

    sim = start_firmware_sim(cfg_file, *sim_args, "--serve-remote", "0", "--clock", "realtime", "--forever",
                             env=ENV, cwd=ROOT)
    run = WallRun(None, sim.url)
    try:
        run.proc = proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", "--config", cfg_file, "--speed", "20",
                                 "--interface", "remote", "--channel", sim.url, *run_args],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT)
        run._threads = [threading.Thread(target=_drain, args=(proc.stderr, run.lines), daemon=True),
                        threading.Thread(target=_drain, args=(proc.stdout, run._out), daemon=True)]
        for th in run._threads:
            th.start()
        if ready is not None:
            run.head = run.lines[:run.wait_for(ready, timeout) + 1]
        yield run
    finally:
        if run.proc is not None and run.proc.poll() is None:  # a failed wait must not leave the service running
            run.proc.kill()
            run.proc.wait()
        run.sim_err = sim.stop(timeout=20)[1]


class Crash(Exception):
    """The controller process dies (kill -9): no final frames, its bus just goes away."""


def crashing_life(cfg, ch: str, clock: str, driving_cycles: int = 100, limit: float = 8.0) -> tuple[bool, list]:
    """One controller life on channel ``ch``: True once it drove ``driving_cycles`` cycles in RUNNING (then it
    crashes: no final frames), False if not within ``limit`` wall s (a timer stops it); and its transitions."""
    bus = can.Bus(interface="virtual", channel=ch)
    svc = Service(cfg, bus, ConstantReference(20.0), clock=clock)
    cycle = svc.cycle
    driven = [0]

    def crashing_cycle(tick=None):
        ran = cycle(tick)
        driven[0] += bool(svc.driving)
        if driven[0] >= driving_cycles:
            raise Crash
        return ran

    svc.cycle = crashing_cycle
    svc.close = lambda reason="": None  # a crash sends no final frames
    stop = StopFlag()
    timer = threading.Timer(limit, stop.set, args=("test limit",))
    timer.start()
    try:
        svc.run(stop)
    except Crash:
        pass
    finally:
        timer.cancel()
        bus.shutdown()
    return driven[0] >= driving_cycles, list(svc.sm.transitions)


def hardware_thread(cfg, ch: str, lockstep: bool):
    """The virtual hardware on channel ``ch`` run by its own loop (firmware_sim.runtime: lockstep, or the wall
    clock without keeping lateness) in a daemon thread, not yet started: (hw, bus, stop, thread)."""
    from firmware_sim.hardware import VirtualHardware
    from firmware_sim.runtime import StopFlag as HwStop, run_lockstep, run_realtime
    from firmware_sim.transport import open_bus

    bus = open_bus(cfg.can, interface="virtual", channel=ch, fast_virtual=True)
    hw = VirtualHardware(cfg, bus, None, lockstep=lockstep)
    stop = HwStop()
    target, kwargs = (run_lockstep, {"stop": stop}) if lockstep else \
        (run_realtime, {"stop": stop, "keep_lateness": False})
    return hw, bus, stop, threading.Thread(target=target, args=(hw,), kwargs=kwargs, daemon=True)


def restarts(cfg, ch: str, clock: str, lives: int, gap: float = 0.6):
    """``lives`` crashing_life()s one after the other, ``gap`` s of silence after each, against one virtual
    hardware that stays up (hardware_thread, lockstep if ``clock`` is): (hw, [(drove, transitions)] a life)."""
    hw, bus, stop, th = hardware_thread(cfg, ch, lockstep=clock == "lockstep")
    th.start()
    try:
        out = []
        for _ in range(lives):
            out.append(crashing_life(cfg, ch, clock))
            time.sleep(gap)
    finally:
        stop.set()
        th.join(3.0)
        bus.shutdown()
    return hw, out
