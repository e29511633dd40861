"""The frames' values without the frames: two ends in one process that hand each other typed payloads,
for a lockstep run whose both sides live in this process (the bench: the controller service and the
virtual hardware, called in turn).

    ctrl, drives = direct_pair()                      # the Controller's end, the drives' end
    ctrl.send(DriveCmd(MotorMode.TORQUE, ClutchMode.CURRENT, 1.5, 0.8))
    drives.poll()                                     # DriveCmd(...) as a frame would carry it, or None

What a frame does to a payload between two calls in one process is kept; what cannot happen there is
not paid for. Each payload goes through ``hil.protocol.spec.quantiser`` of its message, the one
conversion physical -> raw -> physical: the receiving end gets bit for bit the values encode + check
would give (the DBC's resolution, SNA as nan, enum members), and a value the sender could not encode is
the sender's FrameError naming the frame and signal. An end sends only the messages its nodes send in the
DBC. Order is kept (one queue per direction). Nothing else happens: no can.Message, no bytes, no CRC or
alive counter (in one process nothing corrupts, loses or reorders a frame; the E2E checks and every
frame-level fault of a scenario need the real frames: ``hil.bench.can_backend`` uses a bus then), no
receive timestamp (a lockstep Sync's lateness reads 0).

``tests/test_protocol_direct.py`` checks the quantiser against encode + check on random values of every
message, and a lockstep run through this pair against the same run through frames, row by row.
"""

from __future__ import annotations

from collections import deque
from typing import Any, Callable, Sequence

from hil.protocol.codec import Codec, get_codec
from hil.protocol.errors import ProtocolError
from hil.protocol.sender import unencodable
from hil.protocol.spec import quantiser

UNENCODABLE = (ValueError, TypeError, KeyError, OverflowError)  # what to_word raises (as the sender)
CONTROLLER = ("Controller",)
DRIVES = ("MotorDriver", "ClutchDriver", "Encoder", "TimeMaster")


class DirectPort:
    """One end: ``send`` a payload of the messages its nodes send, ``poll`` the next one the other end sent."""

    def __init__(self, codec: Codec, nodes: tuple[str, ...], inbox: deque, outbox: deque):
        self.nodes = nodes
        self.label = "+".join(nodes)
        self._q: dict[type, tuple[Callable[[Any], Any], Any]] = {
            s.payload: (quantiser(s), s) for s in codec.sent_by(*nodes)}
        self._out = outbox.append
        pop = inbox.popleft

        def poll() -> Any:
            # a test, not a caught IndexError: every read ends on an empty queue (about 0.5 us a raise)
            return pop() if inbox else None

        def drain() -> Any:
            # every payload waiting, in order (a reader that takes them all: one call, not one per payload);
            # popleft, not list + clear: a payload sent meanwhile from another thread is never lost
            if not inbox:
                return ()
            out = [pop()]
            while inbox:
                out.append(pop())
            return out

        self.poll = poll
        self.drain = drain
        self.sent = 0
        self.closed = False

    def send(self, payload: Any) -> None:
        """Hand ``payload`` to the other end as its frame would carry it (FrameError if it cannot be sent)."""
        found = self._q.get(payload.__class__)
        if found is None:
            raise ProtocolError(f"{self.label} does not send {type(payload).__name__}")
        try:
            self._out(found[0](payload))
        except UNENCODABLE:
            raise unencodable(found[1], payload) from None
        self.sent += 1

    def frame(self, msg: Any) -> None:
        """Hand a frame (a ``can.Message`` of a drive profile, hil.protocol.profile) to the other end as it is:
        a profile's frames are not drive.dbc's payloads, and their own codec (canopen's, ODrive's) decodes them."""
        self._out(msg)
        self.sent += 1

    def frames(self, msgs: Sequence[Any]) -> None:
        """``frame`` for each of ``msgs`` in order (a profile's frames of one cycle: one call)."""
        out = self._out
        for msg in msgs:
            out(msg)
        self.sent += len(msgs)

    def sender(self, cls: type) -> Callable[[Any], Any]:
        """``send`` bound to the message of payload class ``cls`` (ProtocolError now if this end does not send
        it): hands its payloads over as ``send`` does and returns the payload handed over, without the lookup
        per payload (a sender that knows its messages: the virtual hardware's cycle)."""
        found = self._q.get(cls)
        if found is None:
            raise ProtocolError(f"{self.label} does not send {cls.__name__}")
        quantise, spec = found
        out = self._out

        def send(payload: Any) -> Any:
            try:
                handed = quantise(payload)
            except UNENCODABLE:
                raise unencodable(spec, payload) from None
            out(handed)
            self.sent += 1
            return handed

        return send

    def shutdown(self) -> None:
        """As a python-can bus's: nothing to release (the queues go with the ends)."""
        self.closed = True


def direct_pair(codec: Codec | None = None, a: tuple[str, ...] = CONTROLLER,
                b: tuple[str, ...] = DRIVES) -> tuple[DirectPort, DirectPort]:
    """(the end of nodes ``a``, the end of nodes ``b``): default the Controller's and the drives' (the motor
    and clutch drivers, the encoder node, the lockstep time master)."""
    codec = codec if codec is not None else get_codec()
    a_to_b: deque = deque()
    b_to_a: deque = deque()
    return DirectPort(codec, a, b_to_a, a_to_b), DirectPort(codec, b, a_to_b, b_to_a)
