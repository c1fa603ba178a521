"""DT-guided PPO (paper §3.3): the network's logits plus ``w * log p_DT``, w decaying to 0."""

from __future__ import annotations

from dataclasses import dataclass, field

from dtguided.algos.method import Decision, Method, Source, register_method
from dtguided.algos.networks import actor_logits
from dtguided.algos.ppo import PPOConfig
from dtguided.algos.presets import check_preset, learner_ppo
from dtguided.guidance.fusion import fuse, guidance_term
from dtguided.guidance.priors import Prior
from dtguided.guidance.schedules import GuidanceSchedule, linear, per_call
from dtguided.guidance.utilities import Utility


@register_method
@dataclass(frozen=True)
class DTGuidedPPO(Method):
    """The guidance term is stored with each transition and added again at update time, so
    PPO's ratio measures only the network's change (``docs/method.md``)."""

    name = "dt-ppo"
    label = "DT-guided PPO"
    colour = "tab:red"
    hatch = "-"
    summary = "PPO whose logits add w * log p_DT, w decaying from 1 to 0 (the paper's method)"

    utility: Utility
    prior: Prior = field(default_factory=Prior)
    schedule: GuidanceSchedule = field(default_factory=GuidanceSchedule)
    ppo: PPOConfig = field(default_factory=PPOConfig)

    def __post_init__(self) -> None:
        if self.utility is None:
            raise ValueError("method 'dt-ppo' needs a utility")

    def decide(self, params, obs, utilities, env_steps, minibatches) -> Decision:
        weight = self.schedule.weight(env_steps, minibatches)
        guidance = guidance_term(weight, self.prior.log_prob(utilities))
        return Decision(fuse(actor_logits(params, obs), guidance), guidance, weight)

    @classmethod
    def configure(cls, problem: Source, preset: str) -> DTGuidedPPO:
        knowledge = problem.knowledge(preset)
        original = check_preset(preset) == "original-code"
        schedule = per_call(1e-4) if original else linear(10_000)
        return cls(knowledge.utility, knowledge.fusion_prior, schedule, learner_ppo(preset))
