"""The model and its integrator against the physics of model.md."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import PAIRS, config_path, edited, scenario_path
from hil.config import load_config, parse_config
from hil.model import Params, equations as eq
from hil.model.clutch import current_for_value
from hil.scenario import load_scenario, parse_scenario
from hil.sim import simulate


def _fig_scenario(name):
    return load_scenario(scenario_path("fig3-5" if load_config(config_path(name)).clutch.type == "viscous"
                                       else "fig3-5-current"))


@pytest.fixture(scope="module")
def fig_runs():
    return {name: simulate(load_config(config_path(name)), _fig_scenario(name)) for name in PAIRS}


@pytest.mark.parametrize("name", PAIRS)
def test_energy_and_power_balance_close_on_fig3_5(fig_runs, name):
    """dE/dt = P_motor - P_mesh - P_load - P_clutch - P_visc - P_dry closes to integrator accuracy."""
    m = fig_runs[name].metrics
    limit = 1e-4 if name == "friction-plate" else 1e-6
    assert m["energy_balance_error"] <= limit
    assert m["power_balance_error"] <= 0.01
    assert m["energy_motor"] > 100.0  # the run did real work, the balance is not trivially zero


@pytest.mark.parametrize("name", PAIRS)
def test_clutch_never_produces_energy(fig_runs, name):
    """Every clutch law is dissipative: P_clutch = T_c s >= 0 at every sample."""
    tel = fig_runs[name].telemetry
    assert np.all(tel["P_clutch"] >= 0.0)
    assert tel["P_clutch"].max() > 1.0  # and it did carry torque while slipping


def _ideal(name="paper-viscous", **extra):
    """No friction, efficiency 1, ideal actuators: the conditions of model.md's steady state."""
    zero = {"motor": 0.0, "flywheel": 0.0, "output": 0.0}
    clutch = {"coil_tau": 0.0, "coil_slew": 0.0, **extra.pop("clutch", {})}
    data = edited(name, gear={"efficiency": 1.0}, friction={"viscous": zero, "coulomb": zero},
                  motor={"current_loop_tau": 0.0}, clutch=clutch, **extra)
    return parse_config(data, "ideal")


def test_steady_state_relations_of_model_md():
    """With tau_m = T_L and constant c the slip settles: T_c = -(b/a) T_L, s = -(b/a) T_L / c,
    w_m - w_f = (b/a^2) T_L / c, clutch heat (b/a)^2 T_L^2 / c, no body accelerates."""
    cfg = _ideal()
    p = Params.from_config(cfg)
    T_L, c = 0.8, 1.2
    scn = parse_scenario({"name": "ss", "duration": 3.0, "load": T_L, "initial": {"w_m": 100.0, "w_f": 100.0},
                          "open_loop": {"motor_torque": T_L, "coupling": c}}, "ss")
    tel = simulate(cfg, scn).telemetry
    ss = eq.steady_state(p, T_L, c)
    assert tel["T_c"][-1] == pytest.approx(ss["T_c"], rel=0.01)
    assert tel["slip"][-1] == pytest.approx(ss["slip"], rel=0.01)
    assert tel["w_m"][-1] - tel["w_f"][-1] == pytest.approx(ss["w_m_minus_w_f"], rel=0.01)
    assert tel["P_clutch"][-1] == pytest.approx(ss["P_clutch"], rel=0.01)
    assert abs(tel["tau_m"][-1] - ss["tau_m"]) <= 0.01 * T_L
    assert abs(tel["P_fw"][-1]) < 1e-3 * ss["P_clutch"]  # the flywheel no longer exchanges energy


@pytest.mark.parametrize("name", PAIRS)
def test_gear_reaction_has_the_planetary_torque_ratio(fig_runs, name):
    """The multiplier lambda: carrier gets lambda, sun -a lambda, ring -b lambda, i.e. the torques are in
    the ratio Z_s : Z_r : -(Z_s+Z_r), and with them each body's own equation of motion holds."""
    cfg = load_config(config_path(name))
    p = Params.from_config(cfg)
    tel = fig_runs[name].telemetry
    lam = tel["lambda"]
    zs, zr = cfg.gear.z_sun, cfg.gear.z_ring
    sun, ring, carrier = -p.a * lam, -p.b * lam, lam
    k = np.argmax(np.abs(lam))
    assert abs(lam[k]) > 0.1
    assert sun[k] / carrier[k] == pytest.approx(-zs / (zs + zr), rel=1e-12)
    assert ring[k] / carrier[k] == pytest.approx(-zr / (zs + zr), rel=1e-12)
    # each body alone: J dw/dt = Q + (its share of the gear reaction); accelerations by finite differences
    t = tel["t"]
    Q_m, Q_f, Q_o = eq.generalized_forces(p, eq.NUMPY, tel["w_m"], tel["w_f"], tel["tau_m"], tel["T_c"], tel["T_L"])
    dw_m = np.gradient(tel["w_m"], t)
    dw_f = np.gradient(tel["w_f"], t)
    smooth = slice(2000, 2100)  # a stretch without input steps
    np.testing.assert_allclose((p.J_m * dw_m)[smooth], (Q_m + sun)[smooth], atol=2e-3 * np.abs(Q_m[smooth]).max())
    np.testing.assert_allclose((p.J_f * dw_f)[smooth], (Q_f + ring)[smooth], atol=2e-3 * np.abs(Q_f[smooth]).max())


