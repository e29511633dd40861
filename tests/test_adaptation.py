"""The adaptation (issue 24): the service's Kalman filter estimates factors on the config's clutch law and
friction (hil.service.estimator), the service reports them and, with service.adaptation on, the strategies
run on them (hil.service.adaptation, Strategy.set_params). Hidden truths: the virtual hardware simulates a
drive whose clutch or friction differs from the config the controller has."""

from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np
import pytest
from rigs import config, scenario

from hil.bench.can_backend import run_can
from hil.config import Triple
from hil.errors import ConfigError

SLIPPING = {"duration": 2.0, "initial": {"w_m": 40.0, "w_f": 40.0},
            "reference": {"quasi_periodic": {"offset": 40.0, "amplitude": 15.0, "frequency_hz": 0.6}},
            "load": {"table": [[0.0, 0.5], [0.8, 0.5], [1.0, 1.5]]}}


def clutch_scaled(cfg, k: float):
    """cfg with its clutch table times k (a viscous clutch's coupling range kept inside the table)."""
    c = cfg.clutch
    tab = tuple((x, k * y) for x, y in c.table)
    hi = max(y for _, y in tab)
    cmax = min(c.coupling_max, hi) if c.type == "viscous" else c.coupling_max
    cmin = min(max(c.coupling_min, tab[0][1]), cmax) if c.type == "viscous" else c.coupling_min
    return replace(cfg, clutch=replace(c, table=tab, coupling_min=cmin, coupling_max=cmax))


def friction_scaled(cfg, k: float):
    fr = cfg.friction

    def mul(t):
        return Triple(t.motor * k, t.flywheel * k, t.output * k)

    return replace(cfg, friction=replace(fr, viscous=mul(fr.viscous), coulomb=mul(fr.coulomb)))


def rms_error(tel, after: float = 0.3) -> float:
    use = tel["t"] >= after
    e = tel["w_ref"][use] - tel["w_o_true"][use]
    return float(np.sqrt(np.mean(e * e)))


@pytest.mark.parametrize("pair", ["paper-viscous", "mr-servo", "friction-plate"])
def test_the_clutch_factor_converges_to_a_hidden_truth_and_the_strategy_runs_on_it(pair):
    """Fact: the clutch torque acts on the flywheel and the output in opposite directions, the load on the
    output only, so with slip and current the filter tells a clutch at 0.7 of its config from the unknown
    load: its factor comes within 3 % of 0.7 in 2 s; with adaptation on the strategy (predictive) runs on it
    and tracks better than with the config's law, whose estimator and strategy both expect 1.43x the coupling."""
    base = config(name=pair, service={"adaptation": "on"})
    truth = clutch_scaled(config(name=pair), 0.7)
    scn = scenario(SLIPPING)
    tel, info = run_can(base, scn, "predictive", plant_cfg=truth)
    assert info["fault"] == "NONE"
    k = tel["k_clutch"]
    assert abs(k[-1] - 0.7) < 0.03 * 0.7, k[-1]
    assert 0.0 < tel["k_clutch_sd"][-1] < 0.03
    off, _ = run_can(replace(base, service=replace(base.service, adaptation="off")), scn, "predictive",
                     plant_cfg=truth)
    assert np.all(np.isnan(off["k_clutch"]))
    assert rms_error(tel) < 0.8 * rms_error(off), (rms_error(tel), rms_error(off))


def test_monitor_reports_the_same_estimate_and_leaves_the_strategy_on_the_config():
    """Fact: monitor runs the same filter (the same factor) but the strategy's clutch map stays the config's:
    its coupling demands turn into the config's currents, so the commands differ from on's."""
    truth = clutch_scaled(config(), 0.7)
    scn = scenario(SLIPPING)
    mon, _ = run_can(config(service={"adaptation": "monitor"}), scn, "energy_shaping", plant_cfg=truth)
    on, _ = run_can(config(service={"adaptation": "on"}), scn, "energy_shaping", plant_cfg=truth)
    assert abs(mon["k_clutch"][-1] - 0.7) < 0.02
    # the same coupling demanded asks 1 / 0.7 the coupling of the config's table with on: more current
    late = on["t"] > 1.0
    assert np.mean(on["i_cmd"][late]) > 1.1 * np.mean(mon["i_cmd"][late])


