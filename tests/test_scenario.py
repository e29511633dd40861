"""Scenario contract: every SIGNAL kind means what the contract says; bad scenarios get clear errors."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import config_path, scenario_path
from hil.errors import ScenarioError
from hil.scenario import load_scenario, parse_scenario
from hil.schema import Problems


def sig(value):
    from hil.scenario import parse_signal

    problems = Problems("s")
    s = parse_signal(value, "load", problems)
    problems.raise_if_any()
    return s


def test_constant_and_steps():
    assert sig(2.5)(np.array([0.0, 7.0])).tolist() == [2.5, 2.5]
    s = sig({"steps": [[1.0, 3.0], [2.0, -1.0]]})
    # 0 before the first step, v from t on
    assert s(np.array([0.0, 0.999, 1.0, 1.5, 2.0, 9.0])).tolist() == [0.0, 0.0, 3.0, 3.0, -1.0, -1.0]


def test_table_is_piecewise_linear_and_held_outside():
    s = sig({"table": [[1.0, 0.0], [3.0, 4.0]]})
    assert s(np.array([0.0, 1.0, 2.0, 3.0, 5.0])).tolist() == [0.0, 0.0, 2.0, 4.0, 4.0]


def test_sine_with_offset_and_phase():
    s = sig({"sine": {"amplitude": 2.0, "frequency_hz": 0.5, "offset": 1.0, "phase": np.pi / 2}})
    assert s(0.0) == pytest.approx(3.0)
    assert s(1.0) == pytest.approx(-1.0)


def test_quasi_periodic_phase_is_the_integral_of_the_frequency():
    # frequency ramps 1 -> 3 Hz over 2 s: phase(2) = 2 pi * integral = 2 pi * 4 -> sin = 0; amplitude 2
    s = sig({"quasi_periodic": {"amplitude": 2.0, "frequency_hz": {"table": [[0, 1.0], [2, 3.0]]}, "offset": 5.0}})
    t = np.array([2.0, 0.25])
    phase_quarter = 2 * np.pi * (0.25 + 0.5 * 0.25 ** 2)  # integral of 1 + t from 0 to 0.25
    np.testing.assert_allclose(s(t), [5.0, 5.0 + 2.0 * np.sin(phase_quarter)], atol=1e-6)


def test_noise_is_seeded_band_limited_and_independent_of_sampling():
    spec = {"noise": {"std": 0.3, "cutoff_hz": 2.0, "seed": 7}}
    a, b = sig(spec), sig(spec)
    t = np.linspace(0, 200, 200001)
    x = a(t)
    assert np.array_equal(x, b(t))
    assert a(12.345) == x[12345]  # the same value whatever the sampling
    assert np.std(x) == pytest.approx(0.3, rel=0.25)
    spectrum = np.abs(np.fft.rfft(x * np.hanning(len(x)))) ** 2  # windowed: no leakage from the ends
    f = np.fft.rfftfreq(len(t), t[1] - t[0])
    assert spectrum[f > 2.5].sum() < 1e-6 * spectrum.sum()  # nothing above the cutoff
    assert not np.array_equal(x, sig({"noise": {"std": 0.3, "cutoff_hz": 2.0, "seed": 8}})(t))


def test_sum():
    s = sig({"sum": [1.0, {"steps": [[1.0, 2.0]]}]})
    assert s(np.array([0.0, 1.0])).tolist() == [1.0, 3.0]


@pytest.mark.parametrize("data,fragment", [
    ({"duration": 1, "load": {"ramp": 3}}, "load = {'ramp': 3}: unknown SIGNAL kind 'ramp'"),
    ({"duration": 1, "load": "big"}, "load = 'big': a SIGNAL is a number or a mapping"),
    ({"duration": -1}, "duration = -1: must be > 0"),
    ({}, "duration: is required"),
    ({"duration": 1, "load": {"steps": [[1, 2], [0.5, 1]]}}, "load.steps[1] = [0.5, 1.0]: x must be strictly increasing"),
    ({"duration": 1, "load": {"sine": {"amplitude": 1}}}, "load.sine.frequency_hz: is required"),
    ({"duration": 1, "open_loop": {"motor_torque": 1}}, "open_loop needs coupling"),
    ({"duration": 1, "open_loop": {"motor_torque": 1, "coupling": 1, "clutch_current": 1}}, "not both"),
    ({"duration": 1, "strategy": "pid"}, "strategy = 'pid': must be one of"),
    ({"duration": 1, "loads": 1}, "loads: unknown key"),
])
def test_bad_scenario_errors_name_the_key_and_rule(data, fragment):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(data, "s.yaml")
    assert any(fragment in p for p in exc.value.problems), exc.value.problems


def _hil(*args):
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True, text=True)


def test_simulate_cli_writes_the_contract_files(tmp_path):
    out = tmp_path / "run"
    res = _hil("simulate", "--config", config_path("paper-viscous"), "--scenario", scenario_path("fig3-5"),
               "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "energy_balance_error" in res.stdout
    from hil.analysis.metrics import CONTRACT_METRICS
    from hil.analysis.telemetry import CONTRACT_COLUMNS, read_csv

    tel = read_csv(str(out / "telemetry.csv"))
    assert list(tel)[: len(CONTRACT_COLUMNS)] == list(CONTRACT_COLUMNS)
    assert len(tel["t"]) == 6001 and tel["t"][-1] == pytest.approx(6.0)
    metrics = json.loads((out / "metrics.json").read_text())
    assert all(k in metrics for k in CONTRACT_METRICS)


def test_coupling_signal_on_a_current_driven_clutch_is_a_clear_error(tmp_path):
    res = _hil("simulate", "--config", config_path("mr-servo"), "--scenario", scenario_path("fig3-5"),
               "--out", str(tmp_path))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert "open_loop.coupling" in res.stderr and "clutch_current" in res.stderr
    assert not os.path.exists(tmp_path / "telemetry.csv")


def test_bad_cli_argument_is_one_line(tmp_path):
    res = _hil("simulate", "--config", config_path("mr-servo"))
    assert res.returncode == 2 and "Traceback" not in res.stderr and "required" in res.stderr


def test_shipped_scenarios_load():
    for name in os.listdir(os.path.dirname(scenario_path("x"))):
        if name.endswith(".yaml"):
            load_scenario(os.path.join(os.path.dirname(scenario_path("x")), name))
