"""One batch of runs of an agent, whatever its recipe (plain, transferred or imitating)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dtguided.algos.agents import AgentConfig
from dtguided.algos.imitation import train_imitation
from dtguided.algos.train import TrainResult, train
from dtguided.algos.transfer import PRETRAIN_SIZE, train_transfer
from dtguided.envs.base import Env
from dtguided.experiments.problems import Problem


@dataclass
class CellResult:
    result: TrainResult  # the episodes that count
    pretrain_steps: np.ndarray  # [runs]: env steps spent before those episodes (TL, IL)
    pretrain_seconds: float = 0.0  # the cost of pretrain_steps (TL) or the warm start (IL)
    notes: dict = field(default_factory=dict)


def check_combination(agent_kind: str, problem: Problem) -> None:
    """Refuse (ValueError) an agent that cannot run on this problem."""
    if agent_kind == "tl-ppo" and (problem.maze_size or 0) < PRETRAIN_SIZE:
        raise ValueError(
            f"tl-ppo transfers from a {PRETRAIN_SIZE}x{PRETRAIN_SIZE} maze; "
            f"it needs --env maze with --maze-size >= {PRETRAIN_SIZE}"
        )


def run_cell(
    env: Env,
    agent: AgentConfig,
    seeds: Sequence[int],
    env_params: Sequence[Any],
    episodes: int,
    progress: Callable[[int, int], None] | None = None,
) -> CellResult:
    """Train ``agent`` once per (seed, env params) pair, all in one vmapped program."""
    if agent.kind == "tl-ppo":
        transfer = train_transfer(env, agent, seeds, env_params, episodes, progress=progress)
        pre = transfer.pretrain
        return CellResult(
            transfer.target, pre.end_steps[:, -1], pre.compile_seconds + pre.train_seconds
        )
    if agent.kind == "il-ppo":
        imitation = train_imitation(env, agent, seeds, env_params, episodes, progress)
        return CellResult(
            imitation.target,
            imitation.demo_steps,
            imitation.pretrain_seconds,
            notes={"agreement": [None if np.isnan(a) else float(a) for a in imitation.agreement]},
        )
    result = train(env, agent, seeds, env_params, episodes, progress)
    return CellResult(result, np.zeros(len(seeds), dtype=np.int64))
