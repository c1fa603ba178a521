"""DoorKey (MiniGrid's key-and-door gridworld, ``envs/doorkey.py``) in sizes 5 to 32.

Utility: the designer's plan of subgoals, read from the observation: the key while it lies on
the grid, then the door until it is open, then the doorway while the agent is still in the left
room, then the goal. Each action is valued by minus the steps left to the subgoal after it:
the Manhattan distance (to a cell next to the key or a closed door, onto an open door or the
goal) plus the turns needed to face a direction that shortens it and is not walled off.
Picking up the key in front, or opening the door in front, is worth +1 (the subgoal reached);
an action that changes nothing (a blocked move, a pick-up or toggle with nothing to act on)
costs a step, as does closing the open door. Both rooms are free of obstacles, so the plan is
sound; it is not optimal (the turn count ignores the turn that the last step needs).

The observation shows the grid (the key vanishes when picked up, the door's state is drawn),
so what the plan needs to know (has the key, is the door open) is read from it: the utility
needs no learned belief, unlike the maze's learned walls.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp

from dtguided.envs.doorkey import (
    AGENT,
    CHANNELS,
    CLOSED_DOOR,
    DIRECTIONS,
    GOAL,
    KEY,
    LOCKED_DOOR,
    MAX_SIZE,
    MIN_SIZE,
    OPEN_DOOR,
    WALL,
    DoorKey,
)
from dtguided.guidance.knowledge import Knowledge
from dtguided.guidance.utilities import stateless
from dtguided.problems.problem import Problem, Variants, register_problem


def _find(plane: jax.Array) -> jax.Array:
    """The (x, y) of a plane's (first) marked cell ``[y, x]``."""
    index = jnp.argmax(plane.reshape(-1))
    return jnp.stack([index % plane.shape[1], index // plane.shape[1]]).astype(jnp.int32)


def _turns(a: jax.Array, b: jax.Array) -> jax.Array:
    """Quarter turns from facing ``a`` to facing ``b``."""
    return jnp.minimum((b - a) % 4, (a - b) % 4)


def _steps_to(pos, direction, stand, facing) -> jax.Array:
    """The fewest actions from the pose (``pos``, ``direction``) to standing on ``stand``
    (facing ``facing``, unless it is -1) inside one open room: the moves of a shortest path
    plus the turns of its better order of legs (x first or y first)."""
    gap = stand - pos
    legs = (jnp.where(gap[0] > 0, 0, 2), jnp.where(gap[1] > 0, 1, 3))
    moving = (gap[0] != 0, gap[1] != 0)

    def turns(first: int) -> jax.Array:
        heading, total = direction, jnp.int32(0)
        for leg in (first, 1 - first):
            total = total + jnp.where(moving[leg], _turns(heading, legs[leg]), 0)
            heading = jnp.where(moving[leg], legs[leg], heading)
        return total + jnp.where(facing >= 0, _turns(heading, facing), 0)

    return (jnp.abs(gap).sum() + jnp.minimum(turns(0), turns(1))).astype(jnp.float32)


RIGHT = 0


def _plan(obs: jax.Array, env_params) -> jax.Array:
    del env_params
    side = round((obs.shape[0] // CHANNELS) ** 0.5)
    grid = obs.reshape(side, side, CHANNELS) > 0.5
    pos = _find(jnp.any(grid[..., AGENT:], axis=-1))
    direction = jnp.argmax(grid[pos[1], pos[0], AGENT:]).astype(jnp.int32)
    key_on_grid = jnp.any(grid[..., KEY])
    key = _find(grid[..., KEY])
    door_shut = jnp.any(grid[..., LOCKED_DOOR] | grid[..., CLOSED_DOOR])
    door = _find(grid[..., LOCKED_DOOR] | grid[..., CLOSED_DOOR] | grid[..., OPEN_DOOR])
    before_door, through = door - jnp.array([1, 0]), door + jnp.array([1, 0])
    goal = _find(grid[..., GOAL])
    moves = jnp.asarray(DIRECTIONS)
    # From the doorway the only way on is right: the wall column is above and below it.
    door_to_goal = 1 + _steps_to(through, RIGHT, goal, -1)
    # Where the agent can stand to pick up the key: a free cell beside it, facing it.
    stands = key[None, :] - moves
    free_stands = ~grid[stands[:, 1], stands[:, 0], WALL]

    def steps_left(pos, direction, key_on_grid, door_shut) -> jax.Array:
        """The plan's actions from this pose to the goal."""

        def via(stand, facing):  # to the key, pick it up, on to the door
            to_key = _steps_to(pos, direction, stand, facing)
            return to_key + 1 + _steps_to(stand, facing, before_door, RIGHT)

        via_key = jnp.min(jnp.where(free_stands, jax.vmap(via)(stands, jnp.arange(4)), jnp.inf))
        to_door = jnp.where(key_on_grid, via_key, _steps_to(pos, direction, before_door, RIGHT))
        left_room = to_door + door_shut + 1 + door_to_goal  # (open it,) step in, on to the goal
        in_doorway = _turns(direction, RIGHT) + door_to_goal
        right_room = jnp.where(pos[0] == door[0], in_doorway, _steps_to(pos, direction, goal, -1))
        return jnp.where(pos[0] < door[0], left_room, right_room)

    here = steps_left(pos, direction, key_on_grid, door_shut)
    front = pos + moves[direction]
    ahead = grid[front[1], front[0]]
    blocked = ahead[WALL] | ahead[KEY] | ahead[LOCKED_DOOR] | ahead[CLOSED_DOOR]
    forward = jnp.where(blocked, here, steps_left(front, direction, key_on_grid, door_shut))
    pick_up = jnp.where(ahead[KEY], steps_left(pos, direction, False, door_shut), here)
    at_door = ahead[LOCKED_DOOR] | ahead[CLOSED_DOOR] | ahead[OPEN_DOOR]
    opens = ahead[CLOSED_DOOR] | (ahead[LOCKED_DOOR] & ~key_on_grid)
    toggled = jnp.where(opens, False, jnp.where(ahead[OPEN_DOOR], True, door_shut))
    toggle = jnp.where(at_door, steps_left(pos, direction, key_on_grid, toggled), here)
    left = steps_left(pos, (direction - 1) % 4, key_on_grid, door_shut)
    right = steps_left(pos, (direction + 1) % 4, key_on_grid, door_shut)
    return -(1.0 + jnp.stack([left, right, forward, pick_up, toggle]))


doorkey_utility = stateless(_plan, "doorkey-subgoals")


class DoorKeyProblem(Problem):
    name = "doorkey"
    label = "DoorKey"
    return_range = (0.0, 1.0)
    variants = Variants(
        "size", "--doorkey-size", MIN_SIZE, MAX_SIZE, 5, grid=(5, 8, 16), quick=(5,)
    )
    grid_methods = ("dt", "ppo", "dt-ppo")

    def env(self, variants: Sequence[int | None]) -> DoorKey:
        sizes = {self.check_variant(v) for v in variants}
        if len(sizes) != 1:
            raise ValueError(f"doorkey sizes {sorted(sizes)} do not share an env (one per size)")
        return DoorKey(sizes.pop())

    def env_groups(self, variants: Sequence[int | None]) -> tuple[tuple[int | None, ...], ...]:
        sizes = [self.check_variant(v) for v in variants]
        return tuple((size,) for size in sorted(set(sizes)))

    def params(self, env: DoorKey, variant: int | None, seed: int) -> tuple:
        del variant, seed
        return env.default_params()

    def knowledge(self, preset: str) -> Knowledge:
        del preset  # the authors had no such problem: both presets use the same utility
        return Knowledge(doorkey_utility)


register_problem(DoorKeyProblem())
