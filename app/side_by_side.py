"""Independent command lines run side by side in spawned processes: the demo's tests of its three models share
the machine's cores instead of running one after another.

Each job is a list of stages run in order in one process (stages that share a run folder, such as DeepDDF's
test and validate, stay in one job); the jobs run in ``workers`` processes started with ``spawn`` (a forked
process would inherit the parent's EGL and thread state: docs/rendering.md), each with ``cores // workers``
torch threads. The stage lines are printed by this process when a job starts and as each job ends; the
processes' own output goes to the same terminal.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from dataclasses import dataclass


@dataclass(frozen=True)
class Stage:
    """One command line: its ``name`` (e.g. ``"test transposer"``), its ``expected`` time as text, its ``argv``."""

    name: str
    expected: str
    argv: list[str]


def _run_stages(run: Callable[[list[str]], None], stages: list[Stage], threads: int) -> list[float]:
    """In the worker: each stage's ``run(argv)`` in order; returns their wall-clock seconds."""
    import torch

    torch.set_num_threads(threads)
    seconds = []
    for stage in stages:
        started = time.perf_counter()
        run(stage.argv)
        seconds.append(time.perf_counter() - started)
    return seconds


def run_side_by_side(run: Callable[[list[str]], None], jobs: list[list[Stage]], workers: int,
                     measured: list[tuple[str, float]]) -> None:
    """Run ``jobs`` (each a list of stages, in order) in ``workers`` spawned processes, in the given order of
    jobs; appends ``(stage name, seconds)`` to ``measured`` as jobs end. ``run`` must be picklable (a module-level
    function, e.g. ``cli.main``). The first failure cancels the jobs not yet started and is raised once the
    running ones have ended."""
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    threads = max(1, (os.cpu_count() or 1) // workers)
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {}
        for job in jobs:
            for stage in job:
                print(f"\n=== demo: {stage.name} (expected: {stage.expected}; side by side) ===", flush=True)
            futures[pool.submit(_run_stages, run, job, threads)] = job
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_EXCEPTION)
            for future in done:
                if future.exception() is not None:
                    for other in pending:
                        other.cancel()
                    raise future.exception()
                for stage, seconds in zip(futures[future], future.result(), strict=True):
                    measured.append((stage.name, seconds))
                    print(f"=== demo: {stage.name}: {seconds:.0f} s ===", flush=True)