def test_energy_constant_without_losses_inputs_or_clutch():
    """No friction, no clutch torque, efficiency 1, no input or load: E stays constant from a spinning start."""
    cfg = _ideal(clutch={"coupling_table": [[0.0, 0.0], [3.0, 2.0]], "coupling_min": 0.0})
    scn = parse_scenario({"name": "free", "duration": 2.0, "initial": {"w_m": 300.0, "w_f": -40.0},
                          "open_loop": {"motor_torque": 0.0, "clutch_current": 0.0}}, "free")
    tel = simulate(cfg, scn).telemetry
    E = tel["E"]
    assert E[0] > 1.0
    assert np.max(np.abs(E - E[0])) / E[0] < 1e-12
    assert np.all(tel["T_c"] == 0.0)


def test_friction_clutch_sticks_below_capacity_and_breaks_away_above():
    """Stuck (w_f = w_o exactly) while the torque it must carry is below T_cap(i); slipping once it exceeds it."""
    cfg = parse_config(edited("friction-plate", motor={"current_loop_tau": 0.0},
                              clutch={"coil_tau": 0.0, "coil_slew": 0.0}), "fr")
    p = Params.from_config(cfg)
    i = 0.4
    cap = float(np.interp(i, p.table_x, p.table_y))
    # the motor torque ramps up; a locked gear makes the clutch carry about tau_m / a
    scn = parse_scenario({"name": "ramp", "duration": 2.0, "load": 0.0,
                          "open_loop": {"motor_torque": {"table": [[0.0, 0.0], [2.0, 4.0]]}, "clutch_current": i}},
                         "ramp")
    tel = simulate(cfg, scn).telemetry
    stuck = tel["clutch_mode"] == 0
    assert stuck[1:100].all()  # from rest with torque far below capacity it holds
    assert np.all(tel["w_f"][stuck] == tel["w_o"][stuck])
    assert np.all(np.abs(tel["T_c"][stuck]) <= cap + 1e-9)
    k = int(np.argmax(~stuck[1:])) + 1  # first slipping sample after the start
    assert k > 100, "never stuck"
    assert not stuck[k:].any(), "it breaks away once and keeps slipping while the torque rises"
    # it broke away when the torque it had to carry reached the capacity (to within one period's ramp)
    assert abs(tel["T_c"][k - 1]) == pytest.approx(cap, rel=0.01)
    assert abs(tel["T_c"][k]) == pytest.approx(cap, rel=1e-6)  # slipping: T_c = T_cap(i) sign(s)
    assert np.all(np.abs(tel["slip"][k + 5:]) > 0)
    assert np.all(tel["P_clutch"] >= 0.0)


def test_friction_clutch_locks_again_when_slip_reaches_zero():
    """A slipping clutch with enough capacity re-locks when the slip comes to zero, dissipating, never reversing."""
    cfg = load_config(config_path("friction-plate"))
    scn = parse_scenario({"name": "lock", "duration": 1.0, "initial": {"w_m": 200.0, "w_f": 0.0},
                          "open_loop": {"motor_torque": 0.0, "clutch_current": 0.8}}, "lock")
    res = simulate(cfg, scn)
    tel = res.telemetry
    assert tel["clutch_mode"][0] != 0 and tel["clutch_mode"][-1] == 0
    assert tel["slip"][-1] == 0.0
    assert res.metrics["energy_balance_error"] <= 1e-4


def test_run_is_deterministic():
    cfg = load_config(config_path("mr-servo"))
    scn = _fig_scenario("mr-servo")
    a, b = simulate(cfg, scn), simulate(cfg, scn)
    for col in a.telemetry:
        assert np.array_equal(a.telemetry[col], b.telemetry[col], equal_nan=True), col


def test_clutch_table_inverse_meets_the_forward_law():
    p = Params.from_config(load_config(config_path("mr-servo")))
    ys = np.linspace(p.table_y[0], p.table_y[-1], 57)
    i = current_for_value(p, ys)
    np.testing.assert_allclose([eq.clutch_capacity(p, eq.FLOAT, v) for v in i], ys, rtol=1e-12, atol=1e-12)
    assert current_for_value(p, -5.0) == 0.0 and current_for_value(p, 1e9) == p.i_max


