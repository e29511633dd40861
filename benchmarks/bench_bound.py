"""Benchmark and figures of the optimal-control bound (hil.bound) on the load-pulse experiment:
paper-viscous, load-pulses (9 N m pulses on a 1 N m base), output within +-2 rad/s, periodic, 2 ms grid.

    python benchmarks/bench_bound.py [--drives full,rigid,held] [--band 2] [--window T0,T1] [--coil-lag]
                                     [--energy-cap T [--fixed-start [--end-state W_M,W_F]]] [--out DIR]

Prints per drive the least peak motor torque against the study's figure (field notes, "What the drive can
do at its limit": full 2.8, rigid 8.9, clutch held at coupling_max 8.7 N m) with the 5 % rule, the replay
error, motor energy and clutch heat, and the solve's wall time and iterations (each solve once, no cache:
a median over one run is that run; IPOPT's time on this 2-core shared VM varies 2-4x with the load from other
work; the wall time includes a tiled warm start's one-period solve, hil.bound.warm). --energy-cap T also
solves the least motor energy under a T N m cap and the band (the figure a strategy's energy is held against).
--fixed-start: that energy bound from the scenario's initial state (as a bench run starts), keeping at the end
the start's flywheel speed and kinetic energy, or --end-state's (a compared run's own end). --drives '': none.
--out DIR writes bound.json and bound.png as `hil bound` does.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from hil.bound import solve  # noqa: E402
from hil.config import load_config  # noqa: E402
from hil.scenario import load_scenario  # noqa: E402

STUDY = {"full": 2.8, "rigid": 8.9, "held": 8.7}  # N m, the field notes' least peaks at +-2 rad/s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="paper-viscous")
    ap.add_argument("--scenario", default="load-pulses")
    ap.add_argument("--drives", default="full,rigid,held")
    ap.add_argument("--band", type=float, default=2.0)
    ap.add_argument("--dt", type=float, default=0.002)
    ap.add_argument("--window", default="", help="T0,T1: only that part of the scenario (periodic)")
    ap.add_argument("--coil-lag", action="store_true")
    ap.add_argument("--energy-cap", type=float, default=None)
    ap.add_argument("--fixed-start", action="store_true", help="the energy bound from the scenario's initial state")
    ap.add_argument("--end-state", default="", help="W_M,W_F: the end reserve of a compared run (with --fixed-start)")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, load average "
          f"{os.getloadavg()[0]:.1f}; shared VM: solve times vary 2-4x with other work")
    cfg, scn = load_config(args.config), load_scenario(args.scenario)
    window = tuple(float(v) for v in args.window.split(",")) if args.window else None
    results, ok = [], True
    for d in [d for d in args.drives.split(",") if d]:
        t0 = time.perf_counter()
        r = solve(cfg, scn, band=args.band, drive=d, dt=args.dt, window=window, coil_lag=args.coil_lag, cache=False)
        wall = time.perf_counter() - t0
        results.append(r)
        ref = STUDY.get(d) if args.config == "paper-viscous" and args.scenario == "load-pulses" and args.band == 2.0 \
            else None
        within = "" if ref is None else (f"; study {ref:g} N m: {100 * (r.peak_tau_m / ref - 1):+.1f} % -> "
                                         + ("within 5 %" if abs(r.peak_tau_m / ref - 1) <= 0.05 else "NOT within 5 %"))
        if ref is not None and not (r.ok and abs(r.peak_tau_m / ref - 1) <= 0.05):
            ok = False
        print(f"{d:5s} least peak {r.peak_tau_m:.3f} N m{within}; {r.status}, {r.iterations} iterations, solve "
              f"{r.solve_seconds:.0f} s (wall {wall:.0f} s); replay error {r.replay_error:.1e} rad/s; max |e| "
              f"{r.max_abs_error:.3f} rad/s; motor energy {r.energy_motor:.0f} J, clutch heat "
              f"{r.energy_clutch_heat:.0f} J, peak power {r.peak_motor_power:.0f} W, w_m up to "
              f"{r.peak_motor_speed:.0f} rad/s, w_f {r.flywheel_speed_range[0]:.0f} .. "
              f"{r.flywheel_speed_range[1]:.0f} rad/s (torque limit {r.torque_limit:.2f} N m)"
              + (f"; warm start {r.warm_start}" if r.warm_start else ""))
    if args.energy_cap:
        end = tuple(float(v) for v in args.end_state.split(",")) if args.end_state else None
        t0 = time.perf_counter()
        r = solve(cfg, scn, band=args.band, torque_cap=args.energy_cap, objective="energy", dt=args.dt, window=window,
                  coil_lag=args.coil_lag, cache=False, periodic=not args.fixed_start, end_state=end)
        wall = time.perf_counter() - t0
        results.append(r)
        print(f"least motor energy under {args.energy_cap:g} N m and +-{args.band:g} rad/s: {r.energy_motor:.0f} J "
              f"(clutch heat {r.energy_clutch_heat:.0f} J, peak {r.peak_tau_m:.3f} N m); {r.status}, "
              f"{r.iterations} iterations, {r.solve_seconds:.0f} s (wall {wall:.0f} s); replay error {r.replay_error:.1e}; "
              f"{'periodic' if r.periodic else 'fixed start'}{', end reserve of ' + args.end_state if end else ''}, "
              f"coil {'lag' if r.coil_lag else 'ideal'}; ok {r.ok}"
              + (f"; warm start {r.warm_start}" if r.warm_start else ""))
    if args.out:
        from hil.bound.plot import trajectories

        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "bound.json"), "w", encoding="utf-8") as fh:
            json.dump([r.summary() for r in results], fh, indent=2)
        trajectories([r for r in results if r.objective == "peak"], os.path.join(args.out, "bound.png"),
                     f"bound: {scn.name} on {cfg.name}, +-{args.band:g} rad/s")
        print(f"written: {args.out}/bound.json, {args.out}/bound.png")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
