"""The DBC compiled for the codec: one MessageSpec per message, one SignalSpec per payload signal, and
the conversion between physical values and raw integers written once for every path.

    spec = compile_message(db, db.get_message_by_name("DriveCmd"))   # checks E2E layout, payload class
    fields = bit_fields(spec) or slot_fields(spec)                     # where each raw value sits in a word
    word = to_word(encode_table(spec, fields), (mode, mode_c, 1.5, 0.8))  # ValueError etc. if not encodable
    values = from_word(decode_table(spec, fields), word)               # RawOutOfRange if a raw is invalid

physical = raw * scale + offset; a value is encoded as round((v - offset) / scale) and must land in
[raw_min, raw_max] (the DBC's [min|max]); nan is the signal's SNA raw value (VAL_ ... "SNA") when it has
one; an enum signal carries the IntEnum's values only. The sender (``hil.protocol.sender``) and the
receiver (``hil.protocol.receiver``) use these functions on both their paths, the compiled shift-and-mask
layout (``MessageSpec.layout``, ``hil.protocol.packing``) and the cantools fallback, so the two paths
cannot differ in what they accept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import Any, Callable, Sequence

from hil.protocol import e2e, packing
from hil.protocol.dbc import attribute
from hil.protocol.errors import ProtocolError
from hil.protocol.messages import ENUMS, PAYLOADS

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



def _comment(obj: Any) -> str:
    c = getattr(obj, "comment", None)
    return c if isinstance(c, str) else ""


def compile_signal(msg_name: str, sig: Any) -> SignalSpec:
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


def compile_message(db: Any, msg: Any) -> MessageSpec:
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
    signals = tuple(compile_signal(name, s) for s in msg.signals if s.name not in (crc_name, counter_name))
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
# physical <-> raw, the one place (both paths of the sender and of the receiver)
#
# A frame's raw values travel as one integer, ``word``: where the message has a compiled layout, the frame
# itself read little-endian (each signal at its start bit, ``hil.protocol.packing``); on the cantools path,
# the raw values cantools unpacks (or is to pack) each in a slot of SLOT bits of their own (signal k at bit
# k * SLOT). The same two functions below read and write both, so the paths cannot differ in what they
# accept, and the fast path stays one loop per frame.

SLOT = 128  # bits per raw value on the cantools path: any raw value of a <= 64-bit signal, signed or not
_SLOT_MASK = (1 << SLOT) - 1
_SLOT_SIGN = 1 << (SLOT - 1)

# encode row of a signal: (scale, offset, raw_min, raw_max, sna, {enum value: raw} or None, shift, mask)
EncodeRow = tuple
# decode row of a signal: (name, scale, offset, raw_min, raw_max, sna, {raw: enum member} or None,
#                          shift, mask, sign bit)
DecodeRow = tuple


def bit_fields(spec: MessageSpec) -> tuple[tuple[int, int, int], ...] | None:
    """(shift, mask, sign bit) of each payload signal in the frame's compiled layout; None if the message has
    no layout, or if a raw value the encoder can produce (range, SNA, enum values) does not fit its field
    (cantools refuses such a value where a mask would cut it)."""
    layout = spec.layout
    if layout is None:
        return None
    out = []
    for s in spec.signals:
        f = layout.field(s.name)
        raws = [s.raw_min, s.raw_max]
        raws += [s.sna] if s.sna is not None else []
        raws += [int(m) for m in s.enum] if s.enum is not None else []
        if not all(f.fits(r) for r in raws):
            return None
        out.append((f.start, f.mask, f.sign_bit))
    return tuple(out)


def slot_fields(spec: MessageSpec) -> tuple[tuple[int, int, int], ...]:
    """(shift, mask, sign bit) of each payload signal's slot on the cantools path."""
    return tuple((k * SLOT, _SLOT_MASK, _SLOT_SIGN) for k in range(len(spec.signals)))


def slots_to_raw(word: int, n: int) -> list[int]:
    """The n raw values held in the slots of word (the cantools path's hand-over)."""
    return [(((word >> (k * SLOT)) & _SLOT_MASK) ^ _SLOT_SIGN) - _SLOT_SIGN for k in range(n)]


