"""A virtual CiA 402 servo drive (cyclic synchronous torque) around the MotorDriver core (firmware_sim.profiles).

canopen's ``LocalNode`` gives the object dictionary from the EDS (``dbc/cia402_drive.eds``), the SDO server
and the NMT slave; it has no SYNC consumer, no synchronous PDO engine, no heartbeat consumer and no mapping
rules, so this node adds them (CiA 301): the PDO mapping is the OD's (0x1400/0x1600, 0x1800/0x1A00, set by
any master over SDO; a mapping entry is written only with its PDO invalid (COB-ID bit 31) and its count 0,
to a mappable object, at most 64 bits; one RPDO and one TPDO, as the EDS says), read when the node goes
OPERATIONAL; a synchronous RPDO (type
0..240) received is applied at the next SYNC (0x1005); a synchronous TPDO is sent per SYNC (type 1..240:
every n-th); the heartbeat consumer 0x1016:1 watches one producer from its first heartbeat on; 0x1017
produces this node's heartbeat; EMCY on a fault and on its reset. The power state machine (CiA 402 fig.
46, quick stop option 2: to Switch on disabled) drives the core (``on_request``), the target torque its
command (``on_command`` at each SYNC; per mille of 0x6076, limited by 0x6072), and the core's faults (its
protections and the scenario's injected faults) are the drive's Fault with their EMCY code (0x603F).

Time: ``receive`` and ``emit`` get the simulated time. The TPDO of a SYNC carries the state at the end of
the plant period the SYNC came in (sent by ``emit``; in lockstep before the time master's Sync: what a native
MotorFb carries), the same instant the encoder node's EncoderFb samples: the virtual plant steps whole periods,
so that is this drive's "sampled at the SYNC" (on the wall clock the TPDO leaves up to one period after the
SYNC; a late real-time wake-up's catch-up sends it after the catch-up, not with a state from before it).
The heartbeat consumer counts in simulated time. The core's own DriveCmd watchdog is off: the heartbeat
consumer with 0x6007 is this drive's last line (1 fault: latched CMD_TIMEOUT, EMCY 0x8130; 2 disable
voltage; 3 quick stop), applied to a drive in Operation enabled (as the native drive's watchdog is armed in
ENABLED only); a drive not in operation reports the heartbeat event (EMCY 0x8130, then the error reset) and
stays where it is (a controller that exits after disabling it leaves no fault behind).
"""

from __future__ import annotations

import logging
import math
import struct
from typing import Any, Sequence

import can

from firmware_sim.drivers import MotorDriver
from firmware_sim.profiles import DriveNode
from hil.protocol.cia402 import (
    CW_FAULT_RESET,
    EMCY_OF_FAULT,
    F,
    MODE_CST,
    NRTSO,
    OE,
    QSA,
    RTSO,
    SO,
    SOD,
    STATE_NAMES,
    STATUS_BITS,
    cob_ids,
    error_register,
    shipped_eds,
)
from hil.protocol.profile import frame
from hil.protocol.messages import ClutchMode, DriveCmd, DriverRequest, DriverState, MotorFault, MotorMode

log = logging.getLogger("firmware_sim")

INVALID = 0x80000000  # COB-ID bit 31: PDO not valid
ABORT_STATE, ABORT_MAP, ABORT_LENGTH, ABORT_RANGE = 0x08000022, 0x06040041, 0x06040042, 0x06090030
PDO_CODE = {(8, True): "b", (16, True): "h", (32, True): "i", (8, False): "B", (16, False): "H", (32, False): "I"}
EMCY_PDO_LENGTH = 0x8210  # PDO not processed due to length error
EMCY_HEARTBEAT = 0x8130
EMCY_INHIBIT = 0.1  # s between two EMCYs of the same code
_ENABLED, _FAULT = DriverState.ENABLED, DriverState.FAULT
_REQ_NONE = DriverRequest.NONE
_TORQUE, _OFF, _RELEASE = MotorMode.TORQUE, MotorMode.OFF, ClutchMode.RELEASE  # (globals: the per-SYNC command)
_NEG_INF = -math.inf


