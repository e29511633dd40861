"""`firmware-sim` as its own process: a python-can-remote server on 127.0.0.1 shared with its virtual
channel, lockstep with a client in another process (plain python-can + cantools), one log line per
state transition, a clean stop on SIGTERM and SIGINT with the CAN log flushed, one-line errors."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys

import can
import pytest
from conftest import config_path, console_script
from rigs import ScriptedClient, latest

from hil.bench.firmware_process import start_firmware_sim

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _start(*args: str) -> tuple[subprocess.Popen, str]:
    sim = start_firmware_sim(config_path("paper-viscous"), *args, cwd=ROOT)
    return sim.proc, sim.url


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_own_process_lockstep_over_remote_and_clean_stop(tmp_path, sig):
    """Fact: firmware-sim --serve-remote hosts the bus on 127.0.0.1; a client in this process enables the
    drives and commands torque in lockstep (one DriveCmd per Sync); the transitions are logged one line
    each; on SIGTERM/SIGINT it exits 0 with a summary, and its CAN log holds every frame the client got."""
    log_path = tmp_path / "sim.log"
    proc, url = _start("--serve-remote", "0", "--clock", "lockstep", "--can-log", str(log_path))
    bus = can.Bus(interface="remote", channel=url)
    c = ScriptedClient(bus)
    frames = []
    try:
        syncs = 0
        while syncs < 150:
            m = bus.recv(5.0)
            assert m is not None, "the simulator stopped sending"
            got = c.check(m)
            assert got is not None, "bad CRC from the simulator"
            frames.append(got)
            if got[0] != "Sync":
                continue
            assert got[1]["cycle"] == syncs  # lockstep: one Sync per period, none skipped
            if syncs == 0:
                c.request("READY", "READY")
                c.request("ENABLE", "ENABLE")
            c.command(1.5, 0.5)
            syncs += 1
        fb = latest(frames, "MotorFb")
        assert fb["motor_state"] == "ENABLED" and abs(fb["tau_m"] - 1.5) < 2e-3
        assert latest(frames, "ClutchFb")["clutch_state"] == "ENABLED"
    finally:
        bus.shutdown()
        proc.send_signal(sig)
        try:
            out, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            pytest.fail("firmware-sim did not stop on " + sig.name)
    assert proc.returncode == 0, err[-800:]
    assert re.search(r"MotorDriver: DISABLED -> READY \(request READY\)", err)
    assert re.search(r"MotorDriver: READY -> ENABLED \(request ENABLE\)", err)
    assert f"stopped ({sig.name})" in err
    logged = [ln for ln in log_path.read_text().splitlines() if ln.strip()]
    motor_fb = sum(1 for ln in logged if re.search(r"\b180#", ln))
    drive_cmd = sum(1 for ln in logged if re.search(r"\b100#", ln))
    assert motor_fb >= 150 and drive_cmd >= 150  # both directions, nothing lost at the stop


def test_scenario_duration_ends_the_process(tmp_path):
    """Fact: with a scenario the process runs its duration (here 0.2 s of real time) and exits 0 by
    itself; the scenario's faults are applied (the lost w_o signal and its return are logged)."""
    scn = tmp_path / "s.yaml"
    scn.write_text("name: short\nduration: 0.2\nfaults:\n"
                   "  - {kind: lose_encoder, channel: w_o, start: 0.05, end: 0.1}\n")
    res = subprocess.run([sys.executable, "-m", "firmware_sim.cli", "--config", config_path("paper-viscous"),
                          "--scenario", str(scn), "--clock", "realtime", "--interface", "virtual"],
                         cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    assert "Encoder: OK -> FAULT (signal lost: w_o)" in res.stderr
    assert "Encoder: FAULT -> OK" in res.stderr
    assert re.search(r"stopped at t = 0\.200 s", res.stderr)


@pytest.mark.parametrize("content, key", [
    ("drivers: {motor: {watchdog_timeout: -1}}", "drivers.motor.watchdog_timeout = -1: must be > 0"),
    ("drivers: {clutch: {safe_reaction: brake}}",
     "drivers.clutch.safe_reaction = 'brake': must be one of release, hold"),
    ("drivers: {encoderr: {}}", "drivers.encoderr: unknown key"),
])
def test_bad_config_is_one_line_and_exit_2(tmp_path, content, key):
    """Fact: a bad drivers: section ends firmware-sim with exit 2 and one line naming the key, no traceback."""
    base = open(config_path("paper-viscous"), encoding="utf-8").read()
    cfg = tmp_path / "c.yaml"
    cfg.write_text(base + "\n" + content + "\n")
    res = subprocess.run([sys.executable, "-m", "firmware_sim.cli", "--config", str(cfg)], cwd=ROOT,
                         capture_output=True, text=True, timeout=30)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in res.stderr


def test_bad_fault_is_one_line_and_exit_2(tmp_path):
    """Fact: an unknown message in a fault names the key and the allowed values."""
    scn = tmp_path / "s.yaml"
    scn.write_text("duration: 1\nfaults:\n  - {kind: drop, message: MotorFeedback}\n")
    res = subprocess.run([sys.executable, "-m", "firmware_sim.cli", "--config", config_path("paper-viscous"),
                          "--scenario", str(scn)], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0
    assert "faults[0].message = 'MotorFeedback': must be one of MotorFb, EncoderFb" in res.stderr


def test_console_script_is_installed():
    """Fact: the console command `firmware-sim` is installed in the interpreter's scripts folder and answers
    --help (found without the venv on PATH)."""
    res = subprocess.run([console_script("firmware-sim"), "--help"], capture_output=True, text=True, timeout=30)
    assert res.returncode == 0 and "--serve-remote" in res.stdout
