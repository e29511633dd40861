"""Errors of the CAN protocol layer: each names the frame (and the signal, where there is one)."""

from __future__ import annotations

from hil.errors import HilError


class ProtocolError(HilError):
    """The DBC, the codec's use or the bus broke a rule of the protocol (one line, names what)."""


class FrameError(ProtocolError):
    """One frame could not be encoded or decoded.

    ``frame`` is the message name (or the id in hex when unknown), ``signal`` the signal concerned
    (empty when the whole frame is at fault) and ``kind`` one of the receiver's failure kinds
    (``crc``, ``counter_repeat``, ``counter_jump``, ``wrong_length``, ``unknown_id``, ``out_of_range``)
    or ``encode`` for a value the encoder refused.
    """

    def __init__(self, frame: str, signal: str, kind: str, detail: str):
        self.frame = frame
        self.signal = signal
        self.kind = kind
        self.detail = detail
        where = f"{frame}.{signal}" if signal else frame
        super().__init__(f"{where}: {detail}")


class BusError(ProtocolError):
    """A python-can bus could not be opened or used (names the interface and channel)."""
