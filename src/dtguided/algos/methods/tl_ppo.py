"""TL PPO: PPO pretrained on a smaller variant of the problem (the 3x3 maze of the same seed),
then continued, weights and optimiser state, on the target."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

from dtguided.algos.method import Runs, Source, WarmStart, register_method
from dtguided.algos.methods.ppo import PPO
from dtguided.algos.train import train_from

PRETRAIN_EPISODES = 100


@register_method
@dataclass(frozen=True)
class TLPPO(PPO):
    name = "tl-ppo"
    label = "TL PPO"
    colour = "tab:brown"
    hatch = "/"
    summary = "PPO pretrained on the problem's pretraining variant (a smaller one), then continued"

    pretrain_episodes: int = PRETRAIN_EPISODES

    @classmethod
    def check(cls, problem: Source, variant: int | None) -> None:
        if problem.pretrain_variant(variant) is None:
            shown = problem.name if variant is None else f"{problem.name} {variant}"
            raise ValueError(f"tl-ppo has no smaller variant to pretrain on for {shown}")

    def warm_start(self, runs: Runs) -> WarmStart:
        """Each run pretrains on its own seed's source task until the update that follows its
        ``pretrain_episodes``-th episode."""
        if runs.problem is None or runs.variants is None:
            raise ValueError("tl-ppo needs runs of a registered problem (Runs.problem, variants)")
        for variant in set(runs.variants):
            self.check(runs.problem, variant)
        start = time.perf_counter()
        source = tuple(
            runs.problem.params(runs.env, runs.problem.pretrain_variant(variant), seed)
            for variant, seed in zip(runs.variants, runs.seeds, strict=True)
        )
        pretrain = train_from(replace(runs, env_params=source, episodes=self.pretrain_episodes))
        return WarmStart(pretrain.learners, pretrain.env_steps, time.perf_counter() - start)
