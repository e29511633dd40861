"""`hil dbc`: message listing with cycle times and senders, bus load, config fit, log decoding."""

from __future__ import annotations

import argparse

import pytest

from conftest import config_path, edited
from hil.cli import main
from hil.commands import dbc as dbc_cli
from hil.protocol import messages as M
from hil.protocol.busload import bus_load
from hil.protocol.codec import get_codec
from hil.protocol.recording import CanRecorder
from hil.settings.can import CanConfig
from hil.settings.service import ServiceConfig


def run_dbc(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    dbc_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["dbc", *argv])
    return args.func(args)


def test_listing_shows_every_message_with_cycle_senders_and_load(capsys):
    """Fact: `hil dbc` lists each message with id, cycle time, senders -> receivers and its load, and the
    total worst-case bus load at the default 1 Mbit/s and 1 kHz."""
    assert run_dbc([]) == 0
    out = capsys.readouterr().out
    for spec in get_codec().messages.values():
        line = next(line for line in out.splitlines() if f" {spec.name} " in line)
        assert f"0x{spec.frame_id:03x}" in line and spec.senders[0] in line
    assert "0x100  DriveCmd" in out and "1 ms *" in out and "11.50%" in out
    total = 100 * bus_load(get_codec(), CanConfig().bitrate, ServiceConfig().rate_hz).fraction
    assert f"{total:.1f} %" in out and "-> ok" in out


def test_listing_with_a_config_reports_the_fit(capsys):
    """Fact: with --config the listing uses the config's bitrate and rate and says how the limits fit."""
    assert run_dbc(["--config", config_path("mr-servo")]) == 0
    out = capsys.readouterr().out
    assert "fits the DBC" in out and "0.014 % of torque_max" in out


def test_a_config_that_overloads_the_bus_exits_2_with_one_line_per_problem(tmp_yaml, capsys):
    """Fact: `hil dbc --config C` with a 2 kHz loop exits 2 and names service.rate_hz and the load."""
    path = tmp_yaml(edited(service={"rate_hz": 2000.0}))
    assert main(["dbc", "--config", path]) == 2
    err = capsys.readouterr().err
    assert "hil dbc: config" in err and "service.rate_hz = 2000" in err and "exceeds 50 %" in err


def test_decode_prints_payloads_and_bad_frames(tmp_path, capsys):
    """Fact: `hil dbc --decode LOG` prints each recorded frame decoded in SI units, and a bad one with its kind."""
    codec = get_codec()
    tx = codec.sender("MotorDriver")
    path = tmp_path / "r.asc"
    with CanRecorder(path) as rec:
        rec(tx.encode(M.MotorFb(M.DriverState.ENABLED, 12.5, -0.75, M.MotorFault.NONE)))
        bad = tx.encode(M.MotorFb())
        bad.data[0] ^= 1
        rec(bad)
    assert run_dbc(["--decode", str(path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "MotorFb" in out[0] and "motor_state=ENABLED w_m=12.5 rad/s tau_m=-0.75 Nm motor_fault=NONE" in out[0]
    assert "BAD crc" in out[1]
    assert out[-1] == "2 frames, 1 good, 1 bad: crc 1"


@pytest.mark.parametrize("argv", [["--config", "/nonexistent.yaml"], ["--dbc", "/nonexistent.dbc"]])
def test_missing_files_are_one_line_errors(argv, capsys):
    """Fact: a missing config or DBC is one stderr line and exit 2, no traceback."""
    assert main(["dbc", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
