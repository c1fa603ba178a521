"""The JAX DQN against Stable-Baselines3's own DQN with the same hyperparameters (the
independent reference), on the paper's cart pole (g 9.81, 100-step cap)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
import torch
from conftest import paper_runs
from stable_baselines3 import DQN
from stable_baselines3.common.monitor import Monitor

import dtguided  # noqa: F401 (registers the ids)
from dtguided.algos import train
from dtguided.algos.dqn import DQNConfig
from dtguided.analysis.statistics import bootstrap_mean
from dtguided.integrations.sb3 import EpisodeReturns

pytestmark = pytest.mark.slow  # SB3 trains in PyTorch, step by step
torch.set_num_threads(1)

SEEDS, EPISODES, WINDOW = 8, 200, slice(100, 200)


def _sb3_returns(seed: int, config: DQNConfig) -> np.ndarray:
    """SB3's DQN with the JAX DQN's settings; its exploration fraction is of the steps given
    to ``learn``, so it is set to end where the JAX DQN's does."""
    budget = 100 * EPISODES  # the most steps EPISODES cart-pole episodes can take
    model = DQN(
        "MlpPolicy",
        Monitor(gym.make("dtguided/CartPole-v0")),
        learning_rate=config.learning_rate,
        batch_size=config.batch_size,
        buffer_size=config.buffer_size,
        learning_starts=config.learning_starts,
        gamma=config.gamma,
        target_update_interval=config.target_update_interval,
        train_freq=config.train_freq,
        gradient_steps=config.gradient_steps,
        exploration_fraction=config.exploration_steps / budget,
        exploration_final_eps=config.exploration_final_eps,
        max_grad_norm=config.max_grad_norm,
        policy_kwargs={"net_arch": list(config.hidden)},
        seed=seed,
        device="cpu",
    )
    log = EpisodeReturns(episodes=EPISODES)
    model.learn(budget, callback=log)
    return np.asarray(log.returns[:EPISODES])


def test_jax_dqn_learns_as_sb3s_dqn():
    """Mean return over episodes 100-200, per run, 8 seeds each: the two 95% bootstrap CIs of
    the mean overlap (they differ in their random streams and initialisation draws only)."""
    config = DQNConfig()
    sb3 = np.stack([_sb3_returns(seed, config) for seed in range(SEEDS)])
    ours = train(paper_runs("cartpole", "dqn", range(SEEDS), EPISODES)).returns
    theirs, mine = bootstrap_mean(sb3[:, WINDOW].mean(1)), bootstrap_mean(ours[:, WINDOW].mean(1))
    assert theirs.low <= mine.high and mine.low <= theirs.high, (theirs, mine)
    assert mine.mean > ours[:, :50].mean() + 5  # and it does learn
