"""The service's feedback estimator (hil.service.estimator): the Kalman filter on hil.model, the ride-through
of a missing frame, the drives' speed estimates (hil.model.encoder) it models."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rigs import config, scenario

from hil.bench.can_backend import run_can
from hil.errors import ConfigError
from hil.model import Integrator, Params
from hil.model.encoder import Pll
from hil.service.estimator import Held, Kalman, make_estimator

RAMP = {"duration": 0.6, "initial": {"w_m": 20.0, "w_f": 20.0}, "load": 0.4,
        "reference": {"table": [[0.0, 20.0], [0.1, 20.0], [0.5, 36.0]]}}  # 40 rad/s^2 on the output
PLL = {"motor.speed_estimator": "pll", "encoder.speed_estimator": "pll"}


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def est_error(tel, name: str, rows=slice(50, None)) -> tuple[float, float]:
    """(rms error of the strategy's speed, of the frames' speed) against the plant's true speed."""
    true = tel[name + "_true"][rows]
    return rms(tel[name + "_est"][rows] - true), rms(tel[name][rows] - true)


@pytest.mark.parametrize("drivers", [{}, PLL], ids=["m_method", "pll"])
def test_the_filter_gives_the_strategy_speeds_far_closer_to_the_truth_than_any_encoder(drivers):
    """Fact: three quantised encoders measure two degrees of freedom (Willis); the filter (prediction with
    the commands sent by the model, correction with the three speeds and their quantisation noise) gives the
    strategy w_m, w_f, w_o several times closer to the plant's true speeds than the frames carry, whether
    the drives report the M-method speed (1.53 rad/s quanta) or a PLL's (smooth, but 2 / bandwidth late)."""
    tel, info = run_can(config(drivers=drivers), scenario(RAMP), "baseline")
    assert info["state"] == "RUNNING" and info["fault"] == "NONE"
    for name, gain in (("w_o", 4.0), ("w_f", 4.0), ("w_m", 2.0)):
        est, raw = est_error(tel, name)
        assert est * gain < raw, (name, est, raw)
    assert np.all(tel["bridged"] == 0)  # every frame came


def test_the_load_estimate_converges_to_the_unknown_load():
    """Fact: the load torque is observable from the three speeds and the torque delivered (the drive's total
    momentum changes by tau_e - friction - T_L): the filter's T_L settles at the scenario's load, which the
    controller is not told."""
    tel, _ = run_can(config(), scenario({"duration": 0.8, "initial": {"w_m": 30.0, "w_f": 30.0}, "load": 0.7,
                                         "reference": 30.0}), "baseline")
    late = tel["t"] > 0.5
    assert abs(np.mean(tel["T_L_est"][late]) - 0.7) < 0.03


@pytest.mark.parametrize("kind", ["kalman", "measured"])
def test_a_missing_frame_within_the_limit_is_bridged_by_the_model_and_marked(kind):
    """Fact: a MotorFb and an EncoderFb lost on the bus (two frames each, overlapping, during a 40 rad/s^2
    acceleration; within the staleness limit) are bridged: the strategy runs on the model's prediction with
    the commands sent, within 0.25 rad/s of the true motor speed and 0.1 rad/s of the true output speed
    (a held M-method value is off by up to a quantum, 1.53 rad/s, plus the acceleration); `bridged` marks
    the cycles (1 MotorFb, 2 EncoderFb, 3 both) and no fault trips."""
    faults = [{"kind": "drop", "message": "MotorFb", "start": 0.300, "end": 0.302},
              {"kind": "drop", "message": "EncoderFb", "start": 0.301, "end": 0.303}]
    tel, info = run_can(config(service={"estimator.kind": kind}), scenario({**RAMP, "faults": faults}), "baseline")
    assert info["state"] == "RUNNING" and info["fault"] == "NONE"
    gap = np.flatnonzero(tel["bridged"])
    assert tel["bridged"][gap].tolist() == [1.0, 3.0, 2.0] and tel["t"][gap[0]] == pytest.approx(0.300)
    assert tel["age_motor"][gap].tolist() == [1.0, 2.0, 0.0]
    assert np.all(np.abs(tel["w_m_est"][gap[:2]] - tel["w_m_true"][gap[:2]]) < 0.25)
    assert np.all(np.abs(tel["w_o_est"][gap[1:]] - tel["w_o_true"][gap[1:]]) < 0.1)


def test_a_20_ms_loss_of_every_feedback_frame_is_ridden_through_on_the_model():
    """Fact: with no MotorFb and no EncoderFb for 20 ms (inside the staleness limit) during the acceleration,
    the prediction alone (the model driven by the commands sent and the load estimate) keeps the strategy's
    output speed within 0.1 rad/s of the truth and the drive on track; held values drift by the
    acceleration (0.8 rad/s of the output's in 20 ms) and the strategy drives on them."""
    faults = [{"kind": "drop", "message": m, "start": 0.300, "end": 0.320} for m in ("MotorFb", "EncoderFb")]
    tel, info = run_can(config(), scenario({**RAMP, "faults": faults}), "baseline")
    assert info["fault"] == "NONE"
    gap = (tel["t"] > 0.2995) & (tel["t"] < 0.3195)
    assert np.all(tel["bridged"][gap] == 3) and np.sum(gap) == 20
    assert np.max(np.abs(tel["w_o_est"][gap] - tel["w_o_true"][gap])) < 0.1
    assert np.max(np.abs(tel["w_ref"][gap] - tel["w_o_true"][gap])) < 0.2


