"""The agents compared in the paper, as configurations of one training program."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from dtguided.algos.fper import FPERConfig
from dtguided.algos.ppo import PPOConfig
from dtguided.guidance.dt_agent import DTAction
from dtguided.guidance.priors import Prior
from dtguided.guidance.schedules import GuidanceSchedule
from dtguided.guidance.utilities import Utility

AGENTS = ("dt", "ppo", "tl-ppo", "se-ppo", "il-ppo", "dt-ppo")


@dataclass(frozen=True)
class AgentConfig:
    """What acts and what learns.

    ``dt``: the DT agent alone (acts from p_DT, never updates a network).
    ``ppo``: plain PPO (guidance weight 0).
    ``tl-ppo``: PPO (the transfer from a 3x3 maze happens before, see ``algos.transfer``).
    ``se-ppo``: PPO whose update replays with FPER (``fper``; the paper doubles the epochs).
    ``il-ppo``: PPO (behaviour cloning happens before, see ``algos.imitation``).
    ``dt-ppo``: DT-guided PPO, logits = actor logits + w * log p_DT.
    """

    kind: str = "dt-ppo"
    utility: Utility | None = None
    prior: Prior = field(default_factory=Prior)
    schedule: GuidanceSchedule = field(default_factory=GuidanceSchedule)
    dt_action: DTAction = "sample"
    ppo: PPOConfig = field(default_factory=PPOConfig)
    fper: FPERConfig = field(default_factory=FPERConfig)
    #: IL PPO's warm start: ``clone`` (behaviour cloning) or ``expert-rollouts`` (PPO updates
    #: on rollouts in which the expert acts: the authors' code).
    imitation: str = "clone"
    #: ``behaviour(expert_data, obs) -> action`` acts instead of the policy (set by IL PPO).
    behaviour: Callable[[Any, Any], Any] | None = None

    def __post_init__(self) -> None:
        if self.kind not in AGENTS:
            raise ValueError(f"unknown agent {self.kind!r}; expected one of {', '.join(AGENTS)}")
        if self.dt_action not in ("sample", "argmax"):
            raise ValueError(
                f"unknown DT action rule {self.dt_action!r}; expected sample or argmax"
            )
        if self.imitation not in ("clone", "expert-rollouts"):
            raise ValueError(
                f"unknown imitation {self.imitation!r}; expected clone or expert-rollouts"
            )
        if self.uses_utility and self.utility is None:
            raise ValueError(f"agent {self.kind!r} needs a utility")

    def describe(self) -> dict:
        """The configuration as plain JSON-able data (the utility by its name)."""
        return {
            "kind": self.kind,
            "utility": self.utility.name if self.utility else None,
            "prior": asdict(self.prior),
            "schedule": asdict(self.schedule),
            "dt_action": self.dt_action,
            "ppo": asdict(self.ppo),
            "fper": asdict(self.fper),
            "imitation": self.imitation,
        }

    @property
    def learns(self) -> bool:
        return self.kind != "dt"

    @property
    def uses_utility(self) -> bool:
        return self.kind in ("dt", "dt-ppo")
