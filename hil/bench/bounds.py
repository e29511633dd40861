"""The bench beside the bound (docs/bound.md): for an experiment with a bound (``BOUND_BANDS``: the load-pulse
experiment), the optimal-control bound (hil.bound) of every drive its compare list runs, on the same
(shortened) scenario, each strategy's peak beside its drive's bound in the report, the bounds' numbers in
metrics.json (``bounds``) and two claims whose rules can fail:

* "within X of the bound": some compared strategy on the full drive keeps max |e| within the bound's band
  with a peak motor torque at most ``WITHIN`` x the full drive's least peak;
* "the bound is a bound": no compared run within the band has a peak below ``1 - SLACK`` x its drive's
  least peak (the bound is taken on a 2 ms grid, the runs at 1 ms: SLACK allows that much).

A variant's drive: ``drive: rigid`` -> the rigid drive; the baseline PI or ``exchange: off`` -> the clutch
held at its fixed coupling (control.fixed_coupling, default coupling_max); otherwise the full drive.
Each bound is cached (hil.bound.cache, under the compile cache): the first run pays the solves, every
later one reads them; a solve may take MAX_ITER iterations (the cold cost bounded: the --quick scenario's
full drive, from its load period's optimum tiled (hil.bound.warm), converges in 50 after the period's 60; one
that does not is reported not solved and its claims not decidable). Below ``MIN_SCALE`` of the durations
(the tests' smoke runs) the bound is not taken and the report says so.
"""

from __future__ import annotations

from collections.abc import Sequence

from hil.analysis.report import Finding
from hil.config import Config
from hil.scenario import Scenario, Variant

BOUND_BANDS = {"pulses": 2.0}  # experiment key -> the band (rad/s) its bound is taken at
WITHIN = 1.5  # the "within X of the bound" claim's factor on the full drive's least peak
SLACK = 0.03  # a run may come this fraction below its drive's bound before "the bound is a bound" fails
MAX_ITER = 600  # IPOPT iterations a bench solve may take (the cold cost bounded; not converged -> not decidable)
MIN_SCALE = 0.5  # below this duration scale (smoke runs) no bound is taken
SOURCE = "issue 22 (the optimal-control bound, hil bound)"


def drive_of(v: Variant, cfg: Config) -> tuple[str, float | None]:
    """(bound drive, held coupling) of a compared variant."""
    if v.drive == "rigid":
        return "rigid", None
    exchange = cfg.control.exchange if v.exchange is None else v.exchange
    if v.strategy == "baseline" or not exchange:
        c = v.fixed_coupling if v.fixed_coupling is not None else cfg.control.fixed_coupling
        return "held", c if c is not None else cfg.clutch.coupling_max
    return "full", None


def bound_jobs(cfg: Config, scn: Scenario, key: str) -> list[tuple]:
    """The solves an experiment's bound needs: (cfg, scn, band, drive, coupling), one per distinct drive."""
    band = BOUND_BANDS[key]
    seen: dict[tuple, tuple] = {}
    for v in scn.compare:
        if v.ablation:
            continue
        d = drive_of(v, cfg)
        seen.setdefault(d, (cfg, scn, band, d[0], d[1]))
    return list(seen.values())


def bound_task(job: tuple) -> dict:
    """One solve (a worker's task: plain arguments in, a JSON-ready summary out)."""
    from hil.bound import solve

    cfg, scn, band, drive, coupling = job
    try:
        r = solve(cfg, scn, band=band, drive=drive, coupling=coupling, max_iter=MAX_ITER)
    except Exception as exc:  # noqa: BLE001 - a failed solve is reported, never a lost experiment
        return {"drive": drive, "coupling": coupling, "ok": False, "status": f"{type(exc).__name__}: {exc}"}
    return {**r.summary(), "coupling": coupling}


def _key(drive: str, coupling: float | None) -> str:
    return drive if coupling is None else f"{drive} ({coupling:g} N m s/rad)"