def raw_to_slots(raws: Sequence[int]) -> int:
    word = 0
    for k, r in enumerate(raws):
        word |= (r & _SLOT_MASK) << (k * SLOT)
    return word


def encode_table(spec: MessageSpec, fields_: Sequence[tuple[int, int, int]]) -> tuple[EncodeRow, ...]:
    return tuple((s.scale, s.offset, s.raw_min, s.raw_max, s.sna, {int(m): int(m) for m in s.enum} if s.enum else None,
                  shift, mask) for s, (shift, mask, _) in zip(spec.signals, fields_))


def decode_table(spec: MessageSpec, fields_: Sequence[tuple[int, int, int]]) -> tuple[DecodeRow, ...]:
    return tuple((s.name, s.scale, s.offset, s.raw_min, s.raw_max, s.sna, {int(m): m for m in s.enum} if s.enum else None,
                  shift, mask, sign) for s, (shift, mask, sign) in zip(spec.signals, fields_))


def to_word(table: Sequence[EncodeRow], values: Sequence[Any]) -> int:
    """The raw integers of physical values (in the message's signal order), each put in its field of one
    word. ValueError, TypeError, KeyError or OverflowError when one cannot be encoded (out of range, nan
    without SNA, not an enum value, not a number): the sender then names the signal."""
    word = 0
    for (scale, offset, lo, hi, sna, enum_in, shift, mask), v in zip(table, values):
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
    return word


class RawOutOfRange(ValueError):
    """A received raw value that is neither in the valid range, nor the SNA value, nor an enum value."""

    def __init__(self, signal: str, detail: str):
        super().__init__(f"{signal}: {detail}")
        self.signal = signal
        self.detail = detail


def from_word(table: Sequence[DecodeRow], word: int) -> list[Any]:
    """The physical values (enum members, floats; nan for SNA) of the raw values in word (sign-extended
    where signed); RawOutOfRange on the first invalid one."""
    values = []
    for name, scale, offset, lo, hi, sna, enum_out, shift, mask, sign in table:
        r = (((word >> shift) & mask) ^ sign) - sign
        if enum_out is not None:
            v = enum_out.get(r)
            if v is None:
                raise RawOutOfRange(name, f"raw {r} is not a value of its VAL_ table")
        elif lo <= r <= hi:
            v = r * scale + offset
        elif r == sna:
            v = math.nan
        else:
            raise RawOutOfRange(name, f"raw {r} outside [{lo}, {hi}]")
        values.append(v)
    return values


def word_encoder(names: Sequence[str], table: Sequence[EncodeRow]) -> Callable[[Any], int]:
    """``to_word(table, values)`` of one message as one generated function of its payload (the values read
    by ``names``, in signal order): the same operations in the same order, the same errors, no table walk
    per frame (generated once, as collections.namedtuple builds its class)."""
    ns: dict[str, Any] = {}
    lines = ["def encode(p):", "    word = 0"]
    for k, (name, (scale, offset, lo, hi, sna, enum_in, shift, mask)) in enumerate(zip(names, table)):
        put = f"    word |= (r & {mask}) << {shift}" if shift else f"    word |= r & {mask}"
        if enum_in is not None:
            ns[f"e{k}"] = enum_in
            lines += [f"    r = e{k}[p.{name}]", put]
            continue
        ns[f"s{k}"], ns[f"o{k}"], ns[f"n{k}"] = scale, offset, sna
        # no offset with a positive scale: (v - 0) / s is v / s
        q = f"v / s{k}" if offset == 0 and scale > 0 else f"(v - o{k}) / s{k}"
        lines += [f"    v = p.{name}",
                  "    if v != v:  # nan: not available",
                  "        raise ValueError" if sna is None else f"        r = n{k}",
                  "    else:",
                  f"        r = round({q})",
                  f"        if r < {lo} or r > {hi}:",
                  "            raise ValueError",
                  put]
    lines.append("    return word")
    exec(compile("\n".join(lines) + "\n", "<word encoder>", "exec"), ns)  # noqa: S102 - from the DBC
    return ns["encode"]


