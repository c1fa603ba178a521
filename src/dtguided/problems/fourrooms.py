"""Four rooms (Gymnax ``FourRooms-misc``): walk to the goal through a 13 x 13 map of four rooms
joined by doorways; +1 on the goal, which ends the episode; 500 steps at most; a move fails to
a random one with probability 1/3 (the environment's default).

Utility: the move that brings the agent closest to the goal (Manhattan distance, walls
ignored), a move into a wall ranked half a step worse than standing still: a heuristic that
knows where the goal is but not the way round a wall, so it can stall before one.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from dtguided.guidance.utilities import stateless
from dtguided.problems.gymnax import GymnaxProblem
from dtguided.problems.problem import register_problem

#: Gymnax's move order: up, right, down, left, as (row, column) steps.
MOVES = jnp.array([[-1, 0], [0, 1], [1, 0], [0, -1]])
BUMP_PENALTY = 0.5


def _open_cells() -> jax.Array:
    from gymnax.environments.misc.rooms import four_rooms_map, string_to_bool_map

    return jnp.asarray(string_to_bool_map(four_rooms_map))


def _toward_the_goal(obs: jax.Array, env_params) -> jax.Array:
    del env_params
    position, goal = obs[:2].astype(jnp.int32), obs[2:].astype(jnp.int32)
    ahead = position + MOVES
    bumps = ~_open_cells()[ahead[:, 0], ahead[:, 1]]
    after = jnp.where(bumps[:, None], position, ahead)
    distance = jnp.abs(after - goal).sum(axis=1)
    return -(distance + BUMP_PENALTY * bumps).astype(jnp.float32)


#: Its range: the farthest open cells of the 11 x 11 interior are 20 moves apart.
fourrooms_utility = stateless(
    _toward_the_goal, "fourrooms-toward-the-goal", range=(-20.0 - BUMP_PENALTY, 0.0)
)

register_problem(
    GymnaxProblem("fourrooms", "FourRooms-misc", fourrooms_utility, (0.0, 1.0), "Four rooms")
)
