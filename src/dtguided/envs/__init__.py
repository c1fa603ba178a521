"""JAX environments (pure functions, Gymnax convention)."""

from dtguided.envs.base import Env, TimeStep
from dtguided.envs.cartpole import CartPole, CartPoleParams, CartPoleState
from dtguided.envs.maze import Maze, MazeParams, MazeState, generate_maze

__all__ = [
    "CartPole",
    "CartPoleParams",
    "CartPoleState",
    "Env",
    "Maze",
    "MazeParams",
    "MazeState",
    "TimeStep",
    "generate_maze",
]
