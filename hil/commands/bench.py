"""`hil bench`: one scenario through a backend (default: the controller service and the virtual hardware
over CAN, lockstep) -> telemetry.csv, metrics.json. The CAN backend needs firmware_sim and says so in one
line where it is absent (--backend offline works without it)."""

from __future__ import annotations

import json
import os

from hil.errors import HilError

REQUIRES = ("hil.bench",)


def _bench(args) -> int:
    from hil.analysis.metrics import format_table
    from hil.analysis.telemetry import write_csv
    from hil.bench.runner import run
    from hil.bench.catalog import default_config_path
    from hil.config import load_config
    from hil.scenario import Variant, load_scenario

    from hil.bench.tuned import provenance

    cfg = load_config(args.config or default_config_path())
    prov = provenance(cfg)
    scn = load_scenario(args.scenario)
    variants = list(scn.compare) if args.all else []
    if not variants:
        name = args.strategy or scn.strategy or (cfg.control.strategy if cfg.control else None)
        variants = [None] if scn.open_loop is not None and not args.strategy else [Variant(name, name)]
    try:
        os.makedirs(args.out, exist_ok=True)
    except OSError as exc:
        raise HilError(f"--out {args.out}: cannot create the output folder ({exc.strerror})") from None

    def folder(v) -> str:
        label = v.label if v is not None else "open loop"
        return args.out if len(variants) == 1 else os.path.join(args.out, label.replace(" ", "_").replace(":", ""))

    if args.can_log and args.backend == "can":
        from hil.protocol.recording import check_log_path

        check_log_path(os.path.join(args.out, args.can_log))  # before any run: one line (e.g. .mf4 without asammdf)
    for v in variants:
        sub = folder(v)
        os.makedirs(sub, exist_ok=True)
        opts = {}
        if args.backend == "can":  # one log per run, in its folder
            opts = {"mode": args.mode, "can_log": os.path.join(sub, args.can_log) if args.can_log else None}
        r = run(cfg, scn, v, backend=args.backend, duration_scale=args.duration_scale, can_options=opts)
        write_csv(os.path.join(sub, "telemetry.csv"), r.telemetry)
        meta = {"config": cfg.source, "scenario": scn.source, "name": scn.name, "strategy": r.strategy,
                "label": r.label, "backend": r.backend, "wall": r.wall, **{k: v for k, v in r.info.items()
                                                                          if isinstance(v, (int, float, str))}}
        if r.strategy in prov:  # are its gains hil tune's for this pair (docs/tuning.md)? null: open loop
            meta["tuned"], meta["tuning_reason"] = prov[r.strategy]["tuned"], prov[r.strategy]["reason"]
        with open(os.path.join(sub, "metrics.json"), "w", encoding="utf-8") as fh:
            json.dump({**r.metrics, "run": meta}, fh, indent=2)
        sim_s = scn.duration * args.duration_scale
        loop = r.info.get("loop_wall", r.wall)
        speed = sim_s / loop if loop > 0 else float("nan")
        extra = f", ended {r.info['state']}" + (f" {r.info['fault']}" if r.info.get("fault", "NONE") != "NONE" else "") \
            if "state" in r.info else ""
        print(f"{scn.name} on {cfg.name}: {r.label} ({r.backend}{', ' + r.info['mode'] if 'mode' in r.info else ''}), "
              f"{sim_s:g} s simulated in {r.wall:.2f} s wall ({speed:.1f}x real time in the loop){extra}")
        print(format_table(r.metrics))
        if r.strategy in prov and not prov[r.strategy]["tuned"]:
            print(f"WARNING: the gains of {r.strategy} were not produced by `hil tune` for this pair "
                  f"({prov[r.strategy]['reason']}): not a fair comparison with another strategy (docs/tuning.md)")
        print(f"written: {os.path.join(sub, 'telemetry.csv')}, {os.path.join(sub, 'metrics.json')}")
    return 0


def register(sub) -> None:
    from hil.bench.runner import BACKENDS
    from hil.settings.control import STRATEGIES

    b = sub.add_parser("bench", help="one scenario through a backend (default: CAN, lockstep) -> telemetry, metrics")
    b.add_argument("--config", help="YAML config (default: the embedded configs/paper-viscous.yaml)")
    b.add_argument("--scenario", required=True, help="YAML scenario")
    b.add_argument("--out", required=True, help="output folder for telemetry.csv and metrics.json")
    b.add_argument("--strategy", choices=STRATEGIES, help="closed-loop strategy (overrides scenario and config)")
    b.add_argument("--all", action="store_true", help="run every configuration of the scenario's compare: list")
    b.add_argument("--backend", choices=BACKENDS, default="can")
    b.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="can backend: lockstep in this process (default) or real time across processes")
    b.add_argument("--can-log", metavar="FILE",
                   help="can backend: record the bus to FILE in --out (.blf .asc .log .csv .trc; .mf4 with the mdf "
                        "extra); frames at the recording's start + simulated time")
    b.add_argument("--duration-scale", type=float, default=1.0, help="cut the run to this fraction of its duration")
    b.set_defaults(func=_bench)
