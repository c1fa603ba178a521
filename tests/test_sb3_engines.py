"""The same method in both engines: each SB3 method against the JAX engine's method of the same
name on cart pole, with SB3's own PPO against the engine's PPO as the control.

Per method, 8 seeds x 300 episodes on each side, the same settings (SB3's PPO defaults, the
``paper`` preset's utility, prior and schedules): SB3's mean return over the first 50 and the
last 50 episodes must lie inside the 95% bootstrap CI of the engine's mean over its 8 runs.
SB3 trains step by step in Python: this file takes about a quarter of an hour on two cores,
so it is marked ``engines`` and left out of the default run (``pytest -m engines`` runs it).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
import torch
from conftest import paper_runs
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor

import dtguided  # noqa: F401 (registers dtguided/CartPole-v0)
from dtguided.algos import train
from dtguided.analysis.statistics import bootstrap_mean
from dtguided.integrations.sb3 import (
    KLPPO,
    DTGuidedPPO,
    Heuristic,
    HuRLPPO,
    JumpStart,
    PBRSReward,
    clone_heuristic,
)
from dtguided.problems import cartpole_utility, get_problem

pytestmark = [pytest.mark.slow, pytest.mark.engines]
torch.set_num_threads(1)

SEEDS, EPISODES, WINDOW = 8, 300, 50


class _Until(BaseCallback):
    """Stops learning once ``monitor`` has recorded ``episodes`` episodes (a Monitor inside
    every wrapper sees the episodes JSRL's guide plays whole inside ``reset`` too)."""

    def __init__(self, monitor: Monitor, episodes: int):
        super().__init__()
        self.monitor, self.episodes = monitor, episodes

    def _on_step(self) -> bool:
        return len(self.monitor.get_episode_rewards()) < self.episodes


def _sb3(method: str, seed: int) -> np.ndarray:
    """One SB3 run of ``method``: its first :data:`EPISODES` episode returns."""
    heuristic = Heuristic.from_utility(cartpole_utility)
    rewards = get_problem("cartpole").reward_range
    monitor = Monitor(gym.make("dtguided/CartPole-v0"))
    common = {"seed": seed, "device": "cpu"}
    if method == "ppo":
        model = PPO("MlpPolicy", monitor, **common)
    elif method == "dt-ppo":
        model = DTGuidedPPO("MlpPolicy", monitor, utility=heuristic, **common)
    elif method == "kl-ppo":
        model = KLPPO("MlpPolicy", monitor, heuristic, **common)
    elif method == "jsrl-ppo":
        model = PPO("MlpPolicy", JumpStart(monitor, heuristic, seed=seed), **common)
    elif method == "pbrs-ppo":
        model = PPO("MlpPolicy", PBRSReward(monitor, heuristic, rewards, 0.99), **common)
    elif method == "hurl-ppo":
        model = HuRLPPO("MlpPolicy", lambda: monitor, heuristic, rewards, **common)
    else:  # bc-dt-ppo: the clone's demonstrations are not episodes of the curve
        model = PPO("MlpPolicy", Monitor(gym.make("dtguided/CartPole-v0")), **common)
        clone_heuristic(model, heuristic, seed=seed)
        model.set_env(monitor)
    model.learn(100 * EPISODES, callback=_Until(monitor, EPISODES))
    return np.asarray(monitor.get_episode_rewards()[:EPISODES])


@pytest.mark.parametrize(
    "method", ["ppo", "dt-ppo", "kl-ppo", "jsrl-ppo", "pbrs-ppo", "hurl-ppo", "bc-dt-ppo"]
)
def test_each_sb3_method_matches_the_engines(method):
    ours = np.stack([_sb3(method, seed) for seed in range(SEEDS)])
    engine = train(paper_runs("cartpole", method, range(SEEDS), EPISODES)).returns
    for window in (slice(0, WINDOW), slice(EPISODES - WINDOW, EPISODES)):
        interval = bootstrap_mean(engine[:, window].mean(1))
        mean = ours[:, window].mean()
        assert interval.low <= mean <= interval.high, (method, window, mean, interval)
