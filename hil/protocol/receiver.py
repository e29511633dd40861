"""The receiving side of the codec: CAN frames -> typed SI payloads, after the E2E profile 2 checks.

    rx = codec.receiver("Controller", max_delta_counter=3, fault_threshold=3, resync_after=0.5)
    fb = rx.check(bus.recv(0))           # MotorFb(...) / EncoderFb(...) / ... or None
    rx.latest("MotorFb"), rx.stats("MotorFb"), rx.totals(), rx.e2e_faulted("MotorFb"), rx.resyncs

``Receiver.check`` never raises on a bad frame: it counts the failure under its kind (crc,
counter_repeat, counter_jump, wrong_length, unknown_id, out_of_range), per message, and returns None, so
a bad frame is never passed on. Frames of the DBC that are not addressed to the receiving node are
ignored (counted as ``ignored``, not as failures). The raw values come out of the frame by shift and
mask where the message has a compiled layout, else from cantools; either way
``hil.protocol.spec.from_word`` turns them into the payload's values (per message generated as
``word_decoder``).

The counter rules (AUTOSAR E2E profile 2's receiver state machine, docs/wire-contract.md), checked only
on a frame whose length and CRC are good:

- the first frame of a message is the reference (INITIAL);
- a step of 1 is in sequence; a step of 2..``max_delta_counter`` (MaxDeltaCounter) is accepted and its
  missing frames are counted as ``lost`` (a lost frame is not a corruption: the next good one is used);
- a step of 0 is a replay (``counter_repeat``, refused: a frozen counter stays a fault); a larger step is
  a ``counter_jump`` (refused; the receiver takes that counter as its new reference);
- resynchronisation: a frame that comes after its sender was silent (no frame of that id at all) for more
  than the message's resync time is the new reference whatever its counter, and counted in ``resyncs``
  (a restarted sender starts its counters again: a controller PC that rebooted, a driver that powered
  up). Its CRC has been checked like any frame's; it is never a pass of a bad frame. The resync time is
  ``resync_after`` seconds, but at least (``max_delta_counter`` + 1) cycle times of the message, so a
  message's own period never disables its counter check. Silence is measured on the frames' bus
  timestamps (``msg.timestamp``); frames without one (0) never resynchronise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Iterable

import can

from hil.protocol import e2e
from hil.protocol.errors import FrameError, ProtocolError
from hil.protocol.messages import Payload
from hil.protocol.spec import MessageSpec, RawOutOfRange, decode_table, raw_to_slots, slot_fields, word_decoder
from hil.settings.can import CanConfig

NAN = math.nan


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
    resyncs: int = 0  # frames taken as the new counter reference after their sender was silent
    consecutive_bad: int = 0  # bad frames since the last good one
    last_counter: int = -1  # -1: no frame accepted yet (the next one synchronises)
    last_timestamp: float = NAN  # msg.timestamp of the last good frame
    last_seen: float = NAN  # msg.timestamp of the last frame of this id, good or bad (the sender's silence)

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



class _Rx(RxStats):
    __slots__ = ("spec", "name", "length", "decode", "table", "names", "fields", "data_ids", "cls", "latest",
                 "resync_after", "payload_of")

    def __init__(self, spec: MessageSpec, resync_after: float = math.inf):
        super().__init__()
        self.spec = spec
        self.name = spec.name
        self.length = spec.length
        # decode_simple: Message.decode without the container dispatch (cantools >= 37), else decode
        self.decode = getattr(spec.message, "decode_simple", spec.message.decode)
        self.names = tuple(s.name for s in spec.signals)
        # (shift, mask, sign bit) of each signal in the frame; None: cantools unpacks, the raw values handed
        # over in slots (hil.protocol.spec)
        layout = spec.layout
        self.fields = None if layout is None else tuple(
            (f.start, f.mask, f.sign_bit) for f in map(layout.field, self.names))
        self.table = decode_table(spec, self.fields or slot_fields(spec))
        self.payload_of = word_decoder(spec.payload, self.table)  # cls(*from_word(table, word)), generated
        self.data_ids = spec.data_ids
        self.cls = spec.payload
        self.latest: Any = None
        self.resync_after = resync_after  # s of silence after which the next frame is the new reference


class Receiver:
    """Checks and decodes received frames; counts each failure kind per message; never raises on a frame.

    ``max_delta_counter``: counter steps 1..max accepted (steps > 1 add to ``lost``); a larger step is a
    ``counter_jump`` (refused; the receiver resynchronises on it). A repeated counter is refused.
    ``fault_threshold``: ``e2e_faulted(name)`` once that many bad frames of one message came in a row.
    ``resync_after``: seconds of a sender's silence after which its next frame (CRC good) is the new
    counter reference (at least max_delta_counter + 1 cycle times of the message); None: never.
    The defaults are the strictest rules (the fault threshold is the ``can:`` section's own default); the
    config's are ``hil.protocol.codec.e2e_rules``.
    """

    def __init__(self, specs: Iterable[MessageSpec], all_ids: set[int] | None = None, label: str = "",
                 max_delta_counter: int = 1, fault_threshold: int = CanConfig.e2e_fault_threshold,
                 resync_after: float | None = None):
        if not 1 <= max_delta_counter <= 14:
            raise ProtocolError(f"max_delta_counter = {max_delta_counter}: must be in 1..14")
        if fault_threshold < 1:
            raise ProtocolError(f"fault_threshold = {fault_threshold}: must be >= 1")
        if resync_after is not None and not 0 < resync_after < math.inf:
            raise ProtocolError(f"resync_after = {resync_after}: must be a finite number of seconds > 0 (or None)")
        self.label = label
        self.max_delta = max_delta_counter
        self.fault_threshold = fault_threshold
        self.resync_after = resync_after

        def resync_time(s: MessageSpec) -> float:
            if resync_after is None:
                return math.inf
            return max(resync_after, (max_delta_counter + 1) * (s.cycle_time or 0.0))

        self._rx: dict[int, _Rx] = {s.frame_id: _Rx(s, resync_time(s)) for s in specs}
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
        ts = msg.timestamp
        silence = ts - rx.last_seen  # NaN for the first frame; never > resync_after without timestamps
        rx.last_seen = ts
        data = msg.data
        if len(data) != rx.length:
            return self._fail(rx, "wrong_length", "", f"{len(data)} bytes, expected {rx.length}")
        counter = data[1] & 0x0F
        if e2e.profile2_crc(data, rx.data_ids[counter]) != data[0]:
            return self._fail(rx, "crc", rx.spec.crc_signal, f"CRC 0x{data[0]:02x} wrong (counter {counter})")
        last = rx.last_counter
        if last >= 0:
            delta = (counter - last) & 0x0F
            if delta != 1:
                if silence > rx.resync_after:
                    rx.resyncs += 1  # the sender was silent: this frame is the new reference
                elif delta == 0:
                    return self._fail(rx, "counter_repeat", rx.spec.counter_signal, f"counter {counter} repeated")
                elif delta > self.max_delta:
                    rx.last_counter = counter
                    return self._fail(rx, "counter_jump", rx.spec.counter_signal,
                                      f"counter {last} -> {counter} (step {delta} > {self.max_delta})")
                else:
                    rx.lost += delta - 1
        rx.last_counter = counter
        if rx.fields is not None:
            word = int.from_bytes(data, "little")
        else:
            try:
                raw = rx.decode(data, decode_choices=False, scaling=False)
            except Exception as exc:  # cantools' only decode error is the data size, checked above
                return self._fail(rx, "wrong_length", "", f"cantools: {exc}")
            word = raw_to_slots([raw[name] for name in rx.names])
        try:
            payload = rx.payload_of(word)
        except RawOutOfRange as exc:
            return self._fail(rx, "out_of_range", exc.signal, exc.detail)
        return self._accept(rx, msg, payload)

    @staticmethod
    def _accept(rx: _Rx, msg: can.Message, payload: Payload) -> Payload:
        """A frame that passed every check: its payload becomes the message's latest."""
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

    @property
    def resyncs(self) -> int:
        """Frames taken as a new counter reference after their sender's silence, over all messages."""
        return sum(rx.resyncs for rx in self._rx.values())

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