def test_beyond_the_limit_the_stale_feedback_still_trips_while_the_gap_is_bridged():
    """Fact: the bridge does not hide a lost drive: MotorFb gone for good is STALE_FEEDBACK at the
    staleness limit as without the estimator; until then each cycle is marked bridged."""
    faults = [{"kind": "drop", "message": "MotorFb", "start": 0.3}]
    tel, info = run_can(config(), scenario({**RAMP, "faults": faults}), "baseline")
    assert info["fault"] == "STALE_FEEDBACK"
    after = tel["t"] > 0.3005
    assert np.all(tel["bridged"][after].astype(int) & 1)
    tripped = np.flatnonzero(tel["fault"] != 0)[0]
    limit = config().service.watchdog.stale_timeout
    assert 0.3 < tel["t"][tripped] < 0.3 + limit + 0.01 and tel["age_motor"][tripped] >= 1


def test_held_is_the_frames_as_they_are():
    """Fact: service.estimator.kind held gives the strategy the latest frames' values (no model): its speeds
    are the measured columns, nothing is bridged, no load estimate."""
    tel, _ = run_can(config(service={"estimator.kind": "held"}), scenario(RAMP), "baseline", truth=False)
    for name in ("w_m", "w_f", "w_o"):
        assert np.array_equal(tel[name + "_est"], tel[name], equal_nan=True)
    assert np.all(tel["bridged"] == 0) and np.all(np.isnan(tel["T_L_est"]))


@pytest.mark.parametrize("name", ["paper-viscous", "mr-servo"])
def test_the_prediction_is_the_plant_integrators_own_step(name):
    """Fact: with no measurement the filter's state advances by the plant's own integrator (the same
    substeps, actuator lags and clutch law, hil.model.integrator.period_expr), driven by the commands
    sent and its load estimate: equal to Integrator.step to rounding."""
    cfg = config(name=name)
    p = Params.from_config(cfg)
    k = Kalman(cfg, p, cfg.service.period)
    x, P, act = k._sets[k._k]
    x[:3], act[:] = (31.0, 27.5, 0.6), (1.2, 0.9)
    P[:] = np.eye(k.n).ravel()
    k.inp[:] = (2.0, 1.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    k._one()
    integ = Integrator(p, cfg.service.period, k.substeps)
    ref = integ.step(integ.initial_state(31.0, 27.5, tau_m=1.2, i_clutch=0.9), 2.0, 1.4, 0.6, 0.6)
    assert k.x[:2] == pytest.approx([ref[0], ref[1]], abs=1e-9)
    assert k.act == pytest.approx([ref[4], ref[5]], abs=1e-9) and k.x[2] == 0.6


def test_the_estimator_is_chosen_in_the_config_and_a_bad_choice_is_one_line():
    """Fact: service.estimator.kind picks the estimator (kalman by default); an unknown kind, a
    non-positive noise or a PLL bandwidth unstable at the drives' sample rate is refused naming the key."""
    cfg = config()
    p = Params.from_config(cfg)
    assert isinstance(make_estimator(cfg, p, cfg.service.period), Kalman)
    assert isinstance(make_estimator(config(service={"estimator.kind": "held"}), p, 1e-3), Held)
    for service, drivers, key in (({"estimator.kind": "magic"}, {}, "service.estimator.kind"),
                                  ({"estimator.load_noise": 0}, {}, "service.estimator.load_noise"),
                                  ({}, {"encoder.speed_estimator": "pll", "encoder.pll_bandwidth": 600.0},
                                   "drivers.encoder.pll_bandwidth")):
        with pytest.raises(ConfigError) as err:
            config(service=service, drivers=drivers)
        assert key in str(err.value) and len(str(err.value).splitlines()) == 1


def test_the_pll_tracks_a_constant_speed_exactly_and_lags_two_over_bandwidth_in_an_acceleration():
    """Fact: ODrive's encoder PLL (kp = 2 bw, ki = bw^2) reports a constant speed without error once locked
    (at rest: exactly 0, snapped), and under a constant acceleration alpha its speed lags by alpha (2 / bw - dt)
    (the integral state carries the speed, the proportional path only the position); it refuses a gain
    unstable at its sample rate (2 bw dt >= 1)."""
    cpr, dt, bw = 4096, 1e-3, 300.0
    q = 2 * math.pi / cpr
    for alpha, w0 in ((0.0, 25.0), (40.0, 10.0), (0.0, 0.0)):
        pll = Pll(dt, bw, cpr)
        th, w = 0.3, w0
        pll.seed(math.floor(th / q + 0.5), w)
        errs = []
        for k in range(3000):
            w += alpha * dt
            th += w * dt
            v = pll.step(math.floor(th / q + 0.5))
            if k > 1500:
                errs.append(v - w)
        assert np.mean(errs) == pytest.approx(-alpha * (2 / bw - dt), abs=0.005)  # sampled: 2 / bw - dt
        assert np.std(errs) < 0.1
    assert pll.vel == 0.0
    with pytest.raises(ValueError, match="unstable"):
        Pll(dt, 500.0, cpr)
