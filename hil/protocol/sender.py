"""The sending side of the codec: typed SI payloads -> CAN frames with alive counter and profile 2 CRC.

    tx = codec.sender("Controller")              # or codec.endpoint("Controller").sender
    bus.send(tx.encode(DriveCmd(MotorMode.TORQUE, ClutchMode.CURRENT, 1.5, 0.8)))

``encode`` checks every value against the DBC range in raw integers (``hil.protocol.spec.to_word``: a value
out of range, nan without an SNA, a wrong type or enum value is a FrameError naming the frame and signal),
then packs the raw values and the alive counter (by shift and mask where the message has a compiled
layout, else by cantools), then writes the CRC.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

import can

from hil.protocol import e2e
from hil.protocol.errors import FrameError, ProtocolError
from hil.protocol.messages import Payload
from hil.protocol.spec import MessageSpec, bit_fields, encode_table, slot_fields, slots_to_raw, word_encoder

_UNENCODABLE = (ValueError, TypeError, KeyError, OverflowError)


class _Tx:
    __slots__ = ("spec", "frame_id", "length", "table", "fields", "counter_shift", "names", "encode",
                 "data_ids", "counter", "counter_name", "word")
    # fields: (shift, mask, sign) of each signal in the frame (the fast path), None: cantools packs, the raw
    # values handed over in slots (hil.protocol.spec)

    def __init__(self, spec: MessageSpec):
        self.spec = spec
        self.frame_id = spec.frame_id
        self.length = spec.length
        self.names = tuple(s.name for s in spec.signals)
        self.fields = bit_fields(spec)
        self.table = encode_table(spec, self.fields or slot_fields(spec))
        self.word = word_encoder(self.names, self.table)  # to_word(table, the payload's values), generated
        self.counter_shift = spec.layout.field(spec.counter_signal).start if self.fields is not None else 0
        self.counter_name = spec.counter_signal
        self.encode = spec.message.encode
        self.data_ids = spec.data_ids
        self.counter = 0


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

        Not thread-safe (the counters): one Sender per thread.
        """
        tx = self._tx.get(payload.__class__)
        if tx is None:
            raise ProtocolError(f"{self.label} does not send {type(payload).__name__} "
                                f"(it sends {', '.join(self.names) or 'nothing'})")
        try:
            word = tx.word(payload)
        except _UNENCODABLE:
            raise self._explain(tx, payload) from None
        if counter is None:
            counter = tx.counter
            tx.counter = (counter + 1) & 0x0F
        else:
            counter &= 0x0F
        if tx.fields is not None:
            data = bytearray((word | counter << tx.counter_shift).to_bytes(tx.length, "little"))
        else:
            data = self._pack_cantools(tx, word, counter)
        data[0] = e2e.profile2_crc(data, tx.data_ids[counter])
        return can.Message(arbitration_id=tx.frame_id, is_extended_id=False, dlc=tx.length, data=data,
                           check=False)

    @staticmethod
    def _pack_cantools(tx: _Tx, word: int, counter: int) -> bytearray:
        """The frame bytes (CRC still 0) of a message without a compiled layout, packed by cantools."""
        raw = dict(zip(tx.names, slots_to_raw(word, len(tx.names))))
        raw[tx.spec.crc_signal] = 0
        raw[tx.counter_name] = counter
        try:
            return bytearray(tx.encode(raw, scaling=False, strict=False))
        except Exception as exc:  # not expected after the range check; never a bare cantools error
            raise FrameError(tx.spec.name, "", "encode", f"cantools: {exc}") from None

    @staticmethod
    def _explain(tx: _Tx, payload: Any) -> FrameError:
        """The FrameError for the first value of ``payload`` that cannot be encoded."""
        return unencodable(tx.spec, payload)


def unencodable(spec: MessageSpec, payload: Any) -> FrameError:
    """The FrameError (naming the frame and signal) for the first value of ``payload`` that cannot be encoded."""
    name = spec.name
    for sig in spec.signals:
        v = getattr(payload, sig.name)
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
