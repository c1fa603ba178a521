"""Jump-Start RL (Uchendu et al., ICML 2023) for any SB3 learner, as a Gymnasium wrapper.

``PPO("MlpPolicy", JumpStart(Monitor(env), heuristic))``: at each reset the DT agent (the
guide, actions drawn from ``p_DT``) acts for the first ``h`` steps of the episode inside the
wrapper, and the learner's first observation is the state it hands over; so the guide's steps
never enter the learner's buffer or loss (the JAX engine's ``jsrl-ppo`` weighs them 0), and any
SB3 algorithm can be jump-started. ``h`` follows JSRL's curriculum, the engine's own functions
(``algos.methods.jsrl_ppo``): ``stages`` equal steps from the horizon ``H`` to 0, the next when
the moving average of the last ``window`` episode returns (guide and learner together) comes
within ``tolerance`` of the best so far. ``H`` is the guide's mean length over its first
``calibration`` episodes, which it plays whole (or a fixed ``horizon``).

Every environment step counts: :attr:`JumpStart.guide_steps` is the guide's share (SB3's
``num_timesteps`` counts the learner's only). An episode the guide plays whole ends inside
``reset``, where SB3 sees no episode end: a ``Monitor`` inside the wrapper (as above) records
every episode, one outside only those the learner finished.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from dtguided.algos.methods.jsrl_ppo import evaluated, guide_share, guide_steps, start_curriculum
from dtguided.integrations.sb3.heuristic import Heuristic, check_env

#: The most steps the guide may take inside one ``reset`` before it is an error: an environment
#: whose episodes never end (no time limit) would otherwise keep ``reset`` from returning.
MAX_GUIDE_STEPS = 1_000_000


class JumpStart(gym.Wrapper):
    """The guide acts for the first ``h`` steps of each episode (module docstring)."""

    def __init__(
        self,
        env: gym.Env,
        heuristic: Heuristic,
        horizon: int | None = None,
        calibration: int = 5,
        stages: int = 10,
        window: int = 5,
        tolerance: float = 0.05,
        seed: int = 0,
    ):
        super().__init__(env)
        check_env(env.action_space, "JSRL")
        if horizon is not None and horizon < 1:
            raise ValueError(f"horizon must be None (the guide's) or >= 1, got {horizon}")
        if calibration < 1 or stages < 1 or window < 1:
            raise ValueError("calibration, stages and window must be >= 1")
        if tolerance < 0:
            raise ValueError(f"tolerance must be >= 0, got {tolerance}")
        self.heuristic, self.horizon, self.calibration = heuristic, horizon, calibration
        self.stages, self.tolerance = stages, tolerance
        self.curriculum = start_curriculum(window)
        self.rng = np.random.default_rng(seed)
        self.guide_steps = 0  # environment steps the guide took
        self.measured_steps, self.measured_episodes = 0, 0  # calibration episodes played whole
        self.episode_return, self.episode_length = 0.0, 0

    @property
    def stage(self) -> int:
        """The curriculum's stage: 0 (the guide's whole horizon) .. ``stages`` (the learner's)."""
        return int(self.curriculum.stage)

    def handover(self) -> float:
        """``h`` of the next episode (infinite while the guide is calibrating ``H``)."""
        if self.horizon is None and self.measured_episodes < self.calibration:
            return np.inf
        total = self.horizon or self.measured_steps / self.measured_episodes
        return float(guide_steps(guide_share(self.curriculum, self.stages), total))

    def reset(self, **kwargs: Any):
        taken = 0
        while True:
            obs, info = self.env.reset(**kwargs)
            kwargs.pop("seed", None)  # a seed starts the first episode only
            self.episode_return, self.episode_length = 0.0, 0
            h = self.handover()
            while self.episode_length < h:
                action = self.heuristic.act(np.asarray(obs)[None], self._actions(), self.rng)
                obs, reward, terminated, truncated, info = self.env.step(int(action[0]))
                self.guide_steps += 1
                taken += 1
                if taken > MAX_GUIDE_STEPS:
                    raise RuntimeError(
                        f"JSRL's guide took {MAX_GUIDE_STEPS:,} steps in one reset without "
                        "handing over: does the environment end its episodes (a TimeLimit)?"
                    )
                self._count(reward)
                if terminated or truncated:
                    self._episode_end(whole=True)
                    break
            else:
                return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._count(reward)
        if terminated or truncated:
            self._episode_end(whole=False)
        return obs, reward, terminated, truncated, info

    def _actions(self) -> int:
        return int(self.action_space.n)

    def _count(self, reward: float) -> None:
        self.episode_return += float(reward)
        self.episode_length += 1

    def _episode_end(self, whole: bool) -> None:
        """An episode's return is one evaluation of the curriculum; a whole one of the guide's
        measures ``H`` until ``calibration`` are in."""
        if whole and self.measured_episodes < self.calibration:
            self.measured_steps += self.episode_length
            self.measured_episodes += 1
        self.curriculum = evaluated(
            self.curriculum, np.float32(self.episode_return), self.stages, self.tolerance
        )
