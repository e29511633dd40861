"""The strategies in closed loop on the model (hil simulate's closed loop), each test stating the physics
fact it checks. Short scenarios (configs/scenarios/step, ramp, load-step, limit-step: <= 1.5 s)."""

import math

import numpy as np
import pytest

from conftest import PAIRS, config_path, edited, scenario_path
from hil.analysis.metrics import CONTRACT_METRICS
from hil.analysis.telemetry import CONTRACT_COLUMNS
from hil.config import load_config, parse_config
from hil.control import STATUSES, Feedback, Reference, make_strategy
from hil.control.energy_shaping import EnergyShaping, energy_rate_form, error_energy, passivity_coupling
from hil.control.predictive import Predictive
from hil.errors import ConfigError
from hil.model import Params, equations as eq
from hil.scenario import load_scenario, parse_scenario
from hil.sim import simulate

STRATS = ("baseline", "energy_shaping", "predictive")
STEP = 30.0  # rad/s, configs/scenarios/step.yaml (from t = 0.05 s)


def at_defaults(cfg):
    """The config with every strategy's free gains at their built-in defaults (hil.bench.tuning.defaults):
    these tests check what a strategy's structure guarantees (integral action, feedforward, its bounds);
    the shipped gains are hil tune's trade of tracking against chatter and losses, which the bench
    reports (a tuned predictive overshoots a step by 19 % on mr-servo: its cost asked for less chatter)."""
    from hil.bench.tuning import STRATEGY_ORDER, defaults

    for s in STRATEGY_ORDER:
        cfg = defaults(cfg, s)
    return cfg


@pytest.fixture(scope="module")
def runs():
    cache = {}

    def get(name, scenario, strategy):
        key = (name, scenario, strategy)
        if key not in cache:
            cfg = at_defaults(load_config(config_path(name)))
            cache[key] = simulate(cfg, load_scenario(scenario_path(scenario)), strategy)
        return cache[key]

    return get


def _ideal(**control):
    """No friction, efficiency 1, ideal actuators, viscous clutch: the energy claim's assumptions."""
    zero = {"motor": 0.0, "flywheel": 0.0, "output": 0.0}
    data = edited("paper-viscous", gear={"efficiency": 1.0}, friction={"viscous": zero, "coulomb": zero},
                  motor={"current_loop_tau": 0.0}, clutch={"coil_tau": 0.0, "coil_slew": 0.0}, control=control)
    return parse_config(data, "ideal")


# --- tracking and rejection -------------------------------------------------------------------------
@pytest.mark.parametrize("strategy", STRATS)
@pytest.mark.parametrize("name", PAIRS)
def test_tracks_a_step(runs, name, strategy):
    """A 0 -> 30 rad/s step from rest: within 2 % (0.6 rad/s) from 0.45 s after the step on, overshoot
    <= 15 %, error <= 0.05 rad/s at the end (1 s). The drive is an integrator with a damped internal slip
    mode; every strategy has integral action (the PI, or the load observer's estimate)."""
    tel = runs(name, "step", strategy).telemetry
    t, e, w_o = tel["t"], tel["e"], tel["w_o"]
    assert np.all(np.abs(e[t >= 0.5]) <= 0.02 * STEP)
    assert w_o.max() <= 1.15 * STEP
    assert abs(e[-1]) <= 0.05


@pytest.mark.parametrize("strategy", STRATS)
@pytest.mark.parametrize("name", PAIRS)
def test_tracks_a_ramp(runs, name, strategy):
    """A 60 rad/s^2 ramp (0 -> 60 rad/s over 1 s, 0.2 N m load): |e| <= 0.5 rad/s on the ramp once past
    its start (0.3 .. 1.1 s), |e| <= 2.5 rad/s anywhere (the corners: the slip must change to carry the
    flywheel's acceleration torque), <= 0.05 rad/s 0.4 s after the ramp. A PI on an integrating drive,
    or a J_total dw_ref feedforward, tracks a ramp without steady error."""
    tel = runs(name, "ramp", strategy).telemetry
    t, e = tel["t"], tel["e"]
    assert np.all(np.abs(e[(t >= 0.3) & (t <= 1.1)]) <= 0.5)
    assert np.all(np.abs(e) <= 2.5)
    assert abs(e[-1]) <= 0.05


@pytest.mark.parametrize("strategy", STRATS)
@pytest.mark.parametrize("name", PAIRS)
def test_rejects_a_load_step(runs, name, strategy):
    """A 1 N m load step at 0.2 s while holding 30 rad/s: speed dip <= 1 rad/s (the flywheel's inertia,
    coupled through the clutch, buffers it) and back within 0.05 rad/s 0.4 s later; the motor ends up
    carrying the load (steady state tau_m = T_L + friction, model.md)."""
    r = runs(name, "load-step", strategy)
    tel = r.telemetry
    t, e = tel["t"], tel["e"]
    assert np.all(np.abs(e[t >= 0.2]) <= 1.0)
    assert np.all(np.abs(e[t >= 0.6]) <= 0.05)
    assert tel["tau_m"][-1] == pytest.approx(1.0, abs=0.15)


@pytest.mark.parametrize("name", PAIRS)
def test_observer_estimates_the_load(runs, name):
    """The momentum observer: the total angular momentum J_m w_m + J_f w_f + J_o w_o changes only by the
    external torques (the clutch is internal), so T_hat finds the load for every clutch type, stuck or
    slipping: within 2 % 0.1 s after the step, within 0.5 % at the end."""
    tel = runs(name, "load-step", "energy_shaping").telemetry
    t, T_hat = tel["t"], tel["T_hat"]
    assert np.all(np.abs(T_hat[t >= 0.3] - 1.0) <= 0.02)
    assert abs(T_hat[-1] - 1.0) <= 0.005
    assert np.all(np.abs(T_hat[t < 0.2]) <= 0.02)


