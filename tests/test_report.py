"""`hil report` and the telemetry's units: the bench's own metrics of any recorded run (telemetry CSV or a CAN
log decoded through the DBC), the units sidecar every writer leaves, MDF 4 with units (the mdf extra)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, config_path
from rigs import FakeRig, config

from hil.analysis.metrics import compute_metrics, extended_metrics
from hil.analysis.telemetry import UNITS, read_csv, read_units, units_path, write_csv
from hil.bench.can_backend import TRUE_COLUMNS
from hil.cli import main as hil_main
from hil.console.replay import telemetry_from_log
from hil.protocol.recording import CanRecorder
from hil.service.reference import ConstantReference
from hil.service.telemetry import COLUMNS, CsvTelemetry, MdfTelemetry, mdf_telemetry_available

MDF = pytest.mark.skipif(not mdf_telemetry_available(),
                         reason="asammdf not installed: .mf4 is the optional extra mdf (pip install '.[mdf]'); "
                                "test_mf4_telemetry_without_asammdf_is_one_line covers its absence")


def _run(tmp_path, can_log: bool = False, cycles: int = 600):
    """A FakeRig run at 25 rad/s with a CSV sink (and a CAN log): (csv path, log path or None, rig columns)."""
    cfg = config()
    csv_path = str(tmp_path / "run.csv")
    log_path = str(tmp_path / "bus.blf") if can_log else None
    rec = CanRecorder(log_path) if can_log else None
    r = FakeRig(cfg, ConstantReference(25.0), telemetry=CsvTelemetry(csv_path), can_log=rec)
    try:
        r.to_running()
        for k in range(cycles):
            w = 5.0 + 0.02 * k
            r.step(1, w_m=w, w_f=w + 1.0, i_clutch=0.3)
    finally:
        r.close()
    return csv_path, log_path


def test_every_telemetry_column_has_a_unit_in_a_sidecar_the_csv_readers_never_see(tmp_path):
    """Fact: every column the service, the simulator and the bench write has a unit (SI, "-" for codes,
    "cycles" for ages); the service's CSV gets <csv>.units.json with them in the file's order, and the CSV is
    still one header line and numbers (np.loadtxt skiprows=1 and read_csv read it as before)."""
    from hil.sim import simulate
    from rigs import scenario

    tel = simulate(config(), scenario({"duration": 0.05, "reference": 5.0}), strategy="baseline").telemetry
    for col in (*COLUMNS, *tel, *TRUE_COLUMNS):
        assert UNITS.get(col), col
    csv_path, _ = _run(tmp_path, cycles=50)
    with open(units_path(csv_path), encoding="utf-8") as fh:
        side = json.load(fh)
    header = open(csv_path, encoding="utf-8").readline().strip().split(",")
    assert list(side) == header and side["w_o"] == "rad/s" and side["tau_m"] == "N m" and side["age_motor"] == "cycles"
    assert np.loadtxt(csv_path, delimiter=",", skiprows=1).shape[1] == len(header)
    assert read_units(csv_path) == side
    write_csv(str(tmp_path / "sim.csv"), tel)
    assert read_units(str(tmp_path / "sim.csv"))["W_motor"] == "J"


def test_report_of_a_telemetry_csv_is_the_benchs_own_computation(tmp_path, capsys):
    """Fact: `hil report run.csv --config C --out DIR` writes metrics.json equal to the bench's functions
    (compute_metrics, extended_metrics with the config's torque_max, power_max) on that CSV, report.md with the
    metrics table, the units and the sampled power balance, and the standard plots."""
    csv_path, _ = _run(tmp_path)
    out = tmp_path / "rep"
    assert hil_main(["report", csv_path, "--config", config_path("paper-viscous"), "--out", str(out)]) == 0
    got = json.loads((out / "metrics.json").read_text())
    tel = read_csv(csv_path)
    want = dict(compute_metrics(tel, 7.2))
    want.update(extended_metrics(tel, 7.2, 1500.0))
    assert got["metrics"] == pytest.approx(want, nan_ok=True)
    text = (out / "report.md").read_text()
    assert "| `rms_error` | rad/s |" in text and "`w_o` rad/s" in text and "Power balance (dE/dt" in text
    assert (out / "log-speeds.png").stat().st_size > 1000 and (out / "log-power_balance.png").exists()
    assert "rms_error" in capsys.readouterr().out


def test_report_of_a_can_log_rebuilds_the_services_telemetry(tmp_path):
    """Fact: the service's CAN log (.blf), decoded through the DBC, gives per cycle the same w_m, w_f, w_o,
    tau_m, i_clutch and sent torque as the service's own telemetry of that cycle, w_ref from CtrlDiag (held
    between its 20 ms frames), t = cycle x period from the Sync frames; `hil report bus.blf` writes the
    report and the decoded telemetry.csv with its units."""
    csv_path, log_path = _run(tmp_path, can_log=True)
    cfg = config()
    tel, info = telemetry_from_log(log_path, cfg)
    ref = read_csv(csv_path)
    assert info["bad_frames"] == 0 and info["lockstep_cycles"]
    idx = {int(c): k for k, c in enumerate(ref["cycle"])}
    rows = [(k, idx[int(c)]) for k, c in enumerate(tel["cycle"]) if int(c) in idx]
    assert len(rows) >= 550
    a, b = np.array([k for k, _ in rows]), np.array([j for _, j in rows])
    for col in ("w_m", "w_f", "w_o", "tau_m", "i_clutch"):
        assert np.allclose(tel[col][a], ref[col][b], atol=1e-9), col
    assert np.allclose(tel["tau_out"][a], np.round(ref["tau_out"][b], 3), atol=1e-9)
    assert np.allclose(tel["t"][a], ref["t"][b]) and set(tel["w_ref"][a]) == {25.0}
    out = tmp_path / "rep"
    assert hil_main(["report", log_path, "--config", config_path("paper-viscous"), "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["kind"] == "CAN log" and m["metrics"]["rms_error"] > 0
    assert read_units(str(out / "telemetry.csv"))["T_c"] == "N m"
    assert "refused by their E2E check" in (out / "report.md").read_text()


def test_report_refuses_what_it_cannot_read_in_one_line(tmp_path, capsys):
    """Fact: a missing file, a CSV without the contract's columns and a log of another bus are one line each,
    exit 2."""
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n3,4\n")
    other = tmp_path / "other.log"
    other.write_text("(1.0) vcan0 123#0011223344\n(1.1) vcan0 123#0011223344\n")
    for run, msg in ((str(tmp_path / "none.csv"), "no such file"), (str(bad), "missing telemetry columns"),
                     (str(other), "no cycle with the drives' feedback")):
        assert hil_main(["report", run, "--config", config_path("paper-viscous"), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err


@MDF
def test_mf4_telemetry_has_every_column_with_its_unit(tmp_path):
    """Fact: `--telemetry x.mf4` (MdfTelemetry) streams rows to x.mf4.csv and writes at close an ASAM MDF 4
    file with one channel per column and its unit over t; the CSV is removed once the .mf4 is written, and
    `hil report x.mf4` reads it back with the same metrics as the CSV run."""
    from hil.analysis.telemetry import read_mdf

    path = str(tmp_path / "run.mf4")
    r = FakeRig(config(), ConstantReference(25.0), telemetry=MdfTelemetry(path))
    try:
        r.to_running()
        r.step(300, w_m=8.0, w_f=9.0)
    finally:
        r.close()
    assert os.path.isfile(path) and not os.path.exists(path + ".csv")
    tel, units = read_mdf(path)
    assert list(tel) == list(COLUMNS) and units["w_o"] == "rad/s" and units["P_fw"] == "W" and units["c_cmd"] == "N m s/rad"
    assert len(tel["t"]) == r.svc.telemetry.rows
    out = tmp_path / "rep"
    assert hil_main(["report", path, "--config", config_path("paper-viscous"), "--out", str(out)]) == 0
    got = json.loads((out / "metrics.json").read_text())["metrics"]
    want = dict(compute_metrics(tel, 7.2))
    want.update(extended_metrics(tel, 7.2, 1500.0))
    assert got == pytest.approx(want, nan_ok=True)


def test_mf4_telemetry_without_asammdf_is_one_line(tmp_path):
    """Fact: `hil run --telemetry x.mf4` where asammdf is absent ends with exit 2 and one line naming the
    extra, before the bus is opened; no file is left."""
    code = ("import sys; sys.modules['asammdf'] = None\n"
            "from hil.cli import main\n"
            f"sys.exit(main(['run', '--config', {config_path('paper-viscous')!r}, '--speed', '5', '--telemetry', "
            f"{str(tmp_path / 'x.mf4')!r}, '--cycles', '5']))")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert "x.mf4: .mf4 needs asammdf" in lines[0] and "pip install '.[mdf]'" in lines[0]
    assert not list(tmp_path.iterdir())
