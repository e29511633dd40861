"""The bench: runner backends, the paper's experiments (shortened), the sweep, the report's verdicts."""

import io
import json
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np
import pytest

from conftest import config_path, edited, scenario_path
from hil.bench.runner import BenchRun, run, variant_config
from hil.config import parse_config
from hil.errors import HilError
from hil.scenario import Variant, load_scenario


@pytest.fixture(scope="module")
def cfg():
    # the predictive solver evaluated in process: no gcc compile of a new solver in CI
    return parse_config(edited(control={"predictive.compile": "off"}), "paper-viscous (compile off)")


@pytest.fixture(scope="module")
def cfg_file(tmp_path_factory):
    import yaml

    path = tmp_path_factory.mktemp("cfg") / "paper-viscous-nocompile.yaml"
    path.write_text(yaml.safe_dump(edited(control={"predictive.compile": "off"})), encoding="utf-8")
    return str(path)


def test_variant_config_applies_the_control_overrides(cfg):
    v = variant_config(cfg, Variant("x", "predictive", False, 0.5))
    assert v.control.exchange is False and v.control.fixed_coupling == 0.5
    assert variant_config(cfg, Variant("y", "baseline")) is cfg
    with pytest.raises(HilError, match="fixed_coupling = 9: must be within"):
        variant_config(cfg, Variant("z", "baseline", None, 9.0))


@pytest.mark.parametrize("strategy", ["energy_shaping", "predictive"])
def test_a_repeated_run_gives_identical_metrics(cfg, strategy):
    scn = load_scenario(scenario_path("exp6"))
    v = Variant(strategy, strategy)
    a = run(cfg, scn, v, duration_scale=0.3)
    b = run(cfg, scn, v, duration_scale=0.3)
    assert a.metrics == b.metrics
    assert np.array_equal(a.telemetry["w_o"], b.telemetry["w_o"])


def test_open_loop_scenario_runs_offline_and_not_on_can(cfg):
    scn = load_scenario(scenario_path("fig3-5"))
    r = run(cfg, scn, duration_scale=0.1)
    assert r.label == "open loop" and r.metrics["duration"] == pytest.approx(0.6)
    with pytest.raises(HilError, match="open-loop"):
        run(cfg, scn, backend="can")
    with pytest.raises(HilError, match="backend 'tcp'"):
        run(cfg, scn, backend="tcp")


# --- the CAN backend ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("strategy", ["baseline", "energy_shaping", "predictive"])
def test_can_bench_run_matches_simulate_within_encoder_quantisation(cfg, strategy):
    """The same scenario through the service and the virtual hardware over CAN (lockstep) and through
    `hil simulate`: the output speeds agree within one encoder speed quantum (2 pi / (cpr dt))."""
    from hil.sim import simulate

    scn = load_scenario(scenario_path("load-step"))
    sim = simulate(cfg, scn, strategy=strategy).telemetry
    can_run = run(cfg, scn, Variant(strategy, strategy), backend="can")
    tel = can_run.telemetry
    assert len(tel["t"]) == len(sim["t"]) and np.allclose(tel["t"], sim["t"])
    q = 2 * np.pi / (cfg.motor.encoder_cpr * cfg.simulation.dt)
    assert np.max(np.abs(tel["w_o_true"] - sim["w_o"])) < q
    assert np.max(np.abs(tel["w_o"] - sim["w_o"])) < q
    # the tracking from the true speed is as good as the model's own, within the quantum's noise
    assert can_run.metrics["rms_error_true"] < sim_rms(sim) + q / np.sqrt(12)
    assert can_run.info["state"] == "RUNNING" and can_run.info["missed_syncs"] == 0


def test_can_bench_predictive_carries_the_stale_coil_current_forward(cfg):
    """Fact: ClutchFb comes every 10 ms, the coil follows within 5 ms (paper-viscous); the predictive
    strategy carries the measured current forward through the coil model to now, so through CAN it holds
    exp6's overload as offline does: max |w_ref - w_o_true| under 3 rad/s (taking the 10 ms old current
    as the present one made the coupling chatter between its bounds: 8.3 rad/s)."""
    from hil.sim import simulate

    scn = load_scenario(scenario_path("exp6"))
    v = Variant("predictive", "predictive")
    can_run = run(cfg, scn, v, backend="can")
    assert can_run.info["state"] == "RUNNING"
    assert can_run.metrics["max_abs_error_true"] < 3.0
    assert simulate(cfg, scn, strategy="predictive").metrics["max_abs_error"] < 3.0


