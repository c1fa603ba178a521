"""Every way of using a heuristic, for Stable-Baselines3 users (``docs/guide-your-environment.md``).

One :class:`Heuristic` (the utility, its prior, and what it declares: a range, impossible
actions) is what every method takes:

- DT guidance: :class:`DTGuidedPPO` (``guided``), :class:`DTGuidedDQN` (``dqn``);
- KL to the prior: :class:`KLPPO` (``kl``);
- Jump-Start RL with JSRL's curriculum: the :class:`JumpStart` wrapper, for any learner
  (``jsrl``);
- shaping: the :class:`PBRSReward` wrapper and :class:`HuRLPPO` (``shaping``);
- masking: the :class:`HeuristicMask` wrapper for sb3-contrib's ``MaskablePPO``
  (``masking``), :class:`MaskedDQN` (``dqn``);
- cloning the heuristic: :func:`clone_heuristic`, a warm start of any SB3 policy (``cloning``).

Needs the optional extra ``dtguided[sb3]`` (install ``torch==2.13.0`` first on CPU machines);
``MaskablePPO`` needs ``dtguided[sb3-contrib]``.
"""

from dtguided.integrations.sb3.callbacks import EpisodeReturns
from dtguided.integrations.sb3.cloning import clone_heuristic
from dtguided.integrations.sb3.dqn import DTGuidedDQN, MaskedDQN, sb3_dqn_arguments
from dtguided.integrations.sb3.guided import (
    DTGuidedPolicy,
    DTGuidedPPO,
    Guide,
    GuidedRolloutBuffer,
    GuidedSamples,
)
from dtguided.integrations.sb3.heuristic import Heuristic, batched
from dtguided.integrations.sb3.jsrl import JumpStart
from dtguided.integrations.sb3.kl import KLPPO
from dtguided.integrations.sb3.masking import HeuristicMask
from dtguided.integrations.sb3.shaping import HuRLPPO, HuRLReward, PBRSReward

__all__ = [
    "KLPPO",
    "DTGuidedDQN",
    "DTGuidedPPO",
    "DTGuidedPolicy",
    "EpisodeReturns",
    "Guide",
    "GuidedRolloutBuffer",
    "GuidedSamples",
    "Heuristic",
    "HeuristicMask",
    "HuRLPPO",
    "HuRLReward",
    "JumpStart",
    "MaskedDQN",
    "PBRSReward",
    "batched",
    "clone_heuristic",
    "sb3_dqn_arguments",
]
