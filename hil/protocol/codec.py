"""The DBC codec: typed SI payloads <-> CAN frames, with E2E protection, compiled once for the hot path.

Both sides of the bus use the same classes, from their own node's point of view::

    codec = get_codec()                              # dbc/drive.dbc, loaded and checked once
    ctrl = codec.endpoint("Controller")              # sends DriveCmd, ...; receives MotorFb, ...
    bus.send(ctrl.encode(DriveCmd(MotorMode.TORQUE, ClutchMode.CURRENT, 1.5, 0.8)))
    fb = ctrl.check(bus.recv(0))                     # MotorFb(...) / EncoderFb(...) / ... or None

    motor = codec.endpoint("MotorDriver")            # the virtual driver (firmware_sim)
    cmd = motor.check(frame)                         # DriveCmd(...) or None
    bus.send(motor.encode(MotorFb(DriverState.ENABLED, w_m, tau_m, MotorFault.NONE)))

``Sender.encode`` checks every value against the DBC range in raw integers (a value out of range,
nan without an SNA, a wrong type or enum value is a FrameError naming the frame and signal), then
packs the raw values and the alive counter, then writes the profile 2 CRC. ``Receiver.check`` never
raises on a bad frame: it counts the failure under its kind (crc, counter_repeat, counter_jump,
wrong_length, unknown_id, out_of_range), per message, and returns None, so a bad frame is never
passed on. Frames of the DBC that are not addressed to the receiving node are ignored (counted as
``ignored``, not as failures).

Packing: with the shifts and masks that ``hil.protocol.packing`` compiles from the cantools Message
when the DBC loads (``MessageSpec.layout``, checked against cantools then and in the tests; about
half the time per frame of the bitstruct path). A message it does not compile (a big-endian signal,
say) has ``layout = None`` and is packed and unpacked by cantools
(``Message.encode(scaling=False, strict=False)`` / ``decode_simple(scaling=False)``), which stays
the reference: both paths give the same bytes, payloads, failures and errors.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass, field, fields
from enum import IntEnum
from operator import attrgetter
from typing import Any, Callable, Iterable

import can

from hil.protocol import e2e, packing
from hil.protocol.dbc import attribute, load_database
from hil.protocol.errors import FrameError, ProtocolError
from hil.protocol.messages import ENUMS, PAYLOADS, Payload

NAN = math.nan
MAX_CLASSIC_LENGTH = 8


@dataclass(frozen=True)
class SignalSpec:
    """One payload signal of a message, as the DBC defines it (physical = raw * scale + offset)."""

    name: str
    unit: str
    scale: float
    offset: float
    minimum: float  # physical range of valid values (DBC [min|max])
    maximum: float
    raw_min: int
    raw_max: int
    sna: int | None  # raw value meaning "not available" (VAL_ ... "SNA"), decoded as nan
    enum: type[IntEnum] | None
    comment: str = ""

    @property
    def resolution(self) -> float:
        return abs(self.scale)


@dataclass(frozen=True)
class MessageSpec:
    """One message of the DBC with what the protocol needs to know about it."""

    name: str
    frame_id: int
    length: int
    cycle_time: float | None  # s, GenMsgCycleTime (for control-cycle messages: the default rate)
    control_cycle: bool  # HilRate = ControlCycle: sent once per control cycle
    send_type: str  # GenMsgSendType: Cyclic | Event | CyclicAndEvent
    senders: tuple[str, ...]
    receivers: tuple[str, ...]
    data_ids: tuple[int, ...]  # profile 2 DataIDList, indexed by the counter
    payload: type
    signals: tuple[SignalSpec, ...]
    crc_signal: str
    counter_signal: str
    comment: str = ""
    message: Any = field(default=None, compare=False, repr=False)  # the cantools Message
    # shift-and-mask packer compiled from ``message`` (None: cantools packs and unpacks this message)
    layout: packing.Layout | None = field(default=None, compare=False, repr=False)

    def period(self, control_period: float | None = None) -> float | None:
        """Seconds between two frames: the control period for control-cycle messages."""
        if self.control_cycle and control_period:
            return control_period
        return self.cycle_time

    def signal(self, name: str) -> SignalSpec:
        for sig in self.signals:
            if sig.name == name:
                return sig
        raise ProtocolError(f"{self.name}: no signal {name!r}")


@dataclass
class RxStats:
    """What one receiver saw of one message. Failure kinds are counted separately."""

    received: int = 0  # frames with this id (good and bad)
    ok: int = 0  # passed on
    crc: int = 0
    counter_repeat: int = 0
    counter_jump: int = 0
    wrong_length: int = 0
    out_of_range: int = 0
    lost: int = 0  # frames inferred lost from counter steps 2..max_delta (accepted ones)
    consecutive_bad: int = 0  # bad frames since the last good one
    last_counter: int = -1  # -1: no frame accepted yet (the next one synchronises)
    last_timestamp: float = NAN  # msg.timestamp of the last good frame

    @property
    def failures(self) -> int:
        return self.crc + self.counter_repeat + self.counter_jump + self.wrong_length + self.out_of_range


@dataclass(frozen=True)
class Failure:
    """The last frame a receiver refused: kind, frame (name or hex id), signal, what was wrong."""

    kind: str
    frame: str
    signal: str = ""
    detail: str = ""

    def error(self) -> FrameError:
        return FrameError(self.frame, self.signal, self.kind, self.detail)


# ------------------------------------------------------------------------------------------------
# compiling the DBC


def _comment(obj: Any) -> str:
    c = getattr(obj, "comment", None)
    return c if isinstance(c, str) else ""


def _compile_signal(msg_name: str, sig: Any) -> SignalSpec:
    where = f"{msg_name}.{sig.name}"
    if sig.is_float:
        raise ProtocolError(f"{where}: float signals are not supported (use scaled integers)")
    enum = ENUMS.get(sig.name)
    choices = {int(k): str(v) for k, v in (sig.choices or {}).items()}
    scale, offset = sig.scale, sig.offset
    lo_bits = -(1 << (sig.length - 1)) if sig.is_signed else 0
    hi_bits = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    minimum = sig.minimum if sig.minimum is not None else lo_bits * scale + offset
    maximum = sig.maximum if sig.maximum is not None else hi_bits * scale + offset
    raw_a, raw_b = round((minimum - offset) / scale), round((maximum - offset) / scale)
    raw_min, raw_max = min(raw_a, raw_b), max(raw_a, raw_b)
    if raw_min < lo_bits or raw_max > hi_bits:
        raise ProtocolError(f"{where}: range [{minimum:g}, {maximum:g}] does not fit {sig.length} bits")
    sna = None
    if enum is not None:
        expected = {int(m): m.name for m in enum}
        if choices != expected:
            raise ProtocolError(f"{where}: VAL_ table {choices} differs from hil.protocol.messages.{enum.__name__}")
        if scale != 1 or offset != 0:
            raise ProtocolError(f"{where}: an enum signal must have scale 1 and offset 0")
    else:
        for raw, label in choices.items():
            if label != "SNA":
                raise ProtocolError(f"{where}: value table entry {raw} {label!r}: only SNA is allowed on a "
                                    "physical signal (or add an IntEnum to hil.protocol.messages.ENUMS)")
            if raw_min <= raw <= raw_max:
                raise ProtocolError(f"{where}: SNA raw value {raw} lies inside the valid range")
            sna = raw
    return SignalSpec(sig.name, sig.unit or "", scale, offset, minimum, maximum, raw_min, raw_max, sna, enum,
                      _comment(sig))


def _compile_message(db: Any, msg: Any) -> MessageSpec:
    name = msg.name
    if msg.is_extended_frame or msg.is_fd or msg.is_multiplexed():
        raise ProtocolError(f"{name}: only classic, standard-id, non-multiplexed frames are supported")
    if msg.length > MAX_CLASSIC_LENGTH:
        raise ProtocolError(f"{name}: length {msg.length} > 8")
    payload = PAYLOADS.get(name)
    if payload is None:
        raise ProtocolError(f"{name}: no payload class in hil.protocol.messages.PAYLOADS")
    crc_name, counter_name = f"{name}_crc", f"{name}_counter"
    by_name = {s.name: s for s in msg.signals}
    crc, counter = by_name.get(crc_name), by_name.get(counter_name)
    profile = attribute(db, msg, "E2EProfile")
    if profile != "P02":
        raise ProtocolError(f"{name}: E2EProfile is {profile!r}; every frame must use P02")
    if crc is None or (crc.start, crc.length, crc.byte_order, crc.is_signed) != (0, 8, "little_endian", False):
        raise ProtocolError(f"{name}.{crc_name}: profile 2 needs an unsigned 8-bit CRC at bit 0 (byte 0)")
    if counter is None or (counter.start, counter.length, counter.byte_order, counter.is_signed) != (
        8, 4, "little_endian", False
    ):
        raise ProtocolError(f"{name}.{counter_name}: profile 2 needs an unsigned 4-bit counter at bit 8")
    base = attribute(db, msg, "E2EDataID")
    try:
        data_ids = e2e.data_id_list(int(base))
    except (TypeError, ValueError) as exc:
        raise ProtocolError(f"{name}: E2EDataID: {exc}") from None
    signals = tuple(_compile_signal(name, s) for s in msg.signals if s.name not in (crc_name, counter_name))
    field_names = tuple(f.name for f in fields(payload))
    if field_names != tuple(s.name for s in signals):
        raise ProtocolError(f"{name}: payload class fields {field_names} differ from the DBC signals "
                            f"{tuple(s.name for s in signals)}")
    cycle_ms = msg.cycle_time
    try:
        layout: packing.Layout | None = packing.compile_layout(msg)
    except packing.Unsupported:
        layout = None  # cantools packs this one
    return MessageSpec(
        name=name,
        frame_id=msg.frame_id,
        length=msg.length,
        cycle_time=cycle_ms / 1000.0 if cycle_ms else None,
        control_cycle=attribute(db, msg, "HilRate") == "ControlCycle",
        send_type=str(attribute(db, msg, "GenMsgSendType") or "Cyclic"),
        senders=tuple(msg.senders),
        receivers=tuple(sorted(msg.receivers)),
        data_ids=data_ids,
        payload=payload,
        signals=signals,
        crc_signal=crc_name,
        counter_signal=counter_name,
        comment=_comment(msg),
        message=msg,
        layout=layout,
    )


# ------------------------------------------------------------------------------------------------
# hot-path tables


def _getter(names: tuple[str, ...]) -> Callable[[Any], tuple]:
    if len(names) == 1:
        one = names[0]
        return lambda p: (getattr(p, one),)
    return attrgetter(*names)


def _enum_in(enum: type[IntEnum]) -> dict:
    return {int(m): int(m) for m in enum}


def _enum_out(enum: type[IntEnum]) -> dict:
    return {int(m): m for m in enum}


def _packed_rows(spec: MessageSpec) -> tuple[tuple, int] | None:
    """The sender's rows (scale, offset, raw_min, raw_max, sna, enum_in, shift, mask) of the payload
    signals and the counter's shift, from the compiled layout; None (cantools packs) if there is no
    layout or a raw value the encoder can produce (range, SNA, enum values) does not fit its field:
    cantools refuses such a value where a mask would cut it."""
    layout = spec.layout
    if layout is None:
        return None
    rows = []
    for s in spec.signals:
        f = layout.field(s.name)
        raws = [s.raw_min, s.raw_max]
        raws += [s.sna] if s.sna is not None else []
        raws += [int(m) for m in s.enum] if s.enum is not None else []
        if not all(f.fits(r) for r in raws):
            return None
        rows.append((s.scale, s.offset, s.raw_min, s.raw_max, s.sna, _enum_in(s.enum) if s.enum else None,
                     f.start, f.mask))
    return tuple(rows), layout.field(spec.counter_signal).start


class _Tx:
    __slots__ = ("spec", "frame_id", "length", "get", "table", "rows", "counter_shift", "raw", "encode",
                 "data_ids", "counter", "crc_name", "counter_name")

    def __init__(self, spec: MessageSpec):
        self.spec = spec
        self.frame_id = spec.frame_id
        self.length = spec.length
        self.get = _getter(tuple(s.name for s in spec.signals))
        self.table = tuple(
            (s.name, s.scale, s.offset, s.raw_min, s.raw_max, s.sna, _enum_in(s.enum) if s.enum else None)
            for s in spec.signals
        )
        packed = _packed_rows(spec)
        self.rows, self.counter_shift = packed if packed is not None else (None, 0)
        self.crc_name = spec.crc_signal
        self.counter_name = spec.counter_signal
        self.raw: dict[str, int] = {spec.crc_signal: 0, spec.counter_signal: 0}
        self.encode = spec.message.encode
        self.data_ids = spec.data_ids
        self.counter = 0


class _Rx(RxStats):
    __slots__ = ("spec", "name", "length", "decode", "table", "rows", "data_ids", "cls", "latest")

    def __init__(self, spec: MessageSpec):
        super().__init__()
        self.spec = spec
        self.name = spec.name
        self.length = spec.length
        # decode_simple: Message.decode without the container dispatch (cantools >= 37), else decode
        self.decode = getattr(spec.message, "decode_simple", spec.message.decode)
        self.table = tuple(
            (s.name, s.scale, s.offset, s.raw_min, s.raw_max, s.sna, _enum_out(s.enum) if s.enum else None)
            for s in spec.signals
        )
        # + (shift, mask, sign bit) of each signal in the compiled layout; None: cantools unpacks
        layout, names = spec.layout, [s.name for s in spec.signals]
        self.rows = None if layout is None else tuple(
            row + (f.start, f.mask, f.sign_bit) for row, f in zip(self.table, map(layout.field, names))
        )
        self.data_ids = spec.data_ids
        self.cls = spec.payload
        self.latest: Any = None


# ------------------------------------------------------------------------------------------------


class Codec:
    """The compiled DBC: message specs by name, id and payload class; factory of node views."""

    def __init__(self, db: Any = None, dbc_path: str | os.PathLike[str] | None = None):
        self.db = db if db is not None else load_database(dbc_path)
        specs = [_compile_message(self.db, m) for m in self.db.messages]
        self.messages: dict[str, MessageSpec] = {s.name: s for s in specs}
        self.by_id: dict[int, MessageSpec] = {s.frame_id: s for s in specs}
        self.by_payload: dict[type, MessageSpec] = {s.payload: s for s in specs}
        owner: dict[int, str] = {}
        for s in specs:
            for d in s.data_ids:
                if d in owner:
                    raise ProtocolError(f"{s.name}: E2EDataID list shares data id {d} with {owner[d]} "
                                        "(bases must be 16 apart)")
                owner[d] = s.name
        missing = set(PAYLOADS) - set(self.messages)
        if missing:
            raise ProtocolError(f"messages {sorted(missing)} of hil.protocol.messages are not in the DBC")
        self.nodes: tuple[str, ...] = tuple(n.name for n in self.db.nodes)
        self._tools: tuple[Sender, Receiver] | None = None
        for s in specs:
            for n in s.senders + s.receivers:
                if n not in self.nodes:
                    raise ProtocolError(f"{s.name}: node {n!r} is not declared in BU_")

    # --- lookups ---------------------------------------------------------------------------------

    def spec(self, key: str | type | int) -> MessageSpec:
        """The spec of a message by name, payload class or frame id (ProtocolError if unknown)."""
        table = self.messages if isinstance(key, str) else self.by_id if isinstance(key, int) else self.by_payload
        try:
            return table[key]
        except KeyError:
            shown = hex(key) if isinstance(key, int) else getattr(key, "__name__", key)
            raise ProtocolError(f"{shown}: not a message of the DBC") from None

    def _check_nodes(self, nodes: Iterable[str]) -> tuple[str, ...]:
        nodes = tuple(nodes)
        for n in nodes:
            if n not in self.nodes:
                raise ProtocolError(f"{n!r}: not a node of the DBC (nodes: {', '.join(self.nodes)})")
        return nodes

    def sent_by(self, *nodes: str) -> tuple[MessageSpec, ...]:
        nodes = self._check_nodes(nodes)
        return tuple(s for s in self.messages.values() if any(n in s.senders for n in nodes))

    def received_by(self, *nodes: str) -> tuple[MessageSpec, ...]:
        """Messages addressed to any of ``nodes`` (no nodes: every message, a bus monitor)."""
        nodes = self._check_nodes(nodes)
        if not nodes:
            return tuple(self.messages.values())
        return tuple(s for s in self.messages.values() if any(n in s.receivers for n in nodes))

    # --- node views ------------------------------------------------------------------------------

    def sender(self, *nodes: str) -> "Sender":
        """Encoder of the messages ``nodes`` send (no nodes: every message), one counter per message."""
        specs = self.sent_by(*nodes) if nodes else tuple(self.messages.values())
        return Sender(specs, label="+".join(nodes) or "any node")

    def receiver(self, *nodes: str, max_delta_counter: int = 1, fault_threshold: int = 3) -> "Receiver":
        """Checker/decoder of the messages addressed to ``nodes`` (no nodes: all, a bus monitor)."""
        return Receiver(self.received_by(*nodes), set(self.by_id), label="+".join(nodes) or "monitor",
                        max_delta_counter=max_delta_counter, fault_threshold=fault_threshold)

    def endpoint(self, *nodes: str, max_delta_counter: int = 1, fault_threshold: int = 3) -> "Endpoint":
        """Sender + receiver of one node (or of several nodes played by one process)."""
        if not nodes:
            raise ProtocolError("endpoint: name at least one node")
        return Endpoint(self.sender(*nodes),
                        self.receiver(*nodes, max_delta_counter=max_delta_counter, fault_threshold=fault_threshold))

    def endpoint_for(self, can_cfg: Any, *nodes: str) -> "Endpoint":
        """``endpoint`` with the E2E thresholds of a ``can:`` config section (CanConfig)."""
        return self.endpoint(*nodes, max_delta_counter=can_cfg.e2e_max_delta_counter,
                             fault_threshold=can_cfg.e2e_fault_threshold)

    # --- stateless helpers (tools, tests) --------------------------------------------------------

    def encode(self, payload: Payload, counter: int = 0) -> can.Message:
        """One frame with an explicit counter, no sender state (tools and tests)."""
        if self._tools is None:
            self._tools = (self.sender(), self.receiver())
        return self._tools[0].encode(payload, counter=counter)

    def decode(self, msg: can.Message) -> Payload:
        """Check (length, CRC, ranges; no counter history) and decode one frame; FrameError if bad."""
        if self._tools is None:
            self._tools = (self.sender(), self.receiver())
        rx = self._tools[1]
        rx.reset()
        rx.last_failure = None
        payload = rx.check(msg)
        if payload is None:
            failure = rx.last_failure or Failure("unknown_id", f"0x{msg.arbitration_id:x}", "", "not decoded")
            raise failure.error()
        return payload


class Sender:
    """Encodes payloads into frames with alive counter and CRC; one counter per message."""

    def __init__(self, specs: Iterable[MessageSpec], label: str = ""):
        self.label = label
        self._tx: dict[type, _Tx] = {s.payload: _Tx(s) for s in specs}
        self.names = tuple(t.spec.name for t in self._tx.values())

    def counter(self, name: str) -> int:
        """The counter the next frame of ``name`` will carry."""
        for tx in self._tx.values():
            if tx.spec.name == name:
                return tx.counter
        raise ProtocolError(f"{self.label} does not send {name}")

    def encode(self, payload: Payload, counter: int | None = None) -> can.Message:
        """A frame of ``payload``; the message's counter advances unless ``counter`` is given.

        Not thread-safe (the counters; the cantools path reuses one raw-value dict per message): one
        Sender per thread.
        """
        tx = self._tx.get(payload.__class__)
        if tx is None:
            raise ProtocolError(f"{self.label} does not send {type(payload).__name__} "
                                f"(it sends {', '.join(self.names) or 'nothing'})")
        rows = tx.rows
        if rows is None:
            return self._encode_cantools(tx, payload, counter)
        word = 0
        try:
            for (scale, offset, lo, hi, sna, enum_in, shift, mask), v in zip(rows, tx.get(payload)):
                if enum_in is not None:
                    r = enum_in[v]
                elif v != v:  # nan: not available
                    if sna is None:
                        raise ValueError
                    r = sna
                else:
                    r = round((v - offset) / scale)
                    if r < lo or r > hi:
                        raise ValueError
                word |= (r & mask) << shift
        except (ValueError, TypeError, KeyError, OverflowError):
            raise self._explain(tx, payload) from None
        if counter is None:
            counter = tx.counter
            tx.counter = (counter + 1) & 0x0F
        else:
            counter &= 0x0F
        data = bytearray((word | counter << tx.counter_shift).to_bytes(tx.length, "little"))
        data[0] = e2e.profile2_crc(data, tx.data_ids[counter])
        return can.Message(arbitration_id=tx.frame_id, is_extended_id=False, dlc=tx.length, data=data,
                           check=False)

    def _encode_cantools(self, tx: _Tx, payload: Any, counter: int | None) -> can.Message:
        """``encode`` of a message without a compiled layout: the same checks, packed by cantools."""
        raw = tx.raw
        try:
            for (name, scale, offset, lo, hi, sna, enum_in), v in zip(tx.table, tx.get(payload)):
                if enum_in is not None:
                    r = enum_in[v]
                elif v != v:  # nan: not available
                    if sna is None:
                        raise ValueError
                    r = sna
                else:
                    r = round((v - offset) / scale)
                    if r < lo or r > hi:
                        raise ValueError
                raw[name] = r
        except (ValueError, TypeError, KeyError, OverflowError):
            raise self._explain(tx, payload) from None
        if counter is None:
            counter = tx.counter
            tx.counter = (counter + 1) & 0x0F
        else:
            counter &= 0x0F
        raw[tx.counter_name] = counter
        try:
            data = bytearray(tx.encode(raw, scaling=False, strict=False))
        except Exception as exc:  # not expected after the range check; never a bare cantools error
            raise FrameError(tx.spec.name, "", "encode", f"cantools: {exc}") from None
        data[0] = e2e.profile2_crc(data, tx.data_ids[counter])
        return can.Message(arbitration_id=tx.frame_id, is_extended_id=False, dlc=tx.length, data=data,
                           check=False)

    @staticmethod
    def _explain(tx: _Tx, payload: Any) -> FrameError:
        """The FrameError for the first value of ``payload`` that cannot be encoded."""
        name = tx.spec.name
        for sig, v in zip(tx.spec.signals, tx.get(payload)):
            unit = f" {sig.unit}" if sig.unit else ""
            if sig.enum is not None:
                if isinstance(v, bool) or v not in {int(m) for m in sig.enum}:
                    ok = ", ".join(f"{m.name}={int(m)}" for m in sig.enum)
                    return FrameError(name, sig.name, "encode", f"{v!r} is not a {sig.enum.__name__} ({ok})")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                return FrameError(name, sig.name, "encode", f"{v!r} is not a number")
            if v != v:
                if sig.sna is None:
                    return FrameError(name, sig.name, "encode", "nan (not available) but the signal has no SNA value")
                continue
            if math.isinf(v) or not sig.raw_min <= round((v - sig.offset) / sig.scale) <= sig.raw_max:
                return FrameError(name, sig.name, "encode",
                                  f"{v!r}{unit} outside [{sig.minimum:g}, {sig.maximum:g}]{unit}")
        return FrameError(name, "", "encode", f"cannot encode {payload!r}")


class Receiver:
    """Checks and decodes received frames; counts each failure kind per message; never raises on a frame.

    ``max_delta_counter``: counter steps 1..max accepted (steps > 1 add to ``lost``); a larger step is a
    ``counter_jump`` (refused; the receiver resynchronises on it). A repeated counter is refused.
    ``fault_threshold``: ``e2e_faulted(name)`` once that many bad frames of one message came in a row.
    """

    def __init__(self, specs: Iterable[MessageSpec], all_ids: set[int] | None = None, label: str = "",
                 max_delta_counter: int = 1, fault_threshold: int = 3):
        if not 1 <= max_delta_counter <= 14:
            raise ProtocolError(f"max_delta_counter = {max_delta_counter}: must be in 1..14")
        if fault_threshold < 1:
            raise ProtocolError(f"fault_threshold = {fault_threshold}: must be >= 1")
        self.label = label
        self.max_delta = max_delta_counter
        self.fault_threshold = fault_threshold
        self._rx: dict[int, _Rx] = {s.frame_id: _Rx(s) for s in specs}
        self._by_name: dict[str, _Rx] = {r.name: r for r in self._rx.values()}
        self._known = set(all_ids or ()) | set(self._rx)
        self.unknown_id = 0  # frames whose id is not in the DBC (or has the extended format)
        self.ignored = 0  # DBC frames addressed to other nodes
        self.error_frames = 0
        self.last_failure: Failure | None = None
        self.rx_ids: tuple[int, ...] = tuple(sorted(self._rx))
        self.names: tuple[str, ...] = tuple(r.name for r in self._rx.values())

    # --- the hot path ----------------------------------------------------------------------------

    def check(self, msg: can.Message) -> Payload | None:
        """The typed payload of a good frame, else None (the failure counted, ``last_failure`` set)."""
        rx = self._rx.get(msg.arbitration_id)
        if rx is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            return self._odd(rx, msg)
        rx.received += 1
        data = msg.data
        if len(data) != rx.length:
            return self._fail(rx, "wrong_length", "", f"{len(data)} bytes, expected {rx.length}")
        counter = data[1] & 0x0F
        if e2e.profile2_crc(data, rx.data_ids[counter]) != data[0]:
            return self._fail(rx, "crc", rx.spec.crc_signal, f"CRC 0x{data[0]:02x} wrong (counter {counter})")
        last = rx.last_counter
        if last >= 0:
            delta = (counter - last) & 0x0F
            if delta == 0:
                return self._fail(rx, "counter_repeat", rx.spec.counter_signal, f"counter {counter} repeated")
            if delta > self.max_delta:
                rx.last_counter = counter
                return self._fail(rx, "counter_jump", rx.spec.counter_signal,
                                  f"counter {last} -> {counter} (step {delta} > {self.max_delta})")
            if delta > 1:
                rx.lost += delta - 1
        rx.last_counter = counter
        rows = rx.rows
        if rows is None:
            return self._check_cantools(rx, msg)
        word = int.from_bytes(data, "little")
        values = []
        for name, scale, offset, lo, hi, sna, enum_out, shift, mask, sign in rows:
            r = (((word >> shift) & mask) ^ sign) - sign  # the raw value, sign-extended if signed
            if enum_out is not None:
                v = enum_out.get(r)
                if v is None:
                    return self._fail(rx, "out_of_range", name, f"raw {r} is not a value of its VAL_ table")
            elif lo <= r <= hi:
                v = r * scale + offset
            elif r == sna:
                v = NAN
            else:
                return self._fail(rx, "out_of_range", name, f"raw {r} outside [{lo}, {hi}]")
            values.append(v)
        return self._accept(rx, msg, values)

    def _check_cantools(self, rx: _Rx, msg: can.Message) -> Payload | None:
        """The rest of ``check`` for a message without a compiled layout: cantools unpacks, same checks."""
        try:
            raw = rx.decode(msg.data, decode_choices=False, scaling=False)
        except Exception as exc:  # cantools' only decode error is the data size, checked above
            return self._fail(rx, "wrong_length", "", f"cantools: {exc}")
        values = []
        for name, scale, offset, lo, hi, sna, enum_out in rx.table:
            r = raw[name]
            if enum_out is not None:
                v = enum_out.get(r)
                if v is None:
                    return self._fail(rx, "out_of_range", name, f"raw {r} is not a value of its VAL_ table")
            elif lo <= r <= hi:
                v = r * scale + offset
            elif r == sna:
                v = NAN
            else:
                return self._fail(rx, "out_of_range", name, f"raw {r} outside [{lo}, {hi}]")
            values.append(v)
        return self._accept(rx, msg, values)

    @staticmethod
    def _accept(rx: _Rx, msg: can.Message, values: list) -> Payload:
        """A frame that passed every check: its payload becomes the message's latest."""
        payload = rx.cls(*values)
        rx.ok += 1
        rx.consecutive_bad = 0
        rx.latest = payload
        rx.last_timestamp = msg.timestamp
        return payload

    def _fail(self, rx: _Rx, kind: str, signal: str, detail: str) -> None:
        setattr(rx, kind, getattr(rx, kind) + 1)
        rx.consecutive_bad += 1
        self.last_failure = Failure(kind, rx.name, signal, detail)
        return None

    def _odd(self, rx: _Rx | None, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.error_frames += 1
            self.last_failure = Failure("error_frame", "bus", "", "error frame")
            return None
        frame_id = msg.arbitration_id
        if msg.is_extended_id or frame_id not in self._known:
            self.unknown_id += 1
            fmt = f"0x{frame_id:08x} (extended)" if msg.is_extended_id else f"0x{frame_id:03x}"
            self.last_failure = Failure("unknown_id", fmt, "", "id not in the DBC")
            return None
        if rx is None:
            self.ignored += 1
            return None
        rx.received += 1
        what = "remote frame" if msg.is_remote_frame else "CAN FD frame"
        return self._fail(rx, "wrong_length", "", f"{what}, expected a classic {rx.length}-byte data frame")

    # --- state -----------------------------------------------------------------------------------

    def latest(self, name: str) -> Payload | None:
        """The last good payload of a message (None before the first)."""
        return self._state(name).latest

    def ok_count(self, name: str) -> int:
        """Good frames of ``name`` so far: unchanged between two cycles means nothing fresh arrived."""
        return self._state(name).ok

    def stats(self, name: str) -> RxStats:
        """A snapshot of the counts of one message."""
        rx = self._state(name)
        return RxStats(**{f.name: getattr(rx, f.name) for f in fields(RxStats)})

    def totals(self) -> dict[str, int]:
        """Failures by kind over all messages (the six kinds of e2e.FAILURE_KINDS)."""
        out = {k: 0 for k in e2e.FAILURE_KINDS}
        for rx in self._rx.values():
            for k in e2e.FAILURE_KINDS:
                if k != "unknown_id":
                    out[k] += getattr(rx, k)
        out["unknown_id"] = self.unknown_id
        return out

    def e2e_faulted(self, name: str) -> bool:
        """True once ``fault_threshold`` bad frames of ``name`` arrived without a good one between."""
        return self._state(name).consecutive_bad >= self.fault_threshold

    def faulted(self) -> tuple[str, ...]:
        """Names of the messages over the E2E fault threshold."""
        return tuple(r.name for r in self._rx.values() if r.consecutive_bad >= self.fault_threshold)

    def reset(self, name: str | None = None) -> None:
        """Forget the counter history (e.g. after a sender restart): the next frame resynchronises."""
        for rx in (self._rx.values() if name is None else (self._state(name),)):
            rx.last_counter = -1
            rx.consecutive_bad = 0

    def _state(self, name: str) -> _Rx:
        try:
            return self._by_name[name]
        except KeyError:
            raise ProtocolError(f"{self.label} does not receive {name}") from None


class Endpoint:
    """One node's view of the bus: ``encode`` what it sends, ``check`` what it receives."""

    def __init__(self, sender: Sender, receiver: Receiver):
        self.sender = sender
        self.receiver = receiver
        self.encode = sender.encode
        self.check = receiver.check
        self.rx_ids = receiver.rx_ids


@functools.lru_cache(maxsize=4)
def _cached(path: str | None) -> Codec:
    return Codec(dbc_path=path)


def get_codec(dbc_path: str | os.PathLike[str] | None = None) -> Codec:
    """The Codec of a DBC (default: the project's dbc/drive.dbc), built once per process."""
    return _cached(str(dbc_path) if dbc_path else None)
