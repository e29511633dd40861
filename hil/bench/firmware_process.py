"""`firmware-sim` as its own process: started from this interpreter, up when it has printed its ready line.

    sim = start_firmware_sim("configs/paper-viscous.yaml", "--serve-remote", "0", "--clock", "realtime", "-q")
    bus = can.Bus(interface="remote", channel=sim.url)    # ws://127.0.0.1:PORT/ from the ready line
    ...
    out, err = sim.stop()                                  # SIGTERM, then kill if it does not stop in time

The one helper the bench's real-time CAN mode, the benchmarks and the tests use. It runs
``sys.executable -m firmware_sim.cli`` (not the console script: nothing depends on PATH) and starts no
import of ``firmware_sim`` here: the controller side stays free of it. Waiting is bounded: a process that has
not said it is ready within ``timeout`` seconds is killed and reported in one line.
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

from hil.errors import HilError

READY = "firmware-sim: ready"
_URL = re.compile(r"ws://127\.0\.0\.1:\d+/")


@dataclass
class FirmwareSimProcess:
    proc: subprocess.Popen
    ready: str  # the ready line, as printed
    url: str | None  # the python-can-remote server's URL (with --serve-remote), else None

    def stop(self, timeout: float = 20.0, sig: int = signal.SIGTERM) -> tuple[str, str]:
        """Signal the process (SIGTERM: a clean stop, its CAN log flushed), wait up to ``timeout`` s, kill it
        if it has not ended; the rest of its stdout and its stderr."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.communicate(timeout=10)


def start_firmware_sim(config: str, *args: str, timeout: float = 60.0, prefix: Sequence[str] = (),
                       env: Mapping[str, str] | None = None, cwd: str | None = None,
                       preexec_fn: Callable[[], None] | None = None) -> FirmwareSimProcess:
    """Start ``firmware-sim --config config *args`` (after ``prefix``, e.g. ``chrt -f 70``) with stdout and
    stderr piped, and return once it has printed its ready line; HilError (the process killed) if it ends or
    stays silent for ``timeout`` s first."""
    cmd = [*prefix, sys.executable, "-m", "firmware_sim.cli", "--config", config, *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(env) if env is not None else None, cwd=cwd, preexec_fn=preexec_fn)
    timer = threading.Timer(timeout, proc.kill)  # readline() has no timeout of its own: the kill ends it
    timer.start()
    try:
        for line in proc.stdout:
            if line.startswith(READY):
                m = _URL.search(line)
                return FirmwareSimProcess(proc, line.rstrip("\n"), m.group(0) if m else None)
    finally:
        timer.cancel()
    proc.kill()
    _, err = proc.communicate(timeout=10)
    lines = err.strip().splitlines()
    raise HilError(f"firmware-sim did not come up ({lines[-1] if lines else f'no ready line within {timeout:g} s'})")
