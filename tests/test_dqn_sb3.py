"""The JAX DQN against Stable-Baselines3's own DQN with the same hyperparameters (the
independent reference), on the paper's cart pole (g 9.81, 100-step cap); SB3's DT-guided DQN."""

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
from dtguided.algos.dqn import COMPACT, DQNConfig
from dtguided.analysis.statistics import bootstrap_mean
from dtguided.guidance import constant
from dtguided.integrations.sb3 import DTGuidedDQN, EpisodeReturns, batched, sb3_dqn_arguments
from dtguided.problems import cartpole_utility

pytestmark = pytest.mark.slow  # SB3 trains in PyTorch, step by step
torch.set_num_threads(1)

SEEDS, EPISODES, WINDOW = 8, 200, slice(100, 200)
#: The compact settings (the zoo's with a 64x64 network and half its gradient steps) for both
#: sides: SB3's time goes to its per-step Python, so this halves the check's cost; it still
#: learns (about 22 to 80 over the 200 episodes on either side).
COMPARED = COMPACT


def _sb3_returns(seed: int, config: DQNConfig) -> np.ndarray:
    """SB3's DQN with the JAX DQN's settings (``sb3_dqn_arguments``)."""
    budget = 100 * EPISODES  # the most steps EPISODES cart-pole episodes can take
    model = DQN(
        "MlpPolicy",
        Monitor(gym.make("dtguided/CartPole-v0")),
        **sb3_dqn_arguments(config, budget),
        seed=seed,
        device="cpu",
    )
    log = EpisodeReturns(episodes=EPISODES)
    model.learn(budget, callback=log)
    return np.asarray(log.returns[:EPISODES])


def test_jax_dqn_learns_as_sb3s_dqn():
    """Mean return over episodes 100-200, per run, 8 seeds each, the same settings on both
    sides (:data:`COMPARED`): the two 95% bootstrap CIs of the mean overlap (they differ in
    their random streams and initialisation draws only)."""
    sb3 = np.stack([_sb3_returns(seed, COMPARED) for seed in range(SEEDS)])
    ours = train(paper_runs("cartpole", "dqn", range(SEEDS), EPISODES, dqn=COMPARED)).returns
    theirs, mine = bootstrap_mean(sb3[:, WINDOW].mean(1)), bootstrap_mean(ours[:, WINDOW].mean(1))
    assert theirs.low <= mine.high and mine.low <= theirs.high, (theirs, mine)
    assert mine.mean > ours[:, :50].mean() + 5  # and it does learn


def _sb3_first_50(model_class, seed: int, **kwargs) -> float:
    model = model_class(
        "MlpPolicy",
        Monitor(gym.make("dtguided/CartPole-v0")),
        **sb3_dqn_arguments(DQNConfig(), 50_000),
        seed=seed,
        device="cpu",
        **kwargs,
    )
    log = EpisodeReturns(episodes=50)
    model.learn(50_000, callback=log)
    return float(np.mean(log.returns[:50]))


def test_sb3_dt_dqn_explores_from_the_prior():
    env = Monitor(gym.make("dtguided/CartPole-v0"))
    obs = np.zeros((3, 4), np.float32)
    for weight, expected in ((1.0, None), (0.0, np.full((3, 2), 0.5))):
        model = DTGuidedDQN(
            "MlpPolicy",
            env,
            utility=batched(cartpole_utility),
            guidance=constant(weight),
            device="cpu",
            seed=0,
        )
        probs = model.exploration_probabilities(obs)
        if expected is None:
            expected = np.exp(model.guide.log_prior(obs, 2))
        np.testing.assert_allclose(probs, expected, rtol=1e-5)


def test_sb3_dt_dqn_starts_better_than_sb3s_dqn():
    """SB3's DQN against the same with DT-guided exploration, 4 seeds, first 50 episodes:
    at least 10 return points better (as the JAX engine's, tests/test_dqn.py)."""
    seeds = range(4)
    guided = [_sb3_first_50(DTGuidedDQN, s, utility=batched(cartpole_utility)) for s in seeds]
    plain = [_sb3_first_50(DQN, s) for s in seeds]
    assert np.mean(guided) - np.mean(plain) >= 10.0, (guided, plain)
