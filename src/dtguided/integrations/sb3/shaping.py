"""Reward shaping from the heuristic's state value, on Stable-Baselines3: PBRS (a Gymnasium
reward wrapper) and HuRL (a PPO whose discount follows its schedule).

The state value is the JAX engine's (``guidance.heuristic``): the utility's mean under
``p_DT``, mapped from the heuristic's ``range`` onto ``value_range``, which should be one
step's reward range (the engine's default ``potential="reward"``: the shaping terms are then
of a reward's size; ``results/injection/README.md`` measures what the return's range cost).
``h(s') = 0`` where ``s'`` is terminal; a truncated step's ``s'`` keeps its value. Logged
returns (``Monitor`` inside the wrapper) stay the environment's.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from dtguided.algos.methods.hurl_ppo import mixing, reshaped_reward
from dtguided.algos.methods.pbrs_ppo import shaped_reward
from dtguided.integrations.sb3.heuristic import Heuristic, check_env, require_heuristic


class _HeuristicValue(gym.Wrapper):
    """Keeps ``h`` of the current observation (0 past a terminal step)."""

    def __init__(self, env: gym.Env, heuristic: Heuristic, value_range: tuple[float, float]):
        super().__init__(env)
        check_env(env.action_space, "shaping")
        heuristic.require("range", "shaping (the utility read as a state value)")
        low, high = (float(v) for v in value_range)
        if not low < high:
            raise ValueError(f"value_range must be (low, high) with low < high, got {value_range}")
        self.heuristic, self.value_range = heuristic, (low, high)
        self.value = 0.0

    def h(self, obs: Any) -> float:
        batch = np.asarray(obs)[None]
        num_actions = int(self.action_space.n)
        return float(self.heuristic.state_value(batch, num_actions, self.value_range)[0])

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.value = self.h(obs)
        return obs, info

    def next_value(self, obs: Any, terminated: bool) -> float:
        """``h(s')``, 0 at a terminal ``s'``; the wrapper's value becomes it."""
        here = self.value
        self.value = 0.0 if terminated else self.h(obs)
        return here


class PBRSReward(_HeuristicValue):
    """``r + gamma * Phi(s') - Phi(s)``, ``Phi`` the heuristic's state value (Ng, Harada and
    Russell 1999): the optimal policy is unchanged. ``gamma`` should be the learner's."""

    def __init__(
        self, env: gym.Env, heuristic: Heuristic, value_range: tuple[float, float], gamma: float
    ):
        super().__init__(env, heuristic, value_range)
        self.gamma = gamma

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        potential = self.next_value(obs, terminated)
        shaped = shaped_reward(float(reward), potential, self.value, self.gamma)
        return obs, shaped, terminated, truncated, info


class HuRLReward(_HeuristicValue):
    """``r + (1 - lambda) * gamma * h(s')`` (HuRL's reshaped reward), ``lambda`` set from
    outside (:class:`HuRLPPO` sets it at each rollout)."""

    def __init__(
        self, env: gym.Env, heuristic: Heuristic, value_range: tuple[float, float], gamma: float
    ):
        super().__init__(env, heuristic, value_range)
        self.gamma, self.mixing = gamma, 1.0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.next_value(obs, terminated)
        shaped = reshaped_reward(float(reward), self.value, self.mixing, self.gamma)
        return obs, shaped, terminated, truncated, info


class HuRLPPO(PPO):
    """SB3's PPO on HuRL's problem (Cheng, Kolobov and Swaminathan 2021): each environment
    wrapped in :class:`HuRLReward` (under a ``Monitor``, so logged returns are the
    environment's), the discount ``lambda * gamma`` and ``lambda`` rising from
    ``initial_lambda`` to 1 by HuRL's tanh schedule over ``steps`` environment steps, as the
    JAX engine's ``hurl-ppo``. ``env``: a Gymnasium environment, or a function making one (for
    ``n_envs`` copies). ``lambda`` is set at the start of each rollout (the engine's at its
    end: one rollout apart)."""

    def __init__(
        self,
        policy: Any,
        env: gym.Env | Any,
        heuristic: Heuristic | None = None,
        value_range: tuple[float, float] | None = None,
        initial_lambda: float = 0.95,
        steps: int = 10_000,
        gamma: float = 0.99,
        n_envs: int = 1,
        **kwargs: Any,
    ):
        if not 0 <= initial_lambda <= 1:
            raise ValueError(f"initial_lambda must be in [0, 1], got {initial_lambda}")
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        self.initial_lambda, self.hurl_steps, self.base_gamma = initial_lambda, steps, gamma
        if heuristic is None:  # SB3's load: the environment given is already wrapped
            require_heuristic(heuristic, kwargs, "HuRLPPO")
            super().__init__(policy, env, gamma=gamma, **kwargs)
            return
        if value_range is None:
            raise ValueError("HuRL PPO needs value_range: one step's reward range")
        factory = callable(env) and not isinstance(env, gym.Env)
        if n_envs > 1 and not factory:
            raise ValueError("n_envs > 1 needs a function that makes the environment, not one env")
        make = env if factory else (lambda: env)

        def wrapped() -> gym.Env:
            made = make()
            logged = made if is_wrapped(made, Monitor) else Monitor(made)
            return HuRLReward(logged, heuristic, value_range, gamma)

        super().__init__(policy, DummyVecEnv([wrapped] * n_envs), gamma=gamma, **kwargs)

    @property
    def mixing(self) -> float:
        """HuRL's ``lambda`` at the current step."""
        return float(mixing(self.num_timesteps, self.initial_lambda, self.hurl_steps))

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps) -> bool:
        if not all(env.env_is_wrapped(HuRLReward)):
            raise ValueError(
                "HuRLPPO's environments must be HuRLReward-wrapped (a loaded model: pass "
                "env=HuRLPPO(...).get_env() or DummyVecEnv of HuRLReward(Monitor(env), ...))"
            )
        lam = self.mixing
        self.gamma = rollout_buffer.gamma = lam * self.base_gamma
        env.set_attr("mixing", lam)
        self.logger.record("hurl/lambda", lam)
        return super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
