"""The base of the methods that read the utility as a state value ``h(s)`` (PBRS PPO, HuRL
PPO): its fields, its checks, and ``h`` of each step's state and next state."""

from __future__ import annotations

from dataclasses import dataclass, field

import jax.numpy as jnp

from dtguided.algos.method import Source, require_utility
from dtguided.algos.methods.ppo import PPO
from dtguided.algos.ppo import PPOConfig, Transition
from dtguided.algos.presets import learner_ppo
from dtguided.guidance.corruption import STATE_VALUE
from dtguided.guidance.heuristic import step_values, value_scale
from dtguided.guidance.priors import Prior
from dtguided.guidance.utilities import Utility


@dataclass(frozen=True)
class HeuristicPPO(PPO):
    """``return_range``: the problem's, onto which the utility's range is mapped; ``prior``:
    the DT agent's policy under which the utility's expected value is taken (the fusion
    prior). Not registered."""

    looks_ahead = True
    reads = STATE_VALUE

    ppo: PPOConfig = field(default_factory=PPOConfig)
    utility: Utility | None = None
    return_range: tuple[float, float] = (0.0, 1.0)
    prior: Prior = field(default_factory=Prior)

    def __post_init__(self) -> None:
        require_utility(self)
        value_scale(self.utility, self.return_range)  # refuses a utility without a range

    def values(self, utilities, next_utilities, terminated):
        """``(h(s), h(s'))`` of a step, ``h(s') = 0`` at a terminal ``s'``."""
        return step_values(
            utilities, next_utilities, terminated, self.prior, self.utility, self.return_range
        )

    def bootstrapped(self, rollout: Transition, next_values: jnp.ndarray) -> jnp.ndarray:
        """``h(s')`` where the update looks past the step: 0 also at a truncated step when
        PPO does not bootstrap truncation (``original-code``), which then ends the return
        there as a terminal state would."""
        if self.ppo.bootstrap_truncation:
            return next_values
        return jnp.where(rollout.truncated, 0.0, next_values)

    @classmethod
    def check(cls, problem: Source, variant: int | None) -> None:
        del variant
        value_scale(problem.knowledge("paper").utility, problem.return_range)

    @classmethod
    def configure(cls, problem: Source, preset: str):
        knowledge = problem.knowledge(preset)
        return cls(
            learner_ppo(preset), knowledge.utility, problem.return_range, knowledge.fusion_prior
        )
