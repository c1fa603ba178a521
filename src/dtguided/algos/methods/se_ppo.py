"""SE PPO: PPO whose update replays the rollout with freshness prioritized replay (FPER)."""

from __future__ import annotations

from dataclasses import dataclass, field

from dtguided.algos.fper import FPERConfig, fper_update
from dtguided.algos.method import Source, register_method
from dtguided.algos.methods.ppo import PPO
from dtguided.algos.ppo import PPOConfig
from dtguided.algos.presets import check_preset, learner_ppo

#: "experience replay two times more than the standard PPO"
SE_EPOCHS = 20


@register_method
@dataclass(frozen=True)
class SEPPO(PPO):
    name = "se-ppo"
    label = "SE PPO"
    colour = "tab:green"
    hatch = "."
    summary = "PPO replaying each rollout with freshness prioritized experience replay"

    ppo: PPOConfig = field(default_factory=lambda: PPOConfig(n_epochs=SE_EPOCHS))
    fper: FPERConfig = field(default_factory=FPERConfig)

    def update(self, learner, rollout, last_obs, key, env_steps, minibatches):
        del env_steps, minibatches
        batch = self.batch(learner, rollout, last_obs)
        return fper_update(learner, batch, key, self.ppo, self.fper)

    @classmethod
    def configure(cls, problem: Source, preset: str) -> SEPPO:
        del problem
        original = check_preset(preset) == "original-code"
        fper = FPERConfig(priority="loss", importance_weights=False) if original else FPERConfig()
        return cls(learner_ppo(preset, PPOConfig(n_epochs=SE_EPOCHS)), fper)
