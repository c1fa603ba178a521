"""Saved agents on fresh episodes: returns per run, apart from training, into the store.

Episode ``i`` of run ``s`` starts from the key ``fold_in(fold_in(key(s), EVAL_STREAM), i)``,
a stream no training step draws from; the run's own env params (its maze) stay. The runs are
evaluated one at a time, their episodes vmapped, so a run's numbers depend on its seed and the
number of episodes only, not on which other runs are evaluated beside it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from dtguided.algos.acting import Agent
from dtguided.algos.method import get_method, split_arm
from dtguided.experiments.artifacts import (
    AGENTS_FOLDER,
    AgentFileError,
    SavedAgents,
    find_agents,
)
from dtguided.experiments.store import Store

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


@dataclass(frozen=True)
class Probe:
    """What a study evaluates of its cells' saved agents once they are trained: each run at
    ``checkpoints`` (those it kept), acting with the network fused at ``guidance_weight``
    (0: the network alone; None: the method's own policy), on ``episodes`` fresh episodes;
    the cells of ``methods`` only (arms by their base; None: every method that learns)."""

    checkpoints: tuple[int, ...]
    guidance_weight: float | None = 0.0
    episodes: int = 10
    greedy: bool = False
    methods: tuple[str, ...] | None = None

    def wants(self, saved: SavedAgents) -> bool:
        """Whether it evaluates ``saved``'s cell: one of its methods (an arm by its base),
        whose network has an actor that learns."""
        base = split_arm(saved.meta["cell"]["method"])[0]
        if self.methods is not None and base not in self.methods:
            return False
        try:
            method = get_method(base)
        except ValueError:
            return False
        return method.learns and method.has_actor


def run_probes(
    folder: Path, store: Store, probes: tuple[Probe, ...], on_cell: Callable[[str], None] = print
) -> int:
    """Evaluate, into ``store``, what ``probes`` ask of the saved agents in ``folder`` whose
    cells ``store`` holds and that are not evaluated so already (as many episodes per run);
    the number of (cell, checkpoint) evaluations made. ``on_cell(text)`` reports each, and
    each cell whose file cannot be played or lacks a probed checkpoint (its networks were
    kept every other number of episodes)."""
    if not probes or not (folder / AGENTS_FOLDER).is_dir():
        return 0
    stored = set(store.cells()["cell_hash"])
    done = store.evaluated()
    made = 0
    for saved in find_agents(folder):
        cell = saved.meta["cell"]["hash"]
        if cell not in stored:
            continue
        kept = {int(e) for e in saved.checkpoints.episodes}
        for probe in (p for p in probes if p.wants(saved)):
            missing = [c for c in probe.checkpoints if c not in kept]
            if missing:
                on_cell(f"warning: {saved.name} kept no network at episode(s) {missing}")
            for checkpoint in (c for c in probe.checkpoints if c in kept):
                how = (cell, checkpoint, probe.guidance_weight, probe.greedy)
                if done.get(how) == probe.episodes:
                    continue
                try:
                    result = evaluate(
                        saved, probe.episodes, probe.greedy, probe.guidance_weight, checkpoint
                    )
                except AgentFileError as error:
                    on_cell(f"warning: {saved.name} not evaluated: {error}")
                    break
                store.write_evaluations(result.frame())
                on_cell(f"evaluated {saved.name} at episode {checkpoint}")
                made += 1
    return made
