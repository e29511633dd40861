"""The identification run: the scenario section `excitation:`, its loop, and configs/scenarios/identify.yaml
run by the controller service (watchdogs active) and by `hil simulate`."""

from __future__ import annotations

import numpy as np
import pytest
from rigs import Rig, config, scenario

from conftest import PAIRS, config_path, scenario_path
from hil.config import load_config
from hil.errors import ScenarioError
from hil.identify.excitation import ExcitationLoop
from hil.model import Params
from hil.scenario import load_scenario, parse_scenario
from hil.service.state import Fault, State

IDENTIFY = scenario_path("identify")


def test_identify_scenario_stays_inside_its_limits_and_lasts_a_minute():
    """Fact: identify.yaml asks for motor speeds within +-speed_limit of speed_max, added torque within
    +-torque_max and coil currents within 0..current_max over its whole duration (sampled at 1 kHz), so the
    loop's clamps are a second line of defence, not the design; it lasts about 60 s."""
    scn = load_scenario(IDENTIFY)
    exc = scn.excitation
    assert exc is not None and 50.0 <= scn.duration <= 70.0
    t = np.arange(0.0, scn.duration, 1e-3)
    w, tau, i = exc.speed(t), exc.motor_torque(t), exc.clutch_current(t)
    assert np.max(np.abs(w)) <= exc.speed_limit + 1e-12
    assert np.max(np.abs(tau)) <= 1.0 and exc.torque_limit <= 1.0
    assert np.min(i) >= -1e-12 and np.max(i) <= 1.0 + 1e-12
    # both directions of rotation, several speed levels, the whole current range, coil steps
    assert np.min(w) < -0.3 and np.max(w) > 0.3
    assert np.max(i) >= 0.99 and np.sum(np.abs(np.diff(i)) > 0.02) >= 20


def test_excitation_conflicts_and_ranges_are_one_line_each():
    """Fact: an excitation run runs no strategy: excitation with strategy/open_loop is a problem naming the
    key; out-of-range loop settings name their key and rule."""
    base = {"duration": 1.0, "excitation": {"speed": 0.1}}
    for extra, key in (({"strategy": "baseline"}, "strategy = 'baseline'"),
                       ({"open_loop": {"motor_torque": 0.0, "coupling": 0.1}}, "open_loop")):
        with pytest.raises(ScenarioError) as exc:
            parse_scenario({**base, **extra}, "s.yaml")
        assert any(key in ln and "excitation" in ln for ln in exc.value.problems), exc.value.problems
    for key, value, rule in (("bandwidth", 0.0, "must be > 0"), ("speed_limit", 0.95, "must be <= 0.9"),
                             ("torque_limit", 1.5, "must be <= 1"), ("colour", 1, "unknown key")):
        with pytest.raises(ScenarioError) as exc:
            parse_scenario({"duration": 1.0, "excitation": {"speed": 0.1, key: value}}, "s.yaml")
        lines = exc.value.problems
        assert len(lines) == 1 and f"excitation.{key}" in lines[0] and rule in lines[0], lines


def test_loop_gains_clamps_and_anti_windup():
    """Fact: kp = bandwidth (J_m + J_f + J_o), ki = kp bandwidth / 4; whatever the speed error the torque
    stays within torque_max (the loop's own part within torque_limit torque_max), the current within
    0..current_max, the setpoint within speed_limit speed_max, and a saturated loop does not wind up."""
    cfg = load_config(config_path("paper-viscous"))
    scn = parse_scenario({"duration": 10.0, "excitation": {
        "speed": {"steps": [[0.0, 0.8]]}, "motor_torque": {"steps": [[0.0, 0.5]]},
        "clutch_current": {"steps": [[0.0, 3.0], [1.0, -1.0]]}, "bandwidth": 4.0, "speed_limit": 0.3,
        "torque_limit": 0.6}}, "s.yaml")
    loop = ExcitationLoop(cfg, 1e-3, scn.excitation, p=Params.from_config(cfg))
    J = cfg.inertia.motor + cfg.inertia.flywheel + cfg.inertia.output
    assert loop.kp == pytest.approx(4.0 * J) and loop.ki == pytest.approx(4.0 * J * 1.0)
    tau_max, i_max = cfg.motor.torque_max, cfg.clutch.current_max
    for k in range(3000):  # speed far below the setpoint: saturated for 3 s
        tau, i_sp, w_sp = loop.update(k, 0.0)
        assert w_sp == pytest.approx(0.3 * cfg.motor.speed_max)
        assert tau == pytest.approx(min(0.6 * tau_max + 0.5 * tau_max, tau_max))
        assert i_sp == (i_max if k < 1000 else 0.0)
    assert loop.integral <= 0.6 * tau_max + 1e-12
    # at the setpoint the saturated-then-released loop gives only its integral (no windup beyond the limit)
    tau, _, w_sp = loop.update(3000, w_sp)
    assert abs(tau - 0.5 * tau_max) <= 0.6 * tau_max + 1e-9


