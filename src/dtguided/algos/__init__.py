"""PPO, the agents built on it, and the episode-counted training program."""

from dtguided.algos.agents import AGENTS, AgentConfig
from dtguided.algos.ppo import PPOConfig
from dtguided.algos.train import TrainResult, train

__all__ = ["AGENTS", "AgentConfig", "PPOConfig", "TrainResult", "train"]
