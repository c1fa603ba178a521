"""Gymnasium environments wrapping the JAX ones: same dynamics, same mazes for the same seed.

Each step calls the jitted JAX ``step`` once, so trajectories equal the functional env's for
the same keys and actions. A seeded ``reset(seed=k)`` starts from ``jax.random.key(k)``; later
unseeded resets split that key.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import jax
import numpy as np
from gymnasium import spaces

from dtguided.envs.cartpole import CartPole
from dtguided.envs.maze import Maze
from dtguided.envs.pictures import cartpole_picture, maze_picture

_jit_cache: dict[Any, Any] = {}


def _jitted(env: Any) -> tuple[Any, Any]:
    """Jitted ``reset`` and ``advance`` (split the key, then step), one call per env step."""
    kind = (type(env), getattr(env, "max_size", None))
    if kind not in _jit_cache:

        def advance(key, state, action, params):
            key, step_key = jax.random.split(key)
            return key, env.step(step_key, state, action, params)

        _jit_cache[kind] = (jax.jit(env.reset), jax.jit(advance))
    return _jit_cache[kind]


class _JaxGym(gymnasium.Env):
    """The shared key handling and stepping of a wrapped JAX environment."""

    metadata: ClassVar[dict] = {"render_modes": ["ansi", "rgb_array"], "render_fps": 30}

    def __init__(self, env: Any, params: Any, render_mode: str | None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.jax_env, self.params = env, params
        self._reset_fn, self._step_fn = _jitted(env)
        self._key = jax.random.key(0)
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.key(seed)
        self._key, reset_key = jax.random.split(self._key)
        obs, self._state = self._reset_fn(reset_key, self.params)
        return self._observation(obs), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(
                f"invalid action {action!r}; expected an int in [0, {self.action_space.n})"
            )
        self._key, ts = self._step_fn(self._key, self._state, np.int32(action), self.params)
        self._state = ts.state
        obs, reward, terminated, truncated = jax.device_get(
            (ts.obs, ts.reward, ts.terminated, ts.truncated)
        )
        return self._observation(obs), float(reward), bool(terminated), bool(truncated), {}

    def _observation(self, obs: jax.Array) -> np.ndarray:
        return np.asarray(obs, dtype=self.observation_space.dtype)


class CartPoleEnv(_JaxGym):
    """``dtguided/CartPole-v0``: the paper's cart pole (gravity 9.81, 100-step cap)."""

    def __init__(self, render_mode: str | None = None):
        env = CartPole()
        params = env.default_params()
        super().__init__(env, params, render_mode)
        high = np.array(
            [params.x_threshold * 2, np.inf, params.theta_threshold * 2, np.inf], dtype=np.float32
        )
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Discrete(2)

    def render(self):
        if self.render_mode is None or self._state is None:
            return None
        x, _, theta, _ = np.asarray(self._state.physics, dtype=float)
        if self.render_mode == "ansi":
            width = 41
            cart = round((x / 2.4 + 1) / 2 * (width - 1))
            line = ["-"] * width
            line[min(max(cart, 0), width - 1)] = "#"
            return f"{''.join(line)}  x={x:+.3f} theta={np.degrees(theta):+.1f} deg"
        return cartpole_picture(x, theta)


class MazeEnv(_JaxGym):
    """``dtguided/Maze-v1``: the m x m maze of ``maze_seed`` (gym-maze's rules and generator);
    ``dtguided/Maze-v0``: the same with ``generator="perfect"`` (``envs.maze``)."""

    def __init__(
        self,
        size: int = 5,
        maze_seed: int = 0,
        render_mode: str | None = None,
        generator: str = "gym-maze",
    ):
        env = Maze(size, generator)
        super().__init__(env, env.params(size, maze_seed), render_mode)
        self.size = size
        self.observation_space = spaces.Box(0, size - 1, shape=(2,), dtype=np.int32)
        self.action_space = spaces.Discrete(4)

    def render(self):
        if self.render_mode is None or self._state is None:
            return None
        openings = np.asarray(self.params.openings)
        x, y = (int(v) for v in np.asarray(self._state.pos))
        if self.render_mode == "ansi":
            return self._text(openings, x, y)
        return maze_picture(openings, self.size, (x, y))

    def _text(self, openings: np.ndarray, ax: int, ay: int) -> str:
        m = self.size
        rows = ["+" + "--+" * m]
        for y in range(m):
            cells, floor = "|", "+"
            for x in range(m):
                mark = "A " if (x, y) == (ax, ay) else ("E " if (x, y) == (m - 1, m - 1) else "  ")
                cells += mark + (" " if openings[y, x, 2] else "|")
                floor += ("  " if openings[y, x, 1] else "--") + "+"
            rows += [cells, floor]
        return "\n".join(rows)
