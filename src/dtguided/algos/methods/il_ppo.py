"""IL PPO: a warm start from the problem's expert, then normal PPO from the warm weights."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from dtguided.algos.imitation import (
    DEMO_EPISODES,
    Act,
    agreement,
    behaviour_clone,
    demonstrate,
    greedy,
)
from dtguided.algos.method import Runs, Source, WarmStart, register_method
from dtguided.algos.methods.ppo import PPO
from dtguided.algos.networks import stack_runs
from dtguided.algos.ppo import init_learners
from dtguided.algos.presets import check_preset, learner_ppo
from dtguided.algos.train import train_from
from dtguided.guidance.utilities import Utility

_DEMO_STREAM = 0x64656D6F


@dataclass(frozen=True)
class ExpertActs(PPO):
    """PPO updated on rollouts in which the expert acts, as the authors' ``IL_PPO`` loop
    does (``main.py``): the expert samples its action from its own policy (SB3's ``predict``,
    not deterministic; an expert that is no policy, the maze's shortest path, takes its
    argmax), and the transition keeps that action with the log-prob of the action the learner
    itself sampled in that state, so PPO's ratio compares the learner's policy at the expert's
    action with its own at another. Not registered: a part of IL PPO."""

    name = "il-ppo-expert-rollouts"
    label = "IL PPO warm start"
    utility: Utility | None = None
    sample_expert: bool = False

    def choose(self, key, decision, utilities):
        del decision
        if self.sample_expert:
            return jax.random.categorical(key, utilities)
        return jnp.argmax(utilities)

    def log_prob(self, key, decision, action):
        del action
        own = jax.random.categorical(jax.random.fold_in(key, 1), decision.logits)
        return jax.nn.log_softmax(decision.logits)[own]


def clone(
    runs: Runs, demonstrator: Utility, config, episodes: int | None, steps: int, act: Act = greedy
) -> tuple:
    """Each run watches ``demonstrator`` act by ``act`` for ``episodes`` episodes (in a buffer
    of ``steps``; None: the whole buffer) and clones it: (learners, agreement, demonstrated
    steps). Here rather than in ``imitation``, which ``train`` would import back."""
    keys = jnp.stack([jax.random.fold_in(jax.random.key(s), _DEMO_STREAM) for s in runs.seeds])
    learners = init_learners(runs.seeds, runs.env, config)
    stacked_params = stack_runs(runs.env_params)

    @jax.jit
    def prepare(keys, beliefs, stacked_params, learners):
        def one(key, belief, env_params, learner):
            demo_key, clone_key = jax.random.split(key)
            demos = demonstrate(
                demo_key, belief, env_params, runs.env, demonstrator, episodes, steps, act
            )
            learner = behaviour_clone(learner, demos, clone_key, config)
            return learner, agreement(learner.params, demos), jnp.sum(demos.mask)

        return jax.vmap(one)(keys, beliefs, stacked_params, learners)

    seeds = jnp.asarray(runs.seeds, dtype=jnp.int32)
    beliefs = jax.jit(jax.vmap(demonstrator.run_belief))(stacked_params, seeds)
    learners, agree, demo_steps = prepare(keys, beliefs, stacked_params, learners)
    return jax.block_until_ready(learners), np.asarray(agree), np.asarray(demo_steps)


@register_method
@dataclass(frozen=True)
class ILPPO(PPO):
    """``imitation="clone"``: behaviour cloning on ``DEMO_EPISODES`` demonstrations (the
    paper's text); ``"expert-rollouts"`` (the authors' code): ``DEMO_EPISODES`` episodes in
    which the expert acts while PPO updates the learner on those rollouts (:class:`ExpertActs`),
    then the curve starts."""

    name = "il-ppo"
    label = "IL PPO"
    colour = "tab:purple"
    hatch = "x"
    summary = "PPO warm-started by imitating the problem's expert"
    #: 1: the expert-rollouts warm start is the authors' loop (a sampled expert action, the
    #: learner's own sampled log-prob); version 0 stored the greedy expert's action with its
    #: own log-prob under the learner.
    version = 1

    imitation: Literal["clone", "expert-rollouts"] = "clone"

    def __post_init__(self) -> None:
        if self.imitation not in ("clone", "expert-rollouts"):
            raise ValueError(
                f"unknown imitation {self.imitation!r}; expected clone or expert-rollouts"
            )

    @classmethod
    def check(cls, problem: Source, variant: int | None) -> None:
        del variant
        if not problem.has_expert:
            raise ValueError(f"il-ppo needs an expert; problem {problem.name!r} has none")

    def warm_start(self, runs: Runs) -> WarmStart:
        if runs.problem is None:
            raise ValueError("il-ppo needs runs of a registered problem (Runs.problem)")
        self.check(runs.problem, None)
        start = time.perf_counter()
        expert = runs.problem.expert(runs.env, self.ppo)
        if self.imitation == "expert-rollouts":
            acting = ExpertActs(self.ppo, utility=expert.utility, sample_expert=expert.policy)
            warm = train_from(Runs(runs.env, acting, runs.seeds, runs.env_params, DEMO_EPISODES))
            return WarmStart(warm.learners, warm.env_steps, time.perf_counter() - start)
        steps = DEMO_EPISODES * expert.episode_steps
        learners, agree, demo_steps = clone(runs, expert.utility, self.ppo, DEMO_EPISODES, steps)
        notes = {"agreement": agree}
        return WarmStart(learners, demo_steps, time.perf_counter() - start, notes)

    @classmethod
    def configure(cls, problem: Source, preset: str) -> ILPPO:
        del problem
        original = check_preset(preset) == "original-code"
        return cls(learner_ppo(preset), "expert-rollouts" if original else "clone")
