"""The maze of gym-maze: a random maze per seed, start (0, 0), exit (m-1, m-1).

Two generators (:data:`GENERATORS`), both randomised depth-first backtrackers:

- ``gym-maze`` (the default: the maze environment the paper names, MattChanTK/gym-maze, as its
  authors ran it): the backtracker starts at a random cell, and that cell counts as unvisited
  until a neighbour carves into it (gym-maze marks a cell visited by the walls broken *into*
  it, and the start cell has none), so most mazes get one loop through the start cell and the
  paths are shorter than a perfect maze's (``docs/problems.md``);
- ``perfect``: the backtracker from the top-left cell, every cell visited once: a perfect maze
  (one path between any two cells), longer paths; the maze of this project before it read
  gym-maze's generator (``perfect-maze``, ``dtguided/Maze-v0``).

Mazes of every size share one array shape: the grid is padded to ``max_size`` and the true size
``m`` travels in the params, so runs on mazes of different sizes vmap into one compiled program.
The layout ``openings[y, x, a]`` says whether action ``a`` from cell ``(x, y)`` is free of walls.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dtguided.envs.base import TimeStep

NORTH, SOUTH, EAST, WEST = 0, 1, 2, 3
MOVES = np.array([[0, -1], [0, 1], [1, 0], [-1, 0]], dtype=np.int32)  # (dx, dy) per action
OPPOSITE = np.array([SOUTH, NORTH, WEST, EAST])
MAX_MAZE_SIZE = 64
STEPS_PER_CELL = 10  # an episode is truncated after this many steps per cell of the maze
_MAZE_STREAM = 0x6D617A65  # keeps maze seeds apart from the other random streams of a run


GENERATORS = ("gym-maze", "perfect")


def check_generator(generator: str) -> str:
    if generator not in GENERATORS:
        raise ValueError(f"unknown maze generator {generator!r}; expected {', '.join(GENERATORS)}")
    return generator


def generate_maze(size: int, seed: int, generator: str = "gym-maze") -> np.ndarray:
    """A maze by a randomised depth-first backtracker; a pure function of (size, seed).

    Returns a bool array ``[size, size, 4]``, ``openings[y, x, a]`` each opening seen from both
    sides. Every cell is reachable from every other. ``perfect``: by exactly one path
    (``size * size - 1`` openings); ``gym-maze``: the start cell may be carved into once more,
    closing one loop (at most ``size * size`` openings).
    """
    if not 2 <= size <= MAX_MAZE_SIZE:
        raise ValueError(f"maze size must be in 2..{MAX_MAZE_SIZE}, got {size}")
    check_generator(generator)
    rng = np.random.default_rng([_MAZE_STREAM, size, seed])
    openings = np.zeros((size, size, 4), dtype=bool)
    visited = np.zeros((size, size), dtype=bool)  # for gym-maze: carved into
    if generator == "perfect":
        start = (0, 0)
        visited[0, 0] = True
    else:
        start = (int(rng.integers(size)), int(rng.integers(size)))
    stack = [start]
    while stack:
        x, y = stack[-1]
        free = [
            a
            for a, (dx, dy) in enumerate(MOVES)
            if 0 <= x + dx < size and 0 <= y + dy < size and not visited[y + dy, x + dx]
        ]
        if not free:
            stack.pop()
            continue
        a = free[rng.integers(len(free))]
        nx, ny = x + MOVES[a][0], y + MOVES[a][1]
        openings[y, x, a] = True
        openings[ny, nx, OPPOSITE[a]] = True
        visited[ny, nx] = True
        stack.append((nx, ny))
    return openings


class MazeParams(NamedTuple):
    openings: jax.Array  # bool [max_size, max_size, 4], all walls outside the m x m grid
    size: jax.Array  # int32 m


class MazeState(NamedTuple):
    pos: jax.Array  # int32 [2]: (x, y)
    time: jax.Array  # int32: steps taken in this episode


class Maze:
    """Observation the integer cell ``(x, y)``; actions 0=N (y-1), 1=S (y+1), 2=E (x+1), 3=W (x-1).

    Reward +1 on reaching the exit (terminates), otherwise ``-0.1 / m**2`` per step, bumps
    included; the episode is truncated after ``10 * m**2`` steps, so the worst return is -1.
    """

    name = "maze"
    num_actions = 4
    obs_shape = (2,)

    def __init__(self, max_size: int = 8, generator: str = "gym-maze"):
        if not 2 <= max_size <= MAX_MAZE_SIZE:
            raise ValueError(f"max_size must be in 2..{MAX_MAZE_SIZE}, got {max_size}")
        self.max_size = max_size
        self.generator = check_generator(generator)

    def params(self, size: int, seed: int) -> MazeParams:
        """The maze of ``seed`` at size ``size``, padded to this env's ``max_size``."""
        if size > self.max_size:
            raise ValueError(f"maze size {size} exceeds this env's max_size {self.max_size}")
        padded = np.zeros((self.max_size, self.max_size, 4), dtype=bool)
        padded[:size, :size] = generate_maze(size, seed, self.generator)
        return MazeParams(jnp.asarray(padded), jnp.int32(size))

    def default_params(self) -> MazeParams:
        return self.params(min(5, self.max_size), 0)

    def episode_cap(self, params: MazeParams) -> int:
        """The most steps an episode can take (host-side): ``10 * m**2``."""
        return STEPS_PER_CELL * int(params.size) ** 2

    def reset(self, key: jax.Array, params: MazeParams) -> tuple[jax.Array, MazeState]:
        del key, params  # every episode starts at the top-left cell
        pos = jnp.zeros(2, dtype=jnp.int32)
        return pos, MazeState(pos, jnp.int32(0))

    def step(
        self, key: jax.Array, state: MazeState, action: jax.Array, params: MazeParams
    ) -> TimeStep:
        del key  # the dynamics are deterministic
        x, y = state.pos
        free = params.openings[y, x, action]
        pos = jnp.where(free, state.pos + jnp.asarray(MOVES)[action], state.pos)
        at_exit = jnp.all(pos == params.size - 1)
        area = (params.size * params.size).astype(jnp.float32)
        reward = jnp.where(at_exit, 1.0, -0.1 / area)
        time = state.time + 1
        truncated = (time >= STEPS_PER_CELL * params.size * params.size) & ~at_exit
        return TimeStep(pos, MazeState(pos, time), reward, at_exit, truncated)