# --- an independent high-accuracy integration of model.md ------------------------------------------
def _reference_solution(prm, tau_sig, c_sig, load_sig, breaks, t_eval, x0):
    """model.md integrated directly (its own lines, not hil.model) by scipy's DOP853 at tight tolerance,
    restarted at every input discontinuity."""
    a, b = prm["a"], 1 - prm["a"]
    M = np.array([[prm["Jm"] + a * a * prm["Jo"], a * b * prm["Jo"]], [a * b * prm["Jo"], prm["Jf"] + b * b * prm["Jo"]]])
    Minv = np.linalg.inv(M)

    def sgn(w):
        return math.tanh(w / prm["weps"])

    def rhs(t, x):
        wm, wf = x
        wo = a * wm + b * wf
        tau = tau_sig(t)
        Tc = c_sig(t) * (wf - wo)
        te = tau - (1 - prm["eta"]) * abs(tau) * sgn(wm)
        Qm = te - prm["bm"] * wm - prm["Tdm"] * sgn(wm)
        Qf = -prm["bf"] * wf - prm["Tdf"] * sgn(wf) - Tc
        Qo = -load_sig(t) - prm["bo"] * wo - prm["Tdo"] * sgn(wo) + Tc
        return Minv @ np.array([Qm + a * Qo, Qf + b * Qo])

    out = np.empty((len(t_eval), 2))
    x = np.array(x0, dtype=float)
    edges = [0.0] + sorted(bk for bk in breaks if 0 < bk < t_eval[-1]) + [t_eval[-1]]
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (t_eval >= lo - 1e-12) & (t_eval <= hi + 1e-12)
        sol = solve_ivp(rhs, (lo, hi), x, method="DOP853", rtol=1e-11, atol=1e-9, t_eval=t_eval[sel])
        out[sel] = sol.y.T
        x = sol.y[:, -1]
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_open_loop_matches_independent_integration(seed):
    """w_m, w_f, w_o within 0.1 % of the peak speed of a tight-tolerance integration of model.md,
    on random parameter sets (viscous clutch, ideal actuators, viscous and Coulomb friction)."""
    rng = np.random.default_rng(seed)
    zs = int(rng.choice([12, 18, 20, 24, 30]))
    zr = zs + 2 * int(rng.integers(8, 30))
    prm = dict(a=zs / (zs + zr), Jm=rng.uniform(1e-4, 1e-3), Jf=rng.uniform(5e-3, 5e-2), Jo=rng.uniform(1e-3, 1e-2),
               bm=rng.uniform(0, 1e-4), bf=rng.uniform(0, 1e-3), bo=rng.uniform(0, 2e-3),
               Tdm=rng.uniform(0, 0.01), Tdf=rng.uniform(0, 0.02), Tdo=rng.uniform(0, 0.05),
               eta=rng.uniform(0.9, 1.0), weps=rng.choice([0.01, 0.05, 0.1]))
    c_hi = rng.uniform(0.5, 3.0)
    data = edited(gear={"z_sun": zs, "z_ring": zr, "efficiency": prm["eta"]},
                  inertia={"motor": prm["Jm"], "flywheel": prm["Jf"], "output": prm["Jo"]},
                  friction={"viscous": {"motor": prm["bm"], "flywheel": prm["bf"], "output": prm["bo"]},
                            "coulomb": {"motor": prm["Tdm"], "flywheel": prm["Tdf"], "output": prm["Tdo"]},
                            "smooth_speed": float(prm["weps"])},
                  motor={"current_loop_tau": 0.0, "torque_max": 50.0, "power_max": 1e6},
                  clutch={"coil_tau": 0.0, "coil_slew": 0.0, "current_max": 2.0, "coupling_min": 0.0,
                          "coupling_max": c_hi, "coupling_table": [[0.0, 0.0], [2.0, c_hi]]})
    cfg = parse_config(data, "random")
    t1, t2, t3 = 0.4, 1.1, 1.6
    tau_pts = [[0.0, 1.0], [t1, 1.8], [t3, -0.5]]
    c_pts = [[0.0, 0.05], [0.5, 0.05], [1.0, 0.9 * c_hi], [1.7, 0.3 * c_hi]]
    load_pts = [[0.0, 0.1], [t2, 0.9]]
    scn = parse_scenario({"name": "ref", "duration": 2.0, "open_loop": {"motor_torque": {"steps": tau_pts},
                          "coupling": {"table": c_pts}}, "load": {"steps": load_pts}}, "ref")
    tel = simulate(cfg, scn).telemetry

    def steps(pts):
        return lambda t: [v for tt, v in pts if tt <= t + 1e-15][-1] if t >= pts[0][0] else 0.0

    def table(pts):
        return lambda t: float(np.interp(t, [p[0] for p in pts], [p[1] for p in pts]))

    ref = _reference_solution(prm, steps(tau_pts), table(c_pts), steps(load_pts),
                              [t1, t2, t3] + [p[0] for p in c_pts], tel["t"], (0.0, 0.0))
    wo_ref = prm["a"] * ref[:, 0] + (1 - prm["a"]) * ref[:, 1]
    peak = max(np.abs(ref).max(), np.abs(wo_ref).max())
    assert peak > 10.0
    for ours, theirs in ((tel["w_m"], ref[:, 0]), (tel["w_f"], ref[:, 1]), (tel["w_o"], wo_ref)):
        assert np.max(np.abs(ours - theirs)) <= 1e-3 * peak  # measured: about 1e-7


