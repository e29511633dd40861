"""The drivers' settings (`drivers:` section, read with the config by hil.config) and the scenario's
`faults:` list: documented defaults, every problem one line naming the key; plus the pure cores (encoder,
plant) on their own."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from conftest import SCENARIOS, config_path, edited, raw_config

from firmware_sim.encoder import Encoder
from firmware_sim.plant import VirtualPlant
from hil.commands.check_config import _problems as check_config_problems
from hil.config import load_config, parse_config
from hil.errors import ConfigError, ScenarioError
from hil.model import Integrator, Params
from hil.scenario import KINDS, FaultInjection, load_scenario, parse_faults, parse_scenario


def test_defaults_are_the_documented_ones():
    """Fact: without a drivers: section the documented defaults apply; the encoder CPR and the clutch's
    safe reaction default to the config's motor.encoder_cpr and clutch.safe_state."""
    cfg = load_config(config_path("paper-viscous"))
    d = cfg.drivers
    assert (d.motor.watchdog_timeout, d.motor.overspeed, d.motor.e2e_errors, d.motor.speed_window) == (0.1, 1.2, 5, 1)
    assert (d.clutch.watchdog_timeout, d.clutch.open_coil_time, d.clutch.thermal.limit) == (0.1, 0.02, 130.0)
    assert d.encoder.cpr == cfg.motor.encoder_cpr
    assert d.clutch.safe_reaction == cfg.clutch.safe_state
    hold = parse_config(edited(clutch={"safe_state": "hold"}))
    assert hold.drivers.clutch.safe_reaction == "hold"


def test_drivers_section_through_the_config_file(tmp_yaml):
    """Fact: a drivers: section in the config file is read by hil.config with the rest of the file (typed:
    Config.drivers), the same from the file as from the mapping."""
    data = edited(drivers={"motor.watchdog_timeout": 0.2, "encoder.cpr": 1024, "clutch.thermal.limit": 150})
    path = tmp_yaml(data)
    d = load_config(path).drivers
    assert (d.motor.watchdog_timeout, d.encoder.cpr, d.clutch.thermal.limit) == (0.2, 1024, 150.0)
    assert parse_config(data).drivers == d


def test_every_problem_names_its_key(tmp_yaml):
    """Fact: config and drivers problems come together, one line each, naming key, value and rule (from
    the loader and from `hil check-config` alike)."""
    data = edited(drivers={"motor.watchdog_timeout": 0, "motor.overspeed": 0.9, "clutch.thermal.limit": 10,
                           "encoder.speed_window": 1.5, "lockstep.bogus": 1}, motor={"torque_max": -1})
    path = tmp_yaml(data)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    lines = exc.value.problems
    assert check_config_problems(path) == lines
    expected = ["motor.torque_max = -1: must be > 0",
                "drivers.motor.watchdog_timeout = 0: must be > 0",
                "drivers.motor.overspeed = 0.9: must be > 1",
                "drivers.clutch.thermal.limit = 10: must be above drivers.clutch.thermal.ambient (25)",
                "drivers.encoder.speed_window = 1.5: must be an integer",
                "drivers.lockstep.bogus: unknown key"]
    for e in expected:
        assert any(e in ln for ln in lines), (e, lines)
    assert len(lines) == len(expected)


def test_drivers_must_be_a_mapping():
    with pytest.raises(ConfigError, match="drivers = 3: must be a mapping"):
        parse_config({**raw_config(), "drivers": 3})


def test_fault_kinds_and_their_errors():
    """Fact: every fault kind parses with its own keys; a wrong one names faults[k].key and the rule."""
    ok = [
        {"kind": "drop", "message": "MotorFb", "every": 2, "probability": 0.5, "seed": 1, "start": 0.1, "end": 0.2},
        {"kind": "delay", "message": "DriveCmd", "delay": 0.003},
        {"kind": "corrupt_crc", "message": "Sync"},
        {"kind": "freeze_counter", "message": "StateRequest"},
        {"kind": "stick_encoder", "channel": "w_f"},
        {"kind": "lose_encoder", "channel": "w_m"},
        {"kind": "silence", "node": "Encoder", "restart": True},
        {"kind": "driver_fault", "node": "ClutchDriver", "fault": "OVERTEMP"},
        {"kind": "open_coil", "start": 1.0},
        {"kind": "clutch_drift", "factor": 0.7, "end": 60.0},
        {"kind": "friction_drift", "factor": 1.5, "start": 5.0, "end": 65.0},
    ]
    faults = parse_faults(ok)
    assert {f.kind for f in faults} == set(KINDS)
    assert faults[0].end == 0.2 and math.isinf(faults[1].end)
    bad = [
        ({"kind": "drop"}, "faults[0].message: is required"),
        ({"kind": "drop", "message": "CtrlHeartbeat"}, "faults[0].message = 'CtrlHeartbeat': must be one of"),
        ({"kind": "delay", "message": "MotorFb"}, "faults[0].delay: is required"),
        ({"kind": "delay", "message": "MotorFb", "delay": 0}, "faults[0].delay = 0: must be > 0"),
        ({"kind": "open_coil", "start": 2, "end": 1}, "faults[0].end = 1: must be after start (2 s)"),
        ({"kind": "stick_encoder", "channel": "w_x"}, "faults[0].channel = 'w_x': must be one of w_m, w_f, w_o"),
        ({"kind": "driver_fault", "node": "MotorDriver", "fault": "OPEN_COIL"},
         "faults[0].fault = 'OPEN_COIL': must be one of CMD_TIMEOUT"),
        ({"kind": "silence", "node": "Controller"}, "faults[0].node = 'Controller': must be one of"),
        ({"kind": "open_coil", "message": "MotorFb"}, "faults[0].message: unknown key"),
        ({"kind": "explode"}, "faults[0].kind = 'explode': must be one of drop"),
        ("drop", "faults[0] = 'drop': must be a mapping"),
    ]
    for item, line in bad:
        with pytest.raises(ScenarioError) as exc:
            parse_faults([item], "s.yaml")
        assert len(exc.value.problems) == 1 and line in exc.value.problems[0], (item, exc.value.problems)
        assert exc.value.problems[0].startswith("s.yaml: ")