def test_an_unexcited_factor_holds_instead_of_drifting():
    """Fact: a drive at rest (no slip, no shaft turning) says nothing of the clutch law or the friction: while
    the plant's clutch drifts from 1 to 0.5 of its config (a clutch_drift fault, 0.1 .. 0.6 s) every factor
    and its uncertainty stay exactly where they were (the coil at full current changes nothing); once the
    drive runs under load and the clutch slips, the clutch factor moves to the truth."""
    scn = scenario({"duration": 1.5, "initial": {"w_m": 0.0, "w_f": 0.0},
                    "reference": {"table": [[0.0, 0.0], [0.7, 0.0], [0.9, 30.0]]},
                    "load": {"table": [[0.0, 0.0], [0.7, 0.0], [0.75, 1.5]]},
                    "faults": [{"kind": "clutch_drift", "factor": 0.5, "start": 0.1, "end": 0.6}]})
    tel, info = run_can(config(service={"adaptation": "monitor"}), scn, "baseline")
    assert info["fault"] == "NONE"
    t = tel["t"]
    still = (t > 0.05) & (t < 0.7)
    assert np.all(tel["i_cmd"][still] > 2.9)  # the coil at full current (the baseline's fixed coupling)
    for name in ("k_clutch", "k_friction_m", "k_friction_f"):
        k, sd = tel[name][still], tel[name + "_sd"][still]
        assert np.all(k == 1.0) and np.all(sd == sd[0]), name
    assert abs(tel["k_clutch"][-1] - 0.5) < 0.03  # excited: the truth


def test_the_factors_never_leave_their_physical_bounds():
    """Fact: a clutch far weaker than any drift the filter allows (0.05 of its law; the bound is 0.1) pins the
    factor at its lower bound instead of letting it run below, and no factor leaves its range."""
    from hil.service.estimator import BOUNDS

    truth = clutch_scaled(config(), 0.05)
    tel, _ = run_can(config(service={"adaptation": "monitor"}), scenario(SLIPPING), "baseline", plant_cfg=truth)
    for name, (lo, hi) in zip(("k_clutch", "k_friction_m", "k_friction_f"), BOUNDS):
        k = tel[name][~np.isnan(tel[name])]
        assert np.all((k >= lo) & (k <= hi)), name
    assert tel["k_clutch"][-1] == pytest.approx(BOUNDS[0][0], abs=0.01)


def test_without_drift_the_factors_stay_at_the_config_and_the_run_is_the_same():
    """Fact: on the drive the config describes, the factors stay within 2 % of 1 and the tracking within 1 %
    of adaptation off (the adaptation costs no tracking where there is nothing to adapt)."""
    scn = scenario(SLIPPING)
    on, _ = run_can(config(service={"adaptation": "on"}), scn, "predictive")
    off, _ = run_can(config(service={"adaptation": "off"}), scn, "predictive")
    late = on["t"] > 0.5
    assert np.nanmax(np.abs(on["k_clutch"][late] - 1.0)) < 0.02
    for name in ("k_friction_m", "k_friction_f"):
        assert np.nanmax(np.abs(on[name][late] - 1.0)) < 0.05, name
    assert rms_error(on) == pytest.approx(rms_error(off), rel=0.01)


def test_one_warning_line_when_the_clutch_leaves_its_band(caplog):
    """Fact: a clutch at 0.7 of its config is beyond the 10 % band with its 95 % interval: one warning line
    (run hil identify again), not one per refresh."""
    truth = clutch_scaled(config(), 0.7)
    with caplog.at_level(logging.WARNING, logger="hil.service"):
        run_can(config(service={"adaptation": "monitor"}), scenario(SLIPPING), "baseline", plant_cfg=truth,
                quiet=False)
    lines = [r.getMessage() for r in caplog.records if "adaptation:" in r.getMessage()]
    assert len(lines) == 1 and "clutch law" in lines[0] and "hil identify" in lines[0], lines


