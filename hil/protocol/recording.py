"""CAN recording and replay with python-can's own log formats (chosen by the file suffix).

    with exit_on_signals(), CanRecorder("run.blf") as rec:     # .blf .asc .log .csv .trc (.mf4: the mdf extra)
        rec(bus_msg)                                           # a received frame
        rec.write(tx_msg, tx=True)                             # a frame this process sent
    rec = CanRecorder("bench.blf", simulated=True)             # the bench: frames at simulated times
    rec.write_at(t, msg, tx=True)                              # recorded at rec.epoch + t

Frame times (every format read back with ``can.LogReader`` gives non-decreasing times spanning the run):

* wall clock (``hil run``, default): each frame at its own timestamp (the interface's receive time, Unix
  seconds; the service stamps what it sends with ``time.time()``); a frame without one (0) at the time
  it is recorded.
* simulated (the bench, firmware-sim in lockstep): ``write_at(t, ...)`` records a frame at
  ``epoch + t``, t the simulated time (s, 0 at the run's start) and ``epoch`` the wall-clock time the
  recording was opened, rounded up to a whole millisecond (``CanRecorder.epoch``; the bench writes it
  to metrics.json as ``can_log_epoch``). So the file carries a real date for tools (CANoe, asammdf) and
  ``timestamp - epoch`` is the simulated time (to 0.3 us); python-can's ASC reader returns times
  relative to the first frame, which is the simulated time for a bench log (its first frame is at t = 0).

Why not the simulated time as such: python-can's writers treat a small timestamp as "none": BLF keeps no
start date before 1990 and MF4 stores times relative to the writer's own wall clock, so a log that mixed
0 (replaced by the wall clock) and simulated times read back with a handful of distinct times (.blf,
.log) or times about -1.8e9 s apart (.mf4). Both modes record times non-decreasing: a frame stamped
before the last recorded one (a receive timestamp older than a send stamped since) is recorded at that
time, as python-can's own .log and .asc writers do; the caller's message is never modified (a copy is
written when its time changes).

``CanRecorder`` closes (flushes) its writer on every exit path of the ``with`` block; a BLF file
holds its last container in memory until then, so a process killed without closing it loses those
frames. ``exit_on_signals`` turns SIGTERM into ``SystemExit`` (and keeps SIGINT as
``KeyboardInterrupt``) in the main thread, so a ``with`` block is also left cleanly on ``kill``.

A ``.log`` file is candump's format and decodes with ``cantools decode dbc/drive.dbc < run.log``;
any format decodes with ``decode_log`` (the project's own checks: CRC, counter, ranges). ``.mf4`` needs
asammdf, the optional extra ``mdf`` (``pip install '.[mdf]'``: asammdf and pandas, about 140 MB, and
python-can then imports asammdf at ``import can``, about 0.3 s); without it a .mf4 path is refused in
one line (``check_log_path``) before anything runs.
"""

from __future__ import annotations

import atexit
import contextlib
import math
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


MDF_EXTRA = "the mdf extra: pip install '.[mdf]' in the project folder"  # .mf4 logs need asammdf


def check_log_path(path: str | os.PathLike[str]) -> Path:
    """The path of a CAN log to write, or ProtocolError (one line): not a folder, in an existing folder, a
    suffix python-can writes, and asammdf importable for .mf4."""
    from can.io.logger import MESSAGE_WRITERS

    p = Path(path)
    if p.is_dir():
        raise ProtocolError(f"{p}: is a directory, expected a log file name ({_SUFFIXES})")
    if not p.parent.is_dir():
        raise ProtocolError(f"{p}: directory {p.parent} does not exist")
    suffix = p.suffix.lower()
    if suffix not in MESSAGE_WRITERS and not (suffix == ".gz" and p.suffixes[-2:-1]):
        raise ProtocolError(f"{p}: unknown log format {suffix or '(no suffix)'}: use {_SUFFIXES}")
    if suffix == ".mf4" and not mdf_available():
        raise ProtocolError(f"{p}: .mf4 logs need asammdf, not installed here: install {MDF_EXTRA}")
    return p


_SUFFIXES = ".blf .asc .log .csv .trc, or .mf4 with the mdf extra"


# --- recordings are never overwritten, and a daemon's are rotated -------------------------------------

def numbered(path: str | os.PathLike[str], k: int) -> Path:
    """Part ``k`` of a recording: ``run.csv`` -> ``run.<k>.csv`` (k = 0: the path itself)."""
    p = Path(path)
    if k == 0:
        return p
    return p.with_name(f"{p.stem}.{k}{p.suffix}") if p.suffix else p.with_name(f"{p.name}.{k}")


