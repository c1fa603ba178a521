"""The paper's mazes: Eq. 2-3's utility (known or learned walls), a shortest-path utility as a
perfect heuristic and IL PPO's expert, and the 3x3 maze as TL PPO's source task."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from dtguided.algos.imitation import Expert
from dtguided.algos.ppo import PPOConfig
from dtguided.algos.presets import check_preset
from dtguided.envs.maze import MAX_MAZE_SIZE, MOVES, Maze, MazeParams, MazeState
from dtguided.envs.pictures import maze_picture
from dtguided.guidance.knowledge import Knowledge
from dtguided.guidance.priors import Prior
from dtguided.guidance.utilities import Utility
from dtguided.problems.problem import Problem, Variants, register_problem

#: Utility of a move onto the maze exit, where Eq. 2's 1/distance divides by zero. Every other
#: cell is at least 1 away (utility <= 1), so under T = 0.5 the exit move has probability
#: >= 1 - 3e-8; it equals the authors' 1/(0 + 0.001).
EXIT_UTILITY = 1000.0
#: TL PPO pretrains on the maze of this size.
PRETRAIN_SIZE = 3
#: The smallest padded side of a shared maze env: the paper's mazes (3..8) share one program.
SMALLEST_BUCKET = 8


def size_bucket(size: int) -> int:
    """The bucket of mazes that share one env in a grid: sides up to 8, then up to each power
    of two (16, 32, 64). Padding a 3x3 maze to 32x32 would cost its runs the big maze's utility
    tables and step arrays; within a bucket the padding is below 4x the cells."""
    return max(SMALLEST_BUCKET, 1 << (size - 1).bit_length())


def _cell_table(params: MazeParams, value) -> jax.Array:
    """``value(pos)`` for every cell of the padded grid, as a ``[y, x, ...]`` table."""
    side = params.openings.shape[0]
    cells = jnp.stack(jnp.meshgrid(jnp.arange(side), jnp.arange(side)), -1)  # [y, x] -> (x, y)
    return jax.vmap(jax.vmap(value))(cells)


def _look_up(belief: jax.Array, obs: jax.Array, params: MazeParams) -> jax.Array:
    del params
    pos = obs.astype(jnp.int32)
    return belief[pos[1], pos[0]]


def _into_a_wall(utilities: jax.Array) -> jax.Array:
    """Paper Eq. 3 gives a blocked move 0 and an open one more: 0 marks the impossible."""
    return utilities == 0


#: What the paper's utilities declare: 0 for a wall up to the exit's value, walls impossible.
_FACTS = {"range": (0.0, EXIT_UTILITY), "impossible": _into_a_wall}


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
            return _cell_table(
                params, lambda pos: values(pos, params.openings[pos[1], pos[0]], params.size)
            )

        return Utility(f"maze-{distance}", _look_up, init=table, **_FACTS)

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

    return Utility(f"maze-{distance}-learned-walls", learned, init, update, **_FACTS)


def exit_distances(params: MazeParams) -> jax.Array:
    """``[y, x]``: the fewest moves from each cell to the exit (cells that cannot reach it,
    such as the padding, get the number of cells of the padded grid)."""
    side = params.openings.shape[0]
    far = side * side
    ys, xs = jnp.meshgrid(jnp.arange(side), jnp.arange(side), indexing="ij")
    exit_cell = (xs == params.size - 1) & (ys == params.size - 1)

    def relax(dist: jax.Array, _) -> tuple[jax.Array, None]:
        padded = jnp.pad(dist, 1, constant_values=far)
        through = jnp.stack(
            [padded[1 + dy : 1 + dy + side, 1 + dx : 1 + dx + side] for dx, dy in MOVES], -1
        )
        best = jnp.min(jnp.where(params.openings, through + 1, far), axis=-1)
        return jnp.minimum(dist, best), None

    dist, _ = jax.lax.scan(relax, jnp.where(exit_cell, 0, far), None, length=far)
    return dist


def shortest_path_utility() -> Utility:
    """A perfect heuristic: ``U(s, a) = -`` the moves to the exit after taking ``a`` in ``s``
    (a bump stays in place). Its argmax is the shortest path's move: IL PPO's expert."""

    def table(params: MazeParams) -> jax.Array:
        dist = exit_distances(params)

        def values(pos: jax.Array) -> jax.Array:
            target = pos[None, :] + jnp.asarray(MOVES)
            free = params.openings[pos[1], pos[0]]
            here = dist[pos[1], pos[0]]
            there = dist[jnp.clip(target[:, 1], 0, None), jnp.clip(target[:, 0], 0, None)]
            return -jnp.where(free, there, here).astype(jnp.float32)

        return _cell_table(params, values)

    return Utility("maze-shortest-path", _look_up, init=table)


class MazeProblem(Problem):
    name = "maze"
    label = "Maze"
    return_range = (-1.0, 1.0)
    variants = Variants(
        "size", "--maze-size", 2, MAX_MAZE_SIZE, 5, grid=(3, 4, 5, 6, 7, 8), quick=(3, 5)
    )
    grid_methods = ("dt", "ppo", "tl-ppo", "se-ppo", "dt-ppo")
    has_expert = True

    def env(self, variants: Sequence[int | None]) -> Maze:
        """One maze env padded to the largest size: these sizes share one program."""
        return Maze(max(self.check_variant(v) for v in variants))

    def env_groups(self, variants: Sequence[int | None]) -> tuple[tuple[int | None, ...], ...]:
        sizes = [self.check_variant(v) for v in variants]
        buckets = sorted({size_bucket(size) for size in sizes})
        return tuple(tuple(s for s in sizes if size_bucket(s) == b) for b in buckets)

    def params(self, env: Maze, variant: int | None, seed: int) -> MazeParams:
        return env.params(self.check_variant(variant), seed)

    def knowledge(self, preset: str) -> Knowledge:
        if check_preset(preset) == "original-code":
            return Knowledge(maze_utility("manhattan", 0.001, walls="learned"), Prior("linear"))
        return Knowledge(maze_utility())

    def utilities(self) -> dict[str, Utility]:
        """The presets' (Euclidean with known walls; Manhattan with learned walls) and the
        perfect shortest-path one: the quality of the heuristic as a variable."""
        perfect = shortest_path_utility()
        return {**super().utilities(), perfect.name: perfect}

    def expert(self, env: Maze, ppo: PPOConfig) -> Expert:
        del ppo
        return Expert(shortest_path_utility(), env.max_size**2)

    def draw(self, env: Maze, env_params: MazeParams, states: MazeState) -> list[np.ndarray]:
        """The maze with its walls, the exit, the cells visited so far and the agent."""
        del env
        openings, size = np.asarray(env_params.openings), int(env_params.size)
        cells = [tuple(int(v) for v in pos) for pos in np.asarray(states.pos)]
        return [maze_picture(openings, size, cell, cells[:t]) for t, cell in enumerate(cells)]

    def pretrain_variant(self, variant: int | None) -> int | None:
        return PRETRAIN_SIZE if variant is not None and variant >= PRETRAIN_SIZE else None


register_problem(MazeProblem())
