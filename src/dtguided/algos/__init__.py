"""PPO, the registered methods built on it, and the episode-counted training program."""

from dtguided.algos import methods  # noqa: F401 (registers the built-in methods)
from dtguided.algos.method import (
    Decision,
    Method,
    Runs,
    WarmStart,
    configure,
    get_method,
    method_names,
    register_method,
)
from dtguided.algos.methods.dt import DT
from dtguided.algos.methods.dt_ppo import DTGuidedPPO
from dtguided.algos.methods.il_ppo import ILPPO
from dtguided.algos.methods.ppo import PPO
from dtguided.algos.methods.se_ppo import SEPPO
from dtguided.algos.methods.tl_ppo import TLPPO
from dtguided.algos.ppo import PPOConfig
from dtguided.algos.train import TrainingError, TrainResult, train

__all__ = [
    "DT",
    "ILPPO",
    "PPO",
    "SEPPO",
    "TLPPO",
    "DTGuidedPPO",
    "Decision",
    "Method",
    "PPOConfig",
    "Runs",
    "TrainResult",
    "TrainingError",
    "WarmStart",
    "configure",
    "get_method",
    "method_names",
    "register_method",
    "train",
]
