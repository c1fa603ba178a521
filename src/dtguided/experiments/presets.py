"""Named presets: ``paper`` (the paper's text) and ``original-code`` (what the authors' code did).

Every difference between the two is one field below; ``docs/presets.md`` lists them with the
reason for each.
"""

from __future__ import annotations

from dataclasses import replace

from dtguided.algos.agents import AgentConfig
from dtguided.algos.fper import FPERConfig
from dtguided.algos.ppo import PPOConfig
from dtguided.experiments.problems import Problem
from dtguided.guidance.priors import Prior
from dtguided.guidance.schedules import GuidanceSchedule, linear, per_call
from dtguided.guidance.utilities import maze_utility

PRESETS = ("paper", "original-code")
SE_EPOCHS = 20  # "experience replay two times more than the standard PPO"


def make_agent(kind: str, problem: Problem, preset: str = "paper") -> AgentConfig:
    """The agent ``kind`` on ``problem`` as ``preset`` configures it."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    maze = problem.maze_size is not None
    original = preset == "original-code"
    guided = kind in ("dt", "dt-ppo")
    utility = problem.utility if guided else None
    prior = Prior("softmax", 0.5)
    schedule: GuidanceSchedule = linear(10_000)
    dt_action = "sample"
    ppo = PPOConfig(n_epochs=SE_EPOCHS) if kind == "se-ppo" else PPOConfig()
    fper = FPERConfig()
    imitation = "clone"
    if original:
        if kind != "dt":
            ppo = replace(ppo, bootstrap_truncation=False)
        if kind == "dt-ppo":
            schedule = per_call(1e-4)
        if kind == "se-ppo":
            fper = FPERConfig(priority="loss", importance_weights=False)
        if maze and guided:
            utility = maze_utility("manhattan", 0.001, walls="learned")
        if maze and kind == "dt-ppo":
            prior = Prior("linear")
        if kind == "il-ppo":
            imitation = "expert-rollouts"
        if not maze and kind == "dt":
            dt_action = "argmax"  # a min-max normalised utility over two actions
    return AgentConfig(
        kind,
        utility=utility,
        prior=prior,
        schedule=schedule,
        dt_action=dt_action,
        ppo=ppo,
        fper=fper,
        imitation=imitation,
    )
