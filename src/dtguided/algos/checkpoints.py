"""Each run's network at chosen episode counts, kept on the host while training runs.

Checkpoint ``K`` of a run is its weights at the end of the iteration in which it completed its
K-th episode (after that iteration's update): the weights its later curve came from. The last
checkpoint is always the run's final network (its episodes completed, it is frozen); checkpoint
0, kept when checkpoints are asked for, is the network training starts from (after a method's
warm start). The guidance schedule's clock (env steps, minibatches) and the utility's belief
(the maze's walls found so far) are kept with each, so an agent rebuilt from a checkpoint acts
as the method did at that point.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np


def checkpoint_episodes(episodes: int, every: int | None) -> np.ndarray:
    """The episode counts kept: ``0, every, 2 * every, ...`` below ``episodes``, then
    ``episodes`` itself; only ``episodes`` where ``every`` is None."""
    if every is None:
        return np.array([episodes])
    if every < 1:
        raise ValueError(f"checkpoints every {every} episodes: expected >= 1")
    return np.array([*range(0, episodes, every), episodes])


@dataclass
class Checkpoints:
    """Networks of ``runs`` at ``episodes`` ([C]): params leaves ``[runs, C, ...]``, the
    schedule's clock at each as ``env_steps`` and ``minibatches`` ``[runs, C]``, and the
    leaves of the utility's belief ``[runs, C, ...]`` (none without a utility); NumPy."""

    episodes: np.ndarray
    params: Any
    env_steps: np.ndarray
    minibatches: np.ndarray
    beliefs: list[np.ndarray]

    def take(self, runs: Sequence[int]) -> Checkpoints:
        index = np.asarray(runs)
        return Checkpoints(
            self.episodes,
            jax.tree.map(lambda x: x[index], self.params),
            self.env_steps[index],
            self.minibatches[index],
            [leaf[index] for leaf in self.beliefs],
        )

    def at(self, run: int, checkpoint: int) -> tuple[Any, int, int, list[np.ndarray]]:
        """One run's params, env steps, minibatches and belief leaves at checkpoint index
        ``checkpoint``."""
        params = jax.tree.map(lambda x: x[run, checkpoint], self.params)
        clock = int(self.env_steps[run, checkpoint]), int(self.minibatches[run, checkpoint])
        return params, *clock, [leaf[run, checkpoint] for leaf in self.beliefs]


def host(leaf: jax.Array) -> np.ndarray:
    """A leaf as a NumPy array; a typed PRNG key (a corruption's draws) as its key data."""
    if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
        leaf = jax.random.key_data(leaf)
    return np.asarray(leaf)


def restore(template: Any, leaves: Sequence[np.ndarray]) -> Any:
    """A belief of ``template``'s structure from :func:`host`'s leaves (keys wrapped again)."""

    def like(old: jax.Array, new: np.ndarray) -> jax.Array:
        if jax.dtypes.issubdtype(old.dtype, jax.dtypes.prng_key):
            return jax.random.wrap_key_data(new, impl=jax.random.key_impl(old))
        return jax.numpy.asarray(new)

    treedef = jax.tree.structure(template)
    return jax.tree.unflatten(treedef, map(like, jax.tree.leaves(template), leaves))


def join(parts: Sequence[Checkpoints]) -> Checkpoints:
    """The runs of several batches (the same checkpoint episodes), in order."""
    return Checkpoints(
        parts[0].episodes,
        jax.tree.map(lambda *xs: np.concatenate(xs), *(p.params for p in parts)),
        np.concatenate([p.env_steps for p in parts]),
        np.concatenate([p.minibatches for p in parts]),
        [np.concatenate(leaves) for leaves in zip(*(p.beliefs for p in parts), strict=True)],
    )


class Recorder:
    """Fills :class:`Checkpoints` between jitted iterations: after each, the runs that crossed
    a kept episode count are copied from the batch in flight (one transfer per leaf)."""

    def __init__(self, runs: int, episodes: int, every: int | None):
        self.episodes = checkpoint_episodes(episodes, every)
        self.runs = runs
        self.kept: Checkpoints | None = None

    def _allocate(self, params: Any, beliefs: list[np.ndarray]) -> Checkpoints:
        shape = (self.runs, len(self.episodes))

        def zeros(x: np.ndarray) -> np.ndarray:
            return np.zeros(shape + x.shape[1:], x.dtype)

        return Checkpoints(
            self.episodes,
            jax.tree.map(zeros, params),
            np.zeros(shape, np.int64),
            np.zeros(shape, np.int64),
            [zeros(leaf) for leaf in beliefs],
        )

    def keep(self, slots: np.ndarray, before: np.ndarray, after: np.ndarray, state) -> None:
        """``state``: the batch in flight, run ``slots[i]`` in its slot i; ``before`` and
        ``after``: every run's completed episodes before and after the iteration (the
        starting state is kept with ``before`` -1 and ``after`` 0)."""
        marks = self.episodes
        crossed = (before[slots, None] < marks) & (marks <= after[slots, None])
        rows = np.flatnonzero(crossed.any(axis=1))
        if len(rows) == 0:
            return
        params = jax.tree.map(lambda x: np.asarray(x[rows]), state.learner.params)
        beliefs = [host(leaf[rows]) for leaf in jax.tree.leaves(state.belief)]
        if self.kept is None:
            self.kept = self._allocate(params, beliefs)
        env_steps, minibatches = np.asarray(state.env_steps), np.asarray(state.minibatches)
        targets = jax.tree.leaves(self.kept.params) + self.kept.beliefs
        values = jax.tree.leaves(params) + beliefs
        for i, row in enumerate(rows):
            run, where = slots[row], np.flatnonzero(crossed[row])
            for target, value in zip(targets, values, strict=True):
                target[run, where] = value[i]
            self.kept.env_steps[run, where] = env_steps[row]
            self.kept.minibatches[run, where] = minibatches[row]