# --- predictive: bounds, status, fallback -------------------------------------------------------------
@pytest.mark.parametrize("name", PAIRS)
@pytest.mark.parametrize("scenario", ("limit-step", "step"))
def test_predictive_demand_within_bounds_at_every_step(runs, name, scenario):
    """Every applied predictive command respects |tau_m| <= min(torque_max, power_max / |w_m|) and
    coupling_min <= c <= coupling_max, also in the limit regime (a 120 rad/s step that reaches the power
    limit, then a 3 N m load), so its violation indicator is 0; the motor speed stays near the soft
    limit (0.9 speed_max). The baseline PI's output is clamped to the same limit (anti-windup): in the limit
    regime it works at the limit (saturation_fraction) without ever demanding more."""
    cfg = load_config(config_path(name))
    p = Params.from_config(cfg)
    r = runs(name, scenario, "predictive")
    tel = r.telemetry
    lim = np.array([eq.torque_limit(p, eq.FLOAT, w) for w in tel["w_m"]])
    assert np.all(np.abs(tel["tau_cmd"]) <= lim * (1 + 1e-12))
    assert np.all(tel["c_cmd"] >= cfg.clutch.coupling_min)
    assert np.all(tel["c_cmd"] <= cfg.clutch.coupling_max)
    assert np.all(tel["status"] == STATUSES.index("ok"))
    assert r.metrics["violation_indicator"] == 0.0
    assert tel["w_m"].max() <= cfg.motor.speed_max
    if scenario == "limit-step":
        base = runs(name, scenario, "baseline")
        lim_b = np.array([eq.torque_limit(p, eq.FLOAT, w) for w in base.telemetry["w_m"]])
        assert np.all(np.abs(base.telemetry["tau_cmd"]) <= lim_b * (1 + 1e-12))
        at = np.abs(base.telemetry["tau_m"]) >= 0.995 * lim_b
        assert base.metrics["violation_indicator"] == 0.0 and np.mean(at) > 0.1


def test_predictive_does_not_run_away_on_the_power_limit_after_an_overload():
    """An overload (12.75 N m for 0.45 s, beyond torque_max 7.2) followed by a load (4.5 N m) that the motor
    can carry only below power_max / 4.5 = 333 rad/s: the predictive strategy must not release the coupling
    and let the motor race to where its power limit leaves less torque than the load (it then sits there,
    the drive losing momentum for good: the exp6 robustness-sweep runaway at load amplitude +50 %). It
    keeps the motor at or near the corner speed power_max / torque_max while overloaded, below the speed
    that carries the load afterwards, and recovers the reference, as the baseline does: at torque_max
    against the 4.5 N m load the drive makes up the momentum the overload took by about 1.7 s, then settles
    (a decaying transient of about 1 rad/s at 1.8-2.0 s, time constant about 0.17 s). Recovered means what
    the metrics call settled: within the settling band (0.5 % of the reference) to the end of the run, and
    for at least its last 0.5 s (three of those time constants), so the check sits on the settled state, not
    on the transient (a bound of 1 rad/s from 1.9 s sat on its peak: 0.99 rad/s, and rounding in the
    solver's last bits moved that peak to 1.007)."""
    cfg = load_config(config_path("paper-viscous"))
    scn = parse_scenario({"name": "overload-then-load", "duration": 3.0, "initial": {"w_m": 40.0, "w_f": 40.0},
                          "reference": 40.0,
                          "load": {"table": [[0.0, 1.5], [0.1, 1.5], [0.2, 12.75], [0.6, 12.75], [0.8, 4.5]]}})
    m = cfg.motor
    pred = simulate(cfg, scn, "predictive")
    tel = pred.telemetry
    after = tel["t"] >= 0.8
    assert np.all(np.abs(tel["w_m"][after]) * 4.5 < m.power_max)  # the torque limit covers the load
    assert tel["w_m"].max() <= 1.1 * m.power_max / m.torque_max
    settled = pred.metrics["settling_time"]  # before the fix: never (-220 rad/s at 2 s)
    assert settled is not None and settled <= scn.duration - 0.5, settled
    assert np.all(tel["status"] == STATUSES.index("ok"))
    base = simulate(cfg, scn, "baseline").metrics
    assert base["max_abs_error"] > pred.metrics["max_abs_error"]  # the exchange still helps


class _FailingSolver:
    """Wraps the real solver and corrupts its result the way a test asks."""

    def __init__(self, real, mode):
        self.real, self.mode = real, mode
        for k in ("layout", "stage", "U", "x0", "P", "theta", "U_new", "kkt", "compiled", "note"):
            setattr(self, k, getattr(real, k))

    def solve(self):
        self.real.solve()
        if self.mode == "status":
            self.kkt[0] = 1.0  # a QP that did not converge
        elif self.mode == "nan":
            self.U_new[3] = math.nan
        elif self.mode == "bounds":
            self.U_new[0] = 50.0  # far beyond torque_max


@pytest.mark.parametrize("mode,status", (("status", "failed"), ("nan", "rejected"), ("bounds", "rejected")))
def test_fallback_to_energy_shaping_when_the_solver_fails(mode, status):
    """A failed QP (KKT residual), a non-finite or an out-of-bounds result is never applied: that cycle
    applies the energy-shaping law's command and the failure is counted; the loop still tracks."""
    cfg = load_config(config_path("paper-viscous"))
    p = Params.from_config(cfg)
    good = Predictive(cfg, 1e-3, p=p)
    bad = Predictive(cfg, 1e-3, solver=_FailingSolver(good.solver, mode), p=p)
    shadow = EnergyShaping(cfg, 1e-3, p=p)
    scn = load_scenario(scenario_path("step"))
    res = simulate(cfg, scn, bad)
    tel = res.telemetry
    assert np.all(tel["status"] == STATUSES.index(status))
    st = bad.stats()
    assert st["solves"] == st["fallbacks"] == st[status] == len(tel["t"])
    assert st["ok"] == 0
    # what was applied is exactly the energy-shaping law on the same measurements
    ref = simulate(cfg, scn, shadow).telemetry
    assert np.array_equal(tel["tau_cmd"], ref["tau_cmd"])
    assert np.array_equal(tel["c_cmd"], ref["c_cmd"])
    assert abs(tel["e"][-1]) <= 0.05