def _highest(path: Path) -> int:
    """The highest part number present of ``path`` (-1: none, 0: only the path itself)."""
    best = 0 if path.exists() else -1
    stem, suffix = (path.stem, path.suffix) if path.suffix else (path.name, "")
    try:
        names = os.listdir(path.parent)
    except OSError:
        return best
    head = stem + "."
    for name in names:
        if name.startswith(head) and name.endswith(suffix):
            middle = name[len(head):len(name) - len(suffix)] if suffix else name[len(head):]
            if middle.isdigit():
                best = max(best, int(middle))
    return best


def fresh_path(path: str | os.PathLike[str], overwrite: bool = False) -> Path:
    """Where a new recording asked for at ``path`` goes without destroying an earlier one: the path itself
    if nothing was recorded there (or ``overwrite``), else the part after the highest present
    (``run.csv`` taken -> ``run.1.csv``; ``run.4.csv`` present -> ``run.5.csv``). A restarted daemon
    (systemd's Restart=on-failure) thus keeps the faulted run's recording."""
    p = Path(path)
    if overwrite:
        return p
    return numbered(p, _highest(p) + 1)


@dataclass(frozen=True)
class Rotation:
    """When a recording starts its next part (``fresh_path`` of its first): after ``max_bytes`` bytes or
    ``max_seconds`` s of wall time (0: never), whichever comes first."""

    max_bytes: int = 0
    max_seconds: float = 0.0

    def __bool__(self) -> bool:
        return self.max_bytes > 0 or self.max_seconds > 0

    def due(self, size: int | None, age: float) -> bool:
        return bool((self.max_bytes > 0 and size is not None and size >= self.max_bytes)
                    or (self.max_seconds > 0 and age >= self.max_seconds))


ROTATE_CHECK = 1000  # frames / rows between two looks at a recording's size and age


def mdf_available() -> bool:
    """python-can's MF4 writer can work here: it imported asammdf (at ``import can``) without error."""
    from can.io import mf4

    return getattr(mf4, "asammdf", None) is not None


class CanRecorder:
    """Writes frames to a python-can log file; the format follows the suffix; closes on exit paths.
    simulated: frames come with simulated times (``write_at``), recorded at ``epoch`` + t."""

    def __init__(self, path: str | os.PathLike[str], channel: str | int | None = None, *, simulated: bool = False,
                 rotation: Rotation | None = None):
        self.path = check_log_path(path)
        self.channel = channel
        self._blf = self.path.suffix.lower() == ".blf"
        self.rotation = rotation or Rotation()
        self.paths: list[Path] = [self.path]  # every part written, in order
        self._writer = self._open(self.path)
        self._opened = time.monotonic()
        self._check_at = ROTATE_CHECK
        # after the writer: MF4 stores times relative to the writer's own clock, which then stay >= 0
        self.epoch: float | None = math.ceil(time.time() * 1000.0) / 1000.0 if simulated else None
        self.count = 0
        self._last = -math.inf
        self._lock = threading.Lock()
        self._closed = False
        atexit.register(self.close)

    def _open(self, path: Path) -> Any:
        try:
            return can.Logger(str(path)) if self.channel is None else can.Logger(str(path), channel=self.channel)
        except ValueError as exc:  # unknown suffix: python-can's message names the format
            raise ProtocolError(f"{path}: {exc}") from None
        except (OSError, ImportError, NotImplementedError) as exc:  # NotImplementedError: a missing optional package
            raise ProtocolError(f"{path}: cannot record ({exc})") from None

    def _rotate(self) -> None:
        """The present part is complete (its writer stopped: flushed); the next part opens."""
        self._writer.stop()
        nxt = fresh_path(self.path)
        self._writer = self._open(nxt)
        self.paths.append(nxt)
        self._opened = time.monotonic()
        import logging

        logging.getLogger("hil.protocol.recording").info("CAN log: part %d: %s", len(self.paths), nxt)

    def write(self, msg: can.Message, tx: bool = False) -> None:
        """Record one frame at its own timestamp (wall clock; 0: now); ``tx`` marks a frame this process sent."""
        if self.epoch is not None:
            raise ProtocolError(f"{self.path}: a recorder of simulated time takes frames with write_at(t, msg)")
        self._record(msg, msg.timestamp or time.time(), tx)

    def write_at(self, t: float, msg: can.Message, tx: bool = False, channel: str | int | None = None) -> None:
        """Record one frame at simulated time t (s), i.e. at ``epoch + t``; ``channel`` replaces the frame's."""
        if self.epoch is None:
            raise ProtocolError(f"{self.path}: write_at(t, msg) needs a recorder opened with simulated=True")
        self._record(msg, self.epoch + t, tx, channel)

    def _record(self, msg: can.Message, ts: float, tx: bool, channel: str | int | None = None) -> None:
        with self._lock:
            if self._closed:
                raise ProtocolError(f"{self.path}: recorder is closed")
            if ts < self._last:
                ts = self._last
            self._last = ts
            is_rx = msg.is_rx and not tx
            ch = msg.channel if channel is None else channel
            if self._blf and ch is not None:
                # BLF stores the channel as an unsigned 16-bit number (python-can writes the name's trailing
                # digits + 1): a name such as "svc-ab123456" would raise struct.error on every frame, so it is
                # recorded on the log's own channel instead
                n = can.util.channel2int(ch)
                if n is not None and not 0 <= n < 65535:
                    ch = None
            if ts != msg.timestamp or is_rx != msg.is_rx or ch != msg.channel:
                msg = can.Message(timestamp=ts, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                                  is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
                                  channel=ch, dlc=msg.dlc, data=msg.data,
                                  is_fd=msg.is_fd, is_rx=is_rx, bitrate_switch=msg.bitrate_switch,
                                  error_state_indicator=msg.error_state_indicator, check=False)
            if self.count >= self._check_at:  # before the frame: a part opens only with a frame to hold
                self._check_at = self.count + ROTATE_CHECK
                if self.rotation:
                    size = getattr(self._writer, "file_size", None)
                    if self.rotation.due(size() if size else None, time.monotonic() - self._opened):
                        self._rotate()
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
    """The frames of a python-can log file (format by suffix). A file python-can cannot read (empty,
    truncated, not text, not of its suffix's format) or that holds no frame is one ProtocolError line
    naming the file, what was wrong and how many frames came before."""
    p = Path(path)
    if not p.is_file():
        raise ProtocolError(f"{p}: no such log file")
    if p.stat().st_size == 0:
        raise ProtocolError(f"{p}: empty file, no frames")
    n = 0
    try:
        reader = can.LogReader(str(p))
    except ValueError as exc:
        raise ProtocolError(f"{p}: {exc}") from None
    except Exception as exc:  # a reader's own parse error at the file's header (struct.error, BLFParseError, ...)
        raise ProtocolError(f"{p}: not a readable {p.suffix} log ({_what(exc)})") from None
    try:
        with reader:
            for msg in reader:
                n += 1
                yield msg
    except ProtocolError:
        raise
    except Exception as exc:  # UnicodeDecodeError in a text log, a truncated BLF container, a malformed line
        raise ProtocolError(f"{p}: not a readable {p.suffix} log after {n} frames ({_what(exc)})") from None
    if n == 0:
        raise ProtocolError(f"{p}: no frames (not a {p.suffix} log python-can can read, or an empty one)")


