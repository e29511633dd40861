"""Soak: `hil run --clock wall` against `firmware-sim --clock realtime` in another process, for minutes.

    benchmarks/bench_soak.py                     # 10 minutes, normal scheduling (issue 12.6)
    benchmarks/bench_soak.py --load              # with one extra CPU-bound process running
    benchmarks/bench_soak.py --rt                # hil run --priority 80 --lock-memory (where permitted)
    benchmarks/bench_soak.py --matrix --quick    # all four (normal, load, rt, rt + load), about 30 s each
    benchmarks/bench_soak.py --examples 10       # the README's cross-process examples, each 10 times

The two processes talk over python-can-remote on 127.0.0.1 (firmware-sim's --serve-remote, started by the
project's one spawner, hil.bench.firmware_process), with the shipped config as it is: its limits are the
fact under test (docs/safety.md). The reference is a 0.5 Hz sine around 30 rad/s, the load a slow sine, so
the strategy works every cycle. The simulator runs at SCHED_FIFO 70 (`chrt`) where permitted, in every run:
it plays the drives, other devices that neither the PC's load nor its scheduler stall, so what is measured
is the controller on an ordinary PC (--sim-normal: at normal scheduling, as the README's example runs it;
then a 50 ms starvation of the simulator process on a loaded machine is a feedback loss the service rightly
trips on, seen once in a 30 s run at load average 3.6).

Printed per run, from the service's telemetry (one row per cycle) and both processes' logs:

- trips: faults latched by the service or by a virtual driver while nothing was injected, each with its
  time and reason, and reset 0.5 s later (SIGUSR1) so the soak goes on. False trips (goal 0): a controller
  limit tripped where the drive's own timeout did not; losses: the controller was silent beyond the drive's
  command timeout (the drive stopped too: a real loss on this machine, a stall of the service's process);
  feedback paused by the simulator: a staleness trip when firmware-sim itself woke 20 ms or more late (its
  "woke ... late" log line), the feedback really stopped (real drives, other devices, would not pause);
- the service's wake-up lateness median / p99 / max, its late wake-ups (at least one period late: skipped
  ahead, counted, a fault only beyond lost_time) and overruns (the periods skipped);
- cycles with a feedback frame missing (MotorFb or EncoderFb not fresh in that cycle, from the telemetry's
  ages), and the bridged cycles when the telemetry has the estimator's `bridged` column;
- the simulator's own late wake-ups and overruns (its catch-up, firmware_sim.runtime);
- the stop times of issue 12.5 with the same limits: all feedback silenced (firmware-sim's silence faults,
  all three nodes) -> the torque command at 0 after the last MotorFb (limit: stale_timeout + one cycle);
  `hil run` SIGSTOP'd 0.3 s -> the motor driver's CMD_TIMEOUT after the last DriveCmd, in the simulator's time
  and on the wall clock as a third client of the bus saw it (limit: drivers.motor.watchdog_timeout); after
  SIGCONT the service's fault, whether it held 1 s, and SIGUSR1 -> in control again.

--examples N runs each cross-process example of README.md (`mkdir -p`, a `firmware-sim ... &` line, the
`hil run` line after it, `kill %1`) N times as written, but with a free port, a temp folder for the relative
telemetry path and this interpreter for `.venv/bin/`; clean = hil run exits 0 in control with no fault, no driver fault in
firmware-sim's log.
"""

from __future__ import annotations

import argparse
import array
import csv
import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from benchmarks.bench_service import SCENARIO, machine_caveat  # noqa: E402
from hil.bench.firmware_process import FirmwareSimProcess, start_firmware_sim  # noqa: E402
from hil.config import load_config  # noqa: E402
from hil.errors import HilError  # noqa: E402

ENV = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
HIL = [sys.executable, "-m", "hil.cli"]
FAULT_NAMES = {1: "STALE_FEEDBACK", 2: "E2E", 3: "DRIVER_FAULT", 4: "OVERSPEED", 5: "WILLIS", 6: "BUS", 7: "INTERNAL"}
RUNNING, FAULT = 2.0, 3.0
SIM_FIFO = 70


# --- processes --------------------------------------------------------------------------------------------

def fifo_permitted() -> bool:
    return subprocess.run(["chrt", "-f", "1", "true"], capture_output=True).returncode == 0


