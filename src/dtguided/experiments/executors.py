"""Executors: where the grid's tasks train. Results always come back to the driver process,
which alone writes the results store, so resume and crash safety are the same everywhere.

- :class:`InProcessExecutor` (the default): one task after another in this process.
- :class:`ProcessExecutor`: a pool of worker processes on this machine, each pinned to one core
  with single-threaded XLA. Small batched matmuls do not scale across threads as well as across
  processes: on 2 cores two such workers train about 1.5x faster than one two-threaded process.
  The numbers are identical either way (tested).
"""

from __future__ import annotations

import multiprocessing
import os
import queue
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Protocol

from dtguided.experiments.grid import CellOutcome, Task, execute

Progress = Callable[[str, int, int], None] | None
SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


class Executor(Protocol):
    def run(self, tasks: Sequence[Task], progress: Progress) -> Iterator[list[CellOutcome]]:
        """Yield each task's outcomes as soon as that task completes (any order)."""
        ...


class InProcessExecutor:
    def run(self, tasks: Sequence[Task], progress: Progress) -> Iterator[list[CellOutcome]]:
        for task in tasks:
            yield execute(task, progress)


_worker_progress: multiprocessing.Queue | None = None


def _init_worker(cores: list[int], counter, messages) -> None:
    """Pin this worker to its own core and make XLA single-threaded, before JAX starts."""
    global _worker_progress
    _worker_progress = messages
    with counter.get_lock():
        index = counter.value
        counter.value += 1
    if cores and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cores[index % len(cores)]})
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {SINGLE_THREAD_XLA}".strip()


def _run_in_worker(task: Task) -> list[CellOutcome]:
    def report(name: str, done: int, total: int) -> None:
        if _worker_progress is not None:
            _worker_progress.put((name, done, total))

    return execute(task, report)


def available_cores() -> list[int]:
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


class ProcessExecutor:
    """``workers`` processes (default: one per available core), fresh interpreters (spawn)."""

    def __init__(self, workers: int | None = None):
        self.cores = available_cores()
        self.workers = workers or len(self.cores)
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")

    def run(self, tasks: Sequence[Task], progress: Progress) -> Iterator[list[CellOutcome]]:
        if not tasks:
            return
        context = multiprocessing.get_context("spawn")
        messages = context.Queue()
        counter = context.Value("i", 0)
        with ProcessPoolExecutor(
            min(self.workers, len(tasks)),
            mp_context=context,
            initializer=_init_worker,
            initargs=(self.cores, counter, messages),
        ) as pool:
            pending = {pool.submit(_run_in_worker, task) for task in tasks}
            while pending:
                finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(messages, progress)
                for future in finished:
                    yield future.result()
            _drain(messages, progress)


def _drain(messages, progress: Progress) -> None:
    while True:
        try:
            name, done, total = messages.get_nowait()
        except queue.Empty:
            return
        if progress is not None:
            progress(name, done, total)