def test_one_torque_limit_for_floats_arrays_and_symbols():
    """Fact: the motor's limit min(torque_max, power_max / |w_m|) is one function (equations.torque_limit):
    its float path (the 1 kHz hot path), its numpy and its CasADi forms and the reports' per-sample
    limit agree at every speed, the corner speed power_max / torque_max included."""
    import casadi as ca

    from hil.analysis.metrics import motor_torque_limit as report_limit

    p = Params.from_config(load_config(config_path("paper-viscous")))
    corner = p.P_max / p.tau_max
    w = np.concatenate([np.linspace(-3 * corner, 3 * corner, 2001), [0.0, corner, -corner, 1e-12]])
    floats = np.array([eq.torque_limit(p, eq.FLOAT, float(v)) for v in w])
    assert np.allclose(floats, eq.torque_limit(p, eq.NUMPY, w), rtol=1e-15, atol=0.0)
    assert np.allclose(floats, report_limit(w, p.tau_max, p.P_max), rtol=1e-15, atol=0.0)
    x = ca.SX.sym("w")
    f = ca.Function("lim", [x], [eq.torque_limit(p, eq.casadi_ops(), x)])
    assert np.allclose(floats, [float(f(v)) for v in w], rtol=1e-15, atol=0.0)
    assert floats[-4] == p.tau_max and floats[0] == pytest.approx(p.tau_max / 3)


def test_the_float_table_lookup_is_the_generic_sum_bit_for_bit():
    """Fact: table_value's float path (it stops at the first segment the current does not reach), also with
    the slopes formed once (table_segments), gives the generic piecewise-linear sum exactly, inside, on and
    beyond the breakpoints, for nan and infinities, for the viscous, MR and friction tables."""
    from types import SimpleNamespace

    generic = SimpleNamespace(**vars(eq.FLOAT))  # the same functions, not the FLOAT object: the generic path
    rng = np.random.default_rng(4)
    for name in ("paper-viscous", "mr-servo", "friction-plate"):
        p = Params.from_config(load_config(config_path(name)))
        xs, ys = p.table_x, p.table_y
        segments = eq.table_segments(xs, ys)
        for x in [*rng.uniform(-1.0, 1.3 * xs[-1], 500), *xs, -0.0, 0.0, 3.5, math.inf, -math.inf, math.nan]:
            b = eq.table_value(generic, xs, ys, float(x))
            for a in (eq.table_value(eq.FLOAT, xs, ys, float(x)), eq.table_value(eq.FLOAT, xs, ys, float(x), segments)):
                assert (a != a and b != b) or (a == b and math.copysign(1.0, a) == math.copysign(1.0, b)), (name, x)


def test_the_float_forces_are_the_generic_expressions_bit_for_bit():
    """Fact: effective_torque's and generalized_forces' float paths (the backend's indirections inlined)
    give the generic expressions exactly, signed zeros, infinities and nan included."""
    from types import SimpleNamespace

    generic = SimpleNamespace(**vars(eq.FLOAT))
    p = Params.from_config(load_config(config_path("paper-viscous")))
    rng = np.random.default_rng(5)
    special = [0.0, -0.0, 1e-6, -1e-6, math.inf, -math.inf, math.nan]
    same = lambda a, b: (a != a and b != b) or (a == b and math.copysign(1.0, a) == math.copysign(1.0, b))  # noqa: E731
    for _ in range(3000):
        v = [float(rng.choice(special)) if rng.random() < 0.2 else float(rng.uniform(-400.0, 400.0)) for _ in range(5)]
        assert same(eq.effective_torque(p, eq.FLOAT, v[0], v[1]), eq.effective_torque(p, generic, v[0], v[1])), v
        fast, slow = eq.generalized_forces(p, eq.FLOAT, *v), eq.generalized_forces(p, generic, *v)
        assert all(same(a, b) for a, b in zip(fast, slow)), v