SIM_RT = [False]  # the simulator at SCHED_FIFO (main() decides)


def start_sim(cfg: str, *args: str) -> FirmwareSimProcess:
    try:
        return start_firmware_sim(cfg, "--serve-remote", "0", "--clock", "realtime", "--forever", *args,
                                  prefix=["chrt", "-f", str(SIM_FIFO)] if SIM_RT[0] else (), env=ENV, cwd=ROOT)
    except HilError as exc:
        raise SystemExit(str(exc)) from None


def start_load() -> subprocess.Popen:
    """One CPU-bound process (a pure Python spin), until killed."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def hil_run(cfg: str, url: str, extra: list[str], err_path: str, rt: bool) -> subprocess.Popen:
    cmd = HIL + ["run", "--config", cfg, "--clock", "wall", "--interface", "remote", "--channel", url, *extra]
    if rt:
        cmd += ["--priority", "80", "--lock-memory"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=open(err_path, "w"), text=True, env=ENV, cwd=ROOT)


def wait_line(path: str, pattern: str, after: int = 0, timeout: float = 30.0) -> int:
    """The index of the first line of the file from ``after`` on matching ``pattern`` (polled)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with open(path) as fh:
            lines = fh.readlines()
        for k in range(after, len(lines)):
            if re.search(pattern, lines[k]):
                return k
        time.sleep(0.02)
    raise SystemExit(f"no line matching {pattern!r} in {path} within {timeout:g} s")


def lines_of(path: str) -> list[str]:
    with open(path) as fh:
        return fh.read().splitlines()


# --- the telemetry, streamed (a 10-minute run is 600 000 rows) -------------------------------------------

COLUMNS = ("cycle", "state", "fault", "late", "overruns", "tau_out", "age_motor", "age_encoder", "bridged")


def read_columns(path: str) -> dict[str, np.ndarray]:
    with open(path, newline="") as fh:
        rd = csv.reader(fh)
        header = next(rd)
        idx = {c: header.index(c) for c in COLUMNS if c in header}
        cols = {c: array.array("d") for c in idx}
        for row in rd:
            for c, k in idx.items():
                cols[c].append(float(row[k]))
    return {c: np.frombuffer(v, dtype=float) if len(v) else np.zeros(0) for c, v in cols.items()}


def ms(x: float) -> str:
    return f"{x * 1e3:.2f} ms"


def late_stats(late: np.ndarray) -> tuple[float, float, float]:
    if late.size == 0:
        return (float("nan"),) * 3
    return float(np.median(late)), float(np.percentile(late, 99)), float(late.max())


# --- one soak run ----------------------------------------------------------------------------------------

def soak(args, cfg: str, scn: str, out: str, load: bool, rt: bool) -> dict:
    tag = ("rt" if rt else "normal") + ("+load" if load else "")
    seconds = args.seconds
    csv_path, err_path = os.path.join(out, f"soak-{tag}.csv"), os.path.join(out, f"soak-{tag}.hil.log")
    burner = start_load() if load else None
    sim = start_sim(cfg, "--scenario", scn)
    try:
        proc = hil_run(cfg, sim.url, ["--scenario", scn, "--duration", f"{seconds:g}", "--telemetry", csv_path],
                       err_path, rt)
        resetter = Resetter(proc, err_path)
        try:
            out_text, _ = proc.communicate(timeout=seconds + 120)
        except subprocess.TimeoutExpired:
            proc.kill()
            out_text, _ = proc.communicate()
        finally:
            resetter.stop()
    finally:
        _, sim_err = sim.stop(timeout=20)
        if burner is not None:
            burner.kill()
            burner.wait()
    with open(os.path.join(out, f"soak-{tag}.sim.log"), "w") as fh:
        fh.write(sim_err)
    hil_err = lines_of(err_path)
    tel = read_columns(csv_path)
    c = load_config(cfg)
    period = c.service.period
    running = tel["state"] == RUNNING
    events = trip_events(hil_err, sim_err.splitlines())
    losses = [e for e in events if e[2] == "loss"]
    paused = [e for e in events if e[2] == "simulator"]
    missing = running & ((tel["age_motor"] > 0) | (tel["age_encoder"] > 0))
    late = tel["late"]
    summary = next((ln for ln in out_text.splitlines() if ln.startswith("wall:")), "")
    sim_stats = next((ln for ln in sim_err.splitlines() if "realtime:" in ln and "overruns" in ln), "")
    m = re.search(r"(\d+) overruns in (\d+) late wake-ups", sim_stats)
    refused = [ln for ln in hil_err if "realtime:" in ln]
    return {
        "run": tag, "seconds": seconds, "exit": proc.returncode, "summary": summary,
        "cycles": int(late.size), "running_cycles": int(running.sum()),
        "false_trips": len(events) - len(losses) - len(paused), "losses": len(losses), "sim_paused": len(paused),
        "trips": [f"{t} {why}" + {"loss": " [+ the drive's own timeout: silent beyond its last line]",
                                  "simulator": " [the simulator itself paused: the feedback really stopped]"}.get(kind, "")
                  for t, why, kind in events],
        "drive_timeout": c.drivers.motor.watchdog_timeout,
        "late": late_stats(late), "late_wakeups": int((late >= period).sum()),
        "overruns": int(tel["overruns"][-1]) if late.size else 0,
        "missing_frame_cycles": int(missing.sum()),
        "bridged_cycles": int((tel["bridged"][running] > 0).sum()) if "bridged" in tel else None,
        "sim_overruns": int(m.group(1)) if m else None, "sim_late_wakeups": int(m.group(2)) if m else None,
        "realtime_refused": refused, "telemetry": csv_path,
    }


