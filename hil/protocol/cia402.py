"""CiA 402 over CANopen, the controller's side: the ``cia402`` motor profile (hil.protocol.profile).

With python's ``canopen`` (CiA 301/402: the object dictionary from the EDS, the SDO client, PDO maps,
NMT, EMCY), fed from the service's own poller: no receive thread, ever.

Start (``open``, before the first cycle; the only SDO and NMT of a run):
NMT pre-operational; 0x1000 must name profile 402; 0x6076 rated torque read (mN m, > 0); 0x1005 COB-ID
SYNC written; RPDO1 mapped by SDO (canopen's PdoMap.save) to controlword 0x6040 + target torque 0x6071,
TPDO1 to statusword 0x6041 + velocity actual value 0x606C + torque actual value 0x6077, both synchronous
(transmission type 1), the other PDOs disabled; 0x6060 = 10 (cyclic synchronous torque), checked through
0x6061; 0x6007 abort connection option; 0x1016:1 heartbeat consumer = the controller's node id and
drivers.motor.watchdog_timeout (ms); NMT operational; one SYNC, whose TPDO (across processes: waited for, a
drive that sends none is a start error) is the first cycle's motor feedback.

Every cycle (``write``): the controller's heartbeat when due, RPDO1 (controlword, target torque in per
mille of the rated torque), then SYNC. The drive applies the RPDO at that SYNC and samples its TPDO at it:
the TPDO read in the next cycle (``take``) is one period old, as a native MotorFb is; the command waits for
the SYNC sent right after it (one 0-byte frame, about 50 us at 1 Mbit/s). The controller is the SYNC
producer; in lockstep the virtual hardware stays the time master (its drive.dbc Sync steps the plant) and
the drive's SYNC is still the controller's.

The power state machine by controlword is the enable handshake: READY walks Switch on disabled -> Shutdown
-> Ready to switch on -> Switch on -> Switched on (READY), ENABLE goes on with Enable operation ->
Operation enabled (ENABLED); READY from Operation enabled is Disable operation; the final frames are Quick
stop then Disable voltage; FAULT_RESET is a 0 -> 1 edge of bit 7. A statusword in Fault or Fault reaction
active is the service's FAULT (DRIVER_FAULT), its MotorFault from the drive's EMCY error code (0x603F's
value; ``error_code``, logged once per EMCY and in the telemetry's ``motor_error``).

A drive that restarts while the service runs (its boot-up, NMT state 0x00, or its heartbeat showing
pre-operational) has lost its PDO mapping, its mode and its state: the profile reports it in FAULT at once
(``lost``: why; the service latches DRIVER_FAULT), sends it no RPDO from then on (no torque into an
unconfigured drive) and takes none of its TPDOs, until the service's reset runs the start's set-up again
(``setup_again``: SDO, NMT, the first TPDO); the enable handshake follows as after a start.

A listener (``listen``: `hil monitor`, `hil report` of a CAN log) decodes TPDO1 by the layout the start maps
(the EDS's data types of 0x6041, 0x606C, 0x6077), 0x606C by ``velocity_unit``, 0x6077 by the rated torque
``cia402.rated_torque`` or, heard at the start, the drive's SDO answer for 0x6076 (unknown: tau_m nan), and
the EMCYs by canopen's EMCY consumer; it never sends.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections import deque
from typing import Any, Sequence

import can

from hil.errors import HilError
from hil.protocol.messages import DriverRequest, DriverState, MotorFault, MotorFb, MotorMode
from hil.protocol.profile import FrameUse, MotorProfile, ProfileIO, frame

log = logging.getLogger("hil.service")
QUIET = logging.getLogger("hil.listener")  # a listener's profile: no log lines (hil monitor's screen is its output)
QUIET.addHandler(logging.NullHandler())
QUIET.propagate = False
# canopen logs an SDO client's abort as an error of its own; the start reports it in its one line (HilError), so
# without a handler configured for it (python's last resort would print it too) it stays quiet
logging.getLogger("canopen").addHandler(logging.NullHandler())

MODE_CST = 10  # cyclic synchronous torque (0x6060 / 0x6061)
PROFILE_402 = 402  # 0x1000's low word
# CiA 402 power states and their statusword patterns (mask 0x4F or 0x6F)
NRTSO, SOD, RTSO, SO, OE, QSA, FRA, F = range(8)
STATE_NAMES = ("NOT READY TO SWITCH ON", "SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON",
               "OPERATION ENABLED", "QUICK STOP ACTIVE", "FAULT REACTION ACTIVE", "FAULT")
STATUS_BITS = (0x00, 0x40, 0x21, 0x23, 0x27, 0x07, 0x0F, 0x08)  # a state's bits (the 0x6F mask's)
# controlword commands (CiA 402 table 45; bit 7 fault reset)
CW_DISABLE_VOLTAGE, CW_QUICK_STOP, CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE = 0x00, 0x02, 0x06, 0x07, 0x0F
CW_FAULT_RESET = 0x80
# the service's view of a power state
DRIVER_STATE = (DriverState.DISABLED, DriverState.DISABLED, DriverState.DISABLED, DriverState.READY,
                DriverState.ENABLED, DriverState.DISABLED, DriverState.FAULT, DriverState.FAULT)
# EMCY error codes (CiA 301 / 402) <-> the service's MotorFault: the virtual drive sends the first code of each
EMCY_OF_FAULT = {MotorFault.CMD_TIMEOUT: 0x8130, MotorFault.OVERSPEED: 0x8400, MotorFault.OVERCURRENT: 0x2310,
                 MotorFault.E2E: 0x8100, MotorFault.OVERTEMP: 0x4310, MotorFault.ENCODER: 0x7305,
                 MotorFault.INTERNAL: 0x6100}
ERROR_REGISTER = {0x2: 0x02, 0x3: 0x04, 0x4: 0x08, 0x8: 0x10}  # code's first digit -> 0x1001 bit (else generic)
ABORT_CONNECTION = {"fault": 1, "disable_voltage": 2, "quick_stop": 3}
MAX_EMCY = 100  # EMCYs kept (canopen's lists and ours)
# the hot path's members, looked up once
_FAULT_RESET, _TORQUE = DriverRequest.FAULT_RESET, MotorMode.TORQUE
_D_FAULT, _NO_FAULT, _INTERNAL = DriverState.FAULT, MotorFault.NONE, MotorFault.INTERNAL


def state_of(sw: int) -> int:
    """The power state a statusword shows (CiA 402: masks 0x4F and 0x6F)."""
    s = sw & 0x4F
    if s == 0x00:
        return NRTSO
    if s == 0x40:
        return SOD
    if s == 0x0F:
        return FRA
    if s == 0x08:
        return F
    s = sw & 0x6F
    return {0x21: RTSO, 0x23: SO, 0x27: OE, 0x07: QSA}.get(s, NRTSO)


STATE_OF = tuple(state_of(v) for v in range(0x80))  # by sw & 0x7F: the hot path's lookup


def fault_of_code(code: int) -> MotorFault:
    """The service's MotorFault for an EMCY / 0x603F error code."""
    if code == 0x8130:
        return MotorFault.CMD_TIMEOUT
    top = code >> 12
    if code & 0xFF00 == 0x8400:
        return MotorFault.OVERSPEED
    if top == 0x2:
        return MotorFault.OVERCURRENT
    if top == 0x4:
        return MotorFault.OVERTEMP
    if code & 0xFF00 == 0x7300:
        return MotorFault.ENCODER
    if code & 0xFF00 == 0x8100:
        return MotorFault.E2E
    return MotorFault.INTERNAL


