"""Jobs, the grid's unit of work: the cells of one method on one problem under one preset.

A *cell* is one method on one problem variant under one preset, over all seeds (the unit the
store keeps); a *run* is one seed of a cell. A *job* trains the pending cells of a method on a
problem together, all variants in one compiled program, so compile time is paid once. A job
runs as *chunks* of at most :data:`CHUNK_SEEDS` consecutive seeds (:func:`chunks`), each one
vmapped batch, whose cells :func:`merge_cells` joins again: XLA:CPU is not bitwise
batch-size invariant, so a fixed rule for the batches, not the machine's core count, decides
the numbers, and ``dtguided train`` and the grid give the same numbers for the same list of
seeds.
This is the worker side of the grid: :func:`execute` needs nothing but its job (it loads the
job's plugins), so it runs in any process.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, is_dataclass, replace
from typing import Any

import jax
import numpy as np

from dtguided.algos.checkpoints import join
from dtguided.algos.method import Method, Runs, configure, split_arm
from dtguided.algos.train import first_utilities, train
from dtguided.envs.base import Env
from dtguided.experiments.output import versions
from dtguided.experiments.provenance import current
from dtguided.experiments.store import CellData, CellKey, job_name
from dtguided.guidance.priors import near_uniform_notice
from dtguided.guidance.utilities import check_utility
from dtguided.plugins import load_plugins
from dtguided.problems.problem import Problem, get_problem

#: Update epochs that an env step of a method that does not learn (the DT agent) is worth: its
#: rollout alone (measured: benchmarks/RESULTS.md).
ROLLOUT_EPOCHS = 0.4
#: Seeds per vmapped batch: the measured sweet spot of one single-threaded worker per core
#: (benchmarks/RESULTS.md: 100 seeds over two such workers).
CHUNK_SEEDS = 50


@dataclass(frozen=True)
class Job:
    """What an executor ships to a worker (picklable). ``variants`` are all the grid's
    variants of the problem (they shape the shared env); ``pending`` the ones to train."""

    problem: str
    method: str
    preset: str
    variants: tuple[int | None, ...]
    pending: tuple[int | None, ...]
    seeds: tuple[int, ...]
    episodes: int
    plugins: tuple[str, ...] = ()
    #: Fields of the method changed from the preset's configuration (a utility by its name):
    #: ``dtguided train``'s options.
    options: tuple[tuple[str, Any], ...] = ()
    #: Keep each run's network every this many episodes (None: the final one only); not part
    #: of a cell's key (it changes no number).
    checkpoints: int | None = None

    @property
    def name(self) -> str:
        return job_name(self.problem, self.method, self.preset)

    @property
    def label(self) -> str:
        """The name with the variants and seeds: a chunk's, in progress bars and errors."""
        variants = "" if self.pending == (None,) else f" {list(self.pending)}"
        return f"{self.name}{variants} seeds {self.seeds[0]}-{self.seeds[-1]}"


def configured(problem: Problem, method: str, preset: str, options=()) -> Method:
    """``method`` (an arm: its base) as ``preset`` configures it on ``problem``, with
    ``options`` (an arm's changes, ``train``'s flags) applied; a dotted name changes a field
    of a field (``ppo.bootstrap_truncation``)."""
    changes = dict(options)
    if "utility" in changes:
        changes["utility"] = problem.utility_named(changes["utility"])
    return changed(configure(split_arm(method)[0], problem, preset), changes)


def changed(value: Any, changes: dict[str, Any]) -> Any:
    """The dataclass ``value`` with ``changes`` to its fields, ``a.b`` to field ``b`` of
    field ``a``."""
    own, inner = {}, {}
    for name, new in changes.items():
        head, _, rest = name.partition(".")
        if rest:
            inner.setdefault(head, {})[rest] = new
        else:
            own[head] = new
    for head, nested in inner.items():
        own[head] = changed(own.get(head, getattr(value, head)), nested)
    return replace(value, **own)


def setting(job: Job) -> tuple[Problem, Env, Method]:
    """The job's problem, its shared env and its method as the preset configures it."""
    load_plugins(job.plugins)
    problem = get_problem(job.problem)
    method = configured(problem, job.method, job.preset, job.options)
    return problem, problem.env(job.variants), method


def chunks(job: Job, size: int | None = None) -> list[Job]:
    """The job as jobs of at most ``size`` (:data:`CHUNK_SEEDS`) consecutive seeds each."""
    size = size or CHUNK_SEEDS
    return [replace(job, seeds=job.seeds[i : i + size]) for i in range(0, len(job.seeds), size)]