STAMP = re.compile(r"^(\d\d):(\d\d):(\d\d)\.(\d{3}) ")


def _stamp(line: str) -> float | None:
    m = STAMP.match(line)
    return None if m is None else int(m[1]) * 3600 + int(m[2]) * 60 + int(m[3]) + int(m[4]) / 1e3


def trip_events(hil_lines: list[str], sim_lines: list[str]) -> list[tuple[str, str, str]]:
    """One event per fault latched (the service's, or a driver's not within 1 s of one): (its time stamp, the
    reason, its kind): "loss" when a driver latched CMD_TIMEOUT in the same second (the controller was silent
    beyond the drive's own last line: the drive stopped on it too), "simulator" for a STALE_FEEDBACK within
    0.3 s of the simulator's own late wake-up of 20 ms or more (firmware-sim's "woke ... late" line: the
    drives' feedback really paused, as real drives, other devices, would not), else "false". A driver's fault
    outside the service's run is not one: before its first RUNNING or after its last state change (its stop
    at the end; then it exits) the drives are on their own (an ODrive axis' watchdog, which runs in IDLE too,
    rightly latches before a controller's first frame reaches it and after its last)."""
    svc = [(_stamp(ln), ln) for ln in hil_lines if "-> FAULT:" in ln]
    changes = [t for t in (_stamp(ln) for ln in hil_lines if "hil: state " in ln and " -> " in ln) if t is not None]
    runs = [t for t in (_stamp(ln) for ln in hil_lines if "-> RUNNING" in ln) if t is not None]
    begin, end = (min(runs) if runs else None), (max(changes) if changes else None)
    drv = [(_stamp(ln), ln) for ln in sim_lines if "-> FAULT" in ln]
    paused = [_stamp(ln) for ln in sim_lines if " late: " in ln and "periods integrated" in ln]
    out = []
    used = set()
    for t, ln in svc:
        near = [k for k, (td, _) in enumerate(drv) if t is not None and td is not None and abs(td - t) <= 1.0]
        used.update(near)
        kind = "false"
        if any("CMD_TIMEOUT" in drv[k][1] for k in near):
            kind = "loss"
        elif "STALE_FEEDBACK" in ln and any(tp is not None and t is not None and abs(tp - t) <= 0.3 for tp in paused):
            kind = "simulator"
        out.append((ln[:12], ln.split("-> FAULT: ", 1)[1], kind))
    for k, (t, ln) in enumerate(drv):
        outside = t is not None and ((end is not None and t > end) or (begin is not None and t < begin))
        if k not in used and not outside:
            out.append((ln[:12], ln.split(": ", 1)[1], "loss" if "CMD_TIMEOUT" in ln else "false"))
    return out