def word_decoder(cls: type, table: Sequence[DecodeRow]) -> Callable[[int], Any]:
    """``cls(*from_word(table, word))`` of one message as one generated function: the same operations in the
    same order, the same RawOutOfRange, no table walk per frame (generated once)."""
    ns: dict[str, Any] = {"cls": cls, "nan": math.nan, "RawOutOfRange": RawOutOfRange}
    lines = ["def decode(word):"]
    out = []
    for k, (name, scale, offset, lo, hi, sna, enum_out, shift, mask, sign) in enumerate(table):
        field = f"(word >> {shift}) & {mask}" if shift else f"word & {mask}"
        lines.append(f"    r = ((({field}) ^ {sign}) - {sign})" if sign else f"    r = {field}")
        if enum_out is not None:
            ns[f"e{k}"] = enum_out
            lines += [f"    x{k} = e{k}.get(r)",
                      f"    if x{k} is None:",
                      f"        raise RawOutOfRange({name!r}, f\"raw {{r}} is not a value of its VAL_ table\")"]
        else:
            ns[f"s{k}"], ns[f"o{k}"] = scale, offset
            # no offset with a positive scale: r s + 0 is r s (r s is never -0.0 there)
            val = f"r * s{k}" if offset == 0 and scale > 0 else f"r * s{k} + o{k}"
            lines += [f"    if {lo} <= r <= {hi}:", f"        x{k} = {val}"]
            if sna is not None:
                lines += [f"    elif r == {sna}:", f"        x{k} = nan"]
            lines += ["    else:", f"        raise RawOutOfRange({name!r}, f\"raw {{r}} outside [{lo}, {hi}]\")"]
        out.append(f"x{k}")
    lines.append(f"    return cls({', '.join(out)})")
    exec(compile("\n".join(lines) + "\n", "<word decoder>", "exec"), ns)  # noqa: S102 - from the DBC
    return ns["decode"]


def quantiser(spec: MessageSpec) -> Any:
    """The function payload -> payload as it comes out of a frame: each value through the one conversion,
    ``from_word(to_word(values))`` (raw rounding, SNA, the enum member), with the same errors as ``to_word``
    where a value cannot be encoded (the sender then names the signal). Generated once per message (as
    collections.namedtuple builds its class), so a payload costs one call and no table walk: the frames'
    values without the frames (``hil.protocol.direct``)."""
    ns: dict[str, Any] = {"cls": spec.payload, "nan": math.nan}
    lines = ["def quantise(p):"]
    out = []
    for k, s in enumerate(spec.signals):
        v = f"p.{s.name}"
        if s.enum is not None:
            ns[f"e{k}"] = {int(m): m for m in s.enum}  # to_word's enum_in then from_word's enum_out
            out.append(f"e{k}[{v}]")
            continue
        ns[f"s{k}"], ns[f"o{k}"] = s.scale, s.offset
        # nan: the SNA raw (never inside the range: compile_signal), decoded as nan; no SNA: not encodable
        nan_case = "        raise ValueError\n" if s.sna is None else f"        x{k} = nan\n"
        # no offset with a positive scale: (v - 0) / s is v / s, and r s + 0 is r s (r s is never -0.0 there)
        bare = s.offset == 0 and s.scale > 0
        lines.append(f"    v{k} = {v}\n"
                     f"    if v{k} != v{k}:\n{nan_case}"
                     f"    else:\n"
                     f"        r{k} = round({f'v{k}' if bare else f'(v{k} - o{k})'} / s{k})\n"
                     f"        if r{k} < {s.raw_min} or r{k} > {s.raw_max}:\n"
                     f"            raise ValueError\n"
                     f"        x{k} = r{k} * s{k}{'' if bare else f' + o{k}'}")
        out.append(f"x{k}")
    lines.append(f"    return cls({', '.join(out)})")
    exec(compile("\n".join(lines) + "\n", f"<quantise {spec.name}>", "exec"), ns)  # noqa: S102 - from the DBC
    return ns["quantise"]
