"""A seeded, bounded fuzz of the project's inputs (tests/fuzzing.py): configs, scenarios, command-line
arguments and CAN log files with hostile values, run in this process for about 25 s. The longer run is
benchmarks/bench_fuzz.py (--budget 240)."""

from __future__ import annotations

from fuzzing import Fuzzer


def test_fuzzed_inputs_never_give_a_traceback_nor_exit_0_with_non_finite_output(tmp_path):
    """Fact: over a few hundred seeded cases (huge integers, 1e308, inf, nan, wrong types, deep nesting, alias
    recursion, duplicated keys, garbage logs, refused and edge command-line numbers), every command ends with
    an exit code, never a traceback, and no run that exits 0 wrote NaN or inf (telemetry state columns,
    metrics.json). Cases past their time limit are reported, not counted (the work is bounded, not short)."""
    report = Fuzzer(seed=2024, limit=3.0, workdir=str(tmp_path)).run(budget=25.0)
    summary = "\n".join(report.lines())
    assert report.cases >= 100, summary
    assert report.by_kind["traceback"] == 0, summary
    assert report.by_kind["nonfinite"] == 0, summary
    assert report.exits.get(0, 0) > 0 and report.exits.get(2, 0) > 0, summary  # both paths were exercised
