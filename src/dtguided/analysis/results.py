"""The store's episodes as arrays: one ``[runs, episodes]`` matrix of returns per cell."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

AGENT_ORDER = ("dt", "ppo", "tl-ppo", "se-ppo", "il-ppo", "dt-ppo")
AGENT_LABELS = {
    "dt": "DT",
    "ppo": "PPO",
    "tl-ppo": "TL PPO",
    "se-ppo": "SE PPO",
    "il-ppo": "IL PPO",
    "dt-ppo": "DT-guided PPO",
}
#: The worst and best possible returns of an episode, for normalised scores.
RETURN_RANGE = {"cartpole": (0.0, 100.0), "maze": (-1.0, 1.0)}


@dataclass(frozen=True)
class Cell:
    env: str
    maze_size: int | None
    agent: str
    preset: str
    seeds: np.ndarray  # [runs]
    returns: np.ndarray  # [runs, episodes]

    @property
    def problem(self) -> str:
        return "cartpole" if self.maze_size is None else f"maze{self.maze_size}"

    def normalised(self) -> np.ndarray:
        worst, best = RETURN_RANGE[self.env]
        return (self.returns - worst) / (best - worst)


def cells_from(episodes: pd.DataFrame) -> list[Cell]:
    """Group the joined episode rows into cells, agents in the paper's legend order."""
    cells = []
    frame = episodes.assign(maze_size=episodes["maze_size"].astype("Int64"))
    keys = ["env", "maze_size", "agent", "preset"]
    for (env, size, agent, preset), group in frame.groupby(keys, dropna=False, sort=False):
        table = group.pivot(index="seed", columns="episode", values="return").sort_index()
        cells.append(
            Cell(
                env,
                None if pd.isna(size) else int(size),
                agent,
                preset,
                table.index.to_numpy(),
                table.to_numpy(dtype=np.float64),
            )
        )
    order = {agent: i for i, agent in enumerate(AGENT_ORDER)}
    return sorted(cells, key=lambda c: (c.preset, c.env, c.maze_size or 0, order[c.agent]))


def find(cells: list[Cell], env: str, agent: str, preset: str, size: int | None = None):
    for cell in cells:
        if (cell.env, cell.agent, cell.preset, cell.maze_size) == (env, agent, preset, size):
            return cell
    return None