def merge_cells(parts: Sequence[CellData]) -> CellData:
    """One cell from its chunks' cells (in seed order): runs concatenated, costs summed."""
    first = parts[0]
    if len(parts) == 1:
        return first
    seeds = tuple(s for part in parts for s in part.key.seeds)

    def joined(name: str) -> np.ndarray:
        return np.concatenate([getattr(part, name) for part in parts])

    arrays = ("returns", "lengths", "guidance_weights", "end_steps", "wall_times")
    return replace(
        first,
        key=replace(first.key, seeds=seeds),
        **{name: joined(name) for name in (*arrays, "env_steps", "pretrain_steps")},
        wall_seconds=sum(part.wall_seconds for part in parts),
        compile_seconds=sum(part.compile_seconds for part in parts),
        pretrain_seconds=sum(part.pretrain_seconds for part in parts),
        notes={name: np.concatenate([part.notes[name] for part in parts]) for name in first.notes},
        checkpoints=None if first.checkpoints is None else join([p.checkpoints for p in parts]),
    )


def cell_key(job: Job, variant: int | None, method: Method | None = None) -> CellKey:
    method = method or setting(job)[2]
    config = json.dumps(method.describe(), sort_keys=True)
    version = get_problem(job.problem).version
    return CellKey(
        job.problem, variant, job.method, job.preset, job.seeds, job.episodes, config, version
    )


def expected_cost(job: Job) -> float:
    """A job's compute in relative units: its cells' episode step caps, times the update
    epochs of its method, times seeds x episodes. Only the order matters: the grid starts the
    largest jobs first, so that the longest does not start late and run alone at the end."""
    problem, env, method = setting(job)
    epochs = method.update_cost if method.learns else ROLLOUT_EPOCHS
    caps = sum(env.episode_cap(problem.params(env, variant, 0)) for variant in job.pending)
    return caps * epochs * len(job.seeds) * job.episodes


def job_runs(job: Job) -> Runs:
    """One run per (pending variant, seed), variant-major, in the env of all its variants."""
    problem, env, method = setting(job)
    return problem.runs(method, job.seeds, job.episodes, job.pending, env)


#: Runs per variant whose first observations :func:`prior_notices` reads.
NOTICE_RUNS = 16


def prior_notices(job: Job) -> list[str]:
    """A warning for each pending variant of the job whose p_DT is close to uniform on its
    runs' first observations (``guidance.priors.near_uniform_notice``): a temperature that
    leaves the utility's differences too small to guide. None for a method without a prior."""
    problem, _, method = setting(job)
    prior = getattr(method, "prior", None)
    if prior is None or method.utility is None:
        return []
    first = replace(job, seeds=job.seeds[:NOTICE_RUNS])
    runs, n = job_runs(first), len(first.seeds)
    obs, _ = runs.env.reset(jax.random.key(runs.seeds[0]), runs.env_params[0])
    check_utility(method.utility, obs, runs.env_params[0], runs.env.num_actions)
    notices = []
    for i, variant in enumerate(job.pending):
        values = first_utilities(runs, range(i * n, (i + 1) * n))
        where = f"{job.method} on {problem.cell_name(variant)} ({job.preset})"
        notice = near_uniform_notice(prior, values, where)
        if notice is not None:
            notices.append(notice)
    return notices


def origin(job: Job) -> dict:
    """What rebuilds a job's method and env beside a cell's key, as JSON-able data: the
    env's variants, the options (a dataclass value, such as a prior, as its fields) and the
    plugins (``experiments.artifacts``)."""
    return {
        "variants": list(job.variants),
        "options": [[name, _plain(value)] for name, value in job.options],
        "plugins": list(job.plugins),
    }


def _plain(value: Any) -> Any:
    return {f.name: getattr(value, f.name) for f in fields(value)} if is_dataclass(value) else value


def execute(job: Job, progress: Callable[[str, int, int], None] | None = None) -> list[CellData]:
    """Train the job's pending cells in one program; each cell's share of the wall time is in
    proportion to its env steps. Each cell keeps its runs' final networks (and every
    ``job.checkpoints`` episodes)."""
    runs = job_runs(job)
    report = None if progress is None else (lambda d, t: progress(job.label, d, t))
    start = time.perf_counter()
    result = train(runs, report, job.checkpoints)
    wall = time.perf_counter() - start
    total_steps = max(int(result.env_steps.sum()), 1)
    n = len(job.seeds)
    made_by = current(job.problem, job.method).to_json()
    cells = []
    for i, variant in enumerate(job.pending):
        part = result.take(range(i * n, (i + 1) * n))
        share = int(part.env_steps.sum()) / total_steps
        cells.append(
            CellData(
                cell_key(job, variant, runs.method),
                part.returns,
                part.lengths,
                part.guidance_weights,
                part.end_steps,
                part.wall_times,
                part.env_steps,
                part.pretrain_steps,
                wall * share,
                result.compile_seconds,
                result.pretrain_seconds * share,
                versions(),
                part.notes,
                part.checkpoints,
                origin(job),
                made_by,
            )
        )
    return cells
