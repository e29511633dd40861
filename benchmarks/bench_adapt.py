"""Benchmark of the adaptation (issue 24): a drive that drifts from its config while it runs, tracked by the
service's adaptive Kalman filter (hil.service.estimator, service.adaptation), against the controller that
keeps the config (adaptation off) and against an oracle given the true drifted law.

    python benchmarks/bench_adapt.py                           # clutch x0.7 and friction x1.5, all three pairs
    python benchmarks/bench_adapt.py --pairs paper-viscous --strategies predictive,energy_shaping --drifts clutch
    python benchmarks/bench_adapt.py --no-drift                # the estimates on an undrifted drive
    python benchmarks/bench_adapt.py --no-drift --no-heat      # ... whose clutch heat does not fade it either
    python benchmarks/bench_adapt.py --friction-excitation     # friction x1.5 on the run that tells it

The run: 60 s of Exp 1/5 style running (Exp 1's quasi-periodic reference and load regimes, Exp 5's plateaus
and transitions, in turn), through CAN in lockstep (the bench's direct transport, M-method encoders), with
the scenario fault ``{kind: clutch_drift, factor: 0.7, start: 0, end: 60}`` (the virtual plant's clutch
table scaled linearly from 1 to 0.7) or ``{kind: friction_drift, factor: 1.5, ...}`` (every shaft's friction).
Per pair and strategy, three controllers on the same drifting plant:

* ``off``: service.adaptation off, the service as before: the filter and the strategies on the config;
* ``on``: service.adaptation on: the filter estimates the factors, the strategies run on them;
* ``oracle``: the same channel given the truth: every adaptation_period the strategies get the plant's
  drift factors from the scenario's schedule (and the filter predicts with them), instead of the estimates.
  (The plant's own clutch heat moves its law by under 1 % in these runs; the oracle does not have it.)

Printed: the true RMS tracking error (w_ref - the plant's true w_o, after the first 0.5 s) of each, the
ratio on / oracle (the goal: <= 1.2), the factor's estimate against the truth at the end and its largest
error over the last 20 s where the data excited it (the rows where the estimate moved: the goal, within 5 %
after its excitation; an unexcited factor holds while the truth drifts on), its standard deviation, and the
wall time of each run. ``--no-drift``: the factors' largest distance from 1 after the first second (the goal:
within 2 %) on the undrifted drive. Figures from a shared, noisy 2-core VM for the wall times; the
tracking and estimates are deterministic (lockstep).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

import hil.cli_common  # noqa: E402,F401  (first: the process set-up of `hil experiments`, one BLAS thread)

PAIRS = ("paper-viscous", "mr-servo", "friction-plate")
DURATION = 60.0


def scenario_data(drift: str | None, duration: float = DURATION) -> dict:
    """Exp 1 / Exp 5 style running for ``duration`` s: Exp 1's quasi-periodic speed (40 rad/s mean, amplitude
    and frequency slowly modulated) then Exp 5's plateaus and raised transitions, alternating every 15 s;
    the load in regimes of 0.5 .. 2 N m with a low-frequency disturbance. ``drift``: clutch (x0.7) or
    friction (x1.5) from 0 to the end."""
    ref = []
    load = []
    t = 0.0
    k = 0
    while t < duration - 1e-9:
        if k % 2 == 0:  # Exp 1: 40 + A sin(2 pi f t), sampled every 25 ms
            n = 600
            for j in range(n):
                tj = t + 15.0 * j / n
                A = 10.0 + 10.0 * (j / n)
                ref.append([round(tj, 6), 40.0 + A * math.sin(2 * math.pi * 0.4 * (tj - t))])
        else:  # Exp 5: plateaus 30 / 60 / 40 / 70 joined by 0.75 s transitions
            for dt, w in ((0.0, 40.0), (1.0, 30.0), (4.0, 30.0), (4.75, 60.0), (8.0, 60.0), (8.75, 40.0),
                          (11.0, 40.0), (11.75, 55.0), (14.9, 40.0)):
                ref.append([round(t + dt, 6), w])
        for dt, L in ((0.0, 0.5), (2.5, 0.5), (3.5, 1.5), (7.5, 1.5), (8.5, 0.8), (12.0, 0.8), (13.0, 2.0)):
            load.append([round(t + dt, 6), L])
        t += 15.0
        k += 1
    data = {"name": f"adapt-{drift or 'none'}", "duration": duration, "initial": {"w_m": 40.0, "w_f": 40.0},
            "reference": {"table": ref},
            "load": {"sum": [{"table": load}, {"noise": {"std": 0.1, "cutoff_hz": 0.5, "seed": 1}}]}}
    if drift == "clutch":
        data["faults"] = [{"kind": "clutch_drift", "factor": 0.7, "start": 0.0, "end": duration}]
    elif drift == "friction":
        data["faults"] = [{"kind": "friction_drift", "factor": 1.5, "start": 0.0, "end": duration}]
    return data


def truth_of(scn, t: float) -> tuple[float, float, float]:
    """The plant's (clutch, motor friction, flywheel friction) factors at t by the scenario's drift faults."""
    c = f = 1.0
    for d in scn.faults:
        if d.kind == "clutch_drift":
            c *= d.drift(t)
        elif d.kind == "friction_drift":
            f *= d.drift(t)
    return c, f, f


def oracle_estimator(scn, period: float):
    """A Kalman subclass whose adapted() is the truth: the oracle (with service.adaptation_deadband 0 the
    adaptation hands it to the strategies and to the filter, Kalman.use, once it has held for SETTLE)."""
    from hil.service import estimator as est_mod

    base = est_mod.Kalman

    class Oracle(base):
        def adapted(self):
            if not self.ready:
                return None
            return truth_of(scn, self.cycle * period), (0.0, 0.0, 0.0)

    return Oracle


def run_one(cfg_name: str, strategy: str, drift: str | None, mode: str, heat: bool = True) -> dict:
    from dataclasses import replace

    import numpy as np

    from hil.bench.can_backend import run_can
    from hil.config import load_config
    from hil.scenario import parse_scenario
    from hil.service import estimator as est_mod

    cfg = load_config(cfg_name)
    if not heat:  # the clutch's own heat off, in the plant and the controller: its law is the config's, always
        cfg = replace(cfg, clutch_heat=replace(cfg.clutch_heat, enabled=False))
    cfg = replace(cfg, service=replace(cfg.service, adaptation="on" if mode in ("on", "oracle") else mode,
                                       adaptation_deadband=0.0 if mode == "oracle" else cfg.service.adaptation_deadband))
    scn = parse_scenario(scenario_data(drift), source=f"bench_adapt {drift}")
    saved = est_mod.Kalman
    if mode == "oracle":
        est_mod.Kalman = oracle_estimator(scn, cfg.service.period)
    t0 = time.perf_counter()
    try:
        tel, info = run_can(cfg, scn, strategy)
    finally:
        est_mod.Kalman = saved
    wall = time.perf_counter() - t0
    t = tel["t"]
    use = t >= 0.5
    e = tel["w_ref"][use] - tel["w_o_true"][use]
    out = {"rms": float(np.sqrt(np.mean(e * e))), "wall": wall, "fault": info["fault"], "state": info["state"]}
    if mode != "off":
        truth = np.array([truth_of(scn, tk) for tk in t])
        late = t >= t[-1] - 20.0
        for j, name in enumerate(("k_clutch", "k_friction_m", "k_friction_f")):
            k = tel[name]
            rel = k / truth[:, j] - 1.0
            # excited: the rows whose estimate moved since the previous refresh (an unexcited factor holds; the
            # drift of the truth meanwhile is not an error of the estimate's, until the data show it again)
            moved = np.zeros(len(k), dtype=bool)
            moved[1:] = np.diff(k) != 0.0
            sel = late & moved
            out[name] = (float(k[-1]), float(truth[-1, j]),
                         float(np.nanmax(np.abs(rel[sel]))) if sel.any() else float("nan"),
                         float(tel[name + "_sd"][-1]), float(np.nanmax(np.abs(k[t >= 1.0] - 1.0))))
        if drift == "friction":
            out["observability"] = observability(cfg, tel)
    return out


def observability(cfg, tel) -> dict:
    """What the run can tell of the friction (docs/estimator.md). The unknown load takes up every torque along
    (a, b) (the output's friction with it), so the one balance free of it is b Q_m - a Q_f = b tau_e - b F_m +
    a F_f + a T_c: per row (after 1 s, the plant's true speeds and clutch torque, the config's friction) the
    shares b F_m and a F_f, the change a x1.5 on every shaft makes there (0.5 (a F_f - b F_m): the two nearly
    cancel), the clutch factor's uncertainty there (a sd(k_c) |T_c|), the correlation of F_m and F_f over the
    run (near 1: one combination only), and the rows where the filter's friction gate is open (the clutch
    slipping with next to no torque, under 2 % of torque_max, its uncertainty below the shaft's share):
    medians in N m."""
    import numpy as np

    from hil.model import Params

    p = Params.from_config(cfg)
    use = tel["t"] >= 1.0
    w_m, w_f, T_c = tel["w_m_true"][use], tel["w_f_true"][use], tel["T_c_true"][use]
    F_m = p.b_m * w_m + p.T_dm * np.tanh(w_m / p.w_eps)
    F_f = p.b_f * w_f + p.T_df * np.tanh(w_f / p.w_eps)
    unsure = p.a * tel["k_clutch_sd"][use] * np.abs(T_c)
    gate_w = 2.0 * 2.0 * math.pi / (cfg.motor.encoder_cpr * cfg.service.period)
    slips = (np.abs(p.a * (w_f - w_m)) > gate_w) & (np.abs(T_c) <= 0.02 * p.tau_max)
    return {"bF_m": float(np.median(p.b * np.abs(F_m))), "aF_f": float(np.median(p.a * np.abs(F_f))),
            "x1.5": float(np.median(np.abs(0.5 * (p.a * F_f - p.b * F_m)))), "clutch_sd": float(np.median(unsure)),
            "aT_c": float(np.median(p.a * np.abs(T_c))), "corr": float(np.corrcoef(F_m, F_f)[0, 1]),
            "open_m": float(np.mean(slips & (unsure < p.b * np.abs(F_m)))),
            "open_f": float(np.mean(slips & (unsure < p.a * np.abs(F_f))))}


def cost(pairs, strategies, rounds: int, estimator_only: bool = False) -> None:
    """The estimator's time per cycle (bench_control.estimator_run: feedback + commanded inside a lockstep run)
    with adaptation off and on, alternated; then the whole lockstep loop (bench_bench.can_speed, direct
    transport, exp6) per strategy, off and on alternated: x real time (the goal: >= 10x)."""
    from dataclasses import replace

    import numpy as np

    sys.path.insert(0, HERE)
    from bench_bench import can_speed
    from bench_control import estimator_run

    from hil.config import load_config
    from hil.scenario import load_scenario

    print("\nthe estimator's cycle (feedback + commanded, us; median over the run, median of the rounds)")
    for pair in pairs:
        base = load_config(pair)
        got: dict[str, list[float]] = {"off": [], "on": []}
        for _ in range(rounds):
            for mode in ("off", "on"):
                cfg = replace(base, service=replace(base.service, adaptation=mode))
                us, _ = estimator_run(cfg, 3000)
                got[mode].append(float(np.median(us)))
        m_off, m_on = statistics.median(got["off"]), statistics.median(got["on"])
        print(f"  {pair:15s} off {m_off:6.1f} us   on {m_on:6.1f} us   (+{m_on - m_off:.1f} us; rounds "
              f"{', '.join(f'{a:.1f}/{b:.1f}' for a, b in zip(got['off'], got['on']))})", flush=True)
    if estimator_only:
        return
    print("\nthe lockstep loop, direct transport, exp6, paper-viscous (x real time, mean over runs; goal >= 10x)")
    base = load_config("paper-viscous")
    scn = load_scenario("exp6")
    for st in strategies:
        got = {"off": [], "on": []}
        for _ in range(rounds):
            for mode in ("off", "on"):
                cfg = replace(base, service=replace(base.service, adaptation=mode))
                speeds, svc_us, hw_us, p99 = can_speed(cfg, scn, st, 1)
                got[mode].append(statistics.mean(speeds))
        print(f"  {st:15s} off {statistics.median(got['off']):5.1f}x   on {statistics.median(got['on']):5.1f}x   "
              f"(rounds {', '.join(f'{a:.1f}/{b:.1f}' for a, b in zip(got['off'], got['on']))})", flush=True)


def friction_excitation(pairs: list[str]) -> int:
    """Every shaft's friction at 1.5x the config's on the friction excitation run (the clutch released, the motor
    swung, the load alternating: configs/scenarios/friction-excitation.yaml; adaptation monitor): each friction
    factor every 10 s, and when it came, for good, within 5 % of the truth."""
    from hil.bench.can_backend import run_can
    from hil.config import Triple, load_config
    from hil.scenario import load_scenario

    from dataclasses import replace

    import numpy as np

    print("friction x1.5 on every shaft, configs/scenarios/friction-excitation.yaml (60 s, the clutch released; "
          "adaptation monitor): k_friction_m / k_friction_f (sd) against the truth 1.5")
    scn = load_scenario(os.path.join(ROOT, "configs", "scenarios", "friction-excitation.yaml"))
    for pair in pairs:
        cfg = load_config(pair)
        cfg = replace(cfg, service=replace(cfg.service, adaptation="monitor"))
        fr = cfg.friction

        def mul(t):
            return Triple(t.motor * 1.5, t.flywheel * 1.5, t.output * 1.5)

        truth = replace(cfg, friction=replace(fr, viscous=mul(fr.viscous), coulomb=mul(fr.coulomb)))
        t0 = time.perf_counter()
        tel, info = run_can(cfg, scn, "baseline", plant_cfg=truth)
        t = tel["t"]
        marks = [min(int(np.searchsorted(t, m)), len(t) - 1) for m in (10.0, 20.0, 30.0, 40.0, 50.0, t[-1])]
        row = "  ".join(f"{t[j]:.0f} s {tel['k_friction_m'][j]:.3f} / {tel['k_friction_f'][j]:.3f} "
                        f"({tel['k_friction_m_sd'][j]:.3f} / {tel['k_friction_f_sd'][j]:.3f})" for j in marks)
        within = []
        for name in ("k_friction_m", "k_friction_f"):
            bad = np.flatnonzero(~(np.abs(tel[name] - 1.5) <= 0.075))
            within.append("never" if len(bad) and bad[-1] == len(t) - 1 else
                          f"{t[bad[-1] + 1] if len(bad) else t[0]:.1f} s")
        print(f"  {pair:15s} {row}\n      within 5 % for good from: motor {within[0]}, flywheel {within[1]}; "
              f"fault {info['fault']}; wall {time.perf_counter() - t0:.0f} s", flush=True)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", default=",".join(PAIRS))
    ap.add_argument("--strategies", default="predictive")
    ap.add_argument("--drifts", default="clutch,friction")
    ap.add_argument("--no-drift", action="store_true", help="the estimates on the undrifted drive instead")
    ap.add_argument("--no-heat", action="store_true",
                    help="--no-drift: the clutch's own heat off (a friction plate's lining fades above 180 deg C)")
    ap.add_argument("--cost", action="store_true", help="the cycle's cost with adaptation off and on instead")
    ap.add_argument("--rounds", type=int, default=3, help="--cost: A/B rounds")
    ap.add_argument("--estimator-only", action="store_true", help="--cost: the estimator's cycle only")
    ap.add_argument("--friction-excitation", action="store_true",
                    help="friction x1.5 on configs/scenarios/friction-excitation.yaml instead: the estimates over time")
    args = ap.parse_args()
    import logging

    logging.getLogger("hil.service").setLevel(logging.ERROR)
    print(f"machine: {platform.machine()} {platform.python_version()}, {os.cpu_count()} CPUs "
          f"(a shared, noisy VM: wall times vary; tracking and estimates are deterministic)")
    pairs, strategies = args.pairs.split(","), args.strategies.split(",")
    if args.cost:
        cost(pairs, strategies, args.rounds, args.estimator_only)
        return 0
    if args.friction_excitation:
        return friction_excitation(pairs)
    if args.no_drift:
        print("no drift, adaptation on: the factors' largest |k - 1| after 1 s (goal <= 2 %), RMS on / off"
              + ("; the clutch heat off (its law the config's throughout)" if args.no_heat else ""))
        for pair in pairs:
            for st in strategies:
                off = run_one(pair, st, None, "off", heat=not args.no_heat)
                on = run_one(pair, st, None, "on", heat=not args.no_heat)
                ks = "  ".join(f"{n[2:]} {100 * on[n][4]:.1f} %" for n in ("k_clutch", "k_friction_m", "k_friction_f"))
                print(f"  {pair:15s} {st:15s} {ks}   rms off {off['rms']:.4f} on {on['rms']:.4f} "
                      f"({100 * (on['rms'] / off['rms'] - 1):+.2f} %)", flush=True)
        return 0
    goal_ok = True
    for drift in args.drifts.split(","):
        name = {"clutch": "k_clutch", "friction": "k_friction_f"}[drift]
        print(f"\n{drift} drift ({'x0.7' if drift == 'clutch' else 'x1.5'} over {DURATION:g} s): true RMS tracking "
              f"error, rad/s; the estimate at the end vs the truth, its largest error in the last 20 s")
        for pair in pairs:
            for st in strategies:
                r = {m: run_one(pair, st, drift, m) for m in ("off", "on", "oracle")}
                ratio = r["on"]["rms"] / r["oracle"]["rms"]
                k_end, k_true, k_err, k_sd, _ = r["on"][name]
                extra = ""
                if drift == "friction":
                    km = r["on"]["k_friction_m"]
                    o = r["on"]["observability"]
                    extra = (f"; motor friction {km[0]:.3f} (sd {km[3]:.3f})\n      load-free balance (medians, N m): "
                             f"b F_m {o['bF_m']:.4f}, a F_f {o['aF_f']:.4f}, x1.5 on every shaft moves it by "
                             f"{o['x1.5']:.4f}, the clutch's a T_c {o['aT_c']:.3f} known to {o['clutch_sd']:.4f}; "
                             f"corr(F_m, F_f) {o['corr']:.3f}; friction gate open {100 * o['open_m']:.1f} / "
                             f"{100 * o['open_f']:.1f} % of the rows")
                ok = ratio <= 1.2 and all(r[m]["fault"] == "NONE" for m in r)
                goal_ok &= ok
                print(f"  {pair:15s} {st:15s} off {r['off']['rms']:.4f}  on {r['on']['rms']:.4f}  oracle "
                      f"{r['oracle']['rms']:.4f}  on/oracle {ratio:.2f} {'ok' if ok else 'NOT met'}   "
                      f"{name} {k_end:.3f} (true {k_true:.3f}, sd {k_sd:.3f}, excited last 20 s: err <= {100 * k_err:.1f} %)"
                      f"{extra}   wall {r['off']['wall']:.0f}/{r['on']['wall']:.0f}/{r['oracle']['wall']:.0f} s",
                      flush=True)
    print("\ntracking goal (on within 1.2x of the oracle, no fault):", "met" if goal_ok else "NOT met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
