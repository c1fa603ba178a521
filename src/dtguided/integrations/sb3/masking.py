"""Action masking from the heuristic's impossible actions, for sb3-contrib's ``MaskablePPO``.

``MaskablePPO("MlpPolicy", HeuristicMask(env, heuristic))``: the wrapper remembers the last
observation and answers ``action_masks()``, the method MaskablePPO asks every environment for
(sb3-contrib's ``ActionMasker`` protocol), with the actions the heuristic does not mark
impossible (every action where it would mark them all, as the JAX engine's ``mask-ppo``).
MaskablePPO itself is sb3-contrib's (``pip install 'dtguided[sb3-contrib]'``); this module
needs only Gymnasium. DQN's counterpart is :class:`~dtguided.integrations.sb3.dqn.MaskedDQN`.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from dtguided.integrations.sb3.heuristic import Heuristic, check_env


class HeuristicMask(gym.Wrapper):
    """``action_masks()`` of the current observation from ``heuristic.impossible``."""

    def __init__(self, env: gym.Env, heuristic: Heuristic):
        super().__init__(env)
        check_env(env.action_space, "masking")
        heuristic.require("impossible", "masking")
        self.heuristic = heuristic
        self._obs: Any = None

    def reset(self, **kwargs: Any):
        self._obs, info = self.env.reset(**kwargs)
        return self._obs, info

    def step(self, action):
        self._obs, reward, terminated, truncated, info = self.env.step(action)
        return self._obs, reward, terminated, truncated, info

    def action_masks(self) -> np.ndarray:
        """``bool [num_actions]``: True where the action may be taken."""
        if self._obs is None:
            raise RuntimeError("action_masks() before reset(): there is no observation yet")
        batch = np.asarray(self._obs)[None]
        return self.heuristic.possible(batch, int(self.action_space.n))[0]