class Resetter:
    """Keeps a soak measuring after a trip: each fault the service latches is followed 0.5 s later by
    SIGUSR1 (a reset: accepted once the cause is gone, its FAULT_RESET clears a driver's CMD_TIMEOUT)."""

    def __init__(self, proc: subprocess.Popen, err_path: str):
        self.proc, self.path = proc, err_path
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._watch, daemon=True)
        self._th.start()

    def _watch(self) -> None:
        seen = 0
        while not self._stop.wait(0.1):
            lines = lines_of(self.path)
            new = [ln for ln in lines[seen:] if "-> FAULT:" in ln]
            seen = len(lines)
            if new and not self._stop.wait(0.5) and self.proc.poll() is None:
                self.proc.send_signal(signal.SIGUSR1)

    def stop(self) -> None:
        self._stop.set()
        self._th.join(2.0)


# --- the stop times of issue 12.5 -------------------------------------------------------------------------

def silent_feedback(cfg: str, out: str, load: bool, rt: bool, tag: str) -> dict:
    """All feedback silenced at the simulator's t = 4 s: the torque command at 0 how long after the last
    MotorFb the service had."""
    scn = os.path.join(out, "silence.yaml")
    data = dict(SCENARIO, name="silence", faults=[{"kind": "silence", "node": n, "start": 4.0}
                                                  for n in ("MotorDriver", "Encoder", "ClutchDriver")])
    with open(scn, "w") as fh:
        yaml.safe_dump(data, fh)
    csv_path, err_path = os.path.join(out, f"silence-{tag}.csv"), os.path.join(out, f"silence-{tag}.hil.log")
    burner = start_load() if load else None
    sim = start_sim(cfg, "--scenario", scn)
    try:
        proc = hil_run(cfg, sim.url, ["--scenario", scn, "--duration", "6", "--telemetry", csv_path], err_path, rt)
        proc.communicate(timeout=120)
    finally:
        sim.stop(timeout=20)
        if burner is not None:
            burner.kill()
            burner.wait()
    tel = read_columns(csv_path)
    c = load_config(cfg)
    period = c.service.period
    k = int(np.argmax(tel["state"] >= FAULT)) if (tel["state"] >= FAULT).any() else -1
    res = {"fault": None, "stop": None, "limit": c.service.watchdog.stale_timeout + period}
    if k < 0:
        return res
    last_good = tel["cycle"][k] - tel["age_motor"][k]
    zero = next(i for i in range(k, len(tel["tau_out"])) if tel["tau_out"][i] == 0.0)
    res.update(fault=FAULT_NAMES.get(int(tel["fault"][k]), str(tel["fault"][k])),
               stop=(tel["cycle"][zero] - last_good) * period,
               reason=next((ln.split("-> FAULT: ", 1)[1] for ln in lines_of(err_path) if "-> FAULT:" in ln), ""))
    return res


class Spy:
    """A third client of the bus: the wall time each DriveCmd and MotorFb came (its own clock, not stopped
    with the service); with an ODrive motor drive (drivers.motor.protocol odrive) its Heartbeat in MotorFb's
    place (the state, FAULT on an axis error) with the latest Get_Torques' torque."""

    def __init__(self, url: str, cfg: str | None = None):
        import can

        from hil.protocol.codec import get_codec

        self.bus = can.Bus(interface="remote", channel=url)
        self.rx = get_codec().receiver(max_delta_counter=14)
        self.odrive = None
        c = load_config(cfg) if cfg else None
        if c is not None and c.drivers.motor.protocol == "odrive":
            from hil.protocol.odrive import CanSimple

            self.odrive = CanSimple(c.drivers.motor.node_id)
        self._tau = float("nan")
        self.cmds: list[tuple[float, float]] = []  # (received, monotonic; the bus's timestamp)
        self.motor: list[tuple[float, float, str, float]] = []  # (received, timestamp, state, tau_m)
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._read, daemon=True)
        self._th.start()

    def _read(self) -> None:
        from hil.protocol.messages import DriveCmd, MotorFb

        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            t = time.monotonic()
            od = self.odrive
            if od is not None and od.ours(msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame):
                try:
                    got = od.decode(msg.arbitration_id, msg.data)
                except Exception:
                    continue
                if got is not None and got[0] == "Get_Torques":
                    self._tau = got[1][1]
                elif got is not None and got[0] == "Heartbeat":
                    err, state = got[1][0], got[1][1]
                    name = "FAULT" if err else ("ENABLED" if state == 8 else "READY")
                    self.motor.append((t, msg.timestamp, name, self._tau))
                continue
            p = self.rx.check(msg)
            if isinstance(p, DriveCmd):
                self.cmds.append((t, msg.timestamp))
            elif isinstance(p, MotorFb):
                self.motor.append((t, msg.timestamp, p.motor_state.name, p.tau_m))

    def close(self) -> None:
        self._stop.set()
        self._th.join(2.0)
        self.bus.shutdown()


