"""dtguided: Decision-Theory-guided deep reinforcement learning in JAX.

Importing it registers the Gymnasium environments ``dtguided/CartPole-v0``,
``dtguided/Maze-v1`` (gym-maze's mazes) and ``dtguided/Maze-v0`` (perfect mazes, the maze
before version 1), lazily: nothing heavy is imported until ``gymnasium.make``.
``dtguided.load_agent(folder, seed)`` loads a saved agent (``experiments.artifacts``).
"""

from dtguided.version import __version__

__all__ = ["__version__", "load_agent"]


def _register() -> None:
    import gymnasium

    for env_id, entry, kwargs in (
        ("dtguided/CartPole-v0", "CartPoleEnv", {}),
        ("dtguided/Maze-v0", "MazeEnv", {"generator": "perfect"}),
        ("dtguided/Maze-v1", "MazeEnv", {"generator": "gym-maze"}),
    ):
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point=f"dtguided.envs.wrappers:{entry}", kwargs=kwargs)


_register()


def __getattr__(name: str):
    if name == "load_agent":  # imported on first use: JAX is heavy
        from dtguided.experiments.artifacts import load_agent

        return load_agent
    raise AttributeError(f"module 'dtguided' has no attribute {name!r}")
