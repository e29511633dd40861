"""The fuzz of the project's inputs over a longer budget: configs, scenarios, command-line arguments and CAN
log files with hostile values (tests/fuzzing.py; the suite runs the same for about 25 s).

    python benchmarks/bench_fuzz.py [--budget 240] [--seed 1] [--limit 5] [--quick]

Prints the cases run, the tracebacks (goal 0), the exit-0 runs with non-finite output (goal 0), the cases past
their time limit (bounded but long work: a valid 1000 s scenario takes ~20 s), the exit codes, and one example of
each distinct failure (its command line and input) to reproduce by hand. Exit status 1 if any traceback or
non-finite exit-0 run was found. Machine caveat: the case count depends on the machine and its load (cases
run in this one process); the seed fixes their order, not their number.
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

from fuzzing import Fuzzer  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=float, default=240.0, help="seconds of fuzzing (default 240)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--limit", type=float, default=5.0, help="seconds a case may take before it counts as slow")
    ap.add_argument("--quick", action="store_true", help="a 20 s budget")
    args = ap.parse_args()
    budget = 20.0 if args.quick else args.budget
    logging.disable(logging.CRITICAL)  # the commands' own log lines: not what is counted
    import shutil
    import tempfile

    work = tempfile.mkdtemp(prefix="hil-fuzz-")
    fz = Fuzzer(args.seed, limit=args.limit, workdir=work)
    report = fz.run(budget, on_case=lambda n: print(f"\r{n} cases", end="", file=sys.stderr, flush=True)
                    if n % 50 == 0 else None)
    print(file=sys.stderr)
    print(f"bench_fuzz: seed {args.seed}, budget {budget:g} s, limit {args.limit:g} s per case, "
          f"{platform.python_implementation()} {platform.python_version()}, {os.cpu_count()} CPUs")
    print("\n".join(report.lines()))
    print("machine caveat: the case count depends on the machine and its load; the seed fixes the order of the cases")
    if not (report.by_kind["traceback"] or report.by_kind["nonfinite"]):
        shutil.rmtree(work, ignore_errors=True)  # kept when a failure is to be reproduced from its input
    else:
        print(f"inputs kept in {work}")
    return 1 if report.by_kind["traceback"] or report.by_kind["nonfinite"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
