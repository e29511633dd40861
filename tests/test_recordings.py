"""Nothing recorded is lost on a restart (issue 10 item 8): a recording never overwrites an earlier one (the
next free part, or --overwrite), a daemon's recordings are cut into parts by size or time, and a second
SIGTERM during a shutdown never skips the flush (issue 13 item 5)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import can
import pytest
from conftest import ROOT, config_path

from hil.bench.firmware_process import start_firmware_sim
from hil.protocol import messages as M
from hil.protocol.codec import get_codec
from hil.protocol.recording import CanRecorder, Rotation, fresh_path, numbered, read_log
from hil.service.telemetry import CsvTelemetry


def test_a_new_recording_takes_the_next_free_part_never_an_earlier_file(tmp_path):
    """Fact: run.csv free -> run.csv; taken -> run.1.csv; with run.4.csv present (parts 1-3 pruned) ->
    run.5.csv, so part numbers stay in the order of recording; --overwrite -> run.csv itself."""
    p = tmp_path / "run.csv"
    assert fresh_path(p) == p
    p.write_text("first run\n")
    assert fresh_path(p) == tmp_path / "run.1.csv"
    numbered(p, 4).write_text("a later part\n")
    assert fresh_path(p) == tmp_path / "run.5.csv"
    assert fresh_path(p, overwrite=True) == p
    assert numbered(tmp_path / "noext", 2) == tmp_path / "noext.2"


def test_a_can_log_rotates_by_size_into_complete_readable_parts(tmp_path):
    """Fact: with rotation every 20 kB a CAN log of 6000 frames is cut into parts run.blf, run.1.blf, ...;
    each part is a complete BLF file (read back by python-can) and together they hold every frame in order."""
    tx = get_codec().sender("MotorDriver")
    rec = CanRecorder(tmp_path / "run.blf", rotation=Rotation(max_bytes=20_000))
    for k in range(6000):
        msg = tx.encode(M.MotorFb(w_m=(k % 500) * 0.1))
        msg.timestamp = 1.7e9 + k * 1e-3
        rec.write(msg)
    rec.close()
    assert len(rec.paths) >= 3 and rec.paths[1] == tmp_path / "run.1.blf"
    frames = [m for part in rec.paths for m in read_log(part)]
    assert len(frames) == 6000
    assert [round((m.timestamp - 1.7e9) * 1e3) for m in frames] == list(range(6000))


def test_telemetry_rotates_by_size_each_part_with_its_header(tmp_path):
    """Fact: CSV telemetry rotated every 50 kB: every part starts with the column header and the rows of all
    parts are every row written, in order."""
    from hil.analysis.telemetry import CONTRACT_COLUMNS

    tel = CsvTelemetry(str(tmp_path / "run.csv"), flush_rows=10, rotation=Rotation(max_bytes=50_000))
    cols = tuple(CONTRACT_COLUMNS)
    tel.open(cols)
    for k in range(5000):
        tel.row([k * 1e-3] + [float(k)] * (len(cols) - 1))
    tel.close()
    assert len(tel.paths) >= 2
    rows = []
    for part in tel.paths:
        lines = open(part).read().splitlines()
        assert lines[0] == ",".join(cols)
        rows += [float(ln.split(",")[0]) for ln in lines[1:]]
    assert len(rows) == 5000 and rows == sorted(rows)


def _hil_run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", config_path("paper-viscous"),
                           "--speed", "0", "--duration", "0.2", "--clock", "wall", *args],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)


def test_hil_run_started_twice_keeps_the_first_runs_telemetry(tmp_path):
    """Fact: `hil run --telemetry run.csv` started twice (as systemd's Restart=on-failure does) leaves
    run.csv as the first run wrote it and writes run.1.csv, and says so; --overwrite replaces run.csv."""
    path = tmp_path / "run.csv"
    first = _hil_run("--telemetry", str(path))
    assert first.returncode == 0, first.stderr
    before = path.read_text()
    second = _hil_run("--telemetry", str(path))
    assert second.returncode == 0, second.stderr
    assert path.read_text() == before
    assert (tmp_path / "run.1.csv").read_text().startswith(before.splitlines()[0])
    assert "holds an earlier recording: writing" in second.stderr and "run.1.csv" in second.stdout


def test_a_second_sigterm_during_the_shutdown_never_skips_the_can_log_flush(tmp_path):
    """Fact: firmware-sim hit by a burst of SIGTERMs (an impatient operator, systemd and a script at once)
    stops at the first, ignores the others while it flushes its CAN log and closes the bridge, exits 0 with
    its summary, and the BLF log is complete (was: killed by the second, exit -15, no summary)."""
    log_path = tmp_path / "sim.blf"
    sim = start_firmware_sim(config_path("paper-viscous"), "--clock", "realtime", "--serve-remote", "0",
                             "--no-wait", "--can-log", str(log_path), cwd=ROOT)
    try:
        time.sleep(1.0)
        for _ in range(30):
            sim.proc.send_signal(signal.SIGTERM)
            time.sleep(0.003)
        out, err = sim.proc.communicate(timeout=20)
    finally:
        sim.proc.kill()
    assert sim.proc.returncode == 0, err[-600:]
    assert "stopped (SIGTERM)" in err and "frames sent" in err
    logged = list(read_log(log_path))
    stated = int(err.split("CAN log: ")[1].split("(")[1].split(" frames")[0])
    assert len(logged) == stated and stated > 1000
    assert isinstance(logged[-1], can.Message)


@pytest.mark.parametrize("bad, words", [("x.foo", "unknown log format .foo"), (".", "is a directory"),
                                        ("nowhere/x.blf", "does not exist")])
def test_firmware_sim_can_log_path_problems_are_one_line(tmp_path, bad, words):
    """Fact: firmware-sim --can-log with an unknown suffix, a directory, or a missing folder: one line naming
    the path and the rule, exit 2, before any bus is opened (no 'not properly shut down' line)."""
    r = subprocess.run([sys.executable, "-m", "firmware_sim.cli", "--config", config_path("paper-viscous"),
                        "--duration", "0.01", "--can-log", str(tmp_path / bad) if bad != "." else str(tmp_path)],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and words in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_a_burst_of_sigterms_never_skips_hil_runs_flush(tmp_path):
    """Fact: hil run hit by a burst of SIGTERMs stops at the first and keeps its handlers until its CAN log and
    telemetry are flushed and the bus closed: exit 0, and the log holds every frame it says it recorded."""
    log_path = tmp_path / "run.blf"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", "--config", config_path("paper-viscous"),
                             "--speed", "0", "--clock", "wall", "--can-log", str(log_path), "--telemetry",
                             str(tmp_path / "run.csv")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT)
    try:
        for line in proc.stderr:
            if "state INIT" in line:
                break
        time.sleep(0.5)
        for _ in range(30):
            proc.send_signal(signal.SIGTERM)
            time.sleep(0.003)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-600:]
    stated = int(out.split("CAN log: ")[1].split("(")[1].split(" frames")[0])
    assert stated > 100 and len(list(read_log(log_path))) == stated
