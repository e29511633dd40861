"""CAN logs of the bench and the service: every python-can format reads back with monotone times that span
the run (bench: the recording's epoch + simulated time; service: the wall clock), the frame count right."""

from __future__ import annotations

import subprocess
import sys

import can
import numpy as np
import pytest

from conftest import ROOT, config_path, edited, scenario_path
from hil.config import parse_config
from hil.protocol.errors import ProtocolError
from hil.protocol.recording import CanRecorder, mdf_available
from hil.scenario import Variant, load_scenario

DURATION = 0.25  # s simulated: load-step cut to 0.1 of its duration
PERIOD = 1e-3  # s: service.rate_hz of paper-viscous
FORMATS = [".blf", ".asc", ".log", ".csv", ".trc",
           pytest.param(".mf4", marks=pytest.mark.skipif(
               not mdf_available(), reason="asammdf not installed: .mf4 is the optional extra mdf (pip install '.[mdf]'); "
                                           "test_mf4_without_asammdf_is_one_line covers its absence"))]


@pytest.fixture(scope="module")
def cfg():
    return parse_config(edited(control={"predictive.compile": "off"}), "paper-viscous")


@pytest.mark.parametrize("suffix", FORMATS)
def test_bench_can_log_reads_back_monotone_over_the_simulated_run(cfg, tmp_path, suffix):
    """Fact: a lockstep bench run records every frame the virtual hardware sent and received at the
    recording's epoch + the frame's simulated time: can.LogReader gives that many frames, times
    non-decreasing, one distinct time per control period (not a handful), spanning the simulated run
    (before: simulated t = 0 was taken as "no timestamp" and became the wall clock, BLF/.log read back
    with 7-8 distinct times, CSV/TRC/MF4 jumped back by about 1.8e9 s)."""
    from hil.bench.runner import run

    scn = load_scenario(scenario_path("load-step"))
    log = tmp_path / f"bus{suffix}"
    r = run(cfg, scn, Variant("b", "baseline"), backend="can", duration_scale=DURATION / scn.duration,
            can_options={"can_log": str(log)})
    info = r.info
    frames = list(can.LogReader(str(log)))
    ts = np.array([m.timestamp for m in frames])
    assert len(frames) == info["can_log_frames"] == info["frames_sent_hw"] + info["frames_received_hw"]
    assert len(frames) > 3 * DURATION / PERIOD  # Sync, feedback and DriveCmd every period
    assert (np.diff(ts) >= 0).all()
    periods = int(round(DURATION / PERIOD))
    assert ts[-1] - ts[0] == pytest.approx(DURATION, abs=1.5 * PERIOD)
    assert len(np.unique(np.round(ts - ts[0], 6))) >= periods
    # the simulated time is timestamp - epoch (python-can's ASC reader gives times from the first frame)
    epoch = 0.0 if suffix == ".asc" else info["can_log_epoch"]
    assert ts[0] - epoch == pytest.approx(0.0, abs=1e-6)
    assert info["can_log_epoch"] > 1.5e9  # a real date for the tools (BLF keeps none before 1990)
    if suffix != ".csv":  # python-can's CSV has no direction column
        assert sum(1 for m in frames if m.is_rx) == info["frames_received_hw"]  # the commands, seen by the drivers


def test_wall_clock_recorder_keeps_times_and_never_goes_back(tmp_path):
    """Fact: the service's recorder (wall clock) keeps each frame's own timestamp, stamps a frame without
    one (0) with the time it is recorded, and records a frame stamped before the last one (a receive time
    older than a send stamped since) at the last one's time; the caller's message is not changed."""
    import time

    path = tmp_path / "run.csv"
    t0 = time.time()
    stamps = [t0, t0 + 0.001, t0 + 0.0005, 0.0, t0 + 0.002]  # a late-read frame, a frame without a time
    msgs = [can.Message(timestamp=t, arbitration_id=0x100 + k, data=bytes(8), is_extended_id=False)
            for k, t in enumerate(stamps)]
    with CanRecorder(path) as rec:
        for m in msgs:
            rec.write(m, tx=True)
    got = [m.timestamp for m in can.LogReader(str(path))]
    assert [m.timestamp for m in msgs] == stamps  # not modified
    assert got[:3] == [t0, t0 + 0.001, t0 + 0.001]
    assert t0 + 0.001 <= got[3] <= time.time() and got[4] == max(got[3], t0 + 0.002)
    with pytest.raises(ProtocolError, match="write_at"):
        rec.write_at(0.0, msgs[0])


def test_mf4_without_asammdf_is_one_line(tmp_path):
    """Fact: `hil bench --can-log x.mf4` where asammdf is absent ends before any run with exit 2 and one line
    naming the optional extra (before: a traceback from python-can's MF4 writer)."""
    code = ("import sys; sys.modules['asammdf'] = None\n"  # asammdf absent, whether or not it is installed
            "from hil.cli import main\n"
            f"sys.exit(main(['bench', '--config', {config_path('paper-viscous')!r}, '--scenario', "
            f"{scenario_path('step')!r}, '--out', {str(tmp_path)!r}, '--can-log', 'bus.mf4']))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        f"hil bench: {tmp_path / 'bus.mf4'}: .mf4 logs need asammdf, not installed here: install the mdf extra: "
        "pip install '.[mdf]' in the project folder"]
    assert not (tmp_path / "bus.mf4").exists() and not (tmp_path / "telemetry.csv").exists()


def test_blf_log_takes_a_channel_name_whose_digits_do_not_fit_its_16_bit_field(tmp_path):
    """Fact: BLF stores a frame's channel as an unsigned 16-bit number taken from the name's trailing digits; a
    frame from a channel named like "svc-ab123456" (digits 123456) is still recorded (on the log's own channel)
    and read back, and "can3" keeps its number: python-can's writer raised struct.error for the first, which the
    service took for a failed receive (a lockstep rig stayed in INIT)."""
    path = tmp_path / "bus.blf"
    rec = CanRecorder(path)
    rec.write(can.Message(timestamp=1.0, arbitration_id=0x100, data=b"\x01", channel="svc-ab123456", is_rx=True))
    rec.write(can.Message(timestamp=1.1, arbitration_id=0x101, data=b"\x02", channel="can3", is_rx=True))
    rec.close()
    got = list(can.LogReader(str(path)))
    assert [m.arbitration_id for m in got] == [0x100, 0x101]
    assert got[1].channel == 3 and got[0].channel != 123456

