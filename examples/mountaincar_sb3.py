"""DT guidance for a Gymnasium environment that is not part of dtguided: MountainCar-v0.

The heuristic: push in the direction the car is already moving (it pumps energy into the
swing until the car climbs out of the valley). As a utility over the actions [push left, no
push, push right] that is ``[-v, 0, +v]``, scaled so that |v| <= 0.07 spans a useful range.

Run: python examples/mountaincar_sb3.py [--seeds 3] [--episodes 30]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor

from dtguided.analysis.statistics import bootstrap_mean
from dtguided.guidance import linear
from dtguided.integrations.sb3 import DTGuidedPPO, EpisodeReturns


def momentum_utility(obs: np.ndarray) -> np.ndarray:
    """One row per observation ``[position, velocity]``: push along the velocity."""
    velocity = obs[:, 1] / 0.07
    return np.stack([-velocity, np.zeros_like(velocity), velocity], axis=1)


def first_episodes(model_class, seed: int, episodes: int, **kwargs) -> list[float]:
    env = Monitor(gym.make("MountainCar-v0"))
    model = model_class("MlpPolicy", env, seed=seed, device="cpu", **kwargs)
    log = EpisodeReturns(episodes=episodes)
    model.learn(10**7, callback=log)
    return log.returns[:episodes]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=30)
    args = parser.parse_args()
    torch.set_num_threads(1)
    runs = {
        "PPO": [first_episodes(PPO, s, args.episodes) for s in range(args.seeds)],
        "DT-guided PPO": [
            first_episodes(
                DTGuidedPPO,
                s,
                args.episodes,
                utility=momentum_utility,
                temperature=0.1,
                guidance=linear(20_000),
            )
            for s in range(args.seeds)
        ],
    }
    print(f"mean return over the first {args.episodes} episodes, {args.seeds} seeds [95% CI]:")
    for name, returns in runs.items():
        print(f"  {name:14s} {bootstrap_mean(np.mean(returns, axis=1))}")


if __name__ == "__main__":
    main()