def sim_rms(tel):
    return float(np.sqrt(np.mean((tel["w_ref"] - tel["w_o"]) ** 2)))


def test_can_bench_run_is_deterministic_and_records_the_bus(cfg, tmp_path):
    scn = load_scenario(scenario_path("load-step"))
    log = tmp_path / "bus.log"
    a = run(cfg, scn, Variant("e", "energy_shaping"), backend="can", duration_scale=0.5,
            can_options={"can_log": str(log)})
    b = run(cfg, scn, Variant("e", "energy_shaping"), backend="can", duration_scale=0.5)
    assert a.metrics == b.metrics
    lines = log.read_text().splitlines()
    assert len(lines) > 4 * 400  # feedback, Sync and DriveCmd every cycle


# --- the experiments ---------------------------------------------------------------------------------------
def test_every_experiment_runs_shortened_and_the_report_is_written(cfg_file, tmp_path):
    from hil.bench.catalog import EXPERIMENTS
    from hil.bench.experiments import run_experiments

    out = tmp_path / "exp"
    err = io.StringIO()
    res = run_experiments(cfg_file, str(out), duration_scale=0.05, sweep=False, jobs=1, stream=err)
    report = (out / "report.md").read_text()
    for e in EXPERIMENTS:
        assert f"## {e.heading}:" in report
    data = json.loads((out / "metrics.json").read_text())
    assert set(data["experiments"]) == {e.key for e in EXPERIMENTS}
    for k in ("exp2", "exp3", "exp4"):
        assert data["experiments"][k]["analyses_run_of"] == "exp1"
        assert data["experiments"][k]["runs"] == data["experiments"]["exp1"]["runs"]
    for key, labels in (("exp1", 7), ("exp5", 4), ("exp6", 4), ("pulses", 5), ("fig3-5", 1), ("fig9-10", 3)):
        runs = data["experiments"][key]["runs"]
        assert len(runs) == labels
        for r in runs.values():
            for m in ("rms_error", "peak_tau_cmd", "violation_indicator", "power_balance_error", "energy_motor",
                      "energy_clutch_heat", "energy_per_travel"):
                assert m in r["metrics"]
    for key, e in data["experiments"].items():  # the baseline PI's clamp: never beyond the motor's torque limit
        for r in e["runs"].values():
            if r["strategy"] == "baseline":
                assert r["metrics"]["peak_tau_cmd"] <= 7.2 + 1e-12, key
    n = 7 + 4 + 4 + 5 + 1 + 3 + len(data["studies"])
    assert "[" in err.getvalue() and f"{n}/{n}" in err.getvalue()  # the progress bar
    # every finding says its rule and whether it can fail; the count leaves the by-construction ones out
    claims = data["claims"]
    assert claims and all({"rule", "numbers", "can_fail", "verdict"} <= set(c) for c in claims)
    by = [c for c in claims if not c["can_fail"]]
    assert by and all(c["verdict"] == "by construction" for c in by)
    counts = data["claim_counts"]
    assert counts["by_construction"] == len(by)
    assert counts["reproduced"] + counts["not_reproduced"] + counts["not_decidable"] == len(claims) - len(by)
    assert res.findings and all(f.verdict in (True, False, None) for _, f in res.findings)
    assert data["tuning"]["all_tuned"] is True and "WARNING" not in report  # the shipped gains: hil tune's
    if res.plot_error == "":
        pngs = os.listdir(out / "plots")
        assert {"exp1-speeds.png", "exp3-flywheel_power.png", "exp4-power_decomposition.png",
                "exp6-motor_torque.png"} <= set(pngs)
        assert "![" in report


