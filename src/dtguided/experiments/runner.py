"""One cell of an experiment: an agent on a problem over many seeds, whatever its recipe."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from dtguided.algos.agents import AgentConfig
from dtguided.algos.imitation import train_imitation
from dtguided.algos.train import TrainResult, train
from dtguided.algos.transfer import PRETRAIN_SIZE, train_transfer
from dtguided.experiments.problems import Problem

MAZE_ONLY = ("tl-ppo",)


@dataclass
class CellResult:
    result: TrainResult  # the episodes that count
    pretrain_steps: np.ndarray  # [runs]: env steps spent before those episodes (TL, IL)
    pretrain_seconds: float = 0.0
    notes: dict = field(default_factory=dict)


def check_combination(agent_kind: str, problem: Problem) -> None:
    if agent_kind in MAZE_ONLY and (problem.maze_size or 0) < PRETRAIN_SIZE:
        raise ValueError(
            f"{agent_kind} transfers from a {PRETRAIN_SIZE}x{PRETRAIN_SIZE} maze; "
            f"it needs --env maze with --maze-size >= {PRETRAIN_SIZE}"
        )


def run_cell(
    problem: Problem,
    agent: AgentConfig,
    seeds: Sequence[int],
    episodes: int,
    progress: Callable[[int, int], None] | None = None,
) -> CellResult:
    check_combination(agent.kind, problem)
    params = problem.params_for(seeds)
    if agent.kind == "tl-ppo":
        transfer = train_transfer(
            problem.env,
            agent,
            seeds,
            [problem.maze_size] * len(seeds),
            episodes,
            progress=progress,
        )
        pre = transfer.pretrain
        return CellResult(
            transfer.target, pre.end_steps[:, -1], pre.compile_seconds + pre.train_seconds
        )
    if agent.kind == "il-ppo":
        imitation = train_imitation(problem.env, agent, seeds, params, episodes, progress)
        return CellResult(
            imitation.target,
            imitation.demo_steps,
            notes={"agreement": imitation.agreement.tolist()},
        )
    result = train(problem.env, agent, seeds, params, episodes, progress)
    return CellResult(result, np.zeros(len(seeds), dtype=np.int64))
