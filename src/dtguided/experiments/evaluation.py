"""Saved agents on fresh episodes: returns per run, apart from training, into the store.

Episode ``i`` of run ``s`` starts from the key ``fold_in(fold_in(key(s), EVAL_STREAM), i)``,
a stream no training step draws from; the run's own env params (its maze) stay. The runs are
evaluated one at a time, their episodes vmapped, so a run's numbers depend on its seed and the
number of episodes only, not on which other runs are evaluated beside it.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from dtguided.algos.acting import Agent
from dtguided.experiments.artifacts import SavedAgents

EVAL_STREAM = 0x6576616C  # "eval": keeps evaluation episodes apart from every training stream


@dataclass
class Evaluation:
    """``returns`` and ``lengths`` ``[runs, episodes]`` of one cell's agents."""

    saved: SavedAgents
    checkpoint: int  # the checkpoint's episode count
    guidance_weight: float | None
    greedy: bool
    returns: np.ndarray
    lengths: np.ndarray

    def frame(self) -> pd.DataFrame:
        """The store's ``evaluations`` rows."""
        runs, episodes = self.returns.shape
        run_ids = [f"{self.saved.meta['cell']['hash']}-{seed}" for seed in self.saved.seeds]
        return pd.DataFrame(
            {
                "run_id": np.repeat(run_ids, episodes),
                "checkpoint": self.checkpoint,
                "guidance_weight": pd.array(
                    [self.guidance_weight] * (runs * episodes), dtype="Float64"
                ),
                "greedy": self.greedy,
                "episode": np.tile(np.arange(episodes), runs),
                "return": self.returns.ravel().astype(np.float64),
                "length": self.lengths.ravel().astype(np.int32),
            }
        )


def episode_keys(seed: int, episodes: int) -> jax.Array:
    base = jax.random.fold_in(jax.random.key(seed), EVAL_STREAM)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(episodes))


def play_many(agent: Agent, episodes: int, greedy: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Returns and lengths of ``episodes`` fresh episodes of one agent."""
    played = agent.episodes(episode_keys(agent.seed, episodes), greedy)
    return np.asarray(played.total), np.asarray(played.length)


def evaluate(
    saved: SavedAgents,
    episodes: int,
    greedy: bool = False,
    guidance_weight: float | None = None,
    checkpoint: int | None = None,
) -> Evaluation:
    """Every run of ``saved`` at ``checkpoint`` (None: final) on ``episodes`` fresh episodes."""
    index = saved.checkpoint_index(checkpoint)
    agents = saved.agents(checkpoint, guidance_weight)
    played = [play_many(agent, episodes, greedy) for agent in agents]
    return Evaluation(
        saved,
        int(saved.checkpoints.episodes[index]),
        guidance_weight,
        greedy,
        np.stack([returns for returns, _ in played]),
        np.stack([lengths for _, lengths in played]),
    )
