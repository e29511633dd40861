"""The service on the wall clock and as a process: lost time, SIGTERM with complete telemetry, a bad config,
sd_notify. Short runs (well under a second of service time each)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import can
from conftest import ROOT, edited
from rigs import ENV, channel, config, notify_listener, wall_run

from hil.analysis.telemetry import CONTRACT_COLUMNS, read_csv
from hil.service.reference import ConstantReference
from hil.service.service import Service, StopFlag
from hil.service.state import State
from hil.service.telemetry import MemoryTelemetry

def test_wall_clock_lost_time_ends_in_the_safe_state():
    """Fact: on the wall clock a cycle waking later than watchdog.lost_time (here one 1.2 s stall inside the
    strategy) latches INTERNAL: the torque command is zero from the next cycle on (no ramp: the time is lost),
    the clutch released, SAFE_STOP; the virtual hardware runs in real time in a thread. The limits nest as
    docs/safety.md says, each above the 400 ms a CI VM stalls this whole process by itself (the fact here is
    the one stall put in): staleness and lost time 0.6 s inside the drives' command timeout 0.7 s, so no
    drive trips on a stall before the service's lost-time check could (it did with the drives' old 20 ms);
    during the 1.2 s the drive's timeout rightly trips, and the service's lost-time check, first in the cycle
    after the stall, names the cause."""
    from firmware_sim.hardware import VirtualHardware
    from firmware_sim.runtime import StopFlag as HwStop, run_realtime
    from firmware_sim.transport import open_bus

    cfg = config({"watchdog.lost_time": 0.6, "watchdog.stale_timeout": 0.6},
                 drivers={"motor.watchdog_timeout": 0.7, "clutch.watchdog_timeout": 0.7})
    ch = channel("wall")
    hw_bus = open_bus(cfg.can, interface="virtual", channel=ch, fast_virtual=True)
    svc_bus = can.Bus(interface="virtual", channel=ch)
    hw = VirtualHardware(cfg, hw_bus, None, lockstep=False)
    hw_stop = HwStop()
    th = threading.Thread(target=run_realtime, args=(hw,), kwargs={"stop": hw_stop, "keep_lateness": False},
                          daemon=True)
    tel = MemoryTelemetry()
    svc = Service(cfg, svc_bus, ConstantReference(20.0), clock="wall", telemetry=tel)
    update = svc.strategy.update
    calls = [0]

    def slow_once(fb, ref, t):
        calls[0] += 1
        if calls[0] == 150:
            time.sleep(1.2)
        return update(fb, ref, t)

    svc.strategy.update = slow_once
    stop = StopFlag()
    th.start()
    try:
        timer = threading.Timer(2.0, stop.set, args=("test over",))
        timer.start()
        summary = svc.run(stop)
        timer.cancel()
    finally:
        hw_stop.set()
        th.join(2.0)
        hw_bus.shutdown()
        svc_bus.shutdown()
    assert summary.fault == "INTERNAL" and summary.state == "SAFE_STOP"
    assert calls[0] >= 150
    d = tel.columns_dict()
    k = next(i for i, s in enumerate(d["state"]) if s >= float(State.FAULT))
    assert d["late"][k] > 0.6
    assert all(v == 0.0 for v in d["tau_out"][k:])
    assert d["tau_out"][k - 1] != 0.0
    assert d["overruns"][k] >= 100
    assert "lost time" in [r for a, b, r in summary.transitions if b == "FAULT"][0]


def test_sigterm_clean_exit_with_complete_telemetry(tmp_path, tmp_yaml):
    """Fact: `hil run` against firmware-sim in another process (python-can-remote on 127.0.0.1), SIGTERM while
    running -> the torque ramps to zero, exit status 0, and the telemetry CSV holds one complete row for every
    cycle the service reports (contract columns first, last row torque 0, not RUNNING)."""
    # a shared VM stalls both processes together now and then (222 ms seen in CI): then feedback is truly missing
    # for that long and every watchdog would rightly trip. This test is about the exit path, so each watchdog
    # (the service's and the drivers', and the enable handshake's: a stall inside it trips DRIVER_FAULT) is set
    # far above any stall
    cfg_file = tmp_yaml(edited(service={"watchdog": {"stale_timeout": 9.0, "lost_time": 9.0, "enable_timeout": 9.0}},
                               drivers={"motor.watchdog_timeout": 10.0, "clutch.watchdog_timeout": 10.0}))
    csv_path = str(tmp_path / "run.csv")
    with wall_run(cfg_file, "--telemetry", csv_path, sim_args=("-q",), timeout=20) as run:
        time.sleep(0.4)
        out, err = run.stop(signal.SIGTERM, timeout=20)
    proc = run.proc
    assert proc.returncode == 0, err
    summary = [ln for ln in out.splitlines() if ln.startswith("wall:")][0]
    cycles = int(summary.split()[1])
    assert "ended: SIGTERM" in summary
    # the rate watch's count in the summary (issue 21): a run of about a second or more has a complete window
    assert any(ln.startswith("rate: ") for ln in out.splitlines()), out
    with open(csv_path) as fh:
        rows = fh.read().splitlines()
    header = rows[0].split(",")
    assert header[:len(CONTRACT_COLUMNS)] == list(CONTRACT_COLUMNS)
    assert len(rows) - 1 == cycles
    assert all(len(r.split(",")) == len(header) for r in rows[1:])
    tel = read_csv(csv_path)
    assert tel["tau_out"][-1] == 0.0 and tel["state"][-1] != float(State.RUNNING)
    assert (tel["state"] == float(State.RUNNING)).sum() >= 10  # 0.4 s of wall time, less after a VM stall
    assert "state RUNNING -> READY: SIGTERM" in err


def test_bad_config_exits_nonzero_with_one_clear_line(tmp_yaml):
    """Fact: `hil run` with a config breaking one rule exits 2 with exactly one stderr line naming key,
    value and rule, no traceback."""
    bad = tmp_yaml(edited(service={"rate_hz": -5}))
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", bad, "--speed", "10"],
                          capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("hil run: ") and "service.rate_hz = -5: must be > 0" in lines[0]
    assert "Traceback" not in proc.stderr


def test_config_that_does_not_fit_the_dbc_is_refused(tmp_yaml):
    """Fact: a config whose motor does not fit the DBC's ranges (torque_max 40 N m > 32.767) is refused with
    one line per problem and exit 2 before any bus is opened."""
    bad = tmp_yaml(edited(motor={"torque_max": 40.0}))
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", bad, "--speed", "10"],
                          capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=60)
    assert proc.returncode == 2
    assert all(ln.startswith("hil run: ") for ln in proc.stderr.strip().splitlines())
    assert "torque_max" in proc.stderr and "Traceback" not in proc.stderr


def test_sd_notify_ready_watchdog_and_stopping(tmp_path, tmp_yaml):
    """Fact: under a (fake) systemd socket `hil run` sends READY=1 once the bus is up and the config valid,
    WATCHDOG=1 from the loop at half of WatchdogSec, and STOPPING=1 at exit."""
    addr = str(tmp_path / "notify")
    env = {**ENV, "NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "100000"}
    stop_listening = notify_listener(addr)
    try:
        # a loaded VM may stall the loop (400 ms in CI): lost time above that, inside the drives' timeout
        cfg_file = tmp_yaml(edited(service={"watchdog": {"lost_time": 0.5}},
                                   drivers={"motor.watchdog_timeout": 0.6, "clutch.watchdog_timeout": 0.6}))
        proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", cfg_file,
                               "--speed", "0", "--duration", "1.0", "--channel", channel("notify")],
                              capture_output=True, text=True, env=env, cwd=ROOT, timeout=60)
        assert proc.returncode == 0, proc.stderr
        time.sleep(0.3)
    finally:
        got = stop_listening()
    kinds = [g.split("\n")[0].split("=")[0] for g in got]
    assert kinds[0] == "READY"
    assert kinds.count("WATCHDOG") >= 4  # 1 s of loop, a ping every 50 ms: 20, or fewer after a VM stall
    assert kinds[-1] == "STOPPING"


def test_the_soak_report_without_the_stop_trials_says_they_were_not_measured(capsys):
    """Fact: benchmarks/bench_soak.py --no-stops reports the soak's own figures and that the stop times were not
    measured (it raised KeyError 'limit' on the stop trials' absent results)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_soak", os.path.join(ROOT, "benchmarks", "bench_soak.py"))
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    r = {"run": "normal", "seconds": 30.0, "exit": 0, "cycles": 30000, "running_cycles": 29000, "false_trips": 0,
         "losses": 0, "drive_timeout": 0.1, "sim_paused": 0, "trips": [], "late": (2e-4, 1.8e-3, 0.05),
         "late_wakeups": 3, "overruns": 7, "missing_frame_cycles": 2, "bridged_cycles": 2, "sim_late_wakeups": 1,
         "sim_overruns": 4, "realtime_refused": []}
    bench.report(r, {}, {})
    out = capsys.readouterr().out
    assert "false trips: 0" in out and "late wake-ups 3, overruns 7" in out
    assert "stop times: not measured (--no-stops)" in out and "all feedback silent" not in out


def test_a_wall_clock_loop_that_skips_cycles_warns_once_per_interval_flags_ctrldiag_and_counts_it():
    """Fact (issue 21 item 3): a wall-clock loop whose wake-ups come a period or more late skips those periods
    (no fault under lost_time) and its control is degraded. Over each service.rate_warning.window (here 0.1 s)
    the fraction of periods skipped is measured; above skipped_fraction (5 %) the window is degraded: CtrlDiag
    carries rate_degraded = 1 (hil monitor shows it, text and JSON), one warning line goes out at most once per
    log_every (here 0.5 s of the service's time), and the summary counts the windows. The clock is the
    service's own WallClock on a fake time source: 0.5 s on time, 1 s with a 2.5-period stall every 10th
    cycle (the clock skips the 2 periods it lost: 2 of every 10, 20 %), 0.5 s on time again."""
    import logging

    from hil.clock import WallClock
    from hil.console.tui import render
    from hil.console.view import BusView
    from hil.protocol import messages as M
    from hil.protocol.codec import get_codec

    cfg = config({"rate_warning.window": 0.1, "rate_warning.log_every": 0.5})
    ch = channel("rate")
    bus, spy = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    svc = Service(cfg, bus, ConstantReference(0.0), clock="wall", telemetry=MemoryTelemetry())
    period_ns = 1_000_000
    now = [0]

    def sleep(s: float) -> None:  # returns at the deadline it was asked for
        now[0] += int(round(s * 1e9))

    clock = WallClock(svc.period, now=lambda: now[0], sleep=sleep)
    warned: list[int] = []

    class Lines(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            if "control rate degraded" in record.getMessage():
                warned.append(svc.cycle_no)

    handler = Lines(logging.WARNING)
    logging.getLogger("hil.service").addHandler(handler)
    rx, codec = get_codec().receiver(), get_codec()
    view = BusView(codec, cfg)
    phases: list[list[int]] = []  # CtrlDiag.rate_degraded per phase
    try:
        svc.start()
        clock.start()
        for end, stall in ((500, False), (1500, True), (2000, False)):
            flags = []
            while clock.cycle < end:
                if stall and clock.cycle % 10 == 0:
                    now[0] += int(2.5 * period_ns)  # this wake-up 2.5 periods late: 2 periods skipped
                svc.cycle(clock.wait())
                while (msg := spy.recv(0)) is not None:
                    view.take(msg)
                    p = rx.check(msg)
                    if isinstance(p, M.CtrlDiag):
                        flags.append(p.rate_degraded)
            phases.append(flags)
            if stall:
                snap = view.snapshot()
                assert snap["controller"]["rate_degraded"] is True
                assert any("rate DEGRADED" in line for line in render(snap))
        summary = svc.close("test end")
    finally:
        logging.getLogger("hil.service").removeHandler(handler)
        bus.shutdown()
        spy.shutdown()
    assert summary.fault == "NONE", summary  # no lost-time fault: 2.5 ms < lost_time (INIT: no drives here)
    on_time, stalled, after = phases
    assert set(on_time) == {0}
    assert stalled[-10:] == [1] * 10  # CtrlDiag every 20 ms: the flag from the first degraded window on
    assert after[-5:] == [0] * 5  # cleared by the first window on time again
    snap = view.snapshot()
    assert snap["controller"]["rate_degraded"] is False and any("rate ok" in line for line in render(snap))
    # one line at the first degraded window, then at most one per log_every (500 periods)
    assert 2 <= len(warned) <= 3 and all(b - a >= 500 for a, b in zip(warned, warned[1:])), warned
    assert 500 <= warned[0] <= 620
    # 20 windows of 0.1 s (a window closes at the first tick at or past its end), 9-10 of them in the stalls
    assert summary.rate_windows >= 18 and 9 <= summary.degraded_windows <= 11, summary.rate
    assert "degraded (over 5 % of the periods skipped) in" in summary.rate and "worst window 20.0 %" in summary.rate
