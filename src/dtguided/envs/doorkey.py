"""MiniGrid's DoorKey as a pure JAX environment: pick up the key, unlock the door, reach the goal.

An ``N x N`` grid with walls around it and a wall column that splits it into two rooms, a locked
door in that column, the key and the agent in the left room, the goal in the bottom-right
corner. Each episode draws a new layout as MiniGrid does (the wall's column in ``2..N-3``, the
door's row in ``1..N-3``, key and agent on distinct free cells of the left room, the agent's
direction at random).

Actions (MiniGrid's, without ``drop`` and ``done``, which never help here): 0 turn left,
1 turn right, 2 forward, 3 pick up, 4 toggle. Forward moves onto an empty cell, an open door or
the goal (a wall, the key or a closed door blocks); pick up takes the key in front; toggle in
front of the door unlocks and opens it when the agent carries the key, opens a closed one and
closes an open one. Reward ``1 - 0.9 * t / (10 N^2)`` on reaching the goal, which ends the
episode; 0 otherwise; truncated after ``10 N^2`` steps.

Observation: the whole state as 16 numbers (as the maze's is its cell): the agent's (x, y)
and its direction one-hot, the key's (x, y) and whether the agent carries it, the door's
(x, y) and its state one-hot (locked, closed, open), the goal's (x, y). MiniGrid's default
is a partial 7 x 7 egocentric image; a one-hot image of the whole grid would cost the network
``N^2`` x 10 inputs (2,560 at N = 16) for the same information.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dtguided.envs.base import TimeStep

TURN_LEFT, TURN_RIGHT, FORWARD, PICK_UP, TOGGLE = range(5)
#: MiniGrid's directions: right (+x), down (+y), left, up, as (dx, dy).
DIRECTIONS = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=np.int32)
LOCKED, CLOSED, OPEN = 0, 1, 2
#: Where each part of the state sits in the observation.
POS, DIRECTION, KEY, CARRYING, DOOR, DOOR_STATE, GOAL = (
    slice(0, 2),
    slice(2, 6),
    slice(6, 8),
    8,
    slice(9, 11),
    slice(11, 14),
    slice(14, 16),
)
OBS_SIZE = 16
STEPS_PER_CELL = 10
MIN_SIZE, MAX_SIZE = 5, 32


class DoorKeyState(NamedTuple):
    pos: jax.Array  # int32 [2]: the agent's (x, y)
    direction: jax.Array  # int32: an index of DIRECTIONS
    key: jax.Array  # int32 [2]: the key's cell while it lies on the grid
    carrying: jax.Array  # bool: the agent holds the key
    split: jax.Array  # int32: the wall column's x
    door_row: jax.Array  # int32: the door's y in that column
    door: jax.Array  # int32: LOCKED, CLOSED or OPEN
    time: jax.Array  # int32: steps taken in this episode


class DoorKey:
    """DoorKey-NxN (MiniGrid's ``MiniGrid-DoorKey-N x N-v0`` rules; module docstring)."""

    name = "doorkey"
    num_actions = 5

    def __init__(self, size: int = 5):
        if not MIN_SIZE <= size <= MAX_SIZE:
            raise ValueError(f"doorkey size must be in {MIN_SIZE}..{MAX_SIZE}, got {size}")
        self.size = size
        self.obs_shape = (OBS_SIZE,)

    def default_params(self) -> tuple:
        return ()

    def episode_cap(self, params) -> int:
        del params
        return STEPS_PER_CELL * self.size**2

    def goal(self) -> jax.Array:
        return jnp.array([self.size - 2, self.size - 2], dtype=jnp.int32)

    def walls(self, state: DoorKeyState) -> jax.Array:
        """``[y, x]``: the border, and the split column except at the door."""
        xs, ys = jnp.meshgrid(jnp.arange(self.size), jnp.arange(self.size))
        border = (xs == 0) | (ys == 0) | (xs == self.size - 1) | (ys == self.size - 1)
        return border | ((xs == state.split) & (ys != state.door_row))

    def observe(self, state: DoorKeyState) -> jax.Array:
        parts = [
            state.pos,
            jax.nn.one_hot(state.direction, len(DIRECTIONS)),
            state.key,
            state.carrying[None],
            jnp.stack([state.split, state.door_row]),
            jax.nn.one_hot(state.door, 3),
            self.goal(),
        ]
        return jnp.concatenate([jnp.asarray(p, jnp.float32) for p in parts])

    def reset(self, key: jax.Array, params) -> tuple[jax.Array, DoorKeyState]:
        del params
        split_key, door_key, cells_key, direction_key = jax.random.split(key, 4)
        split = jax.random.randint(split_key, (), 2, self.size - 2)
        door_row = jax.random.randint(door_key, (), 1, self.size - 2)
        xs, ys = jnp.meshgrid(jnp.arange(self.size), jnp.arange(self.size))
        left_room = (xs >= 1) & (xs < split) & (ys >= 1) & (ys <= self.size - 2)
        # Two distinct free cells of the left room, uniformly: the agent's, then the key's.
        noise = jax.random.uniform(cells_key, (self.size * self.size,))
        order = jnp.argsort(jnp.where(left_room.reshape(-1), noise, 2.0))
        cells = jnp.stack([order[:2] % self.size, order[:2] // self.size], -1).astype(jnp.int32)
        state = DoorKeyState(
            pos=cells[0],
            direction=jax.random.randint(direction_key, (), 0, len(DIRECTIONS)),
            key=cells[1],
            carrying=jnp.bool_(False),
            split=split.astype(jnp.int32),
            door_row=door_row.astype(jnp.int32),
            door=jnp.int32(LOCKED),
            time=jnp.int32(0),
        )
        return self.observe(state), state

    def step(self, key: jax.Array, state: DoorKeyState, action: jax.Array, params) -> TimeStep:
        del key, params  # the dynamics are deterministic
        front = state.pos + jnp.asarray(DIRECTIONS)[state.direction]
        at_door = (front[0] == state.split) & (front[1] == state.door_row)
        at_key = jnp.all(front == state.key) & ~state.carrying
        blocked = self.walls(state)[front[1], front[0]] | at_key | (at_door & (state.door != OPEN))
        pos = jnp.where((action == FORWARD) & ~blocked, front, state.pos)
        turn = jnp.where(action == TURN_LEFT, -1, jnp.where(action == TURN_RIGHT, 1, 0))
        toggled = (action == TOGGLE) & at_door
        opens = toggled & ((state.door == CLOSED) | ((state.door == LOCKED) & state.carrying))
        door = jnp.where(opens, OPEN, jnp.where(toggled & (state.door == OPEN), CLOSED, state.door))
        time = state.time + 1
        at_goal = jnp.all(pos == self.goal())
        cap = STEPS_PER_CELL * self.size**2
        new = state._replace(
            pos=pos,
            direction=(state.direction + turn) % len(DIRECTIONS),
            carrying=state.carrying | ((action == PICK_UP) & at_key),
            door=door.astype(jnp.int32),
            time=time,
        )
        reward = jnp.where(at_goal, 1.0 - 0.9 * time / cap, 0.0).astype(jnp.float32)
        return TimeStep(self.observe(new), new, reward, at_goal, (time >= cap) & ~at_goal)