def test_late_solve_falls_back_and_is_counted_only_with_a_clock():
    """With an injected clock (the real-time service) a solve slower than time_budget is late: fallback
    command, counted. Without a clock (simulation) no time is measured: no lateness, deterministic."""
    cfg = load_config(config_path("paper-viscous"))
    ticks = iter(range(10 ** 9))
    slow = Predictive(cfg, 1e-3, clock=lambda: next(ticks) * 1e-3, p=Params.from_config(cfg))  # a solve "takes" 1 ms
    fb, ref = Feedback(10.0, 10.0, 10.0, 1.0), Reference(12.0, 0.0)
    cmds = [slow.update(fb, ref, k * 1e-3) for k in range(5)]
    assert [c.status for c in cmds] == ["late"] * 5
    assert slow.stats()["late"] == slow.stats()["fallbacks"] == 5
    assert all(c.solve_time == pytest.approx(1e-3) for c in cmds)
    free = Predictive(cfg, 1e-3, p=Params.from_config(cfg))
    assert all(free.update(fb, ref, k * 1e-3).status == "ok" for k in range(5))
    assert math.isnan(free.update(fb, ref, 0.005).solve_time)


def _quantised_run(name, scenario, strategy, cpr=4096):
    """Closed loop on encoder-quantised speeds: counts of the shaft angles, speed = count difference
    over one period (the 1.53 rad/s quantum of 4096 counts at 1 kHz)."""
    from hil.control import clutch_map
    from hil.model import Integrator
    from hil.model.integrator import IX

    cfg = load_config(config_path(name))
    p = Params.from_config(cfg)
    scn = load_scenario(scenario_path(scenario))
    dt = 1e-3
    N = int(round(scn.duration / dt))
    integ = Integrator(p, dt)
    strat, cmap = make_strategy(cfg, dt, strategy, p=p), clutch_map(cfg, p)
    H = strat.preview_periods
    w_ref = scn.reference(np.arange(N + 2 + H) * dt)
    load = scn.load(np.arange(N + 1) * dt)
    x = integ.initial_state(*scn.initial, T_L=float(load[0]))

    def counts(x):
        th_m, th_f = x[IX["th_m"]], x[IX["th_f"]]
        return [math.floor(th * cpr / (2 * math.pi) + 0.5) for th in (th_m, th_f, p.a * th_m + p.b * th_f)]

    prev, q = counts(x), 2 * math.pi / cpr / dt
    w = [float(x[0]), float(x[1]), float(p.a * x[0] + p.b * x[1])]
    statuses, errors = [], []
    for k in range(N + 1):
        cmd = strat.update(Feedback(*w, float(x[IX["i_clutch"]])),
                           Reference(float(w_ref[k]), float((w_ref[k + 1] - w_ref[k]) / dt), w_ref[k + 1:k + 1 + H]),
                           k * dt)
        statuses.append(cmd.status)
        errors.append(w_ref[k] - (p.a * x[0] + p.b * x[1]))
        if k < N:
            x = integ.step(x, cmd.tau_m, cmap.current(cmd, p.a * (w[1] - w[0])), load[k], load[k + 1])
            now = counts(x)
            w = [(n1 - n0) * q for n0, n1 in zip(prev, now)]
            prev = now
    return np.array(errors), statuses, strat


@pytest.mark.parametrize("name", PAIRS)
def test_predictive_solves_every_cycle_on_quantised_speeds(name):
    """With encoder-quantised feedback (a near-stuck friction clutch then shows a huge T_cap / |s|) the
    predictive QP stays well posed: no failed solve, and the true speed stays within 0.5 rad/s (a third
    of the speed quantum) of the reference once settled."""
    e, statuses, strat = _quantised_run(name, "step", "predictive")
    assert strat.stats()["fallbacks"] == 0 and set(statuses) == {"ok"}
    t = np.arange(len(e)) * 1e-3
    assert np.all(np.abs(e[t >= 0.5]) <= 0.5)


@pytest.mark.parametrize("strategy", STRATS)
def test_a_non_finite_measurement_is_not_taken(strategy):
    """A NaN speed or current (an encoder not yet valid) never reaches the observer or the QP: the command
    stays finite and within bounds, the bad sample is counted, and the next good sample goes on as if
    the bad one had not been there (the observer's state is not poisoned)."""
    cfg = load_config(config_path("paper-viscous"))
    p = Params.from_config(cfg)
    a, b = make_strategy(cfg, 1e-3, strategy, p=p), make_strategy(cfg, 1e-3, strategy, p=p)
    good = [Feedback(20.0 + 0.1 * k, 19.0 + 0.05 * k, 19.3 + 0.06 * k, 1.0) for k in range(40)]
    for k, fb in enumerate(good):
        ref = Reference(25.0, 0.0)
        ca = a.update(fb, ref, k * 1e-3)
        if k in (10, 11):
            bad = Feedback(math.nan, fb.w_f, fb.w_o, math.nan) if k == 10 else Feedback(fb.w_m, fb.w_f, math.inf)
            cb = b.update(bad, ref, k * 1e-3)
            assert math.isfinite(cb.tau_m) and math.isfinite(cb.coupling)
            assert abs(cb.tau_m) <= 50.0 and 0.02 <= cb.coupling <= 2.0
        else:
            cb = b.update(fb, ref, k * 1e-3)
        assert math.isfinite(ca.tau_m) and math.isfinite(cb.tau_m)
    assert b.stats()["bad_feedback"] == 2 and a.stats()["bad_feedback"] == 0
    assert cb.tau_m == pytest.approx(ca.tau_m, abs=0.15)  # back on track (the PI lost two integration steps)