def test_every_part_of_a_strategy_gets_the_adapted_model():
    """Fact (the channel): Strategy.set_params rebinds the adapted Params in every part a strategy is made of:
    the predictive solver's model (friction), the load observer's friction, the clutch maps, the viscous
    coupling range shrunk to what the adapted table reaches; a new strategy made of those parts gets it
    without code of its own."""
    from hil.control import make_strategy
    from hil.control.clutch_inverse import ClutchMap
    from hil.control.common import Estimator, resolve_plant
    from hil.control.types import Strategy
    from hil.model import Params

    cfg = config()
    p = Params.from_config(cfg)
    pa = p.replace(table_y=tuple(0.7 * y for y in p.table_y), b_m=2 * p.b_m, T_df=3 * p.T_df)
    s = make_strategy(cfg, 1e-3, "predictive", p=p)
    theta0 = s.solver.theta.copy()
    s.set_params(pa)
    assert s.fallback.est.p is pa and s.cmap.ys == pytest.approx(tuple(0.7 * y for y in p.table_y))
    assert s.c_hi == pytest.approx(0.7 * cfg.clutch.coupling_max) and s.fallback.c_hi == s.c_hi
    names = Params.scalar_names()
    k = names.index("b_m")
    assert s.solver.theta[k] == pytest.approx(2 * theta0[k])
    s.set_params(p)  # back: the config's range again (never derived from the adapted one)
    assert s.c_hi == pytest.approx(cfg.clutch.coupling_max)

    class Buffer(Strategy):  # a strategy of the common parts, no set_params of its own
        def __init__(self):
            self.plant = resolve_plant(cfg, 1e-3, p=p)
            self.est = Estimator(self.plant, 10.0, 0.01)
            self.cmap = ClutchMap(p)

    b = Buffer()
    b.set_params(pa)
    assert b.plant.p is pa and b.est.p is pa and b.cmap.ys == pytest.approx(tuple(0.7 * y for y in p.table_y))
    assert b.plant.c_max == pytest.approx(0.7 * cfg.clutch.coupling_max)

    # the shipped buffer strategy (issue 22): its model, observer, clutch map and coupling range all follow
    buf = make_strategy(cfg, 1e-3, "buffer", p=p)
    buf.set_params(pa)
    assert buf.p is pa and buf.est.p is pa and buf.cmap.ys == pytest.approx(tuple(0.7 * y for y in p.table_y))
    assert buf.c_hi == pytest.approx(0.7 * cfg.clutch.coupling_max)
    buf.set_params(p)
    assert buf.c_hi == pytest.approx(cfg.clutch.coupling_max)


def test_the_adaptation_is_chosen_in_the_config_and_a_bad_choice_is_one_line():
    from hil.config import parse_config
    from conftest import edited

    assert config().service.adaptation in ("off", "monitor", "on")
    for raw, want in ((False, "off"), (True, "on"), ("monitor", "monitor")):  # YAML's bare off / on
        assert config(service={"adaptation": raw}).service.adaptation == want
    with pytest.raises(ConfigError) as err:
        config(service={"adaptation": "sometimes"})
    assert "service.adaptation" in str(err.value) and "off, monitor, on" in str(err.value)
    with pytest.raises(ConfigError) as err:
        config(service={"adaptation": "on", "estimator.kind": "held"})
    assert "service.adaptation" in str(err.value) and "held" in str(err.value)
    # held without the key: the default has nothing to estimate with, no problem
    assert parse_config(edited(service={"estimator.kind": "held"}), source="x").service.adaptation == "off"


