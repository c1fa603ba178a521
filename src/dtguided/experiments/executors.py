"""Executors: where the grid's jobs train. Results always come back to the driver process,
which alone writes the results store, so resume and crash safety are the same everywhere.

- :class:`InProcessExecutor` (the default): one job after another in this process.
- :class:`ProcessExecutor`: a pool of worker processes on this machine, each pinned to one core
  with single-threaded XLA: small batched matmuls scale across processes better than across
  threads (the measured gain is in benchmarks/RESULTS.md).
  The numbers are identical either way (tested).
- :class:`RayExecutor`: each job is a Ray task (one CPU, single-threaded XLA) on a local Ray
  instance or a cluster; failed or lost jobs are retried, then reported, and the other
  jobs' cells are kept.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import multiprocessing
import os
import queue
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Protocol

import jax

from dtguided.experiments.jobs import Job, execute
from dtguided.experiments.store import CellData

Progress = Callable[[str, int, int], None] | None
SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def single_threaded(flags: str) -> str:
    """``XLA_FLAGS`` ``flags`` with single-threaded XLA, added only where missing: XLA puts
    its flags into the compilation cache's key, so the same flags, the same programs."""
    return flags if SINGLE_THREAD_XLA in flags else f"{flags} {SINGLE_THREAD_XLA}".strip()


class Executor(Protocol):
    def run(self, jobs: Sequence[Job], progress: Progress) -> Iterator[list[CellData]]:
        """Yield each job's finished cells as soon as that job completes (any order)."""
        ...


class InProcessExecutor:
    def run(self, jobs: Sequence[Job], progress: Progress) -> Iterator[list[CellData]]:
        for job in jobs:
            yield execute(job, progress)


_worker_progress: multiprocessing.Queue | None = None


#: How often a pool worker checks that the driver that started it is still there.
DRIVER_CHECK_SECONDS = 2.0


def _exit_without_driver(driver: int) -> None:
    """Stop this worker once its driver is gone (killed, crashed): its job's cells would have
    nowhere to go, and an orphan would hold a core for the rest of its job."""
    while True:
        time.sleep(DRIVER_CHECK_SECONDS)
        if os.getppid() != driver:
            os._exit(1)


def pin_worker(cores: list[int], counter, messages) -> None:
    """Pin this worker to its own core and make XLA single-threaded, before JAX starts; and
    have it stop when the driver does."""
    global _worker_progress
    _worker_progress = messages
    threading.Thread(target=_exit_without_driver, args=(os.getppid(),), daemon=True).start()
    with counter.get_lock():
        index = counter.value
        counter.value += 1
    if cores and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cores[index % len(cores)]})
    os.environ["XLA_FLAGS"] = single_threaded(os.environ.get("XLA_FLAGS", ""))


def _run_in_worker(job: Job) -> list[CellData]:
    def report(name: str, done: int, total: int) -> None:
        if _worker_progress is not None:
            _worker_progress.put((name, done, total))

    try:
        return execute(job, report)
    finally:
        _return_memory()


def _return_memory() -> None:
    """Give a finished job's memory back to the OS before the worker takes the next job.

    Without this a worker keeps the high-water mark of every job it ran (JAX's caches of
    compiled programs, and freed heap that glibc keeps): benchmarks/RESULTS.md has the numbers.
    """
    gc.collect()
    jax.clear_caches()
    with contextlib.suppress(OSError, AttributeError):  # not glibc: nothing to trim
        ctypes.CDLL("libc.so.6").malloc_trim(0)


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

    def run(self, jobs: Sequence[Job], progress: Progress) -> Iterator[list[CellData]]:
        if not jobs:
            return
        context = multiprocessing.get_context("spawn")
        messages = context.Queue()
        counter = context.Value("i", 0)
        with ProcessPoolExecutor(
            min(self.workers, len(jobs)),
            mp_context=context,
            initializer=pin_worker,
            initargs=(self.cores, counter, messages),
        ) as pool:
            pending = {pool.submit(_run_in_worker, job): job for job in jobs}
            failures: list[tuple[Job, BaseException]] = []
            while pending:
                finished, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(messages, progress)
                for future in finished:
                    job = pending.pop(future)
                    try:
                        cells = future.result()
                    except Exception as error:  # reported below, after the other jobs finish
                        failures.append((job, error))
                        continue
                    yield cells
            _drain(messages, progress)
        if failures:
            raise GridJobError(failures)


def _drain(messages, progress: Progress) -> None:
    while True:
        try:
            name, done, total = messages.get_nowait()
        except queue.Empty:
            return
        if progress is not None:
            progress(name, done, total)


class GridJobError(RuntimeError):
    """Some jobs failed (after their retries, on Ray); the cells of the other jobs were
    stored."""

    def __init__(self, failures: list[tuple[Job, BaseException]]):
        self.failures = failures
        lines = [f"{job.label}: {type(error).__name__}: {error}" for job, error in failures]
        super().__init__(f"{len(failures)} job(s) failed: " + "; ".join(lines))


class RayExecutor:
    """Run jobs as Ray tasks; results come back to the driver, which writes the store.

    ``address``: a cluster to join (``"auto"``, ``"ray://host:10001"``), or None to start a local
    instance. ``retries``: how often a job that raised or whose worker died is run again.
    ``function`` is what a job runs (tests replace it to inject failures).
    """

    def __init__(
        self,
        address: str | None = None,
        retries: int = 2,
        cpus_per_task: int = 1,
        function: Callable[[Job], list[CellData]] = execute,
    ):
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.address, self.retries, self.cpus = address, retries, cpus_per_task
        self.function = function

    def run(self, jobs: Sequence[Job], progress: Progress) -> Iterator[list[CellData]]:
        import ray

        if not jobs:
            return
        if not ray.is_initialized():
            ray.init(
                address=self.address,
                runtime_env={"env_vars": {"XLA_FLAGS": SINGLE_THREAD_XLA}},
                include_dashboard=False,
                log_to_driver=False,
            )
        remote = ray.remote(num_cpus=self.cpus, max_retries=self.retries, retry_exceptions=True)(
            self.function
        )
        pending = {remote.remote(job): job for job in jobs}
        failures: list[tuple[Job, BaseException]] = []
        while pending:
            finished, _ = ray.wait(list(pending), num_returns=1)
            for ref in finished:
                job = pending.pop(ref)
                try:
                    outcomes = ray.get(ref)
                except Exception as error:  # reported below, after the other jobs finish
                    failures.append((job, getattr(error, "cause", None) or error))
                    continue
                if progress is not None:
                    progress(job.label, job.episodes, job.episodes)
                yield outcomes
        if failures:
            raise GridJobError(failures)
