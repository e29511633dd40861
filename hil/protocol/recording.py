"""CAN recording and replay with python-can's own log formats (chosen by the file suffix).

    with exit_on_signals(), CanRecorder("run.blf") as rec:     # .blf .asc .log .csv .trc (.mf4 with asammdf)
        rec(bus_msg)                                           # a received frame
        rec.write(tx_msg, tx=True)                             # a frame this process sent

``CanRecorder`` closes (flushes) its writer on every exit path of the ``with`` block; a BLF file
holds its last container in memory until then, so a process killed without closing it loses those
frames. ``exit_on_signals`` turns SIGTERM into ``SystemExit`` (and keeps SIGINT as
``KeyboardInterrupt``) in the main thread, so a ``with`` block is also left cleanly on ``kill``.

A ``.log`` file is candump's format and decodes with ``cantools decode dbc/drive.dbc < run.log``;
any format decodes with ``decode_log`` (the project's own checks: CRC, counter, ranges).
"""

from __future__ import annotations

import atexit
import contextlib
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import can

from hil.protocol.codec import Codec, Failure, Receiver, get_codec
from hil.protocol.errors import ProtocolError


class CanRecorder:
    """Writes frames to a python-can log file; the format follows the suffix; closes on exit paths."""

    def __init__(self, path: str | os.PathLike[str], channel: str | int | None = None):
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise ProtocolError(f"{self.path}: directory {self.path.parent} does not exist")
        try:
            self._writer = can.Logger(str(self.path)) if channel is None else can.Logger(str(self.path), channel=channel)
        except ValueError as exc:  # unknown suffix: python-can's message names the format
            raise ProtocolError(f"{self.path}: {exc}") from None
        except (OSError, ImportError) as exc:
            raise ProtocolError(f"{self.path}: cannot record ({exc})") from None
        self.count = 0
        self._lock = threading.Lock()
        self._closed = False
        atexit.register(self.close)

    def write(self, msg: can.Message, tx: bool = False) -> None:
        """Record one frame; ``tx`` marks a frame this process sent. A zero timestamp becomes now."""
        if msg.timestamp == 0.0:
            msg.timestamp = time.time()
        if tx:
            msg.is_rx = False
        with self._lock:
            if self._closed:
                raise ProtocolError(f"{self.path}: recorder is closed")
            self._writer.on_message_received(msg)
            self.count += 1

    __call__ = write

    def flush(self) -> None:
        """Push buffered text to the OS (text formats; BLF writes its container on close)."""
        with self._lock:
            f = getattr(self._writer, "file", None)
            if f is not None and not self._closed and hasattr(f, "flush"):
                f.flush()

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Flush and close the file (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.stop()
        atexit.unregister(self.close)

    def __enter__(self) -> "CanRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextlib.contextmanager
def exit_on_signals(exit_code: int = 128 + signal.SIGTERM) -> Iterator[None]:
    """Inside the block, SIGTERM raises SystemExit(exit_code) and SIGINT KeyboardInterrupt (main thread).

    Later signals are ignored once the first has fired, so cleanup in ``finally``/``__exit__`` is
    not interrupted. Outside the main thread this does nothing (Python delivers signals there only).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired = False

    def handler(signum: int, frame: Any) -> None:
        nonlocal fired
        if fired:
            return
        fired = True
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(exit_code)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def read_log(path: str | os.PathLike[str]) -> Iterator[can.Message]:
    """The frames of a python-can log file (format by suffix)."""
    p = Path(path)
    if not p.is_file():
        raise ProtocolError(f"{p}: no such log file")
    try:
        reader = can.LogReader(str(p))
    except ValueError as exc:
        raise ProtocolError(f"{p}: {exc}") from None
    with reader:
        yield from reader


@dataclass(frozen=True)
class LoggedFrame:
    """One recorded frame, decoded: payload for a good frame, failure for a bad one."""

    timestamp: float
    frame_id: int
    name: str | None
    payload: Any | None
    failure: Failure | None
    tx: bool = False


def decode_log(path: str | os.PathLike[str], codec: Codec | None = None,
               receiver: Receiver | None = None) -> Iterator[LoggedFrame]:
    """Decode a recorded log with the project's checks (a monitor receiver: every message, counters too)."""
    codec = codec or get_codec()
    rx = receiver or codec.receiver()
    for msg in read_log(path):
        rx.last_failure = None
        payload = rx.check(msg)
        spec = codec.by_id.get(msg.arbitration_id) if not msg.is_extended_id else None
        yield LoggedFrame(msg.timestamp, msg.arbitration_id, spec.name if spec else None, payload,
                          None if payload is not None else rx.last_failure, tx=not msg.is_rx)