def _what(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text[:120]}" if text else type(exc).__name__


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
               receiver: Receiver | None = None, profile: Any = None, encoder: Any = None) -> Iterator[LoggedFrame]:
    """Decode a recorded log with the project's checks (a monitor receiver: every message, counters too).
    ``profile``: the motor drive's profile as a listener (``hil.protocol.profile.make_listener``, None: the
    native drive): the frames of its ids are decoded by it, its feedback yielded as a MotorFb (the drive's
    other frames, and those it ignored and counted, are not yielded: they are neither drive.dbc's nor bad).
    ``encoder``: the encoder drive's listener (``hil.protocol.encoder_drive.encoder_listener``, None: none): its
    frames are decoded by it and the encoder node's EncoderFb joined with its speed as the service joins them;
    each joined EncoderFb is yielded (at the frame that completed the pair), the node's own are not."""
    codec = codec or get_codec()
    rx = receiver or codec.receiver()
    pids = profile.rx_ids if profile is not None else frozenset()
    pknown = frozenset(f.frame_id for f in type(profile).frames(profile.cfg)) - set(codec.by_id) \
        if profile is not None else frozenset()
    for msg in read_log(path):
        cid = msg.arbitration_id
        if encoder is not None and encoder.owns(msg):
            encoder.take(msg)
            for fb in encoder.drain():
                yield LoggedFrame(msg.timestamp, cid, "EncoderFb", fb, None, tx=not msg.is_rx)
            if cid not in pids and cid not in pknown:  # (a SYNC or NMT id the motor drive shares)
                continue
        if (cid in pids or cid in pknown) and not msg.is_extended_id and not msg.is_error_frame:
            fb = profile.take(msg) if cid in pids else None
            if fb is not None:
                yield LoggedFrame(msg.timestamp, cid, "MotorFb", fb, None, tx=not msg.is_rx)
            continue
        rx.last_failure = None
        payload = rx.check(msg)
        if encoder is not None and payload is not None and payload.__class__.__name__ == "EncoderFb":
            encoder.encoder(payload)
            for fb in encoder.drain():
                yield LoggedFrame(msg.timestamp, cid, "EncoderFb", fb, None, tx=not msg.is_rx)
            continue
        spec = codec.by_id.get(msg.arbitration_id) if not msg.is_extended_id else None
        yield LoggedFrame(msg.timestamp, msg.arbitration_id, spec.name if spec else None, payload,
                          None if payload is not None else rx.last_failure, tx=not msg.is_rx)
