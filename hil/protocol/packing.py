"""Shift-and-mask packing of little-endian integer frames, compiled from the cantools Message at load time.

The DBC stays the only place a frame layout is written down: ``compile_layout(message)`` reads the
start bit, length and signedness of every signal from cantools' own ``Message`` and turns them into
shifts and masks. Read as one little-endian integer ``W = int.from_bytes(data, "little")``, a frame
holds a little-endian (Intel, ``@1``) signal with start bit ``s`` and length ``L`` in bits
``s .. s+L-1`` of ``W`` (cantools numbers a little-endian signal's start bit as its least significant
bit, counted from bit 0 of byte 0), in two's complement when signed. So

    pack:    W = OR over the signals of (raw & (2**L - 1)) << s;  data = W.to_bytes(n, "little")
    unpack:  raw = ((W >> s) & (2**L - 1)), sign-extended for signed signals

which is what cantools computes with bitstruct, for a fraction of the time. Raw values only: the
codec (``hil.protocol.spec``) does scaling, ranges, enums and SNA, and it keeps cantools as the
reference and as the fallback.

``compile_layout`` refuses (``Unsupported``, with the reason) what this arithmetic does not cover:
big-endian (Motorola) signals, float signals, multiplexed and container messages, signals outside
the frame or overlapping each other. And it checks itself against cantools before it returns: it
packs and unpacks probe values (all bits set, alternating bits, each field's extremes, ...) both
ways and refuses the message if a single byte or value differs, so a layout that disagrees with
cantools is never used. ``tests/test_protocol_packing.py`` compares both bit for bit on random
values over the full range of every signal of every message.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

# probes of the load-time self-check (random raw values per field, on top of the fixed patterns)
_PROBES = 16


class Unsupported(ValueError):
    """The message cannot be packed by shift and mask (the reason names message and signal)."""


@dataclass(frozen=True)
class BitField:
    """Where one signal sits in the frame's little-endian integer."""

    name: str
    start: int  # shift: bit 0 of the raw value is bit ``start`` of the frame integer
    length: int
    signed: bool

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def sign_bit(self) -> int:
        """1 << (length - 1) for a signed field, 0 for an unsigned one (for ``(x ^ b) - b``)."""
        return 1 << (self.length - 1) if self.signed else 0

    @property
    def raw_min(self) -> int:
        return -(1 << (self.length - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        return (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1

    def fits(self, raw: int) -> bool:
        return self.raw_min <= raw <= self.raw_max


class Layout:
    """The compiled layout of one message: a BitField per signal, in the message's signal order."""

    __slots__ = ("name", "length", "fields", "_by_name")

    def __init__(self, name: str, length: int, fields: Sequence[BitField]):
        self.name = name
        self.length = length
        self.fields: tuple[BitField, ...] = tuple(fields)
        self._by_name = {f.name: f for f in self.fields}

    def __repr__(self) -> str:
        inner = ", ".join(f"{f.name}@{f.start}:{f.length}{'s' if f.signed else 'u'}" for f in self.fields)
        return f"Layout({self.name}, {self.length} bytes: {inner})"

    def field(self, name: str) -> BitField:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"{self.name}: no signal {name!r}") from None

    def pack(self, raw: Mapping[str, int]) -> bytes:
        """The frame bytes of raw values by signal name (every signal; out-of-bits values are masked)."""
        word = 0
        for f in self.fields:
            word |= (raw[f.name] & f.mask) << f.start
        return word.to_bytes(self.length, "little")

    def unpack(self, data: bytes | bytearray | memoryview) -> dict[str, int]:
        """Raw values by signal name of a frame of exactly ``length`` bytes (sign-extended if signed)."""
        word = int.from_bytes(data, "little")
        return {f.name: (((word >> f.start) & f.mask) ^ f.sign_bit) - f.sign_bit for f in self.fields}


def compile_layout(message: Any) -> Layout:
    """The Layout of a cantools Message, checked against cantools; Unsupported if it has none."""
    name = message.name
    if getattr(message, "is_container", False):
        raise Unsupported(f"{name}: container message")
    if message.is_multiplexed():
        raise Unsupported(f"{name}: multiplexed message")
    n_bits = 8 * message.length
    fields = []
    used = 0
    for sig in message.signals:
        where = f"{name}.{sig.name}"
        if sig.byte_order != "little_endian":
            raise Unsupported(f"{where}: {sig.byte_order} signal")
        if sig.is_float:
            raise Unsupported(f"{where}: float signal")
        if sig.is_multiplexer or sig.multiplexer_ids:
            raise Unsupported(f"{where}: multiplexed signal")
        if sig.length < 1 or sig.start < 0 or sig.start + sig.length > n_bits:
            raise Unsupported(f"{where}: bits {sig.start}..{sig.start + sig.length - 1} outside the "
                              f"{message.length}-byte frame")
        f = BitField(sig.name, sig.start, sig.length, bool(sig.is_signed))
        bits = f.mask << f.start
        if used & bits:
            raise Unsupported(f"{where}: overlaps another signal")
        used |= bits
        fields.append(f)
    layout = Layout(name, message.length, fields)
    _self_check(layout, message)
    return layout


def probe_values(layout: Layout, rng: random.Random, n: int = _PROBES) -> list[dict[str, int]]:
    """Raw value sets exercising every bit of every field: zeros, extremes, -1/all ones, alternating
    bit patterns, and ``n`` random sets over each field's full bit range."""

    def pattern(f: BitField, bits: int) -> int:
        v = bits & f.mask
        return v - (1 << f.length) if f.signed and v >> (f.length - 1) else v

    sets = []
    for pick in (lambda f: 0, lambda f: f.raw_min, lambda f: f.raw_max,
                 lambda f: pattern(f, -1), lambda f: pattern(f, 0x5555555555555555),
                 lambda f: pattern(f, 0xAAAAAAAAAAAAAAAA), lambda f: 1 if f.raw_max >= 1 else 0):
        sets.append({f.name: pick(f) for f in layout.fields})
    for _ in range(n):
        sets.append({f.name: rng.randint(f.raw_min, f.raw_max) for f in layout.fields})
    return sets


def _self_check(layout: Layout, message: Any) -> None:
    """Unsupported unless pack and unpack agree with cantools on every probe (bytes and raw values)."""
    rng = random.Random(0x2F)
    decode = getattr(message, "decode_simple", message.decode)
    for raw in probe_values(layout, rng):
        ours = layout.pack(raw)
        try:
            ref = bytes(message.encode(raw, scaling=False, strict=False))
        except Exception as exc:
            raise Unsupported(f"{layout.name}: cantools cannot encode the probe {raw} ({exc})") from None
        if ours != ref:
            raise Unsupported(f"{layout.name}: packs {ours.hex()} where cantools packs {ref.hex()} ({raw})")
        back = layout.unpack(ref)
        if back != raw or back != dict(decode(ref, decode_choices=False, scaling=False)):
            raise Unsupported(f"{layout.name}: unpacks {ref.hex()} differently from cantools")
    for _ in range(_PROBES):
        data = bytes(rng.getrandbits(8) for _ in range(layout.length))
        if layout.unpack(data) != dict(decode(data, decode_choices=False, scaling=False)):
            raise Unsupported(f"{layout.name}: unpacks {data.hex()} differently from cantools")
