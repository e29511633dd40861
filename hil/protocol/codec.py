"""The DBC codec: typed SI payloads <-> CAN frames, with E2E protection, compiled once for the hot path.

Both sides of the bus use the same classes, from their own node's point of view::

    codec = get_codec()                              # dbc/drive.dbc, loaded and checked once
    ctrl = codec.endpoint("Controller")              # sends DriveCmd, ...; receives MotorFb, ...
    bus.send(ctrl.encode(DriveCmd(MotorMode.TORQUE, ClutchMode.CURRENT, 1.5, 0.8)))
    fb = ctrl.check(bus.recv(0))                     # MotorFb(...) / EncoderFb(...) / ... or None

    motor = codec.endpoint("MotorDriver")            # the virtual driver (firmware_sim)
    cmd = motor.check(frame)                         # DriveCmd(...) or None
    bus.send(motor.encode(MotorFb(DriverState.ENABLED, w_m, tau_m, MotorFault.NONE)))

Three rooms: ``hil.protocol.spec`` (the DBC compiled into MessageSpec / SignalSpec, and the one
conversion physical <-> raw), ``hil.protocol.sender`` (``Sender.encode``: range checks, counter, CRC;
a value that cannot be sent is a FrameError naming the frame and signal) and ``hil.protocol.receiver``
(``Receiver.check``: CRC, counter, length, ranges; never raises on a bad frame, counts it by kind). This
module ties them together: ``Codec`` (the compiled DBC, lookups, node views) and ``get_codec``; it
re-exports the names of the three so ``from hil.protocol.codec import ...`` keeps working.

Packing: with the shifts and masks that ``hil.protocol.packing`` compiles from the cantools Message
when the DBC loads (``MessageSpec.layout``, checked against cantools then and in the tests; about
half the time per frame of the bitstruct path). A message it does not compile (a big-endian signal,
say) has ``layout = None`` and is packed and unpacked by cantools
(``Message.encode(scaling=False, strict=False)`` / ``decode_simple(scaling=False)``), which stays
the reference: both paths give the same bytes, payloads, failures and errors.
"""

from __future__ import annotations

import functools
import os
import threading
from typing import Any, Iterable

import can

from hil.protocol.dbc import load_database
from hil.protocol.errors import ProtocolError
from hil.protocol.messages import PAYLOADS, Payload
from hil.protocol.receiver import Failure, Receiver, RxStats
from hil.protocol.sender import Sender
from hil.protocol.spec import MAX_CLASSIC_LENGTH, MessageSpec, SignalSpec, compile_message

__all__ = ["Codec", "Endpoint", "get_codec", "MessageSpec", "SignalSpec", "Sender", "Receiver", "RxStats",
           "Failure", "MAX_CLASSIC_LENGTH"]


class Codec:
    """The compiled DBC: message specs by name, id and payload class; factory of node views."""

    def __init__(self, db: Any = None, dbc_path: str | os.PathLike[str] | None = None):
        self.db = db if db is not None else load_database(dbc_path)
        specs = [compile_message(self.db, m) for m in self.db.messages]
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
        self._local = threading.local()  # the stateless helpers' Sender/Receiver, one pair per thread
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

    def receiver(self, *nodes: str, **rules: Any) -> "Receiver":
        """Checker/decoder of the messages addressed to ``nodes`` (no nodes: all, a bus monitor). ``rules``:
        the E2E rules, ``Receiver``'s keywords (max_delta_counter, fault_threshold, resync_after); without
        them, ``Receiver``'s defaults, the strictest rules (no lost frame, no resynchronisation); a service
        takes the config's with ``receiver_for``."""
        return Receiver(self.received_by(*nodes), set(self.by_id), label="+".join(nodes) or "monitor", **rules)

    def receiver_for(self, can_cfg: Any, *nodes: str) -> "Receiver":
        """``receiver`` with the E2E rules of a ``can:`` config section (CanConfig): MaxDeltaCounter, the
        fault threshold, the resynchronisation time."""
        return self.receiver(*nodes, **e2e_rules(can_cfg))

    def endpoint(self, *nodes: str, **rules: Any) -> "Endpoint":
        """Sender + receiver of one node (or of several nodes played by one process); ``rules`` as for
        ``receiver``."""
        if not nodes:
            raise ProtocolError("endpoint: name at least one node")
        return Endpoint(self.sender(*nodes), self.receiver(*nodes, **rules))

    def endpoint_for(self, can_cfg: Any, *nodes: str) -> "Endpoint":
        """``endpoint`` with the E2E rules of a ``can:`` config section (CanConfig)."""
        return self.endpoint(*nodes, **e2e_rules(can_cfg))

    # --- stateless helpers (tools, tests) --------------------------------------------------------

    def _tools(self) -> tuple[Sender, Receiver]:
        tools = getattr(self._local, "tools", None)
        if tools is None:
            tools = self._local.tools = (self.sender(), self.receiver())
        return tools

    def encode(self, payload: Payload, counter: int = 0) -> can.Message:
        """One frame with an explicit counter, no sender state (tools and tests; any thread)."""
        return self._tools()[0].encode(payload, counter=counter)

    def decode(self, msg: can.Message) -> Payload:
        """Check (length, CRC, ranges; no counter history) and decode one frame; FrameError if bad (any
        thread: the shared Codec of get_codec() keeps one Receiver per thread for this)."""
        rx = self._tools()[1]
        rx.reset()
        rx.last_failure = None
        payload = rx.check(msg)
        if payload is None:
            failure = rx.last_failure or Failure("unknown_id", f"0x{msg.arbitration_id:x}", "", "not decoded")
            raise failure.error()
        return payload


def e2e_rules(can_cfg: Any) -> dict[str, Any]:
    """The receiver's E2E arguments from a ``can:`` section (CanConfig): one place, both sides of the bus."""
    return {"max_delta_counter": can_cfg.e2e_max_delta_counter, "fault_threshold": can_cfg.e2e_fault_threshold,
            "resync_after": can_cfg.e2e_resync_after or None}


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
