"""Utility functions U(s, a): the designer's knowledge, one value per action.

A :class:`Utility` is three pure functions of one observation, so it runs inside the jitted,
vmapped training program. Most utilities are stateless (``init`` gives ``()``, ``update`` keeps
it); some need a *belief* learned from experience, such as maze walls found by bumping into
them, which the training loop carries across episodes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from dtguided.envs.maze import MOVES, MazeParams

Belief = Any
UtilityFn = Callable[[Belief, jax.Array, Any], jax.Array]

#: Utility of a move onto the maze exit, where Eq. 2's 1/distance divides by zero. Every other
#: cell is at least 1 away (utility <= 1), so under T = 0.5 the exit move has probability
#: >= 1 - 3e-8; it equals the authors' 1/(0 + 0.001).
EXIT_UTILITY = 1000.0
#: The paper's normaliser of the pole angle: the failure threshold of 12 degrees in radians.
POLE_ANGLE_SCALE = 0.209


def _no_belief(env_params: Any) -> Belief:
    del env_params
    return ()


def _keep_belief(
    belief: Belief, obs: jax.Array, action: jax.Array, next_obs: jax.Array, env_params: Any
) -> Belief:
    del obs, action, next_obs, env_params
    return belief


@dataclass(frozen=True)
class Utility:
    """``fn(belief, obs, env_params) -> [num_actions]`` with an optional learned belief.

    ``init(env_params)`` gives the belief at the start of a run; ``update(belief, obs, action,
    next_obs, env_params)`` revises it after every step (next_obs before any reset).
    """

    name: str
    fn: UtilityFn
    init: Callable[[Any], Belief] = _no_belief
    update: Callable[[Belief, jax.Array, jax.Array, jax.Array, Any], Belief] = _keep_belief

    def __call__(self, belief: Belief, obs: jax.Array, env_params: Any) -> jax.Array:
        return self.fn(belief, obs, env_params)


def stateless(fn: Callable[[jax.Array, Any], jax.Array], name: str | None = None) -> Utility:
    """A utility from ``fn(obs, env_params) -> [num_actions]`` that needs no belief."""
    return Utility(name or getattr(fn, "__name__", "utility"), lambda b, o, p: fn(o, p))


def check_utility(utility: Utility, obs: jax.Array, env_params: Any, num_actions: int) -> None:
    """Raise a one-line ValueError if ``utility`` does not return one finite value per action."""
    belief = utility.init(env_params)
    try:
        shape = jax.eval_shape(lambda: utility(belief, obs, env_params)).shape
    except Exception as error:  # the user's function failed to trace: say which one
        raise ValueError(
            f"utility {utility.name!r} failed on observation {obs}: {error}"
        ) from error
    if shape != (num_actions,):
        raise ValueError(
            f"utility {utility.name!r} returned shape {shape}; expected ({num_actions},), "
            "one value per action"
        )
    values = np.asarray(utility(belief, obs, env_params))
    if not np.all(np.isfinite(values)):
        raise ValueError(
            f"utility {utility.name!r} returned non-finite values {values} on observation "
            f"{np.asarray(obs)}"
        )


def _cartpole(obs: jax.Array, env_params: Any) -> jax.Array:
    del env_params
    angle = obs[2] / POLE_ANGLE_SCALE
    return jnp.stack([-angle, angle])


#: Paper Eq. 1: push towards the side the pole leans to, in proportion to the angle.
cartpole_utility = stateless(_cartpole, "cartpole")


def maze_utility(
    distance: Literal["euclidean", "manhattan"] = "euclidean",
    offset: float = 0.0,
    walls: Literal["known", "learned"] = "known",
) -> Utility:
    """Paper Eq. 2-3: ``1 / (distance(next cell, exit) + offset)`` for an open move, else 0.

    ``walls="known"`` reads the maze's walls (the paper: "if no obstacles on a's direction");
    ``walls="learned"`` knows only the grid's border and learns an internal wall when a move
    leaves the agent in place, keeping that knowledge across episodes (the authors' code).
    A move onto the exit gets :data:`EXIT_UTILITY`.
    """
    moves = jnp.asarray(MOVES)

    def values(pos: jax.Array, free: jax.Array, size: jax.Array) -> jax.Array:
        target = pos[None, :] + moves
        gap = (target - (size - 1)).astype(jnp.float32)
        if distance == "euclidean":
            dist = jnp.sqrt(jnp.sum(gap**2, axis=-1))
        else:
            dist = jnp.sum(jnp.abs(gap), axis=-1)
        at_exit = jnp.all(target == size - 1, axis=-1)
        safe = jnp.where(at_exit, 1.0, dist + offset)
        return jnp.where(free, jnp.where(at_exit, EXIT_UTILITY, 1.0 / safe), 0.0)

    def in_grid(pos: jax.Array, size: jax.Array) -> jax.Array:
        target = pos[None, :] + moves
        return jnp.all((target >= 0) & (target < size), axis=-1)

    if walls == "known":
        # Known walls make U a fixed function of the cell: computed for every cell once per
        # run (the "belief" is that table) and looked up at each step.
        def table(params: MazeParams) -> jax.Array:
            side = params.openings.shape[0]
            cells = jnp.stack(jnp.meshgrid(jnp.arange(side), jnp.arange(side)), -1)  # [y, x]
            return jax.vmap(
                jax.vmap(lambda pos: values(pos, params.openings[pos[1], pos[0]], params.size))
            )(cells)

        def known(belief: jax.Array, obs: jax.Array, params: MazeParams) -> jax.Array:
            del params
            pos = obs.astype(jnp.int32)
            return belief[pos[1], pos[0]]

        return Utility(f"maze-{distance}", known, init=table)

    def learned(belief: jax.Array, obs: jax.Array, params: MazeParams) -> jax.Array:
        pos = obs.astype(jnp.int32)
        free = in_grid(pos, params.size) & ~belief[pos[1], pos[0]]
        return values(pos, free, params.size)

    def init(params: MazeParams) -> jax.Array:
        return jnp.zeros(params.openings.shape, dtype=bool)

    def update(
        belief: jax.Array,
        obs: jax.Array,
        action: jax.Array,
        next_obs: jax.Array,
        params: MazeParams,
    ) -> jax.Array:
        pos = obs.astype(jnp.int32)
        bumped = jnp.all(next_obs == obs) & in_grid(pos, params.size)[action]
        return belief.at[pos[1], pos[0], action].set(belief[pos[1], pos[0], action] | bumped)

    return Utility(f"maze-{distance}-learned-walls", learned, init, update)