def test_adaptdiag_carries_the_estimates_within_its_range():
    """Fact: AdaptDiag (0x740, every 100 ms) carries the factors to 0.1 % (k_clutch) through the DBC; a
    value outside a signal's range is SNA, a standard deviation beyond it the range's top."""
    from hil.protocol.codec import get_codec
    from hil.protocol.messages import AdaptationMode, AdaptDiag
    from hil.service.link import Diagnostics

    codec = get_codec()
    spec = codec.spec("AdaptDiag")
    assert spec.frame_id == 0x740 and spec.cycle_time == 0.1
    d = Diagnostics(codec, None)
    d.adapt = AdaptDiag(AdaptationMode.ON, 0.7034, 0.9, 1.5, 9.0)
    frame = d.adapt_diag()
    assert frame.k_clutch_sd == pytest.approx(0.508) and math.isnan(frame.k_friction_f)
    back = codec.decode(codec.encode(frame))
    assert back.adaptation == AdaptationMode.ON and back.k_clutch == pytest.approx(0.703, abs=6e-4)
    assert back.k_friction_m == pytest.approx(1.5, abs=1e-3) and math.isnan(back.k_friction_f)


@pytest.mark.slow
def test_the_online_factor_converges_to_what_the_identification_fits_from_the_same_run():
    """Fact: the filter and `hil identify` stand on the same equations (hil.model's integrator). On one run of
    identify.yaml's first 41 s (segments A-C: the clutch map excited at every current, slip of both signs)
    on a drive whose clutch is at 0.8 of its config, the online factor at the end is within 1.5 % of the
    offline output-error fit of the clutch table (hil.identify.fit, multiple shooting, the rest of the model
    held at the config's as the filter holds it), and both within 2 % of the truth. (The full fit, which
    frees the inertias and friction too, held c(0) at BASE's, above this truth's, and came out at 0.836;
    it now refits with c(0) scaled as the table: 0.796, docs/estimator.md.)"""
    from hil.config import CLUTCH_TABLE
    from hil.identify import fit as F
    from hil.identify.coil import fit_coil
    from hil.identify.parameters import hold
    from hil.identify.record import from_columns
    from hil.model import Params
    from hil.model.integrator import choose_substeps

    base = config()
    truth = clutch_scaled(base, 0.8)
    scn = replace(scenario("identify"), duration=41.0)
    tel, info = run_can(config(service={"adaptation": "monitor"}), scn, "baseline", plant_cfg=truth)
    assert info["fault"] == "NONE"
    rec = from_columns(tel, base.service.period, "identify-41s")
    p = Params.from_config(base)
    substeps = choose_substeps(p, 1.5 * rec.dt)
    coil = fit_coil(rec, p, substeps)
    thetas = F.parameter_set(p, CLUTCH_TABLE[p.clutch][0])
    for th in thetas:
        if not th.name.startswith("table_y["):
            hold(th, "held at the config's, as the filter holds it")
    prob = F.Problem(rec, p, thetas, coil.i_sim, substeps=substeps, window=5, segment=0.5,
                     cpr=base.motor.encoder_cpr)
    res = F.fit(prob)
    ratios = np.array(res.params.table_y)[1:] / np.array(p.table_y)[1:]  # c(0) is held by the fit (viscous)
    k_offline = float(np.mean(ratios))
    k_online = float(tel["k_clutch"][-1])
    assert abs(k_online / k_offline - 1.0) < 0.015, (k_online, ratios)
    assert abs(k_online - 0.8) < 0.016 and abs(k_offline - 0.8) < 0.016


