"""sd_notify in a few lines: READY=1, WATCHDOG=1, STATUS=..., STOPPING=1, EXTEND_TIMEOUT_USEC=... to systemd
over $NOTIFY_SOCKET.

Without systemd (no $NOTIFY_SOCKET) every call does nothing, so the service runs the same by hand.
``watchdog_interval`` is half of $WATCHDOG_USEC (systemd's WatchdogSec), None when systemd does not
expect pings; the control loop itself calls ``watchdog()`` so a stuck loop is what stops the pings.
``extending_start`` keeps systemd's start timeout from running out during a long step before READY (a
cold build of the predictive solver: 15-35 s on a 2-core shared VM against TimeoutStartSec=15s).
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
from typing import Callable, Iterator

EXTEND_EVERY = 2.0  # s between EXTEND_TIMEOUT_USEC messages
EXTEND_BY = 15.0  # s each message grants: room for a few seconds in which this thread cannot run (GIL, a stall)
EXTEND_AT_MOST = 300.0  # s: a build that takes longer is stuck; then systemd's own timeout ends the start


class Notifier:
    def __init__(self, environ: dict | None = None):
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self.sock = None
        self.addr = None
        if addr and (addr[0] in "/@"):
            self.addr = "\0" + addr[1:] if addr[0] == "@" else addr  # '@': Linux abstract namespace
            try:
                self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self.sock.setblocking(False)
            except OSError:
                self.sock = None
        self.watchdog_interval: float | None = None
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_interval = int(usec) / 2e6
        self.sent = 0
        self.errors = 0
        self._lock = threading.Lock()  # the loop and the extend thread share the socket and the counts

    @property
    def enabled(self) -> bool:
        return self.sock is not None

    def notify(self, text: str) -> bool:
        with self._lock:
            if self.sock is None:
                return False
            try:
                self.sock.sendto(text.encode("utf-8", "replace"), self.addr)
                self.sent += 1
                return True
            except OSError:
                self.errors += 1
                return False

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, status: str) -> bool:
        return self.notify(f"STATUS={status}")

    def stopping(self, status: str = "") -> bool:
        return self.notify("STOPPING=1" + (f"\nSTATUS={status}" if status else ""))

    @contextlib.contextmanager
    def extending_start(self, status: str, needed: Callable[[], bool] = lambda: True, every: float = EXTEND_EVERY,
                        by: float = EXTEND_BY, at_most: float = EXTEND_AT_MOST) -> Iterator[None]:
        """While the body runs (before READY), a thread sends EXTEND_TIMEOUT_USEC (``by`` s) and STATUS every
        ``every`` s from the moment ``needed()`` is true (polled every 0.1 s: a compiler run has started),
        for ``at_most`` s at most; nothing without systemd, nothing for a body that needed nothing."""
        if self.sock is None:
            yield
            return
        done = threading.Event()

        def beat() -> None:
            while not needed():
                if done.wait(0.1):
                    return
            end = time.monotonic() + at_most
            while time.monotonic() < end:
                self.notify(f"EXTEND_TIMEOUT_USEC={int(by * 1e6)}\nSTATUS={status}")
                if done.wait(every):
                    return

        th = threading.Thread(target=beat, name="sd-notify-extend", daemon=True)
        th.start()
        try:
            yield
        finally:
            done.set()
            th.join()

    def close(self) -> None:
        with self._lock:
            if self.sock is not None:
                self.sock.close()
                self.sock = None
