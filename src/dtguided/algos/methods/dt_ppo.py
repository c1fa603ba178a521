"""DT-guided PPO (paper §3.3): the network's logits plus ``w * log p_DT``, w decaying to 0.

How the guidance term enters PPO's update (``update_guidance``, ``docs/method.md``):

- ``stored``: ``w * log p_DT`` as collected is added again at update time, so the PPO ratio
  measures only the network's change (1 before the first step);
- ``current`` (the authors' code): ``log p_DT`` is stored and multiplied by the w in force
  when each minibatch is evaluated; the old log-probs stay as collected, so the ratio also
  carries the prior's change of weight;
- ``consistent``: the current w as in ``current``, with the old log-probs recomputed at that w
  (the ratio is 1 again): it separates the lower w in the gradient from the ratio's offset.

``distillation`` adds that coefficient times ``KL(target || pi_net)`` to the loss, the target
being the guided policy that collected the rollout (``distillation_target="collected"``, fixed
for the update) or the fused policy rebuilt from the network at every minibatch (``"fused"``).
The ``paper`` preset uses ``stored`` with collected-target distillation 0.3, chosen by the
withdrawal study (``docs/method.md``): the network absorbs the prior before w reaches 0, so
cart pole's curve has no withdrawal dip, and no maze loses against the paper's update.
``original-code`` uses the authors' ``current`` without distillation.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Literal

import jax
import jax.numpy as jnp

from dtguided.algos.method import Decision, Method, Source, register_method
from dtguided.algos.networks import actor_logits, over_sequence
from dtguided.algos.ppo import (
    DISTILLATION_TARGETS,
    Batch,
    PPOConfig,
    check_distillation,
    distillation_term,
    guided_minibatch,
    update,
)
from dtguided.algos.presets import check_preset, learner_ppo
from dtguided.guidance import competence
from dtguided.guidance.fusion import fuse, guidance_term
from dtguided.guidance.priors import Prior
from dtguided.guidance.schedules import GuidanceSchedule, decisiveness, linear, per_call
from dtguided.guidance.utilities import Utility
from dtguided.options import option


@register_method
@dataclass(frozen=True)
class DTGuidedPPO(Method):
    """``update_guidance`` says how the guidance term enters PPO's update, ``distillation``
    the weight of the pull toward the fused policy (module docstring, ``docs/method.md``)."""

    name = "dt-ppo"
    label = "DT-guided PPO"
    colour = "tab:red"
    hatch = "-"
    summary = "PPO whose logits add w * log p_DT, w decaying from 1 to 0 (the paper's method)"

    utility: Utility
    prior: Prior = field(default_factory=Prior)
    schedule: GuidanceSchedule = field(default_factory=GuidanceSchedule)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    update_guidance: Literal["stored", "current", "consistent"] = option(
        "stored",
        choices=("stored", "current", "consistent"),
        help="how DT-guided PPO's update uses the guidance term (paper preset: stored; "
        "original-code: current, as the authors' code; docs/method.md)",
    )
    distillation: float = option(
        0.3,
        parse=float,
        metavar="C",
        help="DT-guided PPO: add C * KL(target || network) to the loss (paper preset: 0.3, "
        "original-code: 0; docs/method.md)",
    )
    distillation_target: Literal["collected", "fused"] = option(
        "collected",
        choices=DISTILLATION_TARGETS,
        help="DT-guided PPO: the guided policy that collected the rollout (default), or the "
        "fused policy rebuilt at every minibatch (sharpens toward the prior's argmax)",
    )

    def __post_init__(self) -> None:
        if self.utility is None:
            raise ValueError("method 'dt-ppo' needs a utility")
        if self.update_guidance not in ("stored", "current", "consistent"):
            raise ValueError(
                f"unknown update_guidance {self.update_guidance!r}; "
                "expected stored, current or consistent"
            )
        check_distillation(self.distillation, self.distillation_target)
        if self.schedule.adapts and self.update_guidance != "stored":
            raise ValueError(
                f"schedule {self.schedule.kind!r} needs update_guidance 'stored' (the update "
                f"would rebuild each step's w from the time schedule alone), not "
                f"{self.update_guidance!r}"
            )

    def decide(
        self, params, obs, utilities, env_steps, minibatches, episode_step, adaptation
    ) -> Decision:
        del episode_step
        weight = self.schedule.weight(env_steps, minibatches)
        trust = ()
        if isinstance(adaptation, competence.Competence):  # not (): a run, not a saved agent
            weight = competence.weight(adaptation, weight)  # capped, 0 on a probe episode
            trust = competence.trust(adaptation)  # the step's distillation weight
        log_prior = self.prior.log_prob(utilities)
        if self.schedule.per_state:  # w(s) = w * decisiveness(s), kept with the prior term
            log_prior = decisiveness(log_prior) * log_prior
        guidance = guidance_term(weight, log_prior)
        stored = guidance if self.update_guidance == "stored" else log_prior
        return Decision(fuse(actor_logits(params, obs), guidance), stored, weight, trust)

    def start_adaptation(self, episode_cap):
        del episode_cap
        return competence.start() if self.schedule.adapts else ()

    def describe(self) -> dict:
        described = super().describe()
        if self.schedule.adapts:  # the rule's constants are part of what a run did
            described["competence"] = competence.knobs()
        return described

    def adapt(self, adaptation, decision, done, episode_return):
        del decision
        if not self.schedule.adapts:
            return adaptation
        return competence.observe(adaptation, done, episode_return)

    def collected(self, learner, batch: Batch, env_steps, minibatches) -> jax.Array:
        """The log-probs of the guided policy that collected the rollout, every action: the
        update's starting weights with each step's guidance weight at collection."""
        guidance = batch.guidance
        if self.update_guidance != "stored":
            steps = env_steps - self.ppo.n_steps + jnp.arange(self.ppo.n_steps, dtype=jnp.int32)
            weights = jnp.broadcast_to(self.schedule.weight(steps, minibatches), steps.shape)
            guidance = guidance_term(weights[:, None], guidance)
        logits = over_sequence(actor_logits, learner.params, batch.obs)
        return jax.nn.log_softmax(fuse(logits, guidance))

    def update(self, learner, rollout, last_obs, key, env_steps, minibatches):
        batch = self.batch(learner, rollout, last_obs)
        if self.distillation and self.distillation_target == "collected":
            batch = batch._replace(collected=self.collected(learner, batch, env_steps, minibatches))
        if self.distillation and self.schedule.adapts:  # the competence rule's trust, per step
            batch = batch._replace(distillation_weight=rollout.extras)
        terms = (distillation_term(self.distillation),) if self.distillation else ()
        if self.update_guidance == "stored":
            return update(learner, batch, key, self.ppo, terms)
        calls = minibatches + jnp.arange(self.ppo.minibatches_per_update, dtype=jnp.int32)
        weights = jnp.broadcast_to(self.schedule.weight(env_steps, calls), calls.shape)
        weights = weights.reshape(self.ppo.n_epochs, -1)
        old_params = learner.params if self.update_guidance == "consistent" else None

        def prepare(minibatch: Batch, weight: jax.Array) -> Batch:
            return guided_minibatch(minibatch, weight, old_params)

        return update(learner, batch, key, self.ppo, terms, prepare, weights)

    @classmethod
    def configure(cls, problem: Source, preset: str) -> DTGuidedPPO:
        knowledge = problem.knowledge(preset)
        original = check_preset(preset) == "original-code"
        if original:
            return cls(
                knowledge.utility,
                knowledge.fusion_prior,
                per_call(1e-4),
                learner_ppo(preset),
                update_guidance="current",
                distillation=0.0,
            )
        return cls(knowledge.utility, knowledge.fusion_prior, linear(10_000), learner_ppo(preset))


@register_method
@dataclass(frozen=True)
class AdaptiveDTGuidedPPO(DTGuidedPPO):
    """DT-guided PPO with ``--schedule adaptive`` (the competence rule, ``guidance.competence``):
    a method of its own name, so that the grid runs it beside the fixed schedule (``--study
    robustness``). Under ``original-code`` it keeps that preset's prior and PPO but not its
    per-call schedule and ``current`` update, which the rule cannot ride on: the time schedule
    under the cap is linear over 10,000 steps and the update ``stored``."""

    name = "dt-ppo-adaptive"
    label = "DT-guided PPO (adaptive)"
    colour = "darkred"
    hatch = "x"
    #: Version 1: the first probe after three guided episodes, compared alone, and the
    #: distillation weighed by the rule's trust (``guidance.competence``); version 0 probed
    #: first, needed two probes and distilled every step.
    version = 1
    summary = "DT-guided PPO whose w is also cut when guided episodes do worse than probes at w = 0"

    schedule: GuidanceSchedule = field(default_factory=lambda: GuidanceSchedule("adaptive"))

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.schedule.adapts:
            raise ValueError(
                f"{self.name} is DT-guided PPO with the adaptive schedule; for the "
                f"{self.schedule.kind!r} schedule use dt-ppo"
            )

    @classmethod
    def configure(cls, problem: Source, preset: str) -> AdaptiveDTGuidedPPO:
        fixed = DTGuidedPPO.configure(problem, preset)
        settings = {f.name: getattr(fixed, f.name) for f in fields(fixed)}
        settings.update(
            schedule=GuidanceSchedule("adaptive", steps=10_000), update_guidance="stored"
        )
        return cls(**settings)
