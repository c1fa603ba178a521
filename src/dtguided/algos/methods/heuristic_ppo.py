"""The base of the methods that read the utility as a state value ``h(s)`` (PBRS PPO, HuRL
PPO): its fields, its checks, and ``h`` of each step's state and next state."""

from __future__ import annotations

from dataclasses import dataclass, field

from dtguided.algos.method import Source
from dtguided.algos.methods.ppo import PPO
from dtguided.algos.ppo import PPOConfig
from dtguided.algos.presets import learner_ppo
from dtguided.guidance.heuristic import step_values, value_scale
from dtguided.guidance.utilities import Utility


@dataclass(frozen=True)
class HeuristicPPO(PPO):
    """``return_range``: the problem's, which the utility's range is scaled to;
    ``temperature``: the soft maximum's (the fusion prior's). Not registered."""

    looks_ahead = True

    ppo: PPOConfig = field(default_factory=PPOConfig)
    utility: Utility | None = None
    return_range: tuple[float, float] = (0.0, 1.0)
    temperature: float = 0.5

    def __post_init__(self) -> None:
        if self.utility is None:
            raise ValueError(f"method {self.name!r} needs a utility")
        value_scale(self.utility, self.return_range)

    def values(self, utilities, next_utilities, terminated):
        """``(h(s), h(s'))`` of a step, ``h(s') = 0`` at a terminal ``s'``."""
        scale = value_scale(self.utility, self.return_range)
        return step_values(utilities, next_utilities, terminated, self.temperature, scale)

    @classmethod
    def check(cls, problem: Source, variant: int | None) -> None:
        del variant
        value_scale(problem.knowledge("paper").utility, problem.return_range)

    @classmethod
    def configure(cls, problem: Source, preset: str):
        knowledge = problem.knowledge(preset)
        return cls(
            learner_ppo(preset),
            knowledge.utility,
            problem.return_range,
            knowledge.fusion_prior.temperature,
        )
