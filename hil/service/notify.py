"""sd_notify in a few lines: READY=1, WATCHDOG=1, STATUS=..., STOPPING=1 to systemd over $NOTIFY_SOCKET.

Without systemd (no $NOTIFY_SOCKET) every call does nothing, so the service runs the same by hand.
``watchdog_interval`` is half of $WATCHDOG_USEC (systemd's WatchdogSec), None when systemd does not
expect pings; the control loop itself calls ``watchdog()`` so a stuck loop is what stops the pings.
"""

from __future__ import annotations

import os
import socket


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

    @property
    def enabled(self) -> bool:
        return self.sock is not None

    def notify(self, text: str) -> bool:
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

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