def claims_bound(variants: Sequence[Variant], runs: dict, cfg: Config, bounds: Sequence[dict],
                 band: float) -> list[Finding]:
    """The two claims of the module docstring, for whichever strategies the experiment compares."""
    from hil.bench.claims.base import _metric

    by = {_key(b["drive"], b.get("coupling")): b for b in bounds}
    main = [v for v in variants if not v.ablation and v.label in runs]
    full = by.get("full")
    out = []
    if full is None or not full.get("ok"):
        why = "no full-drive bound" if full is None else f"the full drive's bound did not solve ({full.get('status')})"
        out.append(Finding(f"a strategy keeps the motor's peak torque within {WITHIN:g}x of the bound", why, None,
                           source=SOURCE, rule=f"some full-drive run with max |e| <= {band:g} rad/s has peak tau_m <= "
                                               f"{WITHIN:g} x the full drive's least peak"))
    else:
        T = full["peak_tau_m"]
        rows = [(v.label, _metric(runs[v.label].metrics, "peak_tau_m"), _metric(runs[v.label].metrics, "max_abs_error"))
                for v in main if drive_of(v, cfg)[0] == "full"]
        inside = [(lab, pk) for lab, pk, e in rows if e <= band]
        best = min(inside, key=lambda r: r[1]) if inside else None
        ok = best is not None and best[1] <= WITHIN * T
        seen = "; ".join(f"{lab}: peak {pk:.3g} N m ({pk / T:.2f}x), max |e| {e:.3g} rad/s" for lab, pk, e in rows)
        out.append(Finding(
            f"a strategy keeps the motor's peak torque within {WITHIN:g}x of the bound",
            f"the full drive's least peak within +-{band:g} rad/s is {T:.3g} N m (motor energy {full['energy_motor']:.0f} "
            f"J, clutch heat {full['energy_clutch_heat']:.0f} J); {seen or 'no full-drive run'}", ok, source=SOURCE,
            rule=f"some full-drive run with max |e| <= {band:g} rad/s has peak tau_m <= {WITHIN:g} x the full drive's "
                 "least peak",
            numbers={"bound_peak_tau_m": T, **{f"{lab}_peak_tau_m": pk for lab, pk, _ in rows},
                     **{f"{lab}_max_abs_error": e for lab, _, e in rows}}))
    # the bound is a bound: no run within the band below it
    checked, beats, missing = [], [], []
    for v in main:
        b = by.get(_key(*drive_of(v, cfg)))
        if b is None or not b.get("ok"):
            missing.append(v.label)
            continue
        pk, e = _metric(runs[v.label].metrics, "peak_tau_m"), _metric(runs[v.label].metrics, "max_abs_error")
        if e <= band:
            checked.append((v.label, pk, b["peak_tau_m"]))
            if pk < (1.0 - SLACK) * b["peak_tau_m"]:
                beats.append(v.label)
    verdict = None if not checked else not beats
    out.append(Finding(
        "the bound is a bound: no run within the band reaches a lower peak than its drive's least peak",
        ("; ".join(f"{lab}: peak {pk:.3g} against its drive's bound {bt:.3g} N m" for lab, pk, bt in checked)
         or f"no run within +-{band:g} rad/s") + (f"; no bound for {', '.join(missing)}" if missing else ""),
        verdict, source=SOURCE,
        rule=f"every run with max |e| <= {band:g} rad/s has peak tau_m >= {1 - SLACK:g} x its drive's least peak",
        numbers={f"{lab}": {"peak_tau_m": pk, "bound": bt} for lab, pk, bt in checked}))
    return out