def test_verdicts_follow_the_metrics(cfg):
    """A claim's verdict is computed: the same check turns with the numbers."""
    from hil.bench.catalog import experiment
    from hil.bench.claims import Ctx, claims_exp1, claims_exp6

    scn = load_scenario(scenario_path("exp1"))

    def fake(rms_a, rms_b):
        runs = {}
        for v, rms in zip(scn.compare, (rms_a, rms_b, 1.0)):
            runs[v.label] = BenchRun(scn.name, v.label, v.strategy, "offline", {},
                                     {"rms_error": rms, "max_abs_error": 2 * rms}, 0.0)
        return Ctx(experiment("exp1"), cfg, scn.compare, runs)

    assert claims_exp1(fake(0.2, 0.02))[0].verdict is True
    assert claims_exp1(fake(0.2, 0.2))[0].verdict is False
    s6 = load_scenario(scenario_path("exp6"))
    runs = {}
    for v, viol in zip(s6.compare, (0.3, 0.0, 0.0)):
        tel = {"T_L": np.array([1.0, 9.0])}
        runs[v.label] = BenchRun(s6.name, v.label, v.strategy, "offline", tel,
                                 {"violation_indicator": viol, "peak_tau_cmd": 9.0, "peak_tau_m": 7.2,
                                  "saturation_fraction": 0.2, "max_abs_error": 1.0}, 0.0)
    f = {x.claim: x for x in claims_exp6(Ctx(experiment("exp6"), cfg, s6.compare, runs))}
    # the violation indicator is bounded by every strategy's own clamp: reported, never counted
    assert not f["baseline A demands more than the allowable motor torque (violation indicator > 0)"].can_fail
    assert not f["B in full stays within the allowable motor torque over the whole run"].can_fail
    sat = "baseline A and B with the exchange disabled work at the motor's limit during the load peak"
    assert f[sat].can_fail and f[sat].verdict is True
    for lab in runs:
        runs[lab].metrics["saturation_fraction"] = 0.0
    f = {x.claim: x for x in claims_exp6(Ctx(experiment("exp6"), cfg, s6.compare, runs))}
    assert f[sat].verdict is False


def test_the_settling_claim_judges_the_true_error_where_the_bench_has_it(cfg):
    """Fact: on the CAN backend the measured speed is quantised at one encoder count per period (about 1.5
    rad/s at 1 kHz, 4096 counts), 7x the settling band of Figs. 9-10's reference, so whether the measured
    error "ends within the band" says which count the last sample fell on (the same run: native not settled,
    CiA 402 and ODrive settled at 1.99 s; the true error settled at 0.69 s in all three and stayed within
    0.026 rad/s). The claim judges settling_time_true when the run has it, the measured one otherwise (the
    offline backend's exact speeds), and it can fail: a true error that does not settle is NOT reproduced."""
    from hil.bench.catalog import experiment
    from hil.bench.claims import Ctx, claims_fig9_10

    scn = load_scenario(scenario_path("fig9-10"))

    def verdict(metrics):
        runs = {}
        for v in scn.compare:
            t = np.linspace(0.0, 2.0, 201)
            tel = {"t": t, "w_ref": np.full_like(t, 40.0), "w_o": np.full_like(t, 40.0),
                   "w_o_true": np.full_like(t, 40.0), "T_L": np.where(t > 0.5, 2.0, 0.5)}
            runs[v.label] = BenchRun(scn.name, v.label, v.strategy, "can", tel, dict(metrics, final_abs_error=1.42),
                                     0.0)
        return claims_fig9_10(Ctx(experiment("fig9-10"), cfg, scn.compare, runs))[0].verdict

    assert verdict({"settling_time": None, "settling_time_true": 0.69, "final_abs_error_true": 0.01}) is True
    assert verdict({"settling_time": 1.99, "settling_time_true": None, "final_abs_error_true": 0.5}) is False
    assert verdict({"settling_time": 0.7}) is True and verdict({"settling_time": None}) is False  # offline


