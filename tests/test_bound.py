"""The optimal-control bound (hil.bound) on short problems: each solve is a fraction of a second to a few
seconds of CPU (0.2 s of a load pulse at a 4 ms grid); the load-pulse figures are benchmarks/bench_bound.py's."""

from __future__ import annotations

import pytest

from hil.bound import solve
from hil.bound.nlp import rigid_params
from hil.config import load_config
from hil.errors import HilError, WorkLimitError
from hil.model.params import Params
from hil.scenario import parse_scenario

BAND = 1.0  # rad/s
PULSE = 5.0  # N m, on a 1 N m base, 0.06 .. 0.1 s with 10 ms edges
DT = 0.004  # s


def _pulse(duration: float = 0.2):
    return parse_scenario({"name": "pulse", "duration": duration, "initial": {"w_m": 40.0, "w_f": 40.0},
                           "reference": 40.0,
                           "load": {"table": [[0, 1.0], [0.05, 1.0], [0.06, PULSE], [0.1, PULSE], [0.11, 1.0]]}})


@pytest.fixture(scope="module")
def cfg():
    return load_config("paper-viscous")


@pytest.fixture(scope="module")
def bounds(cfg):
    scn = _pulse()
    return {d: solve(cfg, scn, band=BAND, drive=d, dt=DT, cache=False) for d in ("full", "rigid")}


def test_the_replay_is_a_trajectory_of_the_integrator(bounds):
    """Fact: the NLP's dynamics are the integrator's own substeps, so its optimal commands run on
    hil.model.Integrator reproduce its states at every node (to the solver's tolerance), and the replayed
    run keeps the band."""
    for r in bounds.values():
        assert r.success, r.status
        assert r.replay_error < 1e-6
        assert r.ok
        assert r.max_abs_error <= BAND + 1e-5
        assert r.peak_tau_m <= r.peak_tau_cmd + 1e-9  # the delivered torque lags the command, never exceeds it


def test_releasing_the_clutch_lowers_the_least_peak_far_below_the_rigid_drive(bounds):
    """Fact (the drive's promise): with the clutch free the flywheel takes the pulse (its momentum through the
    planetary), so the least peak motor torque is well below the rigid drive's; the rigid drive can only use
    the band's momentum, so its peak is at least the pulse's mean load less J_total x 2 band over the pulse."""
    full, rigid = bounds["full"], bounds["rigid"]
    assert full.peak_tau_m < 0.7 * rigid.peak_tau_m
    cfg = load_config("paper-viscous")
    p = Params.from_config(cfg)
    J = p.J_m + p.J_f + p.J_o
    # the load above the motor over the pulse window 0.05 .. 0.11 s (1 N m base, 5 N m top, 10 ms edges):
    impulse = (PULSE - 1.0) * 0.05  # N m s above the base
    floor = 1.0 + (impulse - J * 2 * BAND) / 0.06
    assert floor < rigid.peak_tau_m <= PULSE
    # the rigid drive has no clutch to slip: no heat; the full drive pays for its low peak in clutch heat
    assert abs(rigid.energy_clutch_heat) < 1e-6
    assert full.energy_clutch_heat > 1.0


def test_cap_and_band_are_dual(cfg, bounds):
    """Fact: the least max |e| under a cap equal to the least peak for a band is that band (the two problems
    have the same optimum seen from either side)."""
    peak = bounds["rigid"].peak_tau_m  # the rigid drive's: the same duality, a fraction of the full drive's solve
    scn = _pulse()
    at = solve(cfg, scn, band=None, torque_cap=peak, objective="error", drive="rigid", dt=DT, cache=False)
    assert at.ok, at.status
    assert at.peak_tau_cmd <= peak + 1e-6
    assert BAND * 0.97 <= at.max_abs_error <= BAND * 1.03


def test_least_energy_under_a_cap_costs_no_more_than_the_least_peak_trajectory(cfg, bounds):
    """Fact: the least-peak trajectory is feasible for the energy problem at a cap above its peak and the same
    band, so the least motor energy there is no more than its energy (and the cap and band are kept)."""
    full = bounds["full"]
    en = solve(cfg, _pulse(), band=BAND, torque_cap=1.1 * full.peak_tau_m, objective="energy", dt=DT, cache=False)
    assert en.ok, en.status
    assert en.peak_tau_cmd <= 1.1 * full.peak_tau_m + 1e-6
    assert en.max_abs_error <= BAND + 1e-5
    assert en.energy_motor <= full.energy_motor * 1.001


