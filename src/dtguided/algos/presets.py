"""Named presets: ``paper`` (the paper's text) and ``original-code`` (what the authors' code did).

Each method's ``configure`` applies the differences that concern it, and each problem's
``knowledge`` the ones that concern its utility; ``docs/presets.md`` lists them all with the
reason for each.
"""

from __future__ import annotations

from dataclasses import replace

from dtguided.algos.ppo import PPOConfig

PRESETS = ("paper", "original-code")


def check_preset(preset: str) -> str:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    return preset


def learner_ppo(preset: str, config: PPOConfig | None = None) -> PPOConfig:
    """PPO's settings for a learning method: SB3's, except that the authors' code treated a
    truncated episode as terminated (no bootstrap from the final observation)."""
    config = config or PPOConfig()
    if check_preset(preset) == "original-code":
        return replace(config, bootstrap_truncation=False)
    return config
