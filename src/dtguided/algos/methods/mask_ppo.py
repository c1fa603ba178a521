"""Mask PPO: PPO that never takes an action the utility marks as impossible (a move into a
known wall), MaskablePPO's rule (Huang and Ontañón 2020; sb3-contrib): a masked action's
logit is pushed to -1e8, so its probability and its share of the entropy are 0. No annealing:
the mask holds for the whole run. Only for utilities that say which actions are impossible
(``Utility.impossible``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax.numpy as jnp

from dtguided.algos.method import Decision, Source, register_method
from dtguided.algos.methods.ppo import PPO
from dtguided.algos.networks import actor_logits
from dtguided.algos.ppo import PPOConfig
from dtguided.algos.presets import learner_ppo
from dtguided.guidance.corruption import IMPOSSIBLE
from dtguided.guidance.fusion import fuse
from dtguided.guidance.utilities import Utility

#: MaskablePPO's logit for a masked action.
MASKED_LOGIT = -1e8


def mask_term(impossible) -> jnp.ndarray:
    """The term added to the logits: ``MASKED_LOGIT`` on impossible actions, 0 elsewhere;
    nothing is masked where every action would be."""
    impossible = impossible & ~jnp.all(impossible, axis=-1, keepdims=True)
    return jnp.where(impossible, MASKED_LOGIT, 0.0).astype(jnp.float32)


def _impossible_actions(utility: Utility | None, name: str) -> None:
    if utility is None or utility.impossible is None:
        shown = "no utility" if utility is None else f"utility {utility.name!r}"
        raise ValueError(f"{name} needs a utility that marks impossible actions; {shown} does not")


@register_method
@dataclass(frozen=True)
class MaskPPO(PPO):
    name = "mask-ppo"
    label = "Mask PPO"
    colour = "tab:gray"
    hatch = "//"
    summary = "PPO with the actions the utility marks impossible masked out (MaskablePPO's rule)"
    reads = IMPOSSIBLE

    ppo: PPOConfig = field(default_factory=PPOConfig)
    utility: Utility | None = None

    def __post_init__(self) -> None:
        _impossible_actions(self.utility, self.name)

    def decide(
        self, params, obs, utilities, env_steps, minibatches, episode_step, adaptation
    ) -> Decision:
        del env_steps, minibatches, episode_step, adaptation
        mask = mask_term(self.utility.impossible(utilities))
        return Decision(fuse(actor_logits(params, obs), mask), mask, jnp.float32(0.0))

    @classmethod
    def check(cls, problem: Source, variant: int | None) -> None:
        del variant
        _impossible_actions(problem.knowledge("paper").utility, cls.name)

    @classmethod
    def configure(cls, problem: Source, preset: str) -> MaskPPO:
        return cls(learner_ppo(preset), problem.knowledge(preset).utility)
