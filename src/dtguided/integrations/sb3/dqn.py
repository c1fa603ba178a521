"""DQN with a heuristic, on Stable-Baselines3: DT-guided exploration (:class:`DTGuidedDQN`)
and Q-values masked where the heuristic marks an action impossible (:class:`MaskedDQN`);
:func:`sb3_dqn_arguments` gives SB3's DQN the JAX engine's settings."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork

from dtguided.algos.methods.mask_ppo import MASKED_LOGIT
from dtguided.guidance.schedules import GuidanceSchedule, linear
from dtguided.integrations.sb3.guided import Guide
from dtguided.integrations.sb3.heuristic import (
    BatchUtility,
    Heuristic,
    as_heuristic,
    batch_of,
    require_heuristic,
)


class ExploringDQN(DQN):
    """SB3's DQN whose exploratory actions, the warm-up's and epsilon's, come from
    :meth:`explore` (uniform over the actions in SB3's); its greedy actions and every other
    argument are DQN's own. Not for direct use: the base of the two below."""

    def explore(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        if not deterministic and np.random.rand() < self.exploration_rate:
            vectorized = self.policy.is_vectorized_observation(observation)
            batch = observation if vectorized else np.asarray(observation)[None]
            actions = self.explore(np.asarray(batch))
            return (actions if vectorized else actions[0]), state
        return self.policy.predict(observation, state, episode_start, deterministic)

    def _sample_action(self, learning_starts, action_noise=None, n_envs=1):
        if self.num_timesteps < learning_starts:  # the warm-up's steps
            action = self.explore(np.asarray(self._last_obs))
            return action, action
        return super()._sample_action(learning_starts, action_noise, n_envs)


class DTGuidedDQN(ExploringDQN):
    """SB3's DQN whose exploratory actions are drawn from ``w * p_DT + (1 - w) * uniform``
    (the JAX engine's ``epsilon`` fusion, ``docs/dqn.md``); its greedy actions and TD targets
    are DQN's own. Its guide (the heuristic and schedule) is saved with the model."""

    def __init__(
        self,
        policy: Any,
        env: Any,
        utility: Heuristic | BatchUtility | None = None,
        temperature: float | None = None,
        guidance: GuidanceSchedule | None = None,
        prior: str | None = None,
        **kwargs: Any,
    ):
        require_heuristic(utility, kwargs, "DTGuidedDQN")
        if utility is not None:  # None: SB3's load, which restores the saved guide after this
            heuristic = as_heuristic(utility, temperature, prior)
            self.guide = Guide(heuristic, guidance or linear(10_000))
        super().__init__(policy, env, **kwargs)

    @property
    def guidance_weight(self) -> float:
        """w at the current step."""
        return self.guide.weight(self.num_timesteps, 0)

    def exploration_probabilities(self, obs: np.ndarray) -> np.ndarray:
        """``w * p_DT + (1 - w) * uniform`` of a batch of observations ``[B, num_actions]``."""
        actions = int(self.action_space.n)
        p_dt = np.exp(self.guide.log_prior(obs, actions)).astype(np.float64)
        p_dt /= p_dt.sum(axis=-1, keepdims=True)
        weight = self.guidance_weight
        return weight * p_dt + (1.0 - weight) / actions

    def explore(self, obs: np.ndarray) -> np.ndarray:
        rng = self.action_space.np_random
        return np.array([rng.choice(len(p), p=p) for p in self.exploration_probabilities(obs)])


class MaskedQNetwork(QNetwork):
    """SB3's Q-network whose Q-values of the actions the heuristic marks impossible on an
    observation are lowered by ``-MASKED_LOGIT`` (MaskablePPO's masked logit), so that the
    greedy action, the TD target's max and ``predict`` all leave them out."""

    def __init__(self, *args: Any, heuristic: Heuristic, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.heuristic = heuristic

    def forward(self, obs: th.Tensor) -> th.Tensor:
        q = super().forward(obs)
        batch = batch_of(obs.detach().cpu().numpy(), self.observation_space)
        possible = self.heuristic.possible(batch, q.shape[-1])
        masked = th.as_tensor(np.where(possible, 0.0, MASKED_LOGIT), dtype=q.dtype, device=q.device)
        return q + masked


class MaskedDQNPolicy(DQNPolicy):
    """SB3's DQN policy with :class:`MaskedQNetwork`s (online and target); ``heuristic``
    arrives through ``policy_kwargs`` (:class:`MaskedDQN` puts it there)."""

    def __init__(self, *args: Any, heuristic: Heuristic, **kwargs: Any):
        self.heuristic = heuristic  # make_q_net, which DQNPolicy's __init__ calls, reads it
        super().__init__(*args, **kwargs)

    def make_q_net(self) -> MaskedQNetwork:
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return MaskedQNetwork(**net_args, heuristic=self.heuristic).to(self.device)


class MaskedDQN(ExploringDQN):
    """SB3's DQN that never takes an action the heuristic marks impossible (the masked-DQN
    counterpart of MaskablePPO): its Q-values are masked (:class:`MaskedQNetwork`) and its
    exploratory actions are drawn uniformly among the possible ones. The heuristic needs
    ``impossible``; it is saved with the model (in its ``policy_kwargs``)."""

    policy_aliases = {"MlpPolicy": MaskedDQNPolicy}  # noqa: RUF012 (SB3's class attribute)

    def __init__(self, policy: Any, env: Any, heuristic: Heuristic | None = None, **kwargs: Any):
        require_heuristic(heuristic, kwargs, "MaskedDQN")
        self.heuristic = heuristic  # None: SB3's load, which restores the saved one after this
        if heuristic is not None:
            heuristic.require("impossible", "masking")
            given = kwargs.get("policy_kwargs") or {}
            kwargs["policy_kwargs"] = {**given, "heuristic": heuristic}
        super().__init__(policy, env, **kwargs)

    def explore(self, obs: np.ndarray) -> np.ndarray:
        rng = self.action_space.np_random
        possible = self.heuristic.possible(obs, int(self.action_space.n))
        return np.array([rng.choice(np.flatnonzero(row)) for row in possible])


def sb3_dqn_arguments(config: Any, total_steps: int) -> dict:
    """SB3 DQN's keyword arguments for the engine's ``DQNConfig``: the same settings, its
    exploration fraction of ``total_steps`` (what ``learn`` is given) ending where the
    engine's ``exploration_steps`` do."""
    return {
        "learning_rate": config.learning_rate,
        "batch_size": config.batch_size,
        "buffer_size": config.buffer_size,
        "learning_starts": config.learning_starts,
        "gamma": config.gamma,
        "target_update_interval": config.target_update_interval,
        "train_freq": config.train_freq,
        "gradient_steps": config.gradient_steps,
        "exploration_fraction": min(config.exploration_steps / total_steps, 1.0),
        "exploration_final_eps": config.exploration_final_eps,
        "max_grad_norm": config.max_grad_norm,
        "policy_kwargs": {"net_arch": list(config.hidden)},
    }