def test_hil_monitor_shows_the_drift_from_the_config_in_percent():
    """Fact: a listener decodes AdaptDiag and shows each factor's drift from the config (100 (k - 1) %) and
    the clutch factor's 95 % interval; before any AdaptDiag the snapshot says None and the screen has no line."""
    import can

    from hil.console.tui import render
    from hil.console.view import BusView
    from hil.protocol.codec import get_codec
    from hil.protocol.messages import AdaptationMode, AdaptDiag

    codec = get_codec()
    view = BusView(codec, config())
    assert view.snapshot(0.0)["adaptation"] is None
    assert not any(ln.startswith("adaptation") for ln in render(view.snapshot(0.0), None, "test"))
    msg = codec.encode(AdaptDiag(AdaptationMode.MONITOR, 0.703, 0.01, 1.52, 0.98))
    msg.timestamp = 1.0
    assert isinstance(msg, can.Message)
    view.take(msg)
    ad = view.snapshot(1.0)["adaptation"]
    assert ad["mode"] == "MONITOR" and ad["drift_clutch"] == pytest.approx(-29.7, abs=0.06)
    assert ad["drift_friction_m"] == pytest.approx(52.0, abs=0.2) and ad["drift_friction_f"] == pytest.approx(-2.0, abs=0.2)
    line = next(ln for ln in render(view.snapshot(1.0), None, "test") if ln.startswith("adaptation"))
    assert "clutch law -29.7 %" in line and "(95 % +-2.0 %)" in line and "motor +52.0 %" in line


def test_hil_report_plots_the_estimates_over_the_run(tmp_path):
    """Fact: `hil report` of a service log with the adaptation's columns plots each factor over the run with
    its 95 % interval and the warning band, and says where each ended relative to the config."""
    from conftest import config_path

    from hil.analysis.telemetry import write_csv
    from hil.cli import main as hil_main

    truth = clutch_scaled(config(), 0.7)
    tel, _ = run_can(config(service={"adaptation": "monitor"}), scenario(dict(SLIPPING, duration=1.0)), "baseline",
                     plant_cfg=truth)
    csv = str(tmp_path / "run.csv")
    write_csv(csv, tel)
    out = tmp_path / "rep"
    assert hil_main(["report", csv, "--config", config_path("paper-viscous"), "--out", str(out)]) == 0
    assert (out / "log-adaptation.png").stat().st_size > 1000
    text = (out / "report.md").read_text()
    k = tel["k_clutch"][-1]
    assert abs(k - 0.7) < 0.03
    assert "Adaptation (the controller's Kalman filter" in text and f"clutch law {100 * (k - 1):+.1f} %" in text


def test_the_clutch_heat_estimate_follows_the_adapted_law():
    """Fact: the heat estimate's slip power is the clutch law's (hil.service.heat); with on, the adaptation
    hands it the drift besides its own temperature factor: a clutch at 0.7 heats 0.7x at the same slip."""
    from hil.model import Params
    from hil.service.adaptation import Adaptation
    from hil.service.controller import Controller
    from hil.service.reference import ConstantReference

    cfg = config(service={"adaptation": "on"})
    ctrl = Controller(cfg, Params.from_config(cfg), 1e-3, ConstantReference(10.0), strategy="baseline")
    if ctrl.heat is None:
        pytest.skip("the shipped pair has no clutch_heat")

    class Est:  # an estimator that has found the clutch at 0.7 (sd 0.5 %), the friction undetermined
        adapting, ready = True, True
        adapt_row = ()

        def adapted(self):
            return (0.7, 1.0, 1.0), (0.005, 0.2, 0.2)

    ad = Adaptation(cfg, Est(), ctrl, None, 1e-3)
    P0 = ctrl.heat.power(2.0, 5.0)
    for k in range(ad.settle):  # a verdict counts once it held for SETTLE of refreshes
        ad.refresh(k * ad.every)
    assert ctrl.heat.power(2.0, 5.0) == pytest.approx(0.7 * P0, rel=1e-6)
    assert ctrl.cmap.ys == pytest.approx(tuple(0.7 * y for y in ctrl.p.table_y))