def error_register(code: int) -> int:
    """0x1001's bits for an error code (bit 0, generic, always; CiA 301 table 48)."""
    return 0 if code == 0 else 0x01 | ERROR_REGISTER.get(code >> 12, 0)


def controlword(state: int, request: DriverRequest) -> int:
    """The controlword that moves a drive in ``state`` toward what ``request`` asks (one CiA 402 transition
    per SYNC); FAULT_RESET's bit 7 is the caller's (an edge)."""
    if request == DriverRequest.ENABLE:
        return CW_SHUTDOWN if state in (SOD, NRTSO) else (CW_SWITCH_ON if state == RTSO else CW_ENABLE)
    if request == DriverRequest.READY:
        return CW_SHUTDOWN if state in (SOD, NRTSO) else (CW_DISABLE_VOLTAGE if state == QSA else CW_SWITCH_ON)
    if request == DriverRequest.DISABLE:
        return CW_QUICK_STOP if state == OE else CW_DISABLE_VOLTAGE
    return CW_DISABLE_VOLTAGE  # FAULT_RESET (with bit 7); NONE is HOLD's


HOLD = (CW_DISABLE_VOLTAGE, CW_DISABLE_VOLTAGE, CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE, CW_QUICK_STOP, CW_DISABLE_VOLTAGE,
        CW_DISABLE_VOLTAGE)  # NONE: the controlword that keeps each state
