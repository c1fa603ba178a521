"""TL PPO: PPO pretrained on the 3x3 maze of the same seed, then continued on the target maze."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from dtguided.algos.agents import AgentConfig
from dtguided.algos.train import TrainResult, train
from dtguided.envs.maze import Maze, MazeParams

PRETRAIN_SIZE = 3
PRETRAIN_EPISODES = 100


@dataclass
class TransferResult:
    target: TrainResult  # only these episodes count in the results
    pretrain: TrainResult  # the source task's episodes and cost, recorded separately


def train_transfer(
    env: Maze,
    agent: AgentConfig,
    seeds: Sequence[int],
    target_params: Sequence[MazeParams],
    episodes: int,
    pretrain_episodes: int = PRETRAIN_EPISODES,
    progress: Callable[[int, int], None] | None = None,
) -> TransferResult:
    """Pretrain each seed on its 3x3 maze until the update that follows its ``pretrain_episodes``-th
    episode, then continue all weights and the optimiser state on its target maze."""
    if not isinstance(env, Maze):
        raise ValueError("tl-ppo transfers between mazes; it needs --env maze")
    pretrain = train(
        env, agent, seeds, [env.params(PRETRAIN_SIZE, s) for s in seeds], pretrain_episodes
    )
    target = train(env, agent, seeds, target_params, episodes, progress, initial=pretrain.learners)
    return TransferResult(target, pretrain)