# --- the sweep ---------------------------------------------------------------------------------------------
def test_apply_point_scales_what_each_axis_names(cfg):
    from hil.bench.robustness import apply_point

    scn = load_scenario(scenario_path("exp6"))
    c, s = apply_point(cfg, scn, {"flywheel_inertia": 0.3, "viscous_friction": -0.2, "load_amplitude": 0.5,
                                  "clutch_bounds": -0.25})
    assert c.inertia.flywheel == pytest.approx(1.3 * cfg.inertia.flywheel)
    assert c.friction.viscous.output == pytest.approx(0.8 * cfg.friction.viscous.output)
    assert c.clutch.coupling_max == pytest.approx(0.75 * cfg.clutch.coupling_max)
    assert c.clutch.table[-1][1] == pytest.approx(0.75 * cfg.clutch.table[-1][1])
    assert s.load(0.8) == pytest.approx(1.5 * scn.load(0.8))
    assert apply_point(cfg, scn, {}) == (cfg, scn)
    with pytest.raises(HilError, match="axis 'mass'"):
        apply_point(cfg, scn, {"mass": 0.1})


def test_grid_levels_and_nominal_point():
    from hil.bench.robustness import default_axes, grid

    assert len(grid(default_axes(3))) == 81
    pts = grid(default_axes(2))
    assert len(pts) == 17 and pts[0] == {a.name: 0.0 for a in default_axes(2)}


def test_sweep_worst_case_is_the_same_serially_and_in_parallel(cfg):
    from hil.bench.robustness import Axis, sweep

    scn = load_scenario(scenario_path("exp6"))
    variants = (Variant("A", "baseline"), Variant("ES", "energy_shaping"))
    axes = (Axis("flywheel_inertia", (-0.3, 0.3)), Axis("load_amplitude", (-0.5, 0.5)))
    from hil.bench.robustness import grid

    pts = grid(axes, include_nominal=False)
    serial = sweep(cfg, scn, variants, pts, axes=axes, jobs=1, duration_scale=0.35)
    import multiprocessing

    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as ex:
        parallel = sweep(cfg, scn, variants, pts, axes=axes, executor=ex, duration_scale=0.35)
    assert serial.worst == parallel.worst
    assert serial.metrics == parallel.metrics
    # the load peak is the worst case of the baseline's peak demand
    assert serial.worst["A"]["peak_tau_cmd"]["point"]["load_amplitude"] == 0.5


def test_sweep_shares_one_predictive_solver_per_structure_over_the_grid(cfg, monkeypatch):
    """The predictive solver is keyed by (N, substeps, coil lag, compile mode) only, the model's numbers
    being run-time parameters: the whole default grid of exp6 needs one, built once before the tasks run,
    in the config's compile mode unless the sweep is told otherwise."""
    import hil.bench.robustness as sw
    from hil.bench.warmup import solver_structure, warm_up
    from hil.control import rti

    scn = load_scenario(scenario_path("exp6"))
    pts = sw.grid(sw.default_axes())
    tasks = [sw.SweepTask(k, cfg, scn, v, tuple(sorted(p.items()))) for k, p in enumerate(pts) for v in scn.compare]
    keys = {solver_structure(*t.solver_run()) for t in tasks} - {None}
    assert keys == {(20, 2, True, "off")}  # cfg: compile off; None = the config's mode
    assert {solver_structure(*replace(t, predictive_compile="auto").solver_run()) for t in tasks} - {None} \
        == {(20, 2, True, "auto")}
    built = []
    real = rti.solver_function
    monkeypatch.setattr(rti, "solver_function", lambda *key: built.append(key) or real(*key))
    solvers = warm_up(t.solver_run() for t in tasks)
    assert built == [(20, 2, True, "off")]
    assert solvers == [{"horizon": 20, "substeps": 2, "coil_lag": True, "compile": "off", "compiled": False,
                        "note": "compile: off", "tasks": 2 * len(pts)}]


def test_can_backend_warm_up_builds_the_solver_of_the_service_rate(cfg, monkeypatch):
    """Fact: on the CAN backend the strategy runs at service.rate_hz, not simulation.dt; the warm-up builds
    that solver structure (here 250 Hz: a 4x longer stage needs 5 RK4 substeps, not 2), so parallel workers
    find it built instead of compiling it side by side."""
    import hil.bench.robustness as sw
    import hil.control.rti as rti
    from hil.bench.experiments import RunTask
    from hil.bench.warmup import solver_structure, warm_up
    from hil.control import make_strategy
    from hil.model import Params

    slow = replace(cfg, service=replace(cfg.service, rate_hz=250.0))
    scn = load_scenario(scenario_path("exp6"))
    pred = [v for v in scn.compare if v.strategy == "predictive"]
    can = [sw.SweepTask(0, slow, scn, v, (), backend="can") for v in pred]
    assert {solver_structure(*t.solver_run()) for t in can} == {(20, 5, True, "off")}
    assert {solver_structure(*replace(t, backend="offline").solver_run()) for t in can} == {(20, 2, True, "off")}
    built = []
    real = rti.solver_function
    monkeypatch.setattr(rti, "solver_function", lambda *key: built.append(key) or real(*key))
    warm_up(t.solver_run() for t in [RunTask(slow, scn, v, "can", 1.0) for v in pred])
    assert set(built) == {(20, 5, True, "off")}
    assert make_strategy(slow, 1.0 / 250.0, "predictive", p=Params.from_config(slow)).solver.layout.substeps == 5