def bound_lines(variants: Sequence[Variant], runs: dict, cfg: Config, bounds: Sequence[dict], band: float) -> list[str]:
    """The report's table: each compared strategy beside its drive's bound, then the bounds themselves."""
    from hil.bench.claims.base import _metric

    by = {_key(b["drive"], b.get("coupling")): b for b in bounds}
    L = [f"Beside the bound (hil bound: the least peak motor torque any controller could reach on the same drive "
         f"and load profile, the load known in advance, the output within +-{band:g} rad/s; CasADi + IPOPT on the "
         "integrator's own substeps, 2 ms grid, periodic; docs/bound.md):", "",
         "| run | drive | peak tau_m (N m) | its drive's least peak (N m) | ratio | max \\|e\\| (rad/s) | motor energy (J) "
         "| clutch heat (J) | peak power (W) |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for v in variants:
        if v.ablation or v.label not in runs:
            continue
        m = runs[v.label].metrics
        k = _key(*drive_of(v, cfg))
        b = by.get(k, {})
        T = b.get("peak_tau_m") if b.get("ok") else None
        pk = _metric(m, "peak_tau_m")
        L.append(f"| {v.label} | {k} | {pk:.3g} | {'-' if T is None else f'{T:.3g}'} | "
                 f"{'-' if T is None else f'{pk / T:.2f}'} | {_metric(m, 'max_abs_error'):.3g} | "
                 f"{_metric(m, 'energy_motor'):.0f} | {_metric(m, 'energy_clutch_heat'):.0f} | "
                 f"{_metric(m, 'peak_motor_power'):.0f} |")
    for k, b in by.items():
        if not b.get("ok"):
            L.append(f"| **bound**, {k} | {k} | - | not solved: {b.get('status')} | | | | | |")
            continue
        L.append(f"| **bound**, {k} | {k} | {b['peak_tau_m']:.3g} | {b['peak_tau_m']:.3g} | 1.00 | "
                 f"{b['max_abs_error']:.3g} | {b['energy_motor']:.0f} | {b['energy_clutch_heat']:.0f} | "
                 f"{b['peak_motor_power']:.0f} |")
    L.append("")
    f, r = by.get("full"), by.get("rigid")
    if f and f.get("ok"):
        power = f"its peak motor power {f['peak_motor_power']:.0f} W"
        if r and r.get("ok"):
            power += f" against the rigid drive's optimum's {r['peak_motor_power']:.0f} W"
        L.append(f"The full drive's optimum pays for its low peak in clutch heat ({f['energy_clutch_heat']:.0f} J) and "
                 f"motor energy ({f['energy_motor']:.0f} J); {power}. Its motor runs up to {f['peak_motor_speed']:.0f} "
                 f"rad/s while the flywheel goes {f['flywheel_speed_min']:.0f} .. {f['flywheel_speed_max']:.0f} rad/s "
                 f"(the optimum replayed on the integrator within {f['replay_error']:.1e} rad/s).")
        L.append("")
    return L


def start(exp_results: Sequence, cfg: Config, scale: float, executor=None, take: bool = True) -> list[tuple]:
    """The bounds of the experiments that have one, submitted to the executor (None: solved in finish):
    [(experiment result, band, [future or job])]. Nothing below MIN_SCALE of the durations, nothing unless
    ``take`` (`hil experiments --bound`: a cold solve takes about a minute a drive here, the --quick scenario's)."""
    from hil.bench.runner import scaled

    out = []
    for er in exp_results:
        band = BOUND_BANDS.get(er.exp.key)
        if band is None or er.analyses != er.exp.key:
            continue
        if not take:
            er.bound_note = ("The bound (docs/bound.md) was not taken: `hil experiments --bound` takes it (the first "
                             "solves about a minute a drive on a 2-core PC, cached afterwards), `hil bound` alone.")
            continue
        if scale < MIN_SCALE:
            er.bound_note = (f"The bound (docs/bound.md) is not taken at durations x{scale:g} (below x{MIN_SCALE:g}: "
                             "a smoke run); `hil experiments` and `--quick` take it.")
            continue
        jobs = bound_jobs(cfg, scaled(er.scenario, scale), er.exp.key)
        out.append((er, band, [executor.submit(bound_task, j) if executor is not None else j for j in jobs]))
    return out


def finish(pending: Sequence[tuple], cfg: Config) -> None:
    """Each experiment's bounds (waiting for the futures, or solving here), its claims added to its findings."""
    for er, band, items in pending:
        er.bounds = [it.result() if hasattr(it, "result") else bound_task(it) for it in items]
        er.findings += claims_bound(er.scenario.compare, er.runs, cfg, er.bounds, band)
        er.bound_band = band