def _statusword(st: int) -> int:
    """The statusword of a power state: its bits, bit 4 voltage enabled, bit 5 quick stop (1: not active), bit 9
    remote."""
    sw = STATUS_BITS[st] | 0x0200
    if st in (RTSO, SO, OE, QSA):
        sw |= 0x10
    if st in (SOD, RTSO, SO):
        sw |= 0x20
    return sw


STATUSWORD = tuple(_statusword(st) for st in range(8))


class Cia402Drive(DriveNode):
    """The drive (module docstring); ``transitions``: (t, old, new, why) of the power state."""

    protocol = "cia402"

    def __init__(self, cfg: Any, core: MotorDriver, period: float, lockstep: bool):
        super().__init__(cfg, core, period, lockstep)
        core.watchdog_timeout = math.inf  # the heartbeat consumer is this drive's last line
        self.ids: set[int] = set()  # updated in place as the OD moves its SYNC and heartbeat ids (the hardware's)
        self.eds = shipped_eds()  # its own EDS, whatever drivers.motor.cia402.eds names for a real drive
        self.rated_mnm = max(1, int(round(cfg.motor.torque_max * 1000)))  # 0x6076: the motor's torque_max
        self.unit = cfg.drivers.motor.cia402.velocity_unit
        self._per_unit = 1.0 / self.unit  # 0x606C units per rad/s
        self._per_mille = 1e6 / self.rated_mnm  # 0x6077 per mille per N m
        self.transitions: list[tuple[float, str, str, str]] = []
        self.ignored = 0  # frames of its ids it could not use
        self.sent_emcy: list[int] = []
        self._was_powered = True
        self._boot(0.0, announce=False)

    @classmethod
    def ids_for(cls, cfg: Any) -> frozenset[int]:
        """The ids the drive consumes once the controller of ``cfg`` has set it up: NMT, its SDO requests, its
        RPDOs, the SYNC and the controller's heartbeat (a bus's receive filter)."""
        ids = cob_ids(cfg)
        return frozenset((0, ids["SDO rx"], ids["RPDO1"], 0x300 + cfg.drivers.motor.node_id, ids["SYNC"],
                          ids["controller heartbeat"]))

    # --- the node's life ----------------------------------------------------------------------------
    def _boot(self, t: float, announce: bool = True) -> None:
        """Power-up: a fresh OD (the EDS's values), NMT pre-operational, Switch on disabled."""
        import canopen

        self.network = canopen.Network(bus=self)
        self._out: list[can.Message] = []
        od = canopen.import_od(self.eds, self.node_id)
        local = self.local = canopen.LocalNode(self.node_id, od)
        local._write_callbacks.remove(local.nmt.on_write)  # 0x1017: produced here, in simulated time
        local.add_write_callback(self._on_write)
        local.add_read_callback(self._on_read)
        self.network.add_node(local)
        local.set_data(0x6076, 0, struct.pack("<I", self.rated_mnm))
        local.nmt._state = 127  # INITIALISING -> PRE-OPERATIONAL
        self.state = SOD
        self.mode = 0  # 0x6060
        self.cw = 0
        self.error_code = 0
        self._emcy_last = (-1, -math.inf)
        self._pending: bytes | None = None  # the RPDO received since the last SYNC
        self._tpdo_due = False
        self._syncs = 0
        self._hb_last = -math.inf  # the consumed heartbeat's last time (-inf: not yet: not monitored)
        self._hb_lost = False
        self._hb_sent = -math.inf
        self._rpdo = self._tpdo = None
        self._rx_at: tuple[int, int] = (-1, -1)  # positions of 0x6040, 0x6071 in the RPDO (-1: not mapped)
        self._tx_plain = False  # the TPDO is 0x6041 + 0x606C + 0x6077 (the hot path's layout)
        self._applied: tuple[int, int] = (-1, -1)  # (controlword, state) after the last controlword applied
        self._tq_max = 1000  # 0x6072, per mille
        self._hb_ms = 0  # 0x1017
        self._abort = 1  # 0x6007
        self._operational = False
        self._live = False  # the node has driven the core since its boot (the core's own boot is then seen)
        self._consumer()
        if announce:
            self._out.append(can.Message(arbitration_id=0x700 + self.node_id, data=b"\x00", is_extended_id=False))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """canopen's bus: what the LocalNode sends (SDO answers) is collected, handed back by receive/emit."""
        self._out.append(msg)

    def _take_out(self) -> Sequence[can.Message]:
        """The frames sent since the last call (receive's and emit's answer; inline there, every frame)."""
        out = self._out
        if not out:  # (most frames are answered by nothing: no new list for them)
            return ()
        self._out = []
        return out

    def _power(self, t: float) -> bool:
        """The core's power (a scenario's silence/restart of MotorDriver): off -> nothing; back -> boot."""
        on = self.core.powered
        if on and not self._was_powered:
            self._boot(t)
        self._was_powered = on
        return on

    def _core_booted(self, t: float) -> None:
        """The core rebooted under the node (a power cycle the hardware does not hand the node, its frames held
        off meanwhile: the core back DISABLED with no request since): the node boots with it (the EDS's values,
        no PDO mapped, pre-operational, its boot-up sent)."""
        core = self.core
        if self._live and core.last_request is _REQ_NONE and core.state == DriverState.DISABLED:
            self._boot(t)

    # --- OD hooks (SDO) -----------------------------------------------------------------------------
    def _on_read(self, index: int, subindex: int, od: Any) -> Any:
        if index == 0x6041:
            return self.statusword()
        if index == 0x6061:
            return self.mode
        if index == 0x6060:
            return self.mode
        if index == 0x603F:
            return self.error_code
        if index == 0x1001:
            return error_register(self.error_code)
        if index == 0x606C:
            return self._velocity()
        if index == 0x6077:
            return self._torque()
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        from canopen.sdo import SdoAbortedError

        get = self.local.get_data
        if index in (0x1600, 0x1A00):
            com = (0x1400 if index < 0x1A00 else 0x1800) + (index & 0xFF)
            cob, = struct.unpack("<I", get(com, 1))
            count = get(index, 0)[0]
            if not cob & INVALID:
                raise SdoAbortedError(ABORT_STATE)  # mapping only with the PDO invalid
            if subindex == 0:
                n = data[0]
                if n > 8:
                    raise SdoAbortedError(ABORT_LENGTH)
                bits = 0
                for s in range(1, n + 1):
                    entry, = struct.unpack("<I", get(index, s))
                    bits += self._mappable(entry, rx=index < 0x1A00)
                if bits > 64:
                    raise SdoAbortedError(ABORT_LENGTH)
            elif count != 0:
                raise SdoAbortedError(ABORT_STATE)  # entries only with the count 0
            else:
                entry, = struct.unpack("<I", data)
                if entry:
                    self._mappable(entry, rx=index < 0x1A00)
        elif index == 0x6060:
            mode = struct.unpack("<b", data)[0]
            if mode not in (0, MODE_CST):
                raise SdoAbortedError(ABORT_RANGE)
            self.mode = mode
        elif index == 0x6007:
            if struct.unpack("<h", data)[0] not in (0, 1, 2, 3):
                raise SdoAbortedError(ABORT_RANGE)
            self._abort = struct.unpack("<h", data)[0]
        elif index == 0x6072:
            self._tq_max = struct.unpack("<H", data)[0]
        elif index == 0x1017:
            self._hb_ms = struct.unpack("<H", data)[0]

    def _mappable(self, entry: int, rx: bool) -> int:
        """The bits of one mapping entry (index << 16 | sub << 8 | bits), or an SDO abort."""
        from canopen.sdo import SdoAbortedError

        index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        od = self.local.object_dictionary
        try:
            var = od[index] if sub == 0 and index in od and not hasattr(od[index], "subindices") else od[index][sub]
        except (KeyError, TypeError):
            raise SdoAbortedError(ABORT_MAP) from None
        if not var.pdo_mappable or len(var) != bits or (rx and not var.writable) or (not rx and not var.readable):
            raise SdoAbortedError(ABORT_MAP)
        return bits

    def _compile(self, com: int, mapping: int) -> tuple[int, int, list[int], struct.Struct] | None:
        """A PDO from the OD: (COB-ID, transmission type, mapped indices, layout), None if invalid."""
        get = self.local.get_data
        cob, = struct.unpack("<I", get(com, 1))
        if cob & INVALID:
            return None
        n = get(mapping, 0)[0]
        idx, fmt = [], "<"
        od = self.local.object_dictionary
        for s in range(1, n + 1):
            entry, = struct.unpack("<I", get(mapping, s))
            index, sub = entry >> 16, (entry >> 8) & 0xFF
            var = od[index][sub] if sub else od[index]
            idx.append(index)
            fmt += PDO_CODE[(len(var), var.data_type in (2, 3, 4))]
        return cob & 0x7FF, get(com, 2)[0], idx, struct.Struct(fmt)

    # --- frames in -----------------------------------------------------------------------------------
    def receive(self, msg: can.Message, t: float) -> Sequence[can.Message]:
        core = self.core
        if not (core.powered and self._was_powered) and not self._power(t):
            return ()
        if self._live and core.last_request is _REQ_NONE:  # (the hot path: one check per frame)
            self._core_booted(t)
        cid = msg.arbitration_id
        op = self._operational
        if op and cid == self._sync_cob:
            if msg.dlc == 0:
                self._on_sync(t)
            else:
                self.ignored += 1
        elif op and self._rpdo is not None and cid == self._rpdo[0]:
            if msg.dlc != self._rpdo[3].size:
                self.ignored += 1
                self._emcy(EMCY_PDO_LENGTH, t)
            else:
                self._pending = bytes(msg.data)
        elif cid == self._hb_id and self._hb_id >= 0:
            if msg.dlc == 1:
                self._hb_last = t
                self._hb_lost = False
            else:
                self.ignored += 1
        elif cid == 0:
            if msg.dlc == 2:
                self.network.notify(cid, msg.data, msg.timestamp)
                self._nmt_changed(t)
            else:
                self.ignored += 1
        elif cid == 0x600 + self.node_id:
            if self.local.nmt.state == "STOPPED":
                pass  # no SDO in Stopped (CiA 301)
            elif msg.dlc == 8:
                self.network.notify(cid, msg.data, msg.timestamp)
            else:
                self.ignored += 1
            self._consumer()
        out = self._out  # (_take_out, inline)
        if not out:
            return ()
        self._out = []
        return out

    def _consumer(self) -> None:
        """0x1016:1 (after an SDO): the producer watched and its time; 0x1005's SYNC id; the ids consumed."""
        get = self.local.get_data
        v, = struct.unpack("<I", get(0x1016, 1))
        self._hb_id = 0x700 + ((v >> 16) & 0x7F) if v & 0xFFFF else -1
        self._hb_time = (v & 0xFFFF) / 1000.0
        self._sync_cob = struct.unpack("<I", get(0x1005, 0))[0] & 0x7FF
        rpdo = struct.unpack("<I", get(0x1400, 1))[0] & 0x7FF
        ids = {0, 0x600 + self.node_id, self._sync_cob, rpdo} | ({self._hb_id} if self._hb_id >= 0 else set())
        self.ids.clear()
        self.ids.update(ids)

    def _nmt_changed(self, t: float) -> None:
        state = self.local.nmt.state
        was = self._operational
        self._operational = state == "OPERATIONAL"
        if state == "INITIALISING":  # reset node / communication: boot again
            self._boot(t)
            return
        if self._operational and not was:
            self._consumer()
            rp = self._rpdo = self._compile(0x1400, 0x1600)
            tp = self._tpdo = self._compile(0x1800, 0x1A00)
            self._rx_at = tuple(rp[2].index(i) if rp is not None and i in rp[2] else -1 for i in (0x6040, 0x6071))
            self._tx_plain = tp is not None and tp[2] == [0x6041, 0x606C, 0x6077]
            self._applied = (-1, -1)
            self._syncs = 0
        elif was and not self._operational and self.state == OE:
            self._abort_connection(t, f"NMT {state} while enabled")

    def _on_sync(self, t: float) -> None:
        """A SYNC: the pending RPDO applied, the TPDO due (now, or after the period in lockstep)."""
        pend = self._pending
        rp = self._rpdo
        if pend is not None and rp is not None and rp[1] <= 240:
            self._pending = None
            values = rp[3].unpack(pend)
            at_cw, at_tq = self._rx_at
            if at_cw >= 0:
                cw = values[at_cw]
                if (cw, self.state) != self._applied:  # the same command in the same state: no transition
                    self._controlword(cw, t)
                    self._applied = (cw, self.state)
            if at_tq >= 0:  # the target torque (per mille of the rated torque) to the core, in Operation
                tq = values[at_tq]  # enabled and mode 10 (inline: every SYNC)
                lim = self._tq_max
                tq = -lim if tq < -lim else lim if tq > lim else tq
                on = self.state == OE and self.mode == MODE_CST
                self.core.on_command(DriveCmd(_TORQUE if on else _OFF, _RELEASE, tq * self.rated_mnm / 1e6, 0.0), t)
        self._syncs += 1
        tp = self._tpdo
        if tp is not None and 1 <= tp[1] <= 240 and self._syncs % tp[1] == 0:
            self._tpdo_due = True  # sent by emit, after the plant period the SYNC came in

    # --- the power state machine ----------------------------------------------------------------------
    def statusword(self) -> int:
        return STATUSWORD[self.state]

    def _set(self, new: int, t: float, why: str) -> None:
        old = self.state
        if new == old:
            return
        self.state = new
        self.transitions.append((t, STATE_NAMES[old], STATE_NAMES[new], why))
        log.info("t=%.4f s CiA 402 drive node %d: %s -> %s (%s)", t, self.node_id, STATE_NAMES[old], STATE_NAMES[new], why)
        core = self.core
        self._live = True
        if new == OE:
            core.on_request(DriverRequest.READY, t)
            core.on_request(DriverRequest.ENABLE, t)
            if core.state != _ENABLED:  # refused (the encoder not ready): back to Switched on
                self.state = SO
                self.transitions.append((t, STATE_NAMES[OE], STATE_NAMES[SO], "enable refused by the drive"))
        elif new == SO:
            core.on_request(DriverRequest.READY, t)
        elif new in (SOD, RTSO, QSA, NRTSO):
            core.on_request(DriverRequest.DISABLE, t)

    def _controlword(self, cw: int, t: float) -> None:
        prev, self.cw = self.cw, cw
        st = self.state
        if st == F:
            if cw & CW_FAULT_RESET and not prev & CW_FAULT_RESET:
                self._fault_reset(t)
            return
        if cw & 0x02 == 0:  # Disable voltage
            self._set(SOD, t, "controlword Disable voltage")
        elif cw & 0x04 == 0:  # Quick stop (option 2: stop, then Switch on disabled)
            if st == OE:
                self._set(QSA, t, "controlword Quick stop")
            self._set(SOD, t, "quick stop done" if st == OE else "controlword Quick stop")
        elif cw & 0x8F == 0x06:  # Shutdown
            if st in (SOD, SO, OE):
                self._set(RTSO, t, "controlword Shutdown")
        elif cw & 0x8F == 0x07:  # Switch on / Disable operation
            if st in (RTSO, OE):
                self._set(SO, t, "controlword Switch on" if st == RTSO else "controlword Disable operation")
        elif cw & 0x8F == 0x0F:  # Enable operation (from Ready to switch on: Switch on first, CiA 402 3 + 4)
            if st == RTSO:
                self._set(SO, t, "controlword Enable operation (switch on)")
            if self.state == SO:
                self._set(OE, t, "controlword Enable operation")

    def _fault(self, code: int, t: float, why: str) -> None:
        if self.state == F:
            return
        self.error_code = code
        self._set(F, t, why)
        self._emcy(code, t)

    def _fault_reset(self, t: float) -> None:
        core = self.core
        if self._hb_id >= 0 and self._hb_last > -math.inf and t - self._hb_last >= self._hb_time:
            self.transitions.append((t, "FAULT", "FAULT", "fault reset refused: the heartbeat is still missing"))
            return
        if core.state == DriverState.FAULT:
            core.on_request(DriverRequest.NONE, t)
            core.on_request(DriverRequest.FAULT_RESET, t)
            if core.state == DriverState.FAULT:  # its cause is still there
                self.transitions.append((t, "FAULT", "FAULT", f"fault reset refused: {core.fault.name}"))
                return
        self._hb_lost = False
        self.error_code = 0
        self._set(SOD, t, "controlword Fault reset")
        self._emcy(0, t)

    def _abort_connection(self, t: float, why: str) -> None:
        """0x6007's reaction to the lost controller."""
        option = self._abort
        if option == 1:
            self.core._trip(MotorFault.CMD_TIMEOUT, why, t)
            self._fault(EMCY_HEARTBEAT, t, why)
        elif option == 2:
            self._set(SOD, t, f"{why}: Disable voltage (0x6007 = 2)")
        elif option == 3:
            if self.state == OE:
                self._set(QSA, t, f"{why}: Quick stop (0x6007 = 3)")
            self._set(SOD, t, "quick stop done")

    def _emcy(self, code: int, t: float) -> None:
        """One EMCY; the same code again within EMCY_INHIBIT is not sent (0x1015's inhibit time: a flood of bad
        frames is not answered by a flood of EMCYs)."""
        if code == self._emcy_last[0] and t - self._emcy_last[1] < EMCY_INHIBIT:
            return
        self._emcy_last = (code, t)
        self.sent_emcy.append(code)
        if len(self.sent_emcy) > 1000:
            del self.sent_emcy[:-1000]
        self.local.emcy.send(code, error_register(code))

    # --- after each plant period ---------------------------------------------------------------------
    def emit(self, t: float) -> Sequence[can.Message]:
        core = self.core
        if not (core.powered and self._was_powered) and not self._power(t):
            return ()
        if self._live and core.last_request is _REQ_NONE:
            self._core_booted(t)
        if core.state == _FAULT and self.state != F:  # a protection or an injected fault
            self._fault(EMCY_OF_FAULT.get(core.fault, 0x6100), t, f"drive fault {core.fault.name}")
        if self._hb_id >= 0 and self._hb_last > _NEG_INF and not self._hb_lost \
                and t - self._hb_last >= self._hb_time > 0:
            self._hb_lost = True  # until the next heartbeat
            why = f"heartbeat of node {self._hb_id - 0x700} missing for {(t - self._hb_last) * 1e3:.0f} ms"
            if self.state in (OE, QSA):  # 0x6007 acts on a drive in operation (the native watchdog: ENABLED only)
                if self._abort != 1:
                    self._emcy(EMCY_HEARTBEAT, t)  # (option 1's Fault sends it as its error code)
                self._abort_connection(t, why)
            elif self.state != F:  # a disabled drive: the heartbeat event is reported, no reaction
                self._emcy(EMCY_HEARTBEAT, t)
                self._emcy(0, t)
                self.transitions.append((t, STATE_NAMES[self.state], STATE_NAMES[self.state], why))
        out = self._out
        if self._tpdo_due:
            self._tpdo_due = False
            tp = self._tpdo
            if self._tx_plain:  # 0x6041, 0x606C, 0x6077 (the controller's mapping; _tpdo_frame, inline)
                w = core.w
                out.append(frame(tp[0], tp[3].pack(STATUSWORD[self.state], 0 if w != w else round(w * self._per_unit),
                                                   round(core.tau * self._per_mille))))
            else:
                out.append(self._tpdo_frame())
        hb = self._hb_ms
        if hb and t - self._hb_sent >= hb / 1000.0 - 1e-9:
            self._hb_sent = t
            out.append(can.Message(arbitration_id=0x700 + self.node_id, data=bytes((self.local.nmt._state,)),
                                   is_extended_id=False))
        if not out:  # (_take_out, inline)
            return ()
        self._out = []
        return out

    def _velocity(self) -> int:
        w = self.core.w
        return 0 if w != w else int(round(w / self.unit))

    def _torque(self) -> int:
        return int(round(self.core.tau * 1e6 / self.rated_mnm))

    def _tpdo_frame(self) -> can.Message:
        tp = self._tpdo
        core = self.core
        w = core.w
        vel = 0 if w != w else round(w * self._per_unit)
        tq = round(core.tau * self._per_mille)
        if self._tx_plain:  # 0x6041, 0x606C, 0x6077 (the controller's mapping)
            data = tp[3].pack(STATUSWORD[self.state], vel, tq)
        else:
            values = {0x6041: STATUSWORD[self.state], 0x606C: vel, 0x6077: tq, 0x6061: self.mode,
                      0x603F: self.error_code}
            data = tp[3].pack(*(values.get(i, 0) for i in tp[2]))
        return frame(tp[0], data)


__all__ = ["Cia402Drive", "NRTSO"]