# (state, DriverRequest NONE..ENABLE) -> controlword: the hot path's lookup
CONTROLWORD = tuple(tuple(controlword(st, DriverRequest(r)) if r else HOLD[st] for r in range(4)) for st in range(8))


def shipped_eds() -> str:
    """The virtual drive's EDS, shipped as package data: dbc/cia402_drive.eds."""
    from hil.shipped import shipped_dir

    return str(shipped_dir("dbc") / "cia402_drive.eds")


def eds_path(cfg: Any) -> str:
    """The drive's EDS: drivers.motor.cia402.eds, else the shipped virtual drive's."""
    return cfg.drivers.motor.cia402.eds or shipped_eds()


def cob_ids(cfg: Any) -> dict[str, int]:
    """The COB-IDs of the drive (node_id) and the controller (master_node_id) by CiA 301's predefined set."""
    n, c = cfg.drivers.motor.node_id, cfg.drivers.motor.cia402
    return {"NMT": 0x000, "SYNC": c.sync_cob_id, "EMCY": 0x80 + n, "TPDO1": 0x180 + n, "RPDO1": 0x200 + n,
            "SDO tx": 0x580 + n, "SDO rx": 0x600 + n, "heartbeat": 0x700 + n, "controller heartbeat":
            0x700 + c.master_node_id}


def _layout(od: Any, objects: tuple[int, ...]) -> str:
    """The struct format of a PDO mapping ``objects`` (sub 0 each) by the OD's data types (CiA 301 little endian)."""
    fmt = "<"
    for index in objects:
        v = od[index]
        fmt += ({8: "b", 16: "h", 32: "i"} if v.data_type in (2, 3, 4) else {8: "B", 16: "H", 32: "I"})[len(v)]
    return fmt


class _Send:
    """canopen's bus: its frames go out through the link (direct port, CAN log and send errors as the link's)."""

    def __init__(self, send):
        self._send = send

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._send(msg):
            raise can.CanOperationError(f"send of 0x{msg.arbitration_id:03x} failed")


