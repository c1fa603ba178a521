"""Plain PPO: the network alone acts (guidance weight 0)."""

from __future__ import annotations

from dataclasses import dataclass, field

import jax.numpy as jnp

from dtguided.algos.method import Decision, Method, Source, register_method
from dtguided.algos.networks import actor_logits
from dtguided.algos.ppo import PPOConfig
from dtguided.algos.presets import learner_ppo
from dtguided.guidance.fusion import fuse


def network_decision(params, obs) -> Decision:
    """The network's own policy, with a zero guidance term (w = 0)."""
    logits = actor_logits(params, obs)
    zeros = jnp.zeros_like(logits)
    return Decision(fuse(logits, zeros), zeros, jnp.float32(0.0))


@register_method
@dataclass(frozen=True)
class PPO(Method):
    name = "ppo"
    label = "PPO"
    colour = "tab:orange"
    hatch = "\\"
    summary = "PPO with Stable-Baselines3's defaults, no prior knowledge"

    ppo: PPOConfig = field(default_factory=PPOConfig)

    def decide(
        self, params, obs, utilities, env_steps, minibatches, episode_step, adaptation
    ) -> Decision:
        del utilities, env_steps, minibatches, episode_step, adaptation
        return network_decision(params, obs)

    @classmethod
    def configure(cls, problem: Source, preset: str) -> PPO:
        del problem
        return cls(learner_ppo(preset))