def frozen_controller(cfg: str, out: str, load: bool, rt: bool, tag: str) -> dict:
    """hil run SIGSTOP'd for 0.3 s: the drive's stop, the service's fault after SIGCONT, held, reset."""
    err_path = os.path.join(out, f"sigstop-{tag}.hil.log")
    burner = start_load() if load else None
    sim = start_sim(cfg)
    spy = Spy(sim.url, cfg)
    res: dict = {"limit": load_config(cfg).drivers.motor.watchdog_timeout}
    try:
        proc = hil_run(cfg, sim.url, ["--speed", "30"], err_path, rt)
        try:
            k = wait_line(err_path, "in control")
            time.sleep(2.0)
            t_stop = time.monotonic()
            proc.send_signal(signal.SIGSTOP)
            time.sleep(0.3)
            proc.send_signal(signal.SIGCONT)
            t_cont = time.monotonic()
            k = wait_line(err_path, r"-> FAULT:", after=k)
            res["fault"] = lines_of(err_path)[k].split("-> FAULT: ", 1)[1]
            time.sleep(1.0)
            res["held"] = not any("-> RUNNING" in ln or "-> INIT" in ln for ln in lines_of(err_path)[k + 1:])
            t_reset = time.monotonic()
            proc.send_signal(signal.SIGUSR1)
            wait_line(err_path, "in control", after=k)
            res["reset_to_control"] = time.monotonic() - t_reset
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
    finally:
        spy.close()
        _, sim_err = sim.stop(timeout=20)
        if burner is not None:
            burner.kill()
            burner.wait()
    trip = next((ln for ln in sim_err.splitlines() if "MotorDriver: ENABLED -> FAULT" in ln), "")
    # native | an ODrive axis' watchdog | CiA 402's heartbeat consumer
    m = re.search(r"(no valid DriveCmd|no frame|heartbeat of node \d+ missing) for ([0-9.]+) ms", trip)
    res["sim_stop"] = float(m.group(2)) * 1e-3 if m else None
    res["sim_stop_after"] = ("" if m is None else "the last DriveCmd" if m.group(1) == "no valid DriveCmd"
                             else "the last command (ODrive: its watchdog)" if m.group(1) == "no frame"
                             else "the controller's last heartbeat (CiA 402: its heartbeat consumer)")
    # on the wall: the frames' bus timestamps (stamped in the simulator's process as they crossed the channel)
    before = [(t, ts) for t, ts in spy.cmds if t < t_cont]
    if before and before[-1][0] >= t_stop - 0.05:
        last = before[-1][1]
        torque = [tau for _, ts, _, tau in spy.motor if last - 0.05 <= ts <= last]
        ref = max((abs(x) for x in torque), default=0.0)
        after = [(ts, st, tau) for _, ts, st, tau in spy.motor if ts > last]
        fault_at = next((ts for ts, st, _ in after if st == "FAULT"), None)
        zero_at = next((ts for ts, st, tau in after if st == "FAULT" and abs(tau) <= max(0.01 * ref, 2e-3)), None)
        res["wall_fault"] = fault_at - last if fault_at is not None else None
        res["wall_zero"] = zero_at - last if zero_at is not None else None
    return res


# --- the README's examples -------------------------------------------------------------------------------