@pytest.mark.parametrize("strategy", STRATS)
def test_results_are_bit_identical_run_to_run(runs, strategy):
    """Same config, scenario and strategy: the same telemetry to the last bit (fresh strategy objects,
    pure float arithmetic and a deterministic compiled QP step, no wall clock)."""
    cfg = load_config(config_path("mr-servo"))
    scn = load_scenario(scenario_path("load-step"))
    a = simulate(cfg, scn, strategy).telemetry
    b = simulate(cfg, scn, strategy).telemetry
    for col in a:
        assert a[col].tobytes() == b[col].tobytes(), col


@pytest.mark.parametrize("strategy", STRATS)
def test_exchange_off_holds_the_coupling(strategy):
    """exchange: off (the paper's "energy exchange disabled"): every strategy keeps c at fixed_coupling (at
    the default gains: the settling this checks is the structure's, not the tuning's)."""
    cfg = at_defaults(parse_config(edited("paper-viscous", control={"exchange": "off", "fixed_coupling": 0.8}), "off"))
    tel = simulate(cfg, load_scenario(scenario_path("load-step")), strategy).telemetry
    assert np.all(tel["c_cmd"] == 0.8)
    assert np.all(np.abs(tel["e"][tel["t"] >= 0.6]) <= 0.05)


# --- the energy function of energy shaping ------------------------------------------------------------
def test_energy_rate_identity():
    """Under the claim's assumptions dV/dt, computed from the model's own derivatives, equals
    -z^T P(c) z - (b/a) T_L s with z = (e_m, s), at random states, couplings and loads."""
    cfg = _ideal()
    p = Params.from_config(cfg)
    k_w = 0.5
    rng = np.random.default_rng(7)
    M = p.mass_matrix()
    for _ in range(200):
        w_ref = rng.uniform(-50, 50)
        w_m, w_f = rng.uniform(-80, 80, 2)
        c, T_L = rng.uniform(0, 2), rng.uniform(-2, 2)
        e = w_ref - eq.output_speed(p, w_m, w_f)
        s = eq.slip(p, w_m, w_f)
        tau = T_L + k_w * e  # the law with an exact load estimate
        dx = np.array(eq.derivatives(p, eq.FLOAT, w_m, w_f, tau, c * s, T_L))
        x_err = np.array([w_ref - w_m, w_ref - w_f])
        dV = -x_err @ M @ dx
        z = np.array([w_ref - w_m, s])
        formula = -z @ energy_rate_form(p, k_w, c) @ z - (p.b / p.a) * T_L * s
        assert dV == pytest.approx(formula, rel=1e-9, abs=1e-9)


def test_energy_function_never_increases_above_the_passivity_coupling():
    """Claim: with c(t) >= c_pass = k_w b^2 / (4 a^2) (the default c0), V = E(x~) never increases
    without load and decays (the output reaches the reference, the slip vanishes). Checked along a
    sampled closed-loop run from a state with both tracking error and slip. (The design defaults of the
    law, bandwidth 25 rad/s and c0 = c_pass, not the tuned gains: a tuned c0 is at or above c_pass by the
    tuning's own bound, docs/tuning.md.)"""
    from dataclasses import replace as _r

    from hil.settings.control import EnergyShapingConfig

    cfg = _ideal()
    cfg = _r(cfg, control=_r(cfg.control, energy_shaping=EnergyShapingConfig()))
    p = Params.from_config(cfg)
    strat = make_strategy(cfg, 1e-3, "energy_shaping", p=p)
    assert strat.passive and strat.c0 == pytest.approx(passivity_coupling(p, strat.k_w))
    scn = parse_scenario({"name": "reg", "duration": 0.5, "reference": 30.0, "load": 0.0,
                          "initial": {"w_m": 50.0, "w_f": 20.0}})
    tel = simulate(cfg, scn, strat).telemetry
    V = error_energy(p, tel["w_ref"], tel["w_m"], tel["w_f"])
    assert np.all(np.diff(V) <= 0.0)
    assert V[-1] <= 1e-4 * V[0]
    assert np.all(tel["c_cmd"] >= strat.c_pass)


def test_energy_function_can_grow_below_the_passivity_coupling():
    """The bound is sharp: with c below c_pass the form P(c) is indefinite, and from a state along its
    negative direction V grows at first; the same state with c just above c_pass decays."""
    cfg0 = _ideal()
    p = Params.from_config(cfg0)
    k_w = 25.0 * (p.J_m + p.J_f + p.J_o)
    c_pass = passivity_coupling(p, k_w)
    ev, vec = np.linalg.eigh(energy_rate_form(p, k_w, 0.5 * c_pass))
    assert ev[0] < 0
    e_m, s = vec[:, 0] * 10.0 / abs(vec[0, 0])
    e_f = e_m - s / p.a
    init = {"w_m": float(30.0 - e_m), "w_f": float(30.0 - e_f)}
    scn = parse_scenario({"name": "reg", "duration": 0.01, "reference": 30.0, "load": 0.0, "initial": init})
    for c0, grows in ((0.5 * c_pass, True), (1.01 * c_pass, False)):
        cfg = _ideal(energy_shaping={"c0": c0, "k1": 0.0, "k2": 0.0})
        tel = simulate(cfg, scn, "energy_shaping").telemetry
        V = error_energy(p, tel["w_ref"], tel["w_m"], tel["w_f"])
        assert (V[3] > V[0]) == grows