# --- analysis on logs, CLI ---------------------------------------------------------------------------------
def test_plots_and_report_work_on_a_telemetry_csv(cfg, tmp_path):
    pytest.importorskip("matplotlib")
    from hil.analysis.plots import PLOTS
    from hil.analysis.report import telemetry_report
    from hil.analysis.telemetry import read_csv, write_csv

    r = run(cfg, load_scenario(scenario_path("load-step")), Variant("b", "baseline"), duration_scale=0.3)
    keep = ("t", "w_ref", "w_m", "w_f", "w_o", "tau_cmd", "tau_m", "c_cmd", "i_cmd", "i_clutch", "T_c", "T_L",
            "E", "P_motor", "P_load", "P_clutch", "P_fw")  # a real log has the contract's columns only
    write_csv(str(tmp_path / "log.csv"), {k: r.telemetry[k] for k in keep})
    tel = read_csv(str(tmp_path / "log.csv"))
    path = telemetry_report({"service log": tel}, str(tmp_path / "rep"), cfg.motor.torque_max, cfg.motor.power_max)
    text = open(path).read()
    assert "`rms_error`" in text and "service log" in text
    for kind in PLOTS:
        assert os.path.getsize(tmp_path / "rep" / f"log-{kind}.png") > 1000


def test_cli_experiments_errors_are_one_line():
    out = subprocess.run([sys.executable, "-m", "hil.cli", "experiments", "--out", "/tmp/x", "--jobs", "0"],
                         capture_output=True, text=True)
    assert out.returncode == 2 and out.stderr.strip() == "hil experiments: --jobs 0: must be >= 1"
    out = subprocess.run([sys.executable, "-m", "hil.cli", "experiments", "--out", "/tmp/x", "--only", "exp9"],
                         capture_output=True, text=True)
    assert out.returncode == 2 and "experiment 'exp9': must be one of" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_cli_bench_offline_writes_the_contract_files(cfg_file, tmp_path):
    out = subprocess.run([sys.executable, "-m", "hil.cli", "bench", "--config", cfg_file, "--scenario",
                          scenario_path("step"), "--backend", "offline", "--strategy", "baseline", "--out",
                          str(tmp_path), "--duration-scale", "0.2"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "telemetry.csv").exists()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["run"]["backend"] == "offline" and "violation_indicator" in m
    assert m["run"]["tuned"] is True and "WARNING" not in out.stdout  # the shipped gains: hil tune's


def test_progress_bar_plain_text():
    """Fact: off a terminal the bar writes one line per 10 % and a full bar at the end."""
    from hil.bench.progress import Progress

    s = io.StringIO()
    p = Progress(20, stream=s)
    for _ in range(20):
        p.step("x")
    lines = s.getvalue().splitlines()
    assert lines[-1].startswith("[" + "#" * 30 + "] 20/20") and len(lines) <= 11


def _schedule(costs, workers, pace, warm_up):
    """Completion times of tasks run costliest first by `workers` parallel workers (list scheduling), each
    taking pace x its cost, after a warm-up: [(time, cost)] in completion order."""
    free = [warm_up] * workers
    done = []
    for c in sorted(costs, reverse=True):
        k = min(range(workers), key=free.__getitem__)
        free[k] += pace * c
        done.append((free[k], c))
    return sorted(done)


def _first_estimate(costs, workers, old=False, pace=3.0, warm_up=20.0):
    """(first estimate of the seconds left, the true seconds left then) of a Progress fed the schedule;
    old: as the bar did before, every step alike and the warm-up counted."""
    from hil.bench.progress import Progress

    now = [0.0]
    bar = Progress(len(costs), enabled=False, cost=None if old else sum(costs), workers=1 if old else workers,
                   clock=lambda: now[0])
    now[0] = warm_up
    if not old:
        bar.start_work()
    events = _schedule(costs, workers, pace, warm_up)
    for t, c in events:
        now[0] = t
        bar.step(cost=None if old else c)
        if bar.eta is not None:
            return bar.eta, events[-1][0] - t
    raise AssertionError("no estimate")


def test_progress_estimate_weighs_the_steps_by_their_expected_cost():
    """Fact: the time left is the pace so far applied to the expected cost still to run, not to the number of
    steps: for the experiments' shape (a few long runs first, then a sweep of hundreds of short ones, on 2
    workers, after a 20 s warm-up) the first estimate is within 2x of the true time left, where counting
    steps was off by more than 10x (the "9092 s left" of a 30 s run); no estimate before each worker has
    finished a step, and the warm-up does not count into the pace."""
    from hil.bench.progress import time_left
    from hil.bench.runner import expected_cost

    exps = [expected_cost(s, "offline", d) for s, d in
            [("predictive", 6), ("energy_shaping", 6), ("baseline", 6), ("predictive", 5), ("predictive", 5),
             ("baseline", 5), ("predictive", 1.5), ("predictive", 1.5), ("baseline", 1.5)]]
    sweep = [expected_cost(s, "offline", 1.5) for s in ("baseline", "predictive", "predictive")] * 81
    for workers in (1, 2):
        eta, truth = _first_estimate(exps + sweep, workers)
        assert 0.5 * truth <= eta <= 2.0 * truth, (workers, eta, truth)
        eta, truth = _first_estimate(exps + sweep, workers, old=True)
        assert eta > 10 * truth, (workers, eta, truth)
    assert time_left(1.0, 10.0, 5.0, steps_done=1, workers=2) is None
    assert time_left(2.0, 10.0, 5.0, steps_done=2, workers=2) == pytest.approx(20.0)
    assert time_left(0.0, 10.0, 5.0, steps_done=3, workers=2) is None
    assert expected_cost("predictive", "offline", 6) > expected_cost("energy_shaping", "offline", 6) \
        > expected_cost("baseline", "offline", 6) and expected_cost("baseline", "can", 1) > expected_cost(
            "predictive", "offline", 1)


def test_hil_without_firmware_sim_runs_offline_and_refuses_can_in_one_line(cfg_file, tmp_path):
    """The controller side works where firmware_sim is absent; the CAN backend says what is missing."""
    code = ("import sys; sys.modules['firmware_sim'] = None\n"
            "from hil.cli import main\n"
            "args = ['bench', '--config', sys.argv[1], '--scenario', sys.argv[2], '--out', sys.argv[3],"
            " '--strategy', 'baseline', '--duration-scale', '0.1']\n"
            "assert main(args + ['--backend', 'offline']) == 0\n"
            "raise SystemExit(main(args + ['--backend', 'can']))\n")
    out = subprocess.run([sys.executable, "-c", code, cfg_file, scenario_path("step"), str(tmp_path)],
                         capture_output=True, text=True)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [
        "hil bench: backend can: the virtual hardware (firmware_sim) is not installed on this PC: use --backend "
        "offline, or install the full distribution"]


# --- fairness: mismatch, the rigid drive, the lead statistic, the tuning ----------------------------------
def test_mismatch_keeps_the_controller_on_the_nominal_config(cfg):
    """Fact: in the model-mismatch view the controller keeps the nominal config while the plant is perturbed:
    the baseline holds the nominal coupling_max (2.0) against a plant whose clutch is 25 % weaker; in the
    matched view it is handed the perturbed config and holds that clutch's coupling_max (1.5)."""
    from hil.bench.runner import run
    from hil.bench.robustness import apply_point

    scn = load_scenario(scenario_path("exp6"))
    pcfg, pscn = apply_point(cfg, scn, {"clutch_bounds": -0.25})
    v = Variant("b", "baseline")
    mism = run(cfg, pscn, v, duration_scale=0.02, plant=pcfg).telemetry
    matched = run(pcfg, pscn, v, duration_scale=0.02).telemetry
    assert mism["c_cmd"][0] == pytest.approx(cfg.clutch.coupling_max)
    assert matched["c_cmd"][0] == pytest.approx(pcfg.clutch.coupling_max)


def test_rigid_drive_never_slips_and_has_the_same_inertia(cfg):
    """Fact: the rigid drive (the clutch replaced by a solid coupling) turns as one body: w_m = w_f = w_o
    through a load pulse, with the drive's total inertia (kinetic energy 1/2 J_total w^2)."""
    from hil.bench.runner import rigid_drive, run

    scn = load_scenario(scenario_path("load-pulses"))
    tel = run(cfg, scn, Variant("r", "baseline", drive="rigid"), duration_scale=0.12).telemetry
    assert np.max(np.abs(tel["w_f"] - tel["w_o"])) < 1e-9 and np.max(np.abs(tel["w_m"] - tel["w_o"])) < 1e-9
    J = cfg.inertia.motor + cfg.inertia.flywheel + cfg.inertia.output
    assert tel["E"][-1] == pytest.approx(0.5 * J * tel["w_o"][-1] ** 2, rel=1e-9)
    assert rigid_drive(cfg).inertia == cfg.inertia


def test_lead_interval_tells_a_lead_from_a_lag():
    """Fact: the lag statistic of Exp. 3 finds a signal that moves 0.2 s before another (interval below 0),
    one that moves 0.2 s after it (interval above 0), and its bootstrap interval covers the true shift."""
    from hil.bench.claims import lead_interval

    rng = np.random.default_rng(3)
    t = np.arange(0.0, 12.0, 0.01)
    base = np.convolve(rng.standard_normal(len(t) + 400), np.ones(40) / 40, mode="same")
    x = base[200:200 + len(t)]
    ahead = base[220:220 + len(t)] + 0.05 * rng.standard_normal(len(t))  # y(t) = x(t + 0.2): y leads
    behind = base[180:180 + len(t)] + 0.05 * rng.standard_normal(len(t))
    lag, r, lo, hi = lead_interval(t, x, ahead, n_boot=60)
    assert lag == pytest.approx(-0.2, abs=0.02) and hi < 0 and lo <= -0.2 <= hi + 0.02
    lag, r, lo, hi = lead_interval(t, x, behind, n_boot=60)
    assert lag == pytest.approx(0.2, abs=0.02) and lo > 0


def test_tuning_is_reproducible_and_writes_the_config(cfg, tmp_path):
    """Fact: the tuning is deterministic (the same config and budget give the same gains), never returns a
    worse cost than where it started, and writes its gains into the config's control: section between its
    markers, which the config reader then returns; writing again replaces the block. Its provenance mark is
    the fingerprint of the gains as written, and a budget other than the procedure's is reported."""
    import shutil

    from hil.bench import tuned as D
    from hil.bench import tuning as T
    from hil.config import load_config as load

    kw = dict(budget=5, training=("load-step",))
    a, b = T.tune(cfg, ["baseline"], **kw), T.tune(cfg, ["baseline"], **kw)
    assert a[0].gains == b[0].gains and a[0].cost["J"] <= a[0].start_cost["J"]
    path = tmp_path / "c.yaml"
    shutil.copy(config_path("paper-viscous"), path)
    D.write_gains(str(path), a, 5)
    D.write_gains(str(path), a, 5)
    text = path.read_text()
    assert text.count(T.TUNED_BEGIN) == 1 and text.count(T.TUNED_END) == 1
    c = load(str(path))
    assert c.control.baseline.kp == pytest.approx(a[0].cfg.control.baseline.kp, rel=1e-5)
    # its provenance mark: the fingerprint of the gains as written, with the budget and training it ran
    (name, budget, fp), = [m for m in c.control.tuned if m[0] == "baseline"]
    assert budget == 5 and fp == D.fingerprint(c, "baseline", 5, ("load-step",))
    assert "budget 5, the procedure's is 48" in D.provenance(c)["baseline"]["reason"]


def test_measured_speeds_are_the_encoders_quantum():
    """Fact: the tuning's sensor is the drive's encoder: the measured speed is a whole number of counts per
    period, 2 pi / (cpr dt) = 1.534 rad/s for 4096 counts at 1 kHz, and its mean is the true speed."""
    from hil.bench.tuning import Measured
    from hil.control.types import Command, Feedback, Strategy

    seen = []

    class Echo(Strategy):
        def reset(self):
            pass

        def update(self, fb, ref, t):
            seen.append(fb.w_o)
            return Command(0.0, 0.0)

    m = Measured(Echo(), 4096, 1e-3)
    for k in range(2000):
        m.update(Feedback(10.0, 10.0, 10.0), 0.0, k * 1e-3)
    q = 2 * np.pi / (4096 * 1e-3)
    vals = np.array(seen[1:])
    assert np.allclose(vals / q, np.round(vals / q)) and np.mean(vals) == pytest.approx(10.0, abs=0.01)


def test_a_config_without_tuned_provenance_is_flagged(tmp_yaml, tmp_path):
    """Fact: a comparison is fair only when every strategy's gains are what `hil tune` produced for this pair:
    a config without the marks, or with a gain edited by hand after the tuning, or with the pair's physics
    changed, is flagged per strategy (metrics.json tuning.provenance / all_tuned, a WARNING line in
    report.md and the summary); the shipped pairs carry valid marks. The open-loop run (w_ref = 0) has no
    tracking metrics (null), Fig. 3's redistribution is measured from the clutch's engagement on, and the
    Figures 3-5 experiment of a current-driven clutch runs its clutch_current scenario."""
    from hil.bench.catalog import experiment
    from hil.bench.experiments import run_experiments
    from hil.bench.paper_report import summary_text
    from hil.bench.tuned import provenance
    from hil.config import load_config

    for pair in ("paper-viscous", "mr-servo", "friction-plate"):
        bad = {s: p["reason"] for s, p in provenance(load_config(config_path(pair))).items() if not p["tuned"]}
        assert not bad, f"{pair}: run `hil tune --config configs/{pair}.yaml --write` (docs/tuning.md): {bad}"
    data = edited()
    hand = provenance(parse_config(edited(control={"baseline.ki": 20.0}), "x"))
    assert not hand["baseline"]["tuned"] and "fingerprint differs" in hand["baseline"]["reason"]
    assert hand["energy_shaping"]["tuned"] and hand["predictive"]["tuned"]
    heavier = provenance(parse_config(edited(inertia={"flywheel": 0.02}), "x"))
    assert not any(p["tuned"] for p in heavier.values())
    del data["control"]["tuned"]
    res = run_experiments(tmp_yaml(data), str(tmp_path / "out"), keys=["fig3-5"], sweep=False, jobs=1,
                          progress=False, plots=False, studies=False)
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["tuning"]["all_tuned"] is False
    assert all(not p["tuned"] and "no hil tune mark" in p["reason"] for p in m["tuning"]["provenance"].values())
    assert "WARNING: not a fair comparison" in (tmp_path / "out" / "report.md").read_text()
    assert "WARNING: not a fair comparison" in summary_text(res)
    ol = m["experiments"]["fig3-5"]["runs"]["open loop"]["metrics"]
    assert ol["rms_error"] is None and ol["max_abs_error"] is None and ol["energy_motor"] > 0
    # Fig. 3's "engaging the clutch redistributes the velocities": from the engagement's start (the coupling's
    # first rise, 1.0 s in fig3-5.yaml), where w_m is far ahead of w_f, to the end of the engaged stage
    tel = res.experiments[0].runs["open loop"].telemetry
    f = next(f for f in m["experiments"]["fig3-5"]["findings"] if "redistributes" in f["claim"])
    k = int(np.searchsorted(tel["t"], 1.0))
    assert abs(tel["t"][k] - 1.0) <= 2e-3
    assert f["numbers"]["gap_start"] == pytest.approx(abs(tel["w_m"][k] - tel["w_f"][k]), rel=0.02)
    assert f["numbers"]["gap_start"] > 100 and f["verdict"] == "reproduced"
    assert experiment("fig3-5").file_for("mr") == "fig3-5-current.yaml"
    assert experiment("fig3-5").file_for("viscous") == "fig3-5.yaml"
