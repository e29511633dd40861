"""Compare two `hil experiments` metrics.json files number by number (issue 24: adaptation on against off).

    python benchmarks/compare_metrics.py runs/off/metrics.json runs/on/metrics.json [--tol 0.01] [--all]

Walks both files' experiments, studies, sweeps and claims (the wall times left out: they are the machine's),
pairs every finite number by its path, and prints those whose relative change exceeds --tol (default 1 %),
with how many numbers were compared and how many verdicts differ. Deterministic runs (lockstep) give
identical numbers wherever the change under test does not reach. Exit 0 always: a report, not a test.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

SKIP = {"wall", "config", "solve_time", "jobs"}  # machine and invocation, not results


def flatten(node, path="", out=None):
    out = {} if out is None else out
    if isinstance(node, dict):
        for k, v in node.items():
            if k in SKIP or k.startswith("wall") or k.endswith("_wall"):
                continue
            flatten(v, f"{path}/{k}", out)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            key = i
            if isinstance(v, dict):  # claims and studies: keyed by what they are, not their position
                key = "|".join(str(v.get(f)) for f in ("where", "claim", "study", "setting", "scenario") if f in v) or i
            flatten(v, f"{path}[{key}]", out)
    else:
        out[path] = node
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--tol", type=float, default=0.01)
    ap.add_argument("--all", action="store_true", help="every number that differs at all")
    args = ap.parse_args()
    a, b = (flatten(json.load(open(f))) for f in (args.a, args.b))
    nums = verdicts = 0
    rows = []
    for k in sorted(set(a) & set(b)):
        x, y = a[k], b[k]
        if k.endswith("/verdict"):
            verdicts += x != y
            if x != y:
                print(f"VERDICT {k}: {x} -> {y}")
            continue
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not isinstance(y, (int, float)):
            continue
        if not (math.isfinite(x) and math.isfinite(y)):
            continue
        nums += 1
        rel = (y - x) / abs(x) if x else (0.0 if y == x else math.inf)
        if abs(rel) > args.tol or (args.all and y != x):
            rows.append((abs(rel), k, x, y, rel))
    only = sorted(set(a) ^ set(b))
    for _, k, x, y, rel in sorted(rows, reverse=True):
        print(f"{100 * rel:+8.2f} %  {k}: {x:.6g} -> {y:.6g}")
    print(f"{nums} numbers compared, {len(rows)} beyond {100 * args.tol:g} %"
          f"{' (or differing)' if args.all else ''}, {verdicts} verdicts differ, {len(only)} paths in one file only")
    return 0


if __name__ == "__main__":
    sys.exit(main())
