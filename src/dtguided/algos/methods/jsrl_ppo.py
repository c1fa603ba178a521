"""JSRL PPO: Jump-Start RL (Uchendu et al., ICML 2023) with the DT agent as the guide. The
guide acts for the first ``h`` steps of each episode, the network after; ``h`` shrinks from
the horizon ``H`` to 0 as the guidance weight ``w`` decays (``h = ceil(w * H)``), so the
network starts from states ever closer to the episode's start. ``H`` is the run's episode cap
unless set: JSRL's curriculum starts from the guide's whole episode.

JSRL's paper shrinks ``h`` in stages, each when the learner's return reaches a threshold;
here the stages follow ``w``'s schedule, the same budget as DT-guided PPO's. PPO is on-policy:
the guide's steps are not the network's actions, so they are left out of the update (zero
weight in the policy and value losses); the network learns from its own steps only, whose
advantages look at later steps of the same episode, all its own.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax.numpy as jnp

from dtguided.algos.method import Decision, Source, register_method, require_utility
from dtguided.algos.methods.dt import dt_logits
from dtguided.algos.methods.ppo import PPO
from dtguided.algos.networks import actor_logits
from dtguided.algos.ppo import PPOConfig, update
from dtguided.algos.presets import learner_ppo
from dtguided.guidance.knowledge import DTAction, check_dt_action
from dtguided.guidance.priors import Prior
from dtguided.guidance.schedules import GuidanceSchedule, linear, refuse_adaptive
from dtguided.guidance.utilities import Utility


def guide_steps(weight, horizon):
    """``h = ceil(w * H)``: how many steps of an episode the guide takes."""
    return jnp.ceil(weight * horizon).astype(jnp.int32)


@register_method
@dataclass(frozen=True)
class JSRLPPO(PPO):
    """``horizon``: the guide's steps per episode while ``w = 1``; ``None`` (the default): the
    run's episode cap, so that at first the guide plays whole episodes on every problem."""

    name = "jsrl-ppo"
    label = "JSRL PPO"
    colour = "gold"
    hatch = "\\\\"
    summary = "the DT agent acts for the first h steps of each episode, h shrinking to 0"

    ppo: PPOConfig = field(default_factory=PPOConfig)
    utility: Utility | None = None
    prior: Prior = field(default_factory=Prior)
    dt_action: DTAction = "sample"
    schedule: GuidanceSchedule = field(default_factory=GuidanceSchedule)
    horizon: int | None = None

    def __post_init__(self) -> None:
        require_utility(self)
        refuse_adaptive(self)
        check_dt_action(self.dt_action)
        if self.horizon is not None and self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")

    def decide(
        self, params, obs, utilities, env_steps, minibatches, episode_step, adaptation
    ) -> Decision:
        weight = self.schedule.weight(env_steps, minibatches)
        guide = episode_step < guide_steps(weight, adaptation)
        own = actor_logits(params, obs)
        guided = dt_logits(utilities, self.prior.log_prob(utilities), self.dt_action)
        logits = jnp.where(guide, guided, own)
        return Decision(logits, jnp.zeros_like(own), weight, guide)

    def start_adaptation(self, episode_cap):
        """The run's horizon ``H``: carried as its adaptation state, which never changes."""
        return jnp.int32(episode_cap if self.horizon is None else self.horizon)

    def acting_adaptation(self, episode_cap):
        return self.start_adaptation(episode_cap)

    def update(self, learner, rollout, last_obs, key, env_steps, minibatches):
        del env_steps, minibatches
        batch = self.batch(learner, rollout, last_obs)
        own = 1.0 - rollout.extras.astype(jnp.float32)
        return update(learner, batch._replace(importance=own), key, self.ppo)

    @classmethod
    def configure(cls, problem: Source, preset: str) -> JSRLPPO:
        knowledge = problem.knowledge(preset)
        return cls(
            learner_ppo(preset),
            knowledge.utility,
            knowledge.fusion_prior,
            knowledge.dt_action,
            linear(10_000),
        )