class Cia402Profile(MotorProfile):
    """A CiA 402 drive in cyclic synchronous torque (module docstring)."""

    protocol = "cia402"
    drive_name = "CiA 402 drive"
    section = "drivers.motor"  # the config section of this drive (its keys in the start's error lines)

    def __init__(self, cfg: Any, period: float):
        super().__init__(cfg, period)
        c = self.c = cfg.drivers.motor.cia402
        ids = self.ids = cob_ids(cfg)
        self.rx_ids = self.rx_ids_for(cfg)
        self.tpdo_id, self.emcy_id, self.hb_id, self.sdo_tx_id = ids["TPDO1"], ids["EMCY"], ids["heartbeat"], ids["SDO tx"]
        self.rated = math.nan  # N m: 0x6076, read at start
        self.per_mille = math.nan  # 1000 / rated: N m -> per mille
        self.tq_unit = math.nan  # rated / 1000: per mille -> N m
        self.unit = c.velocity_unit
        self.hb_every = max(1, int(round(c.heartbeat_period / period)))
        self._hb_due = 0
        self._hb = can.Message(arbitration_id=ids["controller heartbeat"], data=b"\x05", is_extended_id=False)
        self._sync = can.Message(arbitration_id=ids["SYNC"], data=b"", is_extended_id=False)
        self._rpdo_id = ids["RPDO1"]
        self._tpdo = struct.Struct("<Hih")  # the TPDO1 layout, checked against the OD at start
        self._rpdo = struct.Struct("<Hh")
        self.state = NRTSO  # the drive's power state, from the latest TPDO
        self.fault = MotorFault.NONE
        self.network: Any = None
        self.node: Any = None
        self.emcy: deque[tuple[int, int]] = deque(maxlen=MAX_EMCY)  # (code, error register) of the latest EMCYs
        self._last_emcy = -1
        self._started = False
        self.nmt_state = ""
        self.tq_max = 32767
        self.first_feedback: MotorFb | None = None  # the TPDO the start's SYNC brought (across processes)
        self.last_fb: MotorFb | None = None  # the latest TPDO's feedback
        self.log = log
        self.listening = False
        self.rated_source = ""  # where the rated torque came from (0x6076 read at start, the config, an SDO heard)

    def _set_rated(self, rated: float, source: str) -> None:
        self.rated = rated
        self.per_mille = 1000.0 / rated
        self.tq_unit = rated / 1000.0  # N m per per mille
        self.rated_source = source

    # --- check-config -------------------------------------------------------------------------------
    @classmethod
    def rx_ids_for(cls, cfg: Any) -> frozenset[int]:
        ids = cob_ids(cfg)
        return frozenset((ids["TPDO1"], ids["EMCY"], ids["heartbeat"], ids["SDO tx"]))

    @classmethod
    def frames(cls, cfg: Any) -> list[FrameUse]:
        ids, c = cob_ids(cfg), cfg.drivers.motor.cia402
        rate, n = cfg.service.rate_hz, cfg.drivers.motor.node_id
        return [FrameUse("CANopen SYNC", ids["SYNC"], 0, rate, "Controller"),
                FrameUse(f"RPDO1 (node {n})", ids["RPDO1"], 4, rate, "Controller"),
                FrameUse(f"TPDO1 (node {n})", ids["TPDO1"], 8, rate, cls.drive_name),
                FrameUse("controller heartbeat", ids["controller heartbeat"], 1, 1.0 / c.heartbeat_period,
                         "Controller"),
                FrameUse(f"EMCY (node {n})", ids["EMCY"], 8, 0.0, cls.drive_name),
                FrameUse(f"heartbeat (node {n})", ids["heartbeat"], 1, 0.0, cls.drive_name),
                FrameUse(f"SDO (node {n})", ids["SDO tx"], 8, 0.0, cls.drive_name),
                FrameUse(f"SDO (node {n}) request", ids["SDO rx"], 8, 0.0, "Controller"),
                FrameUse("NMT", ids["NMT"], 2, 0.0, "Controller")]

    @classmethod
    def node_ids(cls, cfg: Any) -> list[tuple[str, int]]:
        return [("drivers.motor.node_id", cfg.drivers.motor.node_id),
                ("drivers.motor.cia402.master_node_id", cfg.drivers.motor.cia402.master_node_id)]

    @classmethod
    def problems(cls, cfg: Any) -> list[str]:
        """The heartbeat consumer nests as the native command timeout does (docs/safety.md): the drive's last news
        of a controller that stalls is up to one heartbeat period old, so lost_time + heartbeat_period (at least
        one control period) must be at most the consumer time; and the consumer time fits 0x1016's 16-bit ms."""
        c, wd = cfg.drivers.motor.cia402, cfg.service.watchdog
        timeout = cfg.drivers.motor.watchdog_timeout
        out = []
        gap = wd.lost_time + max(c.heartbeat_period, cfg.service.period)
        if gap > timeout + 1e-12:
            out.append(f"drivers.motor.cia402.heartbeat_period = {c.heartbeat_period:g}: service.watchdog.lost_time "
                       f"{wd.lost_time:g} + the heartbeat period = {gap:g} s exceeds the drive's heartbeat consumer "
                       f"time drivers.motor.watchdog_timeout {timeout:g} s (a stall the service rides through would "
                       "trip the drive; docs/safety.md)")
        if round(timeout * 1000) > 0xFFFF:
            out.append(f"drivers.motor.watchdog_timeout = {timeout:g}: over 65.535 s, 0x1016's 16-bit ms")
        return out

    # --- the start ----------------------------------------------------------------------------------
    def open(self, io: ProfileIO) -> None:
        import canopen

        c, n = self.c, self.node_id
        deadline = time.monotonic() + c.start_timeout
        net = self.network = canopen.Network(bus=_Send(io.send))
        try:
            od = canopen.import_od(eds_path(self.cfg), n)
        except Exception as exc:
            raise HilError(f"drivers.motor.cia402.eds = {eds_path(self.cfg)}: {type(exc).__name__}: {exc}") from None
        node = self.node = canopen.RemoteNode(n, od)
        net.add_node(node)

        def on_frame(m: can.Message) -> None:  # during the start: the first TPDO kept, the rest to canopen
            if m.arbitration_id == self.tpdo_id:
                self.first_feedback = self.take(m)
            else:
                net.notify(m.arbitration_id, m.data, m.timestamp)

        io.on_frame = on_frame
        node.emcy.add_callback(self._on_emcy)
        sdo = node.sdo
        sdo.RESPONSE_TIMEOUT = 0.0
        plain = sdo.read_response

        def read_response() -> bytes:  # canopen's, with the service's poller feeding it meanwhile
            until = min(time.monotonic() + c.sdo_timeout, deadline)
            while sdo.responses.empty() and time.monotonic() < until:
                if not io.pump():
                    time.sleep(0.0002)
            return plain()

        sdo.read_response = read_response
        self.step = "NMT pre-operational"
        try:
            node.nmt.state = "PRE-OPERATIONAL"
            io.pump()
            self.step = "0x1000 device type"
            device = sdo[0x1000].raw
            if device & 0xFFFF != PROFILE_402:
                raise HilError(f"CiA 402 drive node {n}: 0x1000 device type 0x{device:08x} is not profile 402")
            done = self._configure(sdo, od, io, deadline)
            self.step = "NMT operational"
            node.nmt.state = "OPERATIONAL"
            io.send(self._sync)  # the first SYNC: the drive's first TPDO is there for the first cycle's read
            io.pump()
            self.step = "the first TPDO1 after a SYNC"
            while io.other is None and self.first_feedback is None and time.monotonic() < deadline:
                if not io.pump():  # (in one process the hardware sends it with its first frames)
                    time.sleep(0.0005)
            if io.other is None and self.first_feedback is None:
                raise HilError(f"CiA 402 drive node {n}: no TPDO1 (0x{self.tpdo_id:03x}) after a SYNC "
                               f"(0x{c.sync_cob_id:03x}) within {self.section}.cia402.start_timeout")
        except HilError:
            raise
        except Exception as exc:  # canopen's SdoAbortedError / SdoCommunicationError ...: one line
            raise HilError(f"CiA 402 drive node {n} at start, {self.step}: {type(exc).__name__}: {exc}") from None
        self.nmt_state = "OPERATIONAL"
        self._started = True
        log.info("CiA 402 drive node %d: %s", n, done)

    def _configure(self, sdo: Any, od: Any, io: ProfileIO, deadline: float) -> str:
        """The start's set-up between the device type check and NMT operational (the motor drive's: the torque
        PDOs, the mode, the heartbeat consumer); returns what the start's log line says of it."""
        c, n = self.c, self.node_id
        self.step = "0x6076 rated torque"
        rated = sdo[0x6076].raw
        if not rated > 0:
            raise HilError(f"CiA 402 drive node {n}: 0x6076 rated torque {rated} mN m: must be > 0")
        stated = c.rated_torque
        if stated > 0 and abs(rated - stated * 1000.0) > 1.0:
            raise HilError(f"CiA 402 drive node {n}: 0x6076 rated torque {rated} mN m differs from "
                           f"drivers.motor.cia402.rated_torque {stated:g} N m")
        self._set_rated(rated / 1000.0, "0x6076")
        self.step = "0x6072 max torque"
        self.tq_max = min(32767, int(sdo[0x6072].raw)) if 0x6072 in od else 32767
        self.step = "0x1005 COB-ID SYNC"
        if sdo[0x1005].raw & 0x7FF != c.sync_cob_id:
            sdo[0x1005].raw = c.sync_cob_id
        self.step = "RPDO1 mapping"
        self._map(self.node.rpdo, (0x6040, 0x6071), "RPDO1")
        self.step = "TPDO1 mapping"
        self._map(self.node.tpdo, (0x6041, 0x606C, 0x6077), "TPDO1")
        self.step = "0x6060 modes of operation"
        sdo[0x6060].raw = MODE_CST
        self.step = "0x6061 modes of operation display"
        shown = sdo[0x6061].raw
        while shown != MODE_CST and time.monotonic() < deadline:
            io.pump()
            shown = sdo[0x6061].raw
        if shown != MODE_CST:
            raise HilError(f"CiA 402 drive node {n}: 0x6061 shows mode {shown}, not {MODE_CST} (cyclic "
                           "synchronous torque) after 0x6060 = 10")
        self.step = "0x6007 abort connection option"
        sdo[0x6007].raw = ABORT_CONNECTION[c.abort_connection]
        self.step = "0x1016 consumer heartbeat time"
        ms = int(round(self.cfg.drivers.motor.watchdog_timeout * 1000))
        sdo[0x1016][1].raw = (c.master_node_id << 16) | min(ms, 0xFFFF)
        return (f"rated torque {self.rated:g} N m, RPDO1 0x{self._rpdo_id:03x}, TPDO1 0x{self.tpdo_id:03x}, SYNC "
                f"0x{c.sync_cob_id:03x}, heartbeat consumer {ms} ms on node {c.master_node_id}, 0x6007 = "
                f"{c.abort_connection}")

    def _map(self, maps: Any, objects: tuple[int, ...], name: str) -> None:
        """PDO 1 of ``maps`` -> ``objects``, synchronous (transmission type 1); the others disabled; by SDO."""
        maps.read()
        for k, m in maps.map.items():
            if k != 1:
                m.enabled = False
                continue
            m.clear()
            for index in objects:
                m.add_variable(index)
            m.trans_type = 1
            m.enabled = True
        maps.save()
        got = tuple(v.index for v in maps.map[1].map)
        if got != objects:  # read back
            raise HilError(f"CiA 402 drive node {self.node_id}: {name} maps {got}, not {objects}")
        fmt = _layout(self.node.object_dictionary, got)
        if name == "TPDO1":
            self._tpdo = struct.Struct(fmt)
        else:
            self._rpdo = struct.Struct(fmt)

    def _on_emcy(self, e: Any) -> None:
        emcy = self.node.emcy  # canopen keeps every EMCY in lists: bounded here (a node flooding EMCY)
        del emcy.log[:-MAX_EMCY], emcy.active[:-MAX_EMCY]
        self.emcy.append((e.code, e.register))
        repeat = e.code == self._last_emcy
        self._last_emcy = e.code
        if e.code & 0xFF00 == 0:
            if not repeat:
                self.log.info("CiA 402 drive node %d: EMCY error reset (0x%04x)", self.node_id, e.code)
            return
        self.error_code = e.code
        self.fault = fault_of_code(e.code)
        if not repeat:  # one line per code (a repeated EMCY is counted, not logged again)
            self.log.warning("CiA 402 drive node %d: EMCY 0x603F = 0x%04X (%s), error register 0x%02X (a fault: %s)",
                             self.node_id, e.code, e.get_desc() or "no description", e.register, self.fault.name)
        else:
            self.ignored["EMCY repeated"] += 1

    # --- the cycle ----------------------------------------------------------------------------------
    def take(self, msg: can.Message) -> MotorFb | None:
        cid = msg.arbitration_id
        if cid == self.tpdo_id:
            if msg.dlc != self._tpdo.size or msg.is_remote_frame:
                self.ignored["TPDO1 length"] += 1
                return None
            if self.lost:  # the drive restarted: its TPDO's layout is no longer the one mapped
                self.ignored["TPDO1 before the set-up again"] += 1
                return None
            sw, vel, tq = self._tpdo.unpack(msg.data)
            st = self.state = STATE_OF[sw & 0x7F]
            ds = DRIVER_STATE[st]
            if ds is _D_FAULT:
                fault = self.fault if self.fault is not _NO_FAULT else _INTERNAL
            else:
                if self.error_code and self.fault is not _NO_FAULT:  # the fault was reset
                    self.error_code, self.fault = 0, _NO_FAULT
                fault = _NO_FAULT
            fb = self.last_fb = MotorFb(ds, vel * self.unit, tq * self.tq_unit, fault)
            return fb
        if self.listening and cid in self._listen_ids:
            self._heard(msg)
            return None
        if self.network is None:
            self.ignored["before start"] += 1
            return None
        if cid == self.emcy_id and msg.dlc != 8:
            self.ignored["EMCY length"] += 1
            return None
        if cid == self.sdo_tx_id and self._started:  # no SDO after the start: a stray answer is dropped
            self.ignored["SDO outside the start"] += 1
            return None
        if cid == self.hb_id:
            if msg.dlc != 1:
                self.ignored["heartbeat length"] += 1
                return None
            st = msg.data[0] & 0x7F
            if st in (0x00, 0x7F) and self._started and not self.lost:
                self.network.notify(cid, msg.data, msg.timestamp)
                return self._restarted("boot-up" if st == 0 else "heartbeat pre-operational")
        self.network.notify(cid, msg.data, msg.timestamp)
        return None

    def _restarted(self, why: str) -> MotorFb | None:
        """The drive restarted while running (module docstring): FAULT now, no RPDO until ``setup_again``."""
        self.lost = why
        self.nmt_state = ""
        self.state = NRTSO
        self.log.warning("CiA 402 drive node %d: %s while running: the drive restarted, its PDO mapping, mode and "
                         "state are gone; no RPDO (no torque) until a reset sets it up again", self.node_id, why)
        fb = self.last_fb  # its latest speed (no TPDO follows), the state FAULT: the service latches DRIVER_FAULT
        return None if fb is None else MotorFb(_D_FAULT, fb.w_m, 0.0, _INTERNAL)

    def setup_again(self, io: ProfileIO) -> None:
        """The start's set-up again (SDO, NMT, the first TPDO) on a drive that restarted (``lost``); a HilError
        (one line) leaves it lost."""
        why, self.lost = self.lost, ""
        self._started = False
        self.first_feedback = self.last_fb = None
        self.state, self.fault, self.error_code, self._last_emcy = NRTSO, MotorFault.NONE, 0, -1
        t0 = time.monotonic()
        try:
            self.open(io)
        except HilError:
            self.lost = why
            raise
        self.log.info("CiA 402 drive node %d: set up again after its %s in %.0f ms", self.node_id, why,
                      (time.monotonic() - t0) * 1e3)

    # --- a listener -----------------------------------------------------------------------------------
    def listen(self) -> None:
        """A listen-only decoder of the drive's frames (module docstring); the NMT and SDO frames it hears tell
        it the rated torque and a set-up after a restart."""
        import canopen

        self.listening = True
        self.log = QUIET
        try:
            od = canopen.import_od(eds_path(self.cfg), self.node_id)
        except Exception as exc:
            raise HilError(f"drivers.motor.cia402.eds = {eds_path(self.cfg)}: {type(exc).__name__}: {exc}") from None
        self._tpdo = struct.Struct(_layout(od, (0x6041, 0x606C, 0x6077)))
        if self.c.rated_torque > 0:
            self._set_rated(self.c.rated_torque, "drivers.motor.cia402.rated_torque")
        net = self.network = canopen.Network()  # no bus: never sends
        node = self.node = canopen.RemoteNode(self.node_id, od)
        net.add_node(node)
        node.emcy.add_callback(self._on_emcy)
        self._listen_ids = frozenset((self.sdo_tx_id, self.ids["NMT"]))
        self.rx_ids = self.rx_ids | self._listen_ids
        self._started = True  # a listener joins a running drive

    def _heard(self, msg: can.Message) -> None:
        """A listener's NMT or SDO frame: NMT Start of this node ends a restart; the drive's expedited upload
        answer for 0x6076 gives the rated torque (CiA 301: command 0x43-0x4F, index, sub, up to 4 bytes)."""
        d = msg.data
        if msg.arbitration_id == self.ids["NMT"]:
            if len(d) == 2 and d[0] == 0x01 and d[1] in (0, self.node_id):
                self.lost, self.state = "", NRTSO
            return
        if len(d) == 8 and d[0] & 0xE3 == 0x43 and d[1] | d[2] << 8 == 0x6076 and d[3] == 0:
            size = 4 - ((d[0] >> 2) & 3)
            rated = int.from_bytes(bytes(d[4:4 + size]), "little")
            if rated > 0:
                self._set_rated(rated / 1000.0, "0x6076 (the start's SDO answer, heard)")

    def write(self, cycle: int, request: DriverRequest, mode: MotorMode, tau_m: float) -> Sequence[can.Message]:
        if self.lost:  # a restarted drive: no RPDO into its unknown mapping; the heartbeat and SYNC go on
            if cycle >= self._hb_due or cycle < self._hb_due - self.hb_every:
                self._hb_due = cycle + self.hb_every
                return (self._hb, self._sync)
            return (self._sync,)
        if request == _FAULT_RESET:
            cw = CW_FAULT_RESET  # bit 7 held while asked: its 0 -> 1 edge is the reset (after a cycle without it)
        else:
            cw = CONTROLWORD[self.state][request] if 0 <= request <= 3 else CW_DISABLE_VOLTAGE
        tq = 0
        if mode == _TORQUE and tau_m == tau_m:
            tq = round(tau_m * self.per_mille)
            lim = self.tq_max
            tq = -lim if tq < -lim else lim if tq > lim else tq
        rpdo = frame(self._rpdo_id, self._rpdo.pack(cw, tq))  # a new frame each cycle: a recorder may keep one
        if cycle >= self._hb_due or cycle < self._hb_due - self.hb_every:
            self._hb_due = cycle + self.hb_every
            return (self._hb, rpdo, self._sync)
        return (rpdo, self._sync)

    def final(self) -> Sequence[can.Message]:
        """Quick stop (from Operation enabled), then Disable voltage, each applied at its SYNC; the heartbeat
        stops with the service (the drive's consumer then acts, on a drive left enabled by anyone)."""
        if self.lost:
            return []
        pack = self._rpdo.pack
        out = []
        if self.state == OE:
            out += [can.Message(arbitration_id=self._rpdo_id, data=pack(CW_QUICK_STOP, 0), is_extended_id=False),
                    self._sync]
        out += [can.Message(arbitration_id=self._rpdo_id, data=pack(CW_DISABLE_VOLTAGE, 0), is_extended_id=False),
                self._sync]
        return out

    def describe(self) -> str:
        return f"CiA 402 node {self.node_id} (cyclic synchronous torque, SYNC 0x{self.c.sync_cob_id:03x})"


__all__ = ["Cia402Profile", "controlword", "state_of", "fault_of_code", "EMCY_OF_FAULT", "STATE_NAMES",
           "STATUS_BITS", "error_register", "cob_ids", "eds_path", "shipped_eds"]