def readme_examples() -> list[tuple[list[str], str, str]]:
    """(the `mkdir -p` folders before it, the firmware-sim line, the hil run command) of each cross-process
    example in README.md."""
    with open(os.path.join(ROOT, "README.md")) as fh:
        text = fh.read().replace("\\\n", " ")
    lines = [ln.strip() for ln in text.splitlines()]
    out = []
    for k, ln in enumerate(lines):
        if ln.startswith(".venv/bin/firmware-sim") and ln.endswith("&"):
            run = next((x for x in lines[k + 1:k + 3] if x.startswith(".venv/bin/hil run")), None)
            dirs = lines[k - 1].split()[2:] if k > 0 and lines[k - 1].startswith("mkdir -p ") else []
            if run is not None and not run.endswith("&"):  # a run in the foreground (not the operator tools')
                out.append((dirs, ln[:-1].strip(), re.sub(r"\s+", " ", run)))
    return out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def localize(cmd: str, port_from: str, port: int, tmp: str) -> list[str]:
    """The README's command for this run: this interpreter for .venv/bin/, a free port, the telemetry's relative
    path under ``tmp`` (as from a fresh checkout: its folder exists only if the example makes it)."""
    words = shlex.split(cmd.replace(port_from, str(port)))
    exe = {".venv/bin/firmware-sim": [sys.executable, "-m", "firmware_sim.cli"], ".venv/bin/hil": HIL[:]}
    words = exe[words[0]] + words[1:]
    if "--telemetry" in words:
        k = words.index("--telemetry") + 1
        words[k] = os.path.join(tmp, words[k])
    return words


def run_examples(n: int) -> int:
    examples = readme_examples()
    if not examples:
        print("no cross-process example found in README.md")
        return 1
    bad = 0
    for dirs, sim_line, run_line in examples:
        port_from = re.search(r"--serve-remote (\d+)", sim_line).group(1)
        clean = 0
        problems: list[str] = []
        for _ in range(n):
            with tempfile.TemporaryDirectory() as tmp:
                for d in dirs:  # mkdir -p
                    os.makedirs(os.path.join(tmp, d), exist_ok=True)
                port = free_port()
                sim = subprocess.Popen(localize(sim_line, port_from, port, tmp), stdout=subprocess.PIPE,
                                       stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT)
                try:
                    for line in sim.stdout:  # up when it says so
                        if line.startswith("firmware-sim: ready"):
                            break
                    proc = subprocess.run(localize(run_line, port_from, port, tmp), capture_output=True, text=True,
                                          env=ENV, cwd=ROOT, timeout=120)
                finally:
                    sim.send_signal(signal.SIGTERM)  # kill %1
                    _, sim_err = sim.communicate(timeout=30)
                drv = [ln for ln in sim_err.splitlines() if "-> FAULT" in ln]
                summary = next((ln for ln in proc.stdout.splitlines() if " cycles (" in ln), "")
                ok = proc.returncode == 0 and "in control" in proc.stderr and " fault " not in summary and not drv
                clean += ok
                if not ok:
                    why = [ln for ln in proc.stderr.splitlines() if "-> FAULT" in ln] + drv
                    problems.append(f"exit {proc.returncode}: " + ("; ".join(why) or proc.stderr[-300:]))
        bad += clean < n
        print(f"{clean}/{n} clean: {run_line}")
        for p in problems:
            print(f"    {p}")
    return 1 if bad else 0


# --- report ------------------------------------------------------------------------------------------------

