"""Parallel execution of the bench's runs: a function over picklable tasks, serially in this process or on
any ``concurrent.futures.Executor`` (default: a process pool of fresh, spawned workers). Results come back in
task order whatever the order the workers finish in, so nothing downstream depends on scheduling.

    results = execute(run_task, tasks, jobs=2, progress=lambda task, result: ...)
    with process_pool(2) as ex:
        results = execute(run_task, tasks, ex)   # a pool shared by several calls (experiments, then sweep)
"""

from __future__ import annotations

import os
from concurrent.futures import Executor, ProcessPoolExecutor
from typing import Any, Callable, Sequence


def default_jobs() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def process_pool(jobs: int | None = None) -> ProcessPoolExecutor:
    """A process pool of `jobs` workers (default: the CPUs this process may use), spawned fresh (no fork
    of a process holding CasADi objects)."""
    import multiprocessing

    return ProcessPoolExecutor(max_workers=jobs or default_jobs(), mp_context=multiprocessing.get_context("spawn"))


def execute(fn: Callable, tasks: Sequence[Any], executor: Executor | None = None, jobs: int | None = None,
            progress: Callable[[Any, Any], None] | None = None) -> list[Any]:
    """fn over tasks: serially in this process when jobs == 1 (or a single task) and no executor is given,
    else on the executor (default: a process pool of `jobs` workers, shut down afterwards). Results in
    task order; progress(task, result) after each."""
    from concurrent.futures import as_completed

    results: list[Any] = [None] * len(tasks)
    if executor is None and ((jobs or default_jobs()) <= 1 or len(tasks) <= 1):
        for k, t in enumerate(tasks):
            results[k] = fn(t)
            if progress:
                progress(t, results[k])
        return results
    own = executor is None
    ex = process_pool(jobs) if own else executor
    try:
        futs = {ex.submit(fn, t): k for k, t in enumerate(tasks)}
        for fut in as_completed(futs):
            k = futs[fut]
            results[k] = fut.result()
            if progress:
                progress(tasks[k], results[k])
    except BaseException:
        if own:
            ex.shutdown(wait=False, cancel_futures=True)
            own = False
        raise
    finally:
        if own:
            ex.shutdown(wait=True)
    return results