def test_service_runs_the_excitation_loop_over_can():
    """Fact: `hil run --scenario identify.yaml` drives with the excitation loop (no strategy): once the
    drivers are enabled the coil current sent is the scenario's fraction of current_max and the torque
    follows the loop; the telemetry marks the rows as open loop (the strategy bypassed)."""
    scn = load_scenario(IDENTIFY)
    rig = Rig(config(), scn)
    try:
        rig.step(1500)
        assert rig.svc.state == State.RUNNING and rig.svc.driving and rig.svc.excitation is not None
        i_cmd = rig.col("i_cmd")
        t = rig.col("t")
        want = scn.excitation.clutch_current(t) * 3.0
        drive = rig.col("status") == 5.0  # OPEN_LOOP_STATUS: the rows the loop drove
        assert drive.sum() > 1000
        assert np.allclose(i_cmd[drive], want[drive], atol=1e-9)
        w_m = rig.col("w_m")
        assert 0.1 * 524.0 < np.mean(w_m[(t > 1.3) & (t < 1.5)]) < 0.2 * 524.0  # following the first level
    finally:
        rig.close()


def test_watchdogs_stay_active_in_an_identification_run():
    """Fact: the service's watchdogs guard an excitation run like any other: motor feedback lost at 0.5 s
    -> STALE_FEEDBACK, torque to zero, SAFE_STOP."""
    scn = scenario({"duration": 1.0, "excitation": {"speed": 0.1, "clutch_current": 0.3},
                    "faults": [{"kind": "drop", "message": "MotorFb", "start": 0.5}]})
    rig = Rig(config(), scn)
    try:
        rig.step(700)
        assert rig.svc.fault == Fault.STALE_FEEDBACK and rig.svc.state == State.SAFE_STOP
        assert rig.cmds[-1].tau_m_cmd == 0.0
    finally:
        rig.close()


@pytest.mark.parametrize("pair", PAIRS)
def test_simulate_runs_identify_inside_the_speed_range(pair):
    """Fact: `hil simulate` (hil.sim.simulate) runs identify.yaml on the model alone for every shipped pair; the
    motor speed stays within speed_limit (35 %) of speed_max plus the excitation's ripple, the flywheel within
    it too (the clutch only dissipates), and the torque within torque_max."""
    from hil.sim import simulate

    cfg = load_config(config_path(pair))
    from dataclasses import replace

    scn = replace(load_scenario(IDENTIFY), duration=30.0)  # the first half: every regime but the coil sweep
    tel = simulate(cfg, scn).telemetry
    w_max = 0.35 * cfg.motor.speed_max
    assert np.max(np.abs(tel["w_m"])) < 1.2 * w_max and np.max(np.abs(tel["w_f"])) < 1.2 * w_max
    assert np.max(np.abs(tel["tau_m"])) <= cfg.motor.torque_max + 1e-9


def test_signal_integrals_are_exact_and_independent_of_the_times_asked_with():
    """Fact: the integral of a table, steps, sine and noise signal is exact (against a fine numeric integral),
    so a quasi-periodic signal with a table frequency (identify.yaml's sweeps, exp1's reference) has the same
    value at t whatever other times are evaluated with it, and costs the same at every t (the service
    evaluates its setpoints in blocks)."""
    from hil.scenario import Noise, QuasiPeriodic, Signal, Sine, Steps, Table

    t = np.array([0.0, 0.3, 1.7, 5.0, 13.3, 59.9])
    for sig in (Steps(((0.5, 1.0), (2.0, -3.0), (10.0, 2.0))), Table(((1.0, 2.0), (3.0, -1.0), (20.0, 4.0))),
                Table(((5.0, 1.0),)), Sine(2.0, 0.7, 0.3, 0.4), Sine(2.0, 0.0, 0.3, 0.4), Noise(0.1, 40.0, 7)):
        fine = np.concatenate([Signal.integral(sig, t[:k + 1])[-1:] for k in range(len(t))])
        assert np.allclose(sig.integral(t), fine, atol=2e-4 if isinstance(sig, Steps) else 1e-7), type(sig)
    qp = QuasiPeriodic(Table(((0.0, 1.0), (60.0, 2.0))), Table(((46.0, 1.0), (51.0, 25.0))))
    alone = qp(50.0)
    block = qp(np.arange(0.0, 50.0005, 1e-3))[-1]
    assert alone == pytest.approx(block, abs=1e-12)


def test_loop_evaluates_the_whole_run_before_it_starts():
    """Fact: given the run's duration (the service passes the scenario's), the loop evaluates every setpoint
    at construction, so no block of signal evaluation falls inside a 1 kHz cycle of a 60 s run."""
    cfg = load_config(config_path("mr-servo"))
    scn = load_scenario(IDENTIFY)
    loop = ExcitationLoop(cfg, 1e-3, scn.excitation, p=Params.from_config(cfg), duration=scn.duration)
    assert loop._k0 == 0 and loop._k1 >= 60001
    k1 = loop._k1
    for k in (0, 30000, 60000):
        loop.update(k, 0.0)
    assert loop._k1 == k1  # no refill
