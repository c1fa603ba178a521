"""The paper's experiment grid, run cell by cell into the results store, resumable.

A *cell* is one agent on one problem (cart pole, or one maze size) under one preset, over all
seeds. A *job* runs every pending cell of one agent family together: all maze sizes of an agent
train in one compiled program, so compile time is paid once per family. Each cell is written to
the store in its own transaction when its job completes; rerunning the same grid skips the
cells already stored.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from dtguided.experiments.output import versions
from dtguided.experiments.presets import PRESETS, make_agent
from dtguided.experiments.problems import make_problem
from dtguided.experiments.runner import run_cell
from dtguided.experiments.store import CellKey, Store

if TYPE_CHECKING:
    from dtguided.experiments.executors import Executor

CARTPOLE_AGENTS = ("dt", "ppo", "se-ppo", "il-ppo", "dt-ppo")
MAZE_AGENTS = ("dt", "ppo", "tl-ppo", "se-ppo", "dt-ppo")
PAPER_SIZES = (3, 4, 5, 6, 7, 8)


@dataclass(frozen=True)
class GridSpec:
    """Which cells to run: seeds, episodes, maze sizes, agents and presets."""

    seeds: tuple[int, ...] = tuple(range(100))
    episodes: int = 500
    sizes: tuple[int, ...] = PAPER_SIZES
    agents: tuple[str, ...] = tuple(dict.fromkeys(CARTPOLE_AGENTS + MAZE_AGENTS))
    presets: tuple[str, ...] = ("paper",)
    cartpole: bool = True

    def __post_init__(self) -> None:
        if not self.seeds:
            raise ValueError("the grid needs at least one seed")
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        for preset in self.presets:
            if preset not in PRESETS:
                raise ValueError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
        known = set(CARTPOLE_AGENTS + MAZE_AGENTS)
        for agent in self.agents:
            if agent not in known:
                raise ValueError(f"unknown agent {agent!r}; expected some of {', '.join(known)}")
        for size in self.sizes:
            if not 3 <= size <= 16:
                raise ValueError(f"grid maze sizes must be in 3..16, got {size}")


SCALES = {
    "quick": GridSpec(seeds=tuple(range(4)), episodes=100, sizes=(3, 5)),
    "full": GridSpec(),
}


@dataclass(frozen=True)
class Job:
    env: str
    agent: str
    preset: str
    sizes: tuple[int | None, ...] = field(default=(None,))


def jobs(spec: GridSpec) -> Iterator[Job]:
    for preset in spec.presets:
        if spec.cartpole:
            for agent in CARTPOLE_AGENTS:
                if agent in spec.agents:
                    yield Job("cartpole", agent, preset)
        if spec.sizes:
            for agent in MAZE_AGENTS:
                if agent in spec.agents:
                    yield Job("maze", agent, preset, tuple(spec.sizes))


def _setup(job: Job, spec: GridSpec, size: int | None):
    problem = make_problem(job.env, size or 3, max_size=max(spec.sizes, default=3))
    agent = make_agent(job.agent, problem, job.preset)
    return problem, agent


def cell_key(job: Job, spec: GridSpec, size: int | None) -> CellKey:
    _, agent = _setup(job, spec, size)
    config = json.dumps(agent.describe(), sort_keys=True)
    return CellKey(job.env, size, job.agent, job.preset, spec.seeds, spec.episodes, config)


def count_cells(spec: GridSpec) -> int:
    return sum(len(job.sizes) for job in jobs(spec))


@dataclass(frozen=True)
class Task:
    """The pending cells of one job: what an executor ships to a worker (picklable)."""

    job: Job
    spec: GridSpec
    sizes: tuple[int | None, ...]

    @property
    def name(self) -> str:
        return job_name(self.job)


def job_name(job: Job) -> str:
    return f"{job.agent} on {job.env} ({job.preset})"


@dataclass
class CellOutcome:
    """A finished cell as plain NumPy data, ready for the store."""

    key: CellKey
    returns: np.ndarray
    lengths: np.ndarray
    weights: np.ndarray
    end_steps: np.ndarray
    wall_times: np.ndarray
    env_steps: np.ndarray
    pretrain_steps: np.ndarray
    wall_seconds: float
    compile_seconds: float
    pretrain_seconds: float
    versions: dict


#: Update epochs that an env step of an agent that does not learn (the DT agent) is worth: its
#: rollout alone. Measured on the full grid: the DT maze job took 1.0 worker-minute, PPO's 25.
ROLLOUT_EPOCHS = 0.4


def expected_cost(task: Task) -> float:
    """A task's compute in relative units: its cells' episode step caps, times the update
    epochs of its agent (SE PPO replays 20, the other learners 10), times seeds x episodes.

    Only the order matters: :func:`plan` starts the largest tasks first, so that on a few
    workers the longest job (SE PPO on the mazes, a third of the full grid) does not start
    late and run alone at the end (65.6 instead of about 62 minutes on 2 cores).
    """
    total = 0.0
    for size in task.sizes:
        problem, agent = _setup(task.job, task.spec, size)
        params = problem.env.params(size, 0) if size else problem.params(0)
        epochs = agent.ppo.n_epochs if agent.learns else ROLLOUT_EPOCHS
        total += problem.env.episode_cap(params) * epochs
    return total * len(task.spec.seeds) * task.spec.episodes


def plan(spec: GridSpec, store: Store) -> tuple[list[Task], list[CellKey]]:
    """The tasks still to run, largest :func:`expected_cost` first, and the keys of the cells
    already stored."""
    tasks, done = [], []
    for job in jobs(spec):
        keys = {size: cell_key(job, spec, size) for size in job.sizes}
        pending = tuple(size for size in job.sizes if not store.has_cell(keys[size]))
        done += [keys[size] for size in job.sizes if size not in pending]
        if pending:
            tasks.append(Task(job, spec, pending))
    tasks.sort(key=expected_cost, reverse=True)
    return tasks, done


def execute(
    task: Task, progress: Callable[[str, int, int], None] | None = None
) -> list[CellOutcome]:
    """Train the task's cells (all its maze sizes in one program); pure, runs in any process."""
    job, spec = task.job, task.spec
    problem, agent = _setup(job, spec, task.sizes[0])
    seeds = [seed for _ in task.sizes for seed in spec.seeds]
    params = [
        problem.env.params(size, seed) if size else problem.params(seed)
        for size in task.sizes
        for seed in spec.seeds
    ]
    report = None if progress is None else (lambda d, t: progress(task.name, d, t))
    start = time.perf_counter()
    cell = run_cell(problem.env, agent, seeds, params, spec.episodes, report)
    wall = time.perf_counter() - start
    result = cell.result
    total_steps = max(int(result.env_steps.sum()), 1)
    n = len(spec.seeds)
    outcomes = []
    for i, size in enumerate(task.sizes):
        runs = slice(i * n, (i + 1) * n)
        part = result.take(range(i * n, (i + 1) * n))
        share = int(part.env_steps.sum()) / total_steps
        outcomes.append(
            CellOutcome(
                cell_key(job, spec, size),
                part.returns,
                part.lengths,
                part.weights,
                part.end_steps,
                part.wall_times,
                part.env_steps,
                cell.pretrain_steps[runs],
                wall * share,
                result.compile_seconds,
                cell.pretrain_seconds * share,
                versions(),
            )
        )
    return outcomes


