"""Compare the claims' verdicts of two `hil experiments` runs (their metrics.json), keyed by (experiment, claim).

    .venv/bin/hil experiments --backend can --config configs/paper-viscous.yaml --quick --out runs/native
    .venv/bin/hil experiments --backend can --config configs/paper-viscous-odrive.yaml --quick --out runs/odrive
    .venv/bin/python benchmarks/compare_verdicts.py runs/native runs/odrive [--numbers]

Prints every claim whose verdict differs (with the rule's numbers of both runs with ``--numbers``), the
claims present in one run only, and "N of M verdicts the same"; exit 0 when every common claim has the same
verdict and no claim is missing on either side, 1 otherwise, 2 for a folder without a readable metrics.json.
Not a timing script: it compares results (the verdict parity of docs/drives.md), so no machine caveat applies.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def verdicts(folder: str) -> dict[tuple[str, str], dict]:
    """(experiment key, claim text) -> the finding (its "verdict", "numbers", ...) of a run's metrics.json: every
    experiment's findings and the sweep's (key "sweep")."""
    path = Path(folder)
    if path.is_dir():
        path = path / "metrics.json"
    try:
        metrics = json.loads(path.read_text())
        experiments = metrics["experiments"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SystemExit(f"error: {path}: no readable metrics.json with an 'experiments' section ({exc})") from None
    groups = [(key, (exp or {}).get("findings", []) or []) for key, exp in experiments.items()]
    groups.append(("sweep", metrics.get("sweep_findings", []) or []))  # the robustness sweep's claims
    out = {}
    for key, findings in groups:
        for f in findings:
            k, n = (key, f["claim"]), 1
            while k in out:  # the same claim text twice in one experiment: keyed by its occurrence
                n += 1
                k = (key, f"{f['claim']} (#{n})")
            out[k] = f
    return out


def compare(a: dict, b: dict) -> tuple[list, list, list]:
    """(differing keys, keys only in a, keys only in b)."""
    differ = [k for k in a if k in b and a[k]["verdict"] != b[k]["verdict"]]
    return differ, [k for k in a if k not in b], [k for k in b if k not in a]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", help="the reference run's folder (or its metrics.json)")
    ap.add_argument("b", help="the run compared with it")
    ap.add_argument("--numbers", action="store_true", help="print both runs' rule numbers of each differing claim")
    args = ap.parse_args(argv)
    try:
        a, b = verdicts(args.a), verdicts(args.b)
    except SystemExit as exc:
        print(exc, file=sys.stderr)
        return 2
    differ, only_a, only_b = compare(a, b)
    for k in differ:
        print(f"DIFFERS  [{k[0]}] {k[1]}\n         {args.a}: {a[k]['verdict']}   {args.b}: {b[k]['verdict']}")
        if args.numbers:
            print(f"         {args.a}: {a[k].get('numbers')}\n         {args.b}: {b[k].get('numbers')}")
    for k in only_a:
        print(f"ONLY IN {args.a}  [{k[0]}] {k[1]}")
    for k in only_b:
        print(f"ONLY IN {args.b}  [{k[0]}] {k[1]}")
    common = sum(1 for k in a if k in b)
    print(f"{common - len(differ)} of {common} verdicts the same ({len(only_a)} claims only in {args.a}, "
          f"{len(only_b)} only in {args.b})")
    return 0 if not (differ or only_a or only_b) else 1


if __name__ == "__main__":
    sys.exit(main())
