"""`hil simulate`: one scenario on the model alone (no CAN): telemetry.csv, metrics.json, a metrics table."""

from __future__ import annotations

import json
import os

from hil.errors import HilError


def _simulate(args) -> int:
    from hil.analysis.metrics import format_table
    from hil.analysis.telemetry import write_csv
    from hil.config import load_config
    from hil.scenario import load_scenario
    from hil.sim import simulate

    cfg = load_config(args.config)
    scn = load_scenario(args.scenario)
    result = simulate(cfg, scn, strategy=args.strategy)
    try:
        os.makedirs(args.out, exist_ok=True)
    except OSError as exc:
        raise HilError(f"--out {args.out}: cannot create the output folder ({exc.strerror})") from None
    write_csv(os.path.join(args.out, "telemetry.csv"), result.telemetry)
    meta = {"config": args.config, "scenario": args.scenario, "name": scn.name,
            "strategy": args.strategy or ("open_loop" if scn.open_loop else scn.strategy or cfg.control.strategy)}
    with open(os.path.join(args.out, "metrics.json"), "w", encoding="utf-8") as fh:
        json.dump({**result.metrics, "run": meta}, fh, indent=2)
    print(f"{scn.name} on {cfg.name} ({meta['strategy']}), {scn.duration:g} s")
    print(format_table(result.metrics))
    print(f"written: {os.path.join(args.out, 'telemetry.csv')}, {os.path.join(args.out, 'metrics.json')}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("simulate", help="run a scenario on the model alone (no CAN)")
    p.add_argument("--config", required=True, help="YAML config of a motor/clutch pair")
    p.add_argument("--scenario", required=True, help="YAML scenario")
    p.add_argument("--out", required=True, help="output folder for telemetry.csv and metrics.json")
    from hil.settings.control import STRATEGIES

    p.add_argument("--strategy", choices=STRATEGIES, help="closed-loop strategy (overrides scenario and config)")
    p.set_defaults(func=_simulate)