def test_shipped_fault_scenarios_are_valid():
    """Fact: every configs/scenarios/fw-*.yaml loads, its faults validated with it (typed)."""
    names = [n for n in os.listdir(SCENARIOS) if n.startswith("fw-") and n.endswith(".yaml")]
    assert names
    for n in names:
        scn = load_scenario(os.path.join(SCENARIOS, n))
        assert all(isinstance(f, FaultInjection) for f in scn.faults)


def test_bad_faults_are_scenario_problems_with_the_others():
    """Fact: a bad fault entry is one problem line of the scenario reader, reported with the scenario's
    other problems (whatever command reads the scenario), not later by the virtual hardware."""
    with pytest.raises(ScenarioError) as exc:
        parse_scenario({"duration": -1, "faults": [{"kind": "delay", "message": "MotorFb", "delay": 0}, 3]}, "s.yaml")
    lines = exc.value.problems
    assert len(lines) == 3, lines
    assert any("duration = -1: must be > 0" in ln for ln in lines)
    assert any("faults[0].delay = 0: must be > 0" in ln for ln in lines)
    assert any("faults[1] = 3: must be a mapping" in ln for ln in lines)


def test_encoder_estimate_is_the_quantised_mean_speed():
    """Fact: the count-difference estimate is within one quantum 2 pi / (cpr window dt) of the true mean
    speed over the window, whatever the speed; a stuck encoder reads 0 and resumes without a spike."""
    rng = np.random.default_rng(1)
    for window in (1, 4):
        enc = Encoder(4096, 1e-3, window)
        theta, hist = 0.3, [0.3]
        enc.seed(theta, 0.0)
        for _ in range(2000):
            theta += rng.uniform(-2.0, 400.0) * 1e-3
            hist.append(theta)
            est = enc.sample(theta)
            if len(hist) > window:
                mean = (hist[-1] - hist[-1 - window]) / (window * 1e-3)
                assert abs(est - mean) < enc.quantum + 1e-9
    enc = Encoder(4096, 1e-3, 1)
    enc.seed(0.0, 100.0)
    theta = 0.0
    readings = []
    for k in range(30):
        theta += 0.1
        enc.stuck = 10 <= k < 20
        readings.append(enc.sample(theta))
    assert all(r == 0.0 for r in readings[10:20])
    assert all(abs(r - 100.0) < enc.quantum for r in readings[20:])


@pytest.mark.parametrize("rate", [1000, 800, 4000, 3000])
def test_plant_time_is_the_rounded_period_boundary(rate):
    """Fact: the plant's time after period k is round(k * period, 12), the float a scenario's time of that
    boundary reads as, bit for bit: at a rate dividing 10^12 it is computed as k / rate (the same float below
    2048 s, hil.clock.exact_time_divisor), from there and at any other rate (3000 Hz) with round() itself."""
    cfg = load_config(config_path("paper-viscous"))
    period = 1.0 / rate
    plant = VirtualPlant(cfg, period, compile=False)
    rng = np.random.default_rng(7)
    ks = [0, 1, 2, 999, 2048 * rate - 2, 2048 * rate - 1, 2048 * rate] + rng.integers(0, 2100 * rate, 40).tolist()
    for k in ks:
        plant.cycle = k
        plant.step(0.0, 0.0)
        assert plant.t == round((k + 1) * period, 12), (rate, k)


def test_plant_steps_exactly_like_the_integrator():
    """Fact: the plant adds no physics of its own: held setpoints give the integrator's states bit for bit (the
    clutch's own heat off: with it the plant's law is the config's scaled by its temperature,
    tests/test_clutch_heat.py)."""
    cfg = parse_config(edited("mr-servo", clutch_heat={"enabled": False}), "mr-servo.yaml")
    plant = VirtualPlant(cfg, 1e-3, load=lambda t: 0.2, initial=(5.0, 1.0))
    integ = Integrator(Params.from_config(cfg), 1e-3, cfg.simulation.substeps)
    x = integ.initial_state(5.0, 1.0, T_L=0.2)
    for k in range(200):
        tau, i = 1.0 + 0.01 * k, 0.5
        plant.step(tau, i)
        x = integ.step(x, tau, i, 0.2, 0.2)
    assert np.array_equal(plant.x, x)
    truth = plant.truth()
    assert truth.w_o == pytest.approx(cfg.gear.a * truth.w_m + cfg.gear.b * truth.w_f)