# --- the closed loop of hil simulate -------------------------------------------------------------------
def test_closed_loop_fills_the_telemetry_and_metrics_contracts(runs):
    """Closed-loop telemetry has every contract column (tau_cmd the demand before any limit, tau_m the
    delivered torque) and the metrics every contract name; the energy balance closes as in open loop."""
    r = runs("paper-viscous", "limit-step", "energy_shaping")
    for col in CONTRACT_COLUMNS:
        assert col in r.telemetry and len(r.telemetry[col]) == len(r.telemetry["t"])
    for name in CONTRACT_METRICS:
        assert name in r.metrics
    assert r.metrics["peak_tau_cmd"] > r.metrics["peak_tau_m"]  # the demand beyond the limit is recorded
    assert r.metrics["energy_balance_error"] <= 1e-5


def test_simulate_cli_strategy_override(tmp_path):
    """hil simulate --strategy runs the closed loop and writes the contract files."""
    from hil.cli import main

    out = tmp_path / "o"
    rc = main(["simulate", "--config", config_path("paper-viscous"), "--scenario", scenario_path("load-step"),
               "--out", str(out), "--strategy", "baseline"])
    assert rc == 0
    assert (out / "telemetry.csv").exists() and (out / "metrics.json").exists()


def test_scenario_strategy_key_picks_the_strategy():
    """A scenario's strategy: key wins over the config's control.strategy."""
    cfg = load_config(config_path("paper-viscous"))
    scn = parse_scenario({"name": "s", "duration": 0.05, "reference": 5.0, "strategy": "baseline"})
    tel = simulate(cfg, scn).telemetry
    assert np.all(tel["status"] == STATUSES.index("law"))
    assert np.all(tel["c_cmd"] == cfg.clutch.coupling_max)  # baseline holds fixed_coupling


# --- settings --------------------------------------------------------------------------------------
def test_control_settings_defaults_and_errors():
    """Every key has a default; bad values and unknown keys are one line each, naming key, value, rule."""
    cfg = load_config(config_path("paper-viscous"))
    assert cfg.control.strategy == "energy_shaping" and cfg.control.predictive.horizon == 20
    bad = edited("paper-viscous", control={"predictive": {"horizon": 0, "compile": "maybe", "weights": {"x": 1}},
                                           "energy_shaping": {"k1": -1}, "observer": {"bandwidth": 0}, "nope": 1})
    with pytest.raises(ConfigError) as err:
        parse_config(bad, "bad.yaml")
    text = "\n".join(err.value.problems)
    for key in ("control.predictive.horizon = 0", "control.predictive.compile = 'maybe'",
                "control.predictive.weights.x: unknown key", "control.energy_shaping.k1 = -1",
                "control.observer.bandwidth = 0", "control.nope: unknown key"):
        assert key in text
    off = parse_config(edited("paper-viscous", control={"fixed_coupling": 5.0}), "c.yaml")
    with pytest.raises(ConfigError, match=r"control.fixed_coupling = 5: must be within"):
        make_strategy(off, 1e-3, "baseline", p=Params.from_config(off))


# --- the predictive step itself ---------------------------------------------------------------------
@pytest.mark.parametrize("lag", (False, True))
def test_condensed_gauss_newton_matches_autodiff(lag):
    """The O(N^2) condensing (stage Jacobians, backward recursions) gives exactly J^T J and J^T r of
    CasADi's own Jacobian of the stacked residuals of the cost (the same Gauss-Newton QP)."""
    from hil.control.common import resolve_plant
    from hil.control.rti import NPAR_FIXED, build_linearisation, theta_vector
    from hil.settings.control import PredictiveConfig

    cfg = load_config(config_path("mr-servo"))
    plant = resolve_plant(cfg, 1e-3, p=Params.from_config(cfg))
    pc = PredictiveConfig(horizon=6)
    lin, lay = build_linearisation(6, 2, lag, name="t_rti")
    theta = theta_vector(plant, pc, 1.0)
    rng = np.random.default_rng(3)
    N = 6
    U = np.empty(2 * N)
    U[0::2] = rng.uniform(-3, 3, N)
    U[1::2] = rng.uniform(0.1, 1.9, N)
    x0 = np.array([40.0, 25.0, 0.7])[:lay.nx]
    P = np.zeros(NPAR_FIXED + N)
    P[:NPAR_FIXED] = [0.4, 0.6, 1.1, 0.5, 0.9, 0.02, 2.0]
    P[NPAR_FIXED:] = 30.0 + rng.uniform(0, 3, N)
    H, g, lb, ub, Ul = (np.array(v) for v in lin(U, x0, P, theta))
    Hn, gn = _naive_gn(plant, pc, lay, Ul.ravel(), x0, P, lag)
    assert np.allclose(H, Hn, rtol=1e-9, atol=1e-9 * np.abs(Hn).max())
    assert np.allclose(g.ravel(), gn, rtol=1e-9, atol=1e-9 * np.abs(gn).max())


