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
    utility = problem.utility
    prior = Prior("softmax", 0.5)
    schedule: GuidanceSchedule = linear(10_000)
    dt_action = "sample"
    ppo = PPOConfig()
    fper = FPERConfig()
    if original:
        ppo = replace(ppo, bootstrap_truncation=False)
        schedule = per_call(1e-4)
        fper = FPERConfig(priority="loss", importance_weights=False)
        if maze:
            utility = maze_utility("manhattan", 0.001, walls="learned")
            if kind == "dt-ppo":
                prior = Prior("linear")
        elif kind == "dt":
            dt_action = "argmax"  # a min-max normalised utility over two actions
    if kind == "se-ppo":
        ppo = replace(ppo, n_epochs=SE_EPOCHS)
    return AgentConfig(
        kind,
        utility=utility,
        prior=prior,
        schedule=schedule,
        dt_action=dt_action,
        ppo=ppo,
        fper=fper,
    )