def run_grid(
    spec: GridSpec,
    store: Store,
    executor: Executor | None = None,
    on_cell: Callable[[CellKey, bool], None] | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> None:
    """Run every cell of ``spec`` not yet in ``store``; only this process writes the store.

    ``on_cell(key, ran)`` is called once per cell (``ran`` False when it was already stored),
    right after a ran cell is committed; ``progress(job_name, episodes_done, episodes)``
    reports the jobs in flight.
    """
    from dtguided.experiments.executors import InProcessExecutor

    tasks, done = plan(spec, store)
    for key in done:
        if on_cell is not None:
            on_cell(key, False)
    for outcomes in (executor or InProcessExecutor()).run(tasks, progress):
        for outcome in outcomes:
            store.write_cell(outcome)
            if on_cell is not None:
                on_cell(outcome.key, True)


def parse_sizes(text: str) -> tuple[int, ...]:
    """``"3,4,5"`` or ``"3-8"`` to a tuple of sizes."""
    if "-" in text:
        low, high = (int(t) for t in text.split("-", 1))
        return tuple(range(low, high + 1))
    return tuple(int(t) for t in text.split(",") if t)


def scale_spec(
    scale: str,
    seeds: int | None,
    episodes: int | None,
    sizes: Sequence[int] | None,
    agents: Sequence[str] | None,
    presets: Sequence[str],
) -> GridSpec:
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; expected one of {', '.join(SCALES)}")
    base = SCALES[scale]
    return GridSpec(
        seeds=tuple(range(seeds)) if seeds else base.seeds,
        episodes=episodes or base.episodes,
        sizes=tuple(sizes) if sizes is not None else base.sizes,
        agents=tuple(agents) if agents else base.agents,
        presets=tuple(presets),
    )