def _naive_gn(plant, pc, lay, Ul, x0, P, lag):
    """J^T J + reg I and J^T r from CasADi AD of the stacked residual vector (written out independently)."""
    import casadi as ca

    from hil.control.rti import NPAR_FIXED, prediction_params

    pm = prediction_params(plant, pc)
    w = pc.weights
    ops = eq.casadi_ops()
    N, nsub, hs = lay.N, lay.substeps, plant.dt * pc.stage_periods
    Uz = ca.SX.sym("U", 2 * N)
    T_hat, tau_bias, c_ref, tau_prev, c_prev = (float(v) for v in P[:5])
    wref = P[NPAR_FIXED:]

    def f(x, u):
        c = x[2] if lag else u[1]
        dm, df = eq.derivatives(pm, ops, x[0], x[1], u[0], c * eq.slip(pm, x[0], x[1]), T_hat)
        return ca.vertcat(dm, df, (u[1] - x[2]) / pm.tau_coil) if lag else ca.vertcat(dm, df)

    x = ca.DM(x0)
    r = []
    J_total = pm.J_m + pm.J_f + pm.J_o
    for k in range(N):
        u = Uz[2 * k:2 * k + 2]
        h = hs / nsub
        for _ in range(nsub):
            k1 = f(x, u)
            k2 = f(x + h / 2 * k1, u)
            k3 = f(x + h / 2 * k2, u)
            k4 = f(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q = w.terminal if k == N - 1 else w.tracking
        r.append(math.sqrt(q) * (pm.a * x[0] + pm.b * x[1] - wref[k]))
        c_heat = x[2] if lag else u[1]
        r.append(ca.sqrt(w.clutch_heat * hs * ca.fmax(c_heat, 1e-6)) * eq.slip(pm, x[0], x[1]))
        over = ca.fmax(x[0] - plant.speed_limit, 0) + ca.fmin(x[0] + plant.speed_limit, 0)
        r.append(math.sqrt(w.overspeed) * over)
        acc = (wref[k] - wref[max(k - 1, 0)]) / hs
        acc = min(max(acc, -pm.tau_max / J_total), pm.tau_max / J_total)
        r.append(math.sqrt(w.torque) * (u[0] - tau_bias - J_total * acc))
        r.append(math.sqrt(w.coupling) * (u[1] - c_ref))
        tp = tau_prev if k == 0 else Uz[2 * k - 2]
        cp = c_prev if k == 0 else Uz[2 * k - 1]
        r.append(math.sqrt(w.torque_rate) * (u[0] - tp))
        r.append(math.sqrt(w.coupling_rate) * (u[1] - cp))
    # terminal energy about the steady state (friction included, as the controller does)
    wN = float(wref[-1])
    _, q_f, q_o = eq.generalized_forces(pm, eq.FLOAT, wN, wN, 0.0, 0.0, T_hat)
    s_ss = (q_f + pm.b * q_o) / pm.a / c_ref
    x_ss = np.array([wN - pm.b / pm.a * s_ss, wN + s_ss])
    L = np.linalg.cholesky(pm.mass_matrix()).T
    dxN = ca.DM(x_ss) - x[:2]
    r.append(math.sqrt(w.terminal_energy) * ca.mtimes(ca.DM(L), dxN))
    r = ca.vertcat(*r)
    J = ca.jacobian(r, Uz)
    fun = ca.Function("n", [Uz], [ca.mtimes(J.T, J) + pc.regularization * ca.DM.eye(2 * N), ca.mtimes(J.T, r)])
    Hn, gn = fun(Ul)
    return np.array(Hn), np.array(gn).ravel()


def test_compiled_and_in_process_steps_agree():
    """The generated-C step and CasADi's in-process evaluation of the same Function agree to rounding."""
    from hil.control.common import resolve_plant
    from hil.control.rti import RtiSolver
    from hil.settings.control import PredictiveConfig

    cfg = load_config(config_path("paper-viscous"))
    plant = resolve_plant(cfg, 1e-3, p=Params.from_config(cfg))
    a = RtiSolver(plant, PredictiveConfig(horizon=20, compile="auto"))
    if not a.compiled:
        pytest.skip(f"no compiled step here: {a.note}")
    b = RtiSolver(plant, PredictiveConfig(horizon=20, compile="off"))
    for s in (a, b):
        s.U[0::2], s.U[1::2] = 1.0, 1.0
        s.x0[:] = [20.0, 15.0, 1.0][:len(s.x0)]
        s.P[:7] = [0.3, 0.4, 1.1, 0.5, 1.0, 0.02, 2.0]
        s.P[7:] = 25.0
        s.solve()
    assert np.allclose(a.U_new, b.U_new, rtol=1e-8, atol=1e-8)
    assert a.kkt[0] <= 1e-6 and b.kkt[0] <= 1e-6


def test_the_compiled_steps_tanh_is_libms_to_a_few_units_in_the_last_place(tmp_path):
    """The compiled step's tanh (hil.control.rti.FAST_TANH: one exp() instead of libm's expm1-based tanh) is
    within 4.5e-16 of math.tanh over the smooth sign's whole range (the errors of (1 - e) / (1 + e) are
    roundings of e, of the sum and of the quotient, each of at most half an ulp of 1), exact +-1 beyond
    |x| = 22 and at +-inf, odd (the sign of -0.0 kept), NaN kept: built with the compiler as the step is."""
    import ctypes
    import shutil
    import subprocess

    from hil.codegen import c_compiler, isa_flags
    from hil.control.rti import CFLAGS, FAST_TANH

    cc = c_compiler()
    if cc is None or shutil.which(cc) is None:
        pytest.skip("no C compiler here")
    src = tmp_path / "t.c"
    src.write_bytes(FAST_TANH + b"double t(double x) { return tanh(x); }\n")
    lib = tmp_path / "t.so"
    subprocess.run([cc, *CFLAGS, *isa_flags(), str(src), "-o", str(lib), "-lm"], check=True)
    t = ctypes.CDLL(str(lib)).t
    t.restype, t.argtypes = ctypes.c_double, [ctypes.c_double]
    x = np.concatenate((np.linspace(-25.0, 25.0, 20001), np.geomspace(1e-300, 30.0, 4001)))
    err = max(abs(t(float(v)) - math.tanh(v)) for v in np.concatenate((x, -x)))
    assert err <= 4.5e-16, err
    assert t(22.5) == 1.0 and t(-22.5) == -1.0 and t(math.inf) == 1.0 and t(-math.inf) == -1.0
    assert math.copysign(1.0, t(-0.0)) == -1.0 and t(0.0) == 0.0 and math.isnan(t(math.nan))


def test_predictive_carries_the_coil_current_forward_with_the_setpoints_its_couplings_asked_for():
    """Fact: the setpoints the carry-forward uses are, per cycle since, ClutchMap.for_coupling(coupling, slip)
    of the command that cycle sent (the newest MAX_AGE_CYCLES of them), whether the current came fresh (age
    0: they are computed only when a stale one needs them) or stale for a while, in every clutch type."""
    from hil.control.predictive import MAX_AGE_CYCLES

    for name in ("paper-viscous", "mr-servo", "friction-plate"):
        cfg = parse_config(edited(name, control={"predictive.compile": "off"}), name)
        dt = 1e-3
        s = Predictive(cfg, dt, p=Params.from_config(cfg))
        assert s.lag, name
        expected, seen = [], []
        carry = s._coil_now

        def spy(i, age):  # the setpoints the carry-forward had when it ran
            out = carry(i, age)
            seen.append(list(s.i_asked))
            return out

        s._coil_now = spy
        rng = np.random.default_rng(7)
        # fresh currents for longer than MAX_AGE_CYCLES, then stale ones (ClutchFb's 10 ms), fresh again
        ages = [0] * (MAX_AGE_CYCLES + 30) + [k % 10 for k in range(45)] + [0] * 5 + [3, 4]
        for k, n in enumerate(ages):
            w_m = 100.0 + 20.0 * math.sin(0.01 * k) + float(rng.normal(0.0, 0.5))
            w_f = w_m - 3.0 + float(rng.normal(0.0, 0.5))
            w_o = s.p.a * w_m + s.p.b * w_f
            seen.clear()
            cmd = s.update(Feedback(w_m, w_f, w_o, 1.0, 0.0, 0.0, 0.0, n * dt), Reference(w_o + 1.0), k * dt)
            if n:  # a carry-forward ran this cycle, on the setpoints of the cycles before this one
                assert seen == [expected[-MAX_AGE_CYCLES:]], (name, k)
            expected.append(s.cmap.for_coupling(cmd.coupling, s.p.a * (w_f - w_m)))
        assert len(expected) > MAX_AGE_CYCLES + 40


def _compiled_solver(horizon=20):
    from hil.control.common import resolve_plant
    from hil.control.rti import RtiSolver
    from hil.settings.control import PredictiveConfig

    cfg = load_config(config_path("paper-viscous"))
    plant = resolve_plant(cfg, 1e-3, p=Params.from_config(cfg))
    s = RtiSolver(plant, PredictiveConfig(horizon=horizon, compile="auto"))
    if not s.compiled:
        pytest.skip(f"no compiled step here: {s.note}")
    s.U[0::2], s.U[1::2] = 0.5, 1.0
    s.P[:7] = [0.3, 0.4, 1.1, 0.5, 1.0, 0.02, 2.0]
    return s


def _cold(s, U, x0, P):
    """s solved from every bound inactive (daqp's cold start) at (U, x0, P): (U_new, kkt, working set)."""
    s.U[:], s.x0[:], s.P[:] = U, x0, P
    s.ws[:] = 0.0
    s.U_new[:] = U
    s.solve()
    return s.U_new.copy(), s.kkt[0], s.ws.copy()


def test_the_qp_warm_started_from_the_last_working_set_is_the_cold_starts_to_rounding():
    """Fact: daqp started from the previous solve's working set reaches the optimum of the cold start (every
    bound inactive): a chain of real-time iterations whose speed moves every step (bounds active, the working
    set changing on the way) gives, step by step, the cold start's U_new within 1e-10, a KKT residual <= 1e-12
    and the same final working set (-1/+1 lower/upper active)."""
    a, b = _compiled_solver(), _compiled_solver()
    started, changed = 0, 0
    for k in range(30):
        a.x0[:] = [20.0 + 0.3 * k, 17.0, 1.0][:a.layout.nx]
        a.P[7:] = 25.0 + 0.02 * k
        ws0 = a.ws.copy()
        U_c, kkt_c, ws_c = _cold(b, a.U, a.x0, a.P)
        a.kkt[0] = np.nan
        a.solve()
        assert np.abs(a.U_new - U_c).max() <= 1e-10 and a.kkt[0] <= 1e-12 and kkt_c <= 1e-12
        assert np.array_equal(a.ws, ws_c) and set(np.unique(a.ws)) <= {-1.0, 0.0, 1.0}
        started += bool(ws0.any())
        changed += not np.array_equal(ws0, a.ws)
        a.U[:] = a.U_new
    assert started == 29 and changed >= 2  # warm from the 2nd step on; the set moved (the 1st: from empty)


def test_a_working_set_that_does_not_fit_the_qp_is_only_a_start():
    """Fact: a working set that is wrong for this QP (every bound active at its upper or at its lower side, the
    right set with the sides swapped, a random one, a NaN) leaves the answer the cold start's within 1e-10, with
    its working set; an input that breaks the QP (x0 NaN) fails the solve (kkt NaN, no optimum) and clears the
    working set, and the next solve from good inputs succeeds."""
    s = _compiled_solver()
    s.x0[:] = [24.0, 17.0, 1.0][:s.layout.nx]
    s.P[7:] = 25.0
    U, x0, P = s.U.copy(), s.x0.copy(), s.P.copy()
    U_c, kkt_c, ws_c = _cold(s, U, x0, P)
    assert np.count_nonzero(ws_c) >= 5 and kkt_c <= 1e-12
    rng = np.random.default_rng(1)
    n = s.layout.nu
    for bad in (np.ones(n), -np.ones(n), -ws_c, rng.integers(-1, 2, n).astype(float), np.full(n, np.nan)):
        s.U[:], s.x0[:], s.P[:], s.ws[:], s.U_new[:] = U, x0, P, bad, U  # U: as if the last solve's
        s.kkt[0] = np.nan
        s.solve()
        assert np.abs(s.U_new - U_c).max() <= 1e-10 and s.kkt[0] <= 1e-12 and np.array_equal(s.ws, ws_c)
    s.x0[0] = np.nan
    s.kkt[0] = 0.0
    s.solve()
    assert not s.kkt[0] <= 1.0 and not s.ws.any()  # NaN: the strategy counts a failed solve
    s.x0[:] = x0
    s.solve()
    assert np.abs(s.U_new - U_c).max() <= 1e-10 and s.kkt[0] <= 1e-12


def test_a_working_set_one_bound_off_is_refused_by_the_optimality_check():
    """Fact: the compiled step first checks whether the last working set is still this QP's optimum (free inputs
    strictly inside their bounds, every held bound's multiplier of its side's sign) and only then skips daqp; a
    set one bound off the optimal one (a bound dropped, or a free input held at either side) fails that check,
    and the answer stays the cold start's within 1e-10 with the cold start's working set. A check that accepted
    a wrong set would return another point here."""
    s = _compiled_solver()
    s.x0[:] = [24.0, 17.0, 1.0][:s.layout.nx]
    s.P[7:] = 25.0
    U, x0, P = s.U.copy(), s.x0.copy(), s.P.copy()
    U_c, kkt_c, ws_c = _cold(s, U, x0, P)
    assert 5 <= np.count_nonzero(ws_c) < len(ws_c) and kkt_c <= 1e-12
    tried = 0
    for j in range(len(ws_c)):
        for side in ((1.0, -1.0) if ws_c[j] == 0.0 else (0.0,)):
            bad = ws_c.copy()
            bad[j] = side
            s.U[:], s.x0[:], s.P[:], s.ws[:], s.U_new[:] = U, x0, P, bad, U  # U: as if the last solve's
            s.kkt[0] = np.nan
            s.solve()
            assert np.abs(s.U_new - U_c).max() <= 1e-10 and s.kkt[0] <= 1e-12 and np.array_equal(s.ws, ws_c)
            tried += 1
    s.U[:], s.x0[:], s.P[:], s.ws[:], s.U_new[:] = U, x0, P, ws_c, U  # the optimal set itself: accepted
    s.solve()
    assert np.abs(s.U_new - U_c).max() <= 1e-10 and s.kkt[0] <= 1e-12 and np.array_equal(s.ws, ws_c)
    assert tried > len(ws_c)


def test_a_working_set_is_a_start_only_after_the_solve_that_left_it():
    """Fact: the QP's working set is a start only when the warm start U is the U_new of the solve that left it
    (the strategy took that trajectory); after a warm start from elsewhere (a fallback command, a strategy
    reset) the QP starts cold: the answer is a new solver's bit for bit, even with a working set left that is
    all wrong, so a run does not depend on what an earlier run left behind."""
    s, fresh = _compiled_solver(), _compiled_solver()
    s.x0[:] = fresh.x0[:] = [24.0, 17.0, 1.0][:s.layout.nx]
    s.P[7:] = fresh.P[7:] = 25.0
    s.solve()
    fresh.solve()
    assert s.ws.any() and np.array_equal(s.U_new, fresh.U_new)
    s.ws[:] = 1.0  # every bound at its upper side: wrong, and a different daqp path if it were taken
    s.U[0::2], s.U[1::2] = 0.7, 1.1  # a warm start from a fallback command: not the last solve's
    fresh.U[:] = s.U
    fresh.ws[:] = 0.0
    s.solve()
    fresh.solve()
    assert np.array_equal(s.U_new, fresh.U_new) and s.kkt[0] == fresh.kkt[0] and np.array_equal(s.ws, fresh.ws)


def test_predictive_carries_a_stale_coil_current_forward_through_the_coil_model():
    """Fact: a coil current measured n periods ago under a held setpoint is, now, setpoint + (i0 -
    setpoint) exp(-n dt / coil_tau) (first-order lag) unless the slew limit binds, then it moved by
    coil_slew n dt at most; age 0 or no measurement (NaN) is taken as it is."""
    cfg = parse_config(edited("mr-servo", control={"predictive.compile": "off"}), "mr-servo")
    dt = 1e-3
    s = Predictive(cfg, dt, p=Params.from_config(cfg))
    p = s.p
    assert s._coil_now(0.3, 0.004) == 0.3  # no setpoints asked yet: nothing to carry it with
    s.i_asked.extend([1.2] * 10)
    assert s._coil_now(0.3, 0.0) == 0.3 and math.isnan(s._coil_now(math.nan, 0.005))
    i0, sp, n = 1.0, 1.2, 8
    band = p.slew * dt if p.slew > 0 else math.inf
    assert band * n > sp - i0  # the slew limit does not bind here
    assert s._coil_now(i0, n * dt) == pytest.approx(sp + (i0 - sp) * math.exp(-n * dt / p.tau_coil), rel=1e-12)
    slew = parse_config(edited("mr-servo", control={"predictive.compile": "off"}, clutch={"coil_slew": 20.0}),
                        "mr-servo, slew 20 A/s")
    slow = Predictive(slew, dt, p=Params.from_config(slew))
    slow.i_asked.extend([p.i_max] * 10)
    # each period the lag would add (i_max - i) (1 - exp(-dt / coil_tau)) > 0.02 A: the slew band binds
    assert slow._coil_now(0.0, 10 * dt) == pytest.approx(20.0 * 10 * dt, rel=1e-12)
