"""The paper's two problems: an environment, the params of each seed's run, a default utility."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from dtguided.envs.base import Env
from dtguided.envs.cartpole import CartPole
from dtguided.envs.maze import MAX_MAZE_SIZE, Maze
from dtguided.guidance.utilities import Utility, cartpole_utility, maze_utility

ENVS = ("cartpole", "maze")


@dataclass(frozen=True)
class Problem:
    """An environment plus what a run of seed k on it needs."""

    name: str
    env: Env
    utility: Utility
    maze_size: int | None = None

    def params(self, seed: int) -> Any:
        """Run ``seed``'s env params: the maze of that seed, or cart pole's constants."""
        if isinstance(self.env, Maze):
            return self.env.params(self.maze_size, seed)
        return self.env.default_params()

    def params_for(self, seeds: Sequence[int]) -> list[Any]:
        return [self.params(seed) for seed in seeds]


def make_problem(env: str, maze_size: int = 5, max_size: int | None = None) -> Problem:
    """``cartpole`` (the paper's variant) or an m x m ``maze`` padded to ``max_size``."""
    if env == "cartpole":
        return Problem("cartpole", CartPole(), cartpole_utility)
    if env == "maze":
        if not 2 <= maze_size <= MAX_MAZE_SIZE:
            raise ValueError(f"maze size must be in 2..{MAX_MAZE_SIZE}, got {maze_size}")
        return Problem(f"maze{maze_size}", Maze(max_size or maze_size), maze_utility(), maze_size)
    raise ValueError(f"unknown env {env!r}; expected one of {', '.join(ENVS)}")