def test_an_answer_is_cached_by_what_it_depends_on(cfg, tmp_path, monkeypatch):
    """Fact: a second identical solve is read from the cache with the same numbers; a different band is not."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    scn = _pulse(0.12)
    a = solve(cfg, scn, band=BAND, drive="rigid", dt=DT)
    b = solve(cfg, scn, band=BAND, drive="rigid", dt=DT)
    assert not a.cached and b.cached
    assert b.peak_tau_m == a.peak_tau_m and (b.trajectories["tau_cmd"] == a.trajectories["tau_cmd"]).all()
    c = solve(cfg, scn, band=1.5 * BAND, drive="rigid", dt=DT)
    assert not c.cached and c.peak_tau_m < a.peak_tau_m


def test_the_rigid_drive_is_the_benchs(cfg):
    """Fact: the bound's rigid drive is the bench's (hil.bench.runner.rigid_drive), number for number."""
    from hil.bench.runner import rigid_drive

    assert rigid_params(Params.from_config(cfg)) == Params.from_config(rigid_drive(cfg))


def test_bad_requests_are_one_line_errors(cfg):
    """Fact: a friction clutch, a missing band or cap, an absurd grid or more work than one solve may take
    are refused with one line naming what was asked."""
    scn = _pulse()
    with pytest.raises(HilError, match="friction"):
        solve(load_config("friction-plate"), scn, band=BAND, cache=False)
    with pytest.raises(HilError, match="--band"):
        solve(cfg, scn, band=None, cache=False)
    with pytest.raises(HilError, match="--torque-cap"):
        solve(cfg, scn, band=BAND, objective="energy", cache=False)
    with pytest.raises(HilError, match="--dt"):
        solve(cfg, scn, band=BAND, dt=0.003, cache=False)
    with pytest.raises(WorkLimitError, match="intervals"):
        solve(cfg, _pulse(60.0), band=BAND, cache=False)


def test_the_command_writes_the_bound_and_its_plot(tmp_path):
    """Fact: `hil bound` solves each drive asked, replays it, writes bound.json (the replayed figures), one CSV
    of trajectories per drive and the PNG, and exits 0 only when every answer is a converged, replayed one;
    a bad argument is one line, exit 2."""
    import json
    import subprocess

    from conftest import config_path, console_script

    scn = tmp_path / "pulse.yaml"
    scn.write_text("name: pulse\nduration: 0.12\ninitial: {w_m: 40.0, w_f: 40.0}\nreference: 40.0\n"
                   "load: {table: [[0, 1.0], [0.05, 1.0], [0.06, 5.0], [0.1, 5.0], [0.11, 1.0]]}\n")
    hil = console_script("hil")
    out = tmp_path / "out"
    env = {**__import__("os").environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    res = subprocess.run([hil, "bound", "--config", config_path("paper-viscous"), "--scenario", str(scn), "--band",
                          "1", "--drive", "rigid,held", "--dt", "0.006", "--out", str(out)],
                         capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    data = json.loads((out / "bound.json").read_text())
    assert set(data["bounds"]) == {"rigid", "held"}
    assert all(b["ok"] and b["max_abs_error"] <= 1.0 + 1e-5 for b in data["bounds"].values())
    assert data["bounds"]["held"]["peak_tau_m"] < data["bounds"]["rigid"]["peak_tau_m"]  # the held clutch slips
    assert (out / "bound_rigid.csv").read_text().startswith("t,")
    assert (out / "bound.png").stat().st_size > 10_000
    bad = subprocess.run([hil, "bound", "--config", config_path("paper-viscous"), "--scenario", str(scn),
                          "--drive", "stiff", "--band", "1", "--out", str(out)], capture_output=True, text=True, env=env)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "--drive" in bad.stderr


def test_the_commands_choices_are_the_bounds():
    """Fact: the command's literal choices (kept there so `hil --help` imports nothing) are hil.bound's."""
    from hil.bound import DEFAULT_DT, OBJECTIVES
    from hil.commands import bound as cmd

    assert cmd.OBJECTIVES == OBJECTIVES and cmd.DEFAULT_DT == DEFAULT_DT


def test_sizing_a_bigger_flywheel_lowers_the_rigid_drives_peak_and_the_full_drive_stays_below(cfg):
    """Fact: on the grid, the rigid drive's least peak falls as its inertia grows (the band's momentum is
    J_total x 2 band), the full drive's is below the rigid drive's at every inertia, and the crossing of
    torque_max is found between the grid points where it lies."""
    from hil.bound.sizing import first_meets, size

    rows = size(cfg, _pulse(0.12), band=BAND, J_f_scales=(0.5, 2.0), coupling_scales=(1.0,), load_scales=(1.0,),
                dt=0.006, cache=False)
    assert all(r["ok"] for r in rows), [r["status"] for r in rows]
    rigid = {r["J_f_scale"]: r["peak_tau_m"] for r in rows if r["drive"] == "rigid"}
    full = {r["J_f_scale"]: r["peak_tau_m"] for r in rows if r["drive"] == "full"}
    assert rigid[2.0] < rigid[0.5]
    assert all(full[k] < rigid[k] for k in rigid)
    tmax = 0.5 * (rigid[0.5] + rigid[2.0])  # a motor between the two: met at J_f x2, crossing in between
    f = next(x for x in first_meets(rows, tmax) if x["drive"] == "rigid")
    assert f["first_J_f_scale"] == 2.0 and 0.5 < f["crossing_J_f_scale"] < 2.0


def test_a_sizing_grid_asking_too_much_is_one_line(cfg):
    """Fact: the work a grid may ask for is bounded: too many points x intervals is refused before any solve."""
    from hil.bound.sizing import plan

    with pytest.raises(WorkLimitError, match="sizing grid"):
        plan(cfg, load_scenario_named("load-pulses"), [0.25, 0.5, 1, 2], [0.5, 1, 2], [1, 1.5], 0.002, None)


def load_scenario_named(name: str):
    from hil.scenario import load_scenario

    return load_scenario(name)


def _runs(**peaks_errors):
    from types import SimpleNamespace

    return {lab: SimpleNamespace(metrics={"peak_tau_m": pk, "max_abs_error": e}) for lab, (pk, e) in peaks_errors.items()}


def test_the_benchs_bound_claims_can_go_either_way(cfg):
    """Fact: the bench's "within 1.5x of the bound" holds only when a full-drive run within the band has a peak
    at most 1.5 x the full drive's least peak (a run outside the band does not count), "the bound is a bound"
    fails when a run within the band comes below its drive's least peak, and a missing bound is not decidable;
    each variant is held against its own drive's bound (rigid, held clutch, full)."""
    from hil.bench.bounds import bound_lines, claims_bound, drive_of
    from hil.scenario import Variant

    vs = (Variant("rigid", "baseline", drive="rigid"), Variant("off", "predictive", exchange=False),
          Variant("full", "predictive"), Variant("buf", "predictive", preview=False))
    assert [drive_of(v, cfg)[0] for v in vs[:3]] == ["rigid", "held", "full"]
    bounds = [{"drive": "full", "coupling": None, "ok": True, "peak_tau_m": 2.8, "energy_motor": 1800.0,
               "energy_clutch_heat": 900.0, "max_abs_error": 2.0, "peak_motor_power": 1400.0,
               "peak_motor_speed": 280.0, "flywheel_speed_min": -43.0, "flywheel_speed_max": 40.0, "replay_error": 1e-9},
              {"drive": "rigid", "coupling": None, "ok": True, "peak_tau_m": 8.9, "energy_motor": 540.0,
               "energy_clutch_heat": 0.0, "max_abs_error": 2.0, "peak_motor_power": 1300.0},
              {"drive": "held", "coupling": cfg.clutch.coupling_max, "ok": True, "peak_tau_m": 8.7,
               "energy_motor": 600.0, "energy_clutch_heat": 10.0, "max_abs_error": 2.0, "peak_motor_power": 1300.0}]
    good = claims_bound(vs, _runs(rigid=(7.2, 3.0), off=(7.2, 2.9), full=(3.6, 1.7)), cfg, bounds, 2.0)
    assert [f.verdict for f in good] == [True, True]
    far = claims_bound(vs, _runs(rigid=(7.2, 3.0), off=(7.2, 2.9), full=(7.2, 1.2)), cfg, bounds, 2.0)
    assert far[0].verdict is False
    outside = claims_bound(vs, _runs(rigid=(7.2, 3.0), off=(7.2, 2.9), full=(3.6, 2.4)), cfg, bounds, 2.0)
    assert outside[0].verdict is False  # a low peak bought with more than the band does not count
    beaten = claims_bound(vs, _runs(rigid=(8.0, 1.9), off=(7.2, 2.9), full=(3.6, 1.7)), cfg, bounds, 2.0)
    assert beaten[1].verdict is False  # the rigid run within the band below the rigid bound: not a bound
    none = claims_bound(vs, _runs(full=(3.6, 1.7)), cfg, [], 2.0)
    assert [f.verdict for f in none] == [None, None]
    text = "\n".join(bound_lines(vs, _runs(rigid=(7.2, 3.0), off=(7.2, 2.9), full=(3.6, 1.7)), cfg, bounds, 2.0))
    assert "| full | full | 3.6 | 2.8 | 1.29 |" in text and "**bound**, rigid" in text


def test_a_fixed_start_keeps_the_reserve_it_started_with(cfg):
    """Fact: from a fixed start (the scenario's speeds, zero torque and current) the optimum ends with the
    flywheel no slower and the kinetic energy no less than at the start, so none of the initial state's
    energy or momentum is spent on the pulse (rigid drive: it converges reliably; see docs/bound.md)."""
    from hil.model import equations as eq

    r = solve(cfg, _pulse(), band=BAND, drive="rigid", dt=DT, periodic=False, cache=False)
    assert r.ok, r.status
    tr = r.trajectories
    assert tr["w_m"][0] == pytest.approx(40.0) and tr["w_f"][0] == pytest.approx(40.0) and abs(tr["tau_m"][0]) < 1e-12
    p = Params.from_config(cfg)
    assert tr["w_f"][-1] >= 40.0 - 1e-6
    E = eq.kinetic_energy(p, tr["w_m"], tr["w_f"])
    assert E[-1] >= E[0] - 1e-6