def test_the_friction_factors_hold_where_the_load_free_balance_cannot_tell_them():
    """Fact: the unknown load takes up every torque along (a, b), the output's friction with it; the one balance
    free of it, b Q_m - a Q_f = b tau_e - b F_m + a F_f + a T_c, carries the clutch's torque known to
    a sd(k_c) |T_c|, far above the shafts' friction there (about 0.004 N m each; x1.5 on every shaft moves the
    balance by 0.0005 N m, the two shares nearly cancel). So on a slipping, current-carrying drive whose friction
    is 1.5x the config's, the friction factors stay near 1 with their prior's spread (the filter says it does
    not know, and the strategies keep the config's friction), and the clutch factor does not take the friction
    up: it stays at the truth, 1."""
    base = config(service={"adaptation": "monitor"})
    tel, info = run_can(base, scenario(SLIPPING), "predictive", plant_cfg=friction_scaled(config(), 1.5))
    assert info["fault"] == "NONE"
    for name in ("k_friction_m", "k_friction_f"):
        k = tel[name][~np.isnan(tel[name])]
        assert np.max(np.abs(k - 1.0)) < 0.02, (name, k.min(), k.max())
        assert tel[name + "_sd"][-1] > 0.18  # about the prior's 0.2: the data said next to nothing
    assert abs(tel["k_clutch"][-1] - 1.0) < 0.02


def test_the_motor_friction_factor_moves_to_the_truth_where_the_data_separate_it():
    """Fact: with a friction plate released (no current: no clutch torque at all) the load-free balance is the
    shafts' friction and the motor torque alone, and identify.yaml's segment A swings the motor between +-35 %
    of speed_max, both directions, while the flywheel hardly turns: F_m(w_m) changes sign and size apart from
    F_f, so the motor's friction is told apart. Its factor moves from 1 towards the truth 1.5 (past 1.3 in
    9 s, its standard deviation falling from 0.2); the clutch factor, never excited, holds at exactly 1."""
    pair = "friction-plate"
    base = config(name=pair, service={"adaptation": "monitor"})
    scn = replace(scenario("identify"), duration=9.0)
    tel, info = run_can(base, scn, "baseline", plant_cfg=friction_scaled(config(name=pair), 1.5))
    assert info["fault"] == "NONE"
    assert tel["k_friction_m"][-1] > 1.3 and tel["k_friction_m_sd"][-1] < 0.15
    assert np.all(tel["k_clutch"][~np.isnan(tel["k_clutch"])] == 1.0)


def test_hil_identify_says_when_the_held_clutch_drag_leaves_the_friction_at_zero():
    """Fact: `hil identify` holds a viscous clutch's c(0) at BASE's (with two speeds, four dampers make one 2x2
    damping matrix) and lets the b absorb its error, which works only while the b stay >= 0. A clutch drifted to
    0.8 of its whole law (c(0) included) drags less than BASE's c(0): the fit leaves b_m and b_o at 0 and biases
    the table (0.84) and J_m (+62 %) (docs/identification.md); the identification says so in one note, says
    nothing where the b are inside their range, and refits once with c(0) scaled as the table came out (an
    eddy-current clutch's drag and coupling are one rotor's conductivity): here 0.8 x BASE's c(0)."""
    from hil.config import CLUTCH_TABLE
    from hil.identify.parameters import parameter_set
    from hil.identify.pipeline import _drag_from_table, _held_damper_note
    from hil.model import Params
    from types import SimpleNamespace

    p = Params.from_config(config())
    thetas = parameter_set(p, CLUTCH_TABLE[p.clutch][0])
    assert _held_damper_note(p, thetas, SimpleNamespace(params=p)) == []
    note = _held_damper_note(p, thetas, SimpleNamespace(params=p.replace(b_m=0.0, b_o=0.0)))
    assert len(note) == 1 and note[0].startswith("b_m, b_o fitted at the bound 0") and "c(0)" in note[0]
    weaker = p.replace(b_m=0.0, table_y=tuple(0.8 * y for y in p.table_y))
    assert _drag_from_table(p, thetas, SimpleNamespace(params=weaker)) == pytest.approx(0.8 * p.table_y[0])
    assert _drag_from_table(p, thetas, SimpleNamespace(params=p)) is None  # the b inside their range: no refit
    pf = Params.from_config(config(name="friction-plate"))  # no held damper: nothing to say
    assert _held_damper_note(pf, parameter_set(pf, CLUTCH_TABLE[pf.clutch][0]),
                             SimpleNamespace(params=pf.replace(b_m=0.0))) == []