def report(r: dict, silent: dict, frozen: dict) -> None:
    med, p99, mx = r["late"]
    print(f"\n== {r['run']}: {r['seconds']:g} s, {r['cycles']} cycles ({r['running_cycles']} RUNNING), "
          f"hil run exit {r['exit']}")
    print(f"  false trips: {r['false_trips']} (a controller limit tripped, the drive's own timeout did not); "
          f"losses: {r['losses']} (the controller silent beyond the drive's {ms(r['drive_timeout'])}: both "
          f"stopped); feedback paused by the simulator: {r['sim_paused']} (each trip reset 0.5 s later by SIGUSR1, "
          "the soak goes on)" + "".join(f"\n    {t}" for t in r["trips"]))
    print(f"  lateness median {med * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, max {mx * 1e3:.1f} ms; "
          f"late wake-ups {r['late_wakeups']}, overruns {r['overruns']}")
    bridged = "n/a (no `bridged` column yet)" if r["bridged_cycles"] is None else str(r["bridged_cycles"])
    print(f"  cycles with a feedback frame missing: {r['missing_frame_cycles']}; bridged cycles: {bridged}")
    print(f"  simulator: {r['sim_late_wakeups']} late wake-ups, {r['sim_overruns']} periods caught up")
    for line in r["realtime_refused"]:
        print(f"  {line}")
    if not silent and not frozen:
        print("  stop times: not measured (--no-stops)")
        return
    if silent.get("stop") is not None:
        print(f"  all feedback silent: {silent['fault']}, torque 0 {ms(silent['stop'])} after the last MotorFb "
              f"(limit {ms(silent['limit'])}: stale_timeout + 1 cycle)")
    else:
        print("  all feedback silent: no fault latched (!)")
    sim_stop = frozen.get("sim_stop")
    print("  hil run SIGSTOP 0.3 s: motor driver CMD_TIMEOUT "
          + (f"{ms(sim_stop)} after {frozen.get('sim_stop_after')} in its own time" if sim_stop is not None
             else "not seen (!)")
          + (f", on the wall {ms(frozen['wall_fault'])} (torque 0 at {ms(frozen['wall_zero'])})"
             if frozen.get("wall_fault") is not None and frozen.get("wall_zero") is not None else "")
          + f" (limit {ms(frozen['limit'])})")
    print(f"    after SIGCONT: {frozen.get('fault', 'no fault (!)')}; held 1 s: {frozen.get('held')}; "
          f"SIGUSR1 -> in control again after {frozen.get('reset_to_control', float('nan')):.2f} s")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="soak length (default 10)")
    ap.add_argument("--quick", action="store_true", help="30 s soaks")
    ap.add_argument("--load", action="store_true", help="with one extra CPU-bound process running")
    ap.add_argument("--rt", action="store_true", help="hil run --priority 80 --lock-memory")
    ap.add_argument("--sim-normal", action="store_true", help="the simulator at normal scheduling (default: FIFO 70 "
                                                              "where permitted: it plays the drives)")
    ap.add_argument("--matrix", action="store_true", help="all four: normal, load, rt, rt + load")
    ap.add_argument("--no-stops", action="store_true", help="skip the stop-time trials")
    ap.add_argument("--examples", type=int, metavar="N", help="run the README's cross-process examples N times each")
    ap.add_argument("--config", default=os.path.join(ROOT, "configs", "paper-viscous.yaml"))
    ap.add_argument("--out", help="folder for the telemetry and logs (default: a temp folder)")
    args = ap.parse_args()
    print(machine_caveat())
    if args.examples:
        return run_examples(args.examples)
    args.seconds = 30.0 if args.quick else args.minutes * 60.0
    out = args.out or tempfile.mkdtemp(prefix="bench-soak-")
    os.makedirs(out, exist_ok=True)
    scn = os.path.join(out, "soak.yaml")
    with open(scn, "w") as fh:
        yaml.safe_dump(dict(SCENARIO, duration=args.seconds + 60.0), fh)
    runs = [(False, False), (True, False), (False, True), (True, True)] if args.matrix else [(args.load, args.rt)]
    permitted = fifo_permitted()
    SIM_RT[0] = permitted and not args.sim_normal
    print(f"simulator: {'SCHED_FIFO %d' % SIM_FIFO if SIM_RT[0] else 'normal scheduling'}")
    results = []
    for load, rt in runs:
        if rt and not permitted:
            print(f"\n== rt{'+load' if load else ''}: SCHED_FIFO not permitted here (needs CAP_SYS_NICE): skipped")
            continue
        r = soak(args, args.config, scn, out, load, rt)
        silent = frozen = {}
        if not args.no_stops:
            silent = silent_feedback(args.config, out, load, rt, r["run"])
            frozen = frozen_controller(args.config, out, load, rt, r["run"])
        report(r, silent, frozen)
        results.append({"soak": r, "silent_feedback": silent, "frozen_controller": frozen})
    with open(os.path.join(out, "results.json"), "w") as fh:
        json.dump(results, fh, indent=1, default=str)
    print(f"\ntelemetry, logs and results.json in {out}")
    return 0 if all(x["soak"]["false_trips"] == 0 and x["soak"]["losses"] == 0 and x["soak"]["sim_paused"] == 0
                    for x in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
