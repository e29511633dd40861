"""CAN recording: python-can formats by suffix; a recorded log replays and decodes (ours and cantools')."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from conftest import ROOT
from hil.protocol import messages as M
from hil.protocol.codec import get_codec
from hil.protocol.errors import ProtocolError
from hil.protocol.recording import CanRecorder, decode_log, read_log

DBC = os.path.join(ROOT, "dbc", "drive.dbc")


def session():
    """A short exchange: the controller's commands and the drivers' feedback, 20 cycles."""
    codec = get_codec()
    ctrl, drivers = codec.sender("Controller"), codec.sender("TimeMaster", "MotorDriver", "Encoder", "ClutchDriver")
    out = []
    for k in range(20):
        out.append((drivers.encode(M.Sync(k)), False))
        out.append((drivers.encode(M.MotorFb(M.DriverState.ENABLED, 10.0 + k, 0.25 * k, M.MotorFault.NONE)), False))
        out.append((drivers.encode(M.EncoderFb(M.EncoderStatus.OK, 5.0 - k, 7.5)), False))
        out.append((ctrl.encode(M.DriveCmd(M.MotorMode.TORQUE, M.ClutchMode.CURRENT, 0.1 * k, 0.5)), True))
        if k % 10 == 0:
            out.append((drivers.encode(M.ClutchFb(M.DriverState.ENABLED, 0.5, M.ClutchFault.NONE)), False))
    return out


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_recorded_log_replays_and_decodes_to_the_same_payloads(tmp_path, suffix):
    """Fact: frames recorded to .blf/.asc/.log read back with can.LogReader and decode with the project's
    decoder (CRC, counters, ranges all good) to the payloads that were sent, in order, Rx/Tx preserved."""
    frames = session()
    codec = get_codec()
    sent = [codec.decode(m) for m, _ in frames]
    path = tmp_path / f"run{suffix}"
    with CanRecorder(path) as rec:
        for i, (msg, tx) in enumerate(frames):
            msg.timestamp = 1000.0 + i * 1e-4
            rec.write(msg, tx=tx)
    assert rec.closed and rec.count == len(frames)
    decoded = list(decode_log(path))
    assert [d.failure for d in decoded] == [None] * len(frames)
    assert [d.payload for d in decoded] == sent
    assert [d.name for d in decoded] == [codec.spec(m.arbitration_id).name for m, _ in frames]
    if suffix != ".log":  # candump's format has no direction column python-can reads back
        assert [d.tx for d in decoded] == [tx for _, tx in frames]
    # timestamps survive relative to the first frame (BLF and ASC store them relative to a start time)
    assert decoded[-1].timestamp - decoded[0].timestamp == pytest.approx((len(frames) - 1) * 1e-4, abs=1e-5)


def test_recorded_candump_log_decodes_with_cantools(tmp_path):
    """Fact: a .log recording is candump's format: `cantools decode dbc/drive.dbc < run.log` decodes it."""
    path = tmp_path / "run.log"
    with CanRecorder(path) as rec:
        for msg, tx in session()[:8]:
            rec.write(msg, tx=tx)
    with open(path, encoding="ascii") as fh:
        res = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", DBC], stdin=fh,
                             capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.strip().splitlines()
    assert len(lines) == 8
    assert "MotorFb(" in lines[1] and "w_m: 10.0 rad/s" in lines[1] and "motor_state: ENABLED" in lines[1]
    assert "DriveCmd(" in lines[3] and "clutch_mode: CURRENT" in lines[3]


def test_corrupted_frame_in_a_log_is_reported_not_passed(tmp_path):
    """Fact: decode_log refuses a recorded frame with a bad CRC and names the kind."""
    path = tmp_path / "bad.asc"
    frames = session()[:4]
    frames[1][0].data[4] ^= 0xFF
    with CanRecorder(path) as rec:
        for msg, tx in frames:
            rec.write(msg, tx=tx)
    decoded = list(decode_log(path))
    assert decoded[1].payload is None and decoded[1].failure.kind == "crc" and decoded[1].name == "MotorFb"
    assert all(d.payload is not None for i, d in enumerate(decoded) if i != 1)


def test_unknown_suffix_is_a_protocol_error(tmp_path):
    """Fact: a log suffix python-can does not know is one error line naming the file."""
    with pytest.raises(ProtocolError, match="run.xyz"):
        CanRecorder(tmp_path / "run.xyz")
    with pytest.raises(ProtocolError, match="no such log file"):
        list(read_log(tmp_path / "missing.blf"))


CHILD = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {root!r})
    from hil.protocol.codec import get_codec
    from hil.protocol.messages import MotorFb
    from hil.protocol.recording import CanRecorder, exit_on_signals
    tx = get_codec().sender("MotorDriver")
    with exit_on_signals(), CanRecorder({path!r}) as rec:
        for k in range(3000):
            rec(tx.encode(MotorFb(w_m=k * 0.1)))
        print("ready", flush=True)
        time.sleep(30)
""")


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, -signal.SIGINT)])
def test_recording_is_flushed_on_sigterm_and_sigint(tmp_path, signum, code):
    """Fact: a recorder inside exit_on_signals loses nothing when the process gets SIGTERM or SIGINT:
    all 3000 frames are in the BLF file (whose last container is only written on close)."""
    path = str(tmp_path / "sig.blf")
    proc = subprocess.Popen([sys.executable, "-c", CHILD.format(root=ROOT, path=path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(signum)
        proc.wait(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == code
    assert sum(1 for _ in read_log(path)) == 3000