def test_a_factor_swinging_for_less_than_the_settling_time_neither_warns_nor_is_used(caplog):
    """Fact: a drift takes seconds or more, a start transient of the filter about 0.1 s (friction-plate's clutch
    factor 1.0 -> 0.50 +- 0.07 -> 0.83 +- 0.04 -> 0.99 on exp6 with the buffer strategy): a factor outside the
    band, or determined, for fewer refreshes than SETTLE (0.5 s) gives no warning and no hand-over; held for
    SETTLE it gives one warning and is handed over."""
    from hil.model import Params
    from hil.service.adaptation import SETTLE, Adaptation
    from hil.service.controller import Controller
    from hil.service.reference import ConstantReference

    cfg = config(service={"adaptation": "on"})
    ctrl = Controller(cfg, Params.from_config(cfg), 1e-3, ConstantReference(10.0), strategy="baseline")
    values = []

    class Est:
        adapting, ready = True, True
        adapt_row = ()

        def adapted(self):
            return values[-1]

    ad = Adaptation(cfg, Est(), ctrl, None, 1e-3)
    assert ad.settle * ad.every * 1e-3 == pytest.approx(SETTLE) and ad.settle >= 2
    swing = [((0.5, 1.0, 1.0), (0.07, 0.2, 0.2)), ((0.83, 1.0, 1.0), (0.004, 0.2, 0.2))] * (ad.settle // 2)
    swing += [((1.0, 1.0, 1.0), (0.004, 0.2, 0.2))]
    n = 0
    with caplog.at_level(logging.WARNING, logger="hil.service"):
        for v in swing[:ad.settle - 1] + swing[-1:]:
            values.append(v)
            ad.refresh(n * ad.every)
            n += 1
        assert ad.warnings == 0 and ad.applied == 0 and ctrl.cmap.ys == pytest.approx(ctrl.p.table_y)
        for _ in range(ad.settle):  # the clutch truly at 0.7, determined: SETTLE of refreshes
            values.append(((0.7, 1.0, 1.0), (0.005, 0.2, 0.2)))
            ad.refresh(n * ad.every)
            n += 1
    assert ad.warnings == 1 and ad.applied == 1 and "clutch law is at 70 %" in caplog.text
    assert ctrl.cmap.ys == pytest.approx(tuple(0.7 * y for y in ctrl.p.table_y))


def test_an_undrifted_friction_plate_that_sticks_and_slips_by_turns_keeps_its_factor_within_2_percent():
    """Fact: a friction plate's torque is its capacity times the sign of its slip, so near zero slip, where the
    buffer strategy holds it on exp1 and it sticks and slips by turns, every turn is model error (the filter's
    stick/slip decision a period off the plant's), not evidence on the capacity. The learner takes it up in
    its own speeds (LEARNER_NOISE: they go nowhere) and its clutch factor learns only while the sign of its
    slip is sure (SLIP_SIGMA standard deviations off 0), so on the undrifted plate the factor stays within 2 %
    of 1 (0.9 %; 5.5 % before, 2.3 % with the learner's noise alone, 3.7 % with the sign gate alone), while the
    clutch drift is still learnt
    (test_the_clutch_factor_converges_to_a_hidden_truth_and_the_strategy_runs_on_it)."""
    tel, info = run_can(config(name="friction-plate", service={"adaptation": "monitor"}), scenario("exp1"), "buffer")
    assert info["fault"] == "NONE"
    late = tel["t"] >= 1.0
    k = tel["k_clutch"][late]
    assert np.all(np.isfinite(k)) and np.max(np.abs(k - 1.0)) < 0.02, np.max(np.abs(k - 1.0))
    moved = np.count_nonzero(np.diff(tel["k_clutch_sd"][late]))
    assert moved > 20, moved  # the factor was excited (it learnt), not merely held at its prior


def test_monitor_and_on_without_a_hand_over_are_adaptation_off_bit_for_bit():
    """Fact: the factors are learnt by a filter of their own (hil.service.learner); the control's filter carries
    none and predicts with the config's model until a factor is handed over, so on the drive the config
    describes (the estimates within the dead band) monitor and on command exactly what off does, while their
    learner still reports a determined clutch factor near 1."""
    scn = scenario(SLIPPING)
    runs = {m: run_can(config(service={"adaptation": m}), scn, "predictive")[0] for m in ("off", "monitor", "on")}
    for m in ("monitor", "on"):
        for name in ("tau_cmd", "i_cmd", "T_hat", "w_m_est", "T_L_est", "w_o_true"):
            assert np.array_equal(runs[m][name], runs["off"][name], equal_nan=True), (m, name)
        assert abs(runs[m]["k_clutch"][-1] - 1.0) < 0.02 and runs[m]["k_clutch_sd"][-1] < 0.02


def test_a_factor_is_handed_over_beyond_the_dead_band_and_given_back_under_half_of_it():
    """Fact: with on, a determined factor within service.adaptation_deadband (2 %) of 1 stays the config's
    (estimation noise never moves the control); beyond it the controller and the control's filter
    (Kalman.use) get it; it is given back, the config's exactly, only under half the dead band."""
    from hil.model import Params
    from hil.service.adaptation import Adaptation
    from hil.service.controller import Controller
    from hil.service.reference import ConstantReference

    cfg = config(service={"adaptation": "on"})
    p = Params.from_config(cfg)
    ctrl = Controller(cfg, p, 1e-3, ConstantReference(10.0), strategy="baseline")
    used = []

    class Est:
        adapting, ready = True, True
        adapt_row = ()
        value = 1.0

        def adapted(self):
            return (self.value, 1.0, 1.0), (0.002, 0.2, 0.2)

        def use(self, pa):
            used.append(pa.table_y[-1] / p.table_y[-1])

    est = Est()
    ad = Adaptation(cfg, est, ctrl, None, 1e-3)

    def hold(value):
        est.value = value
        for _ in range(ad.settle + 1):
            ad.refresh(ad.due)

    hold(0.985)  # determined, 1.5 % off: inside the dead band
    assert ad.applied == 0 and used == [] and ctrl.cmap.ys == pytest.approx(p.table_y)
    hold(0.975)  # beyond it: handed over to the strategy and to the filter
    assert ad.applied == 1 and used == [pytest.approx(0.975)]
    hold(0.988)  # back inside, but not under half of it: kept, following the estimate
    assert used[-1] == pytest.approx(0.988) and ad.used[0] == pytest.approx(0.988)
    hold(0.995)  # under half the dead band: the config's again, exactly
    assert used[-1] == 1.0 and ad.used == (1.0, 1.0, 1.0) and ctrl.cmap.ys == pytest.approx(p.table_y)


def test_the_friction_excitation_run_tells_both_shafts_friction_to_within_5_percent():
    """Fact: with the friction plate released (no clutch torque at all) the load-free balance holds the
    motor's and the flywheel's friction alone, and configs/scenarios/friction-excitation.yaml moves w_m and
    w_f apart (the motor swung +-30 % of speed_max, the load alternating +-1.5 N m at another frequency): on a
    plant whose friction is 1.5x the config's on every shaft, both factors end within 5 % of 1.5, each with
    its spread well under the prior's 0.2, while the never-excited clutch factor holds at exactly 1."""
    pair = "friction-plate"
    tel, info = run_can(config(name=pair, service={"adaptation": "monitor"}), scenario("friction-excitation"),
                        "baseline", plant_cfg=friction_scaled(config(name=pair), 1.5))
    assert info["fault"] == "NONE"
    for name in ("k_friction_m", "k_friction_f"):
        assert abs(tel[name][-1] - 1.5) < 0.05 * 1.5, (name, tel[name][-1])
        assert tel[name + "_sd"][-1] < 0.1, (name, tel[name + "_sd"][-1])
    assert np.all(tel["k_clutch"][~np.isnan(tel["k_clutch"])] == 1.0)
