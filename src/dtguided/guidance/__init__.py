"""The decision-theory side: utilities, priors, guidance weight schedules and their fusion."""

from dtguided.guidance.fusion import fuse, guidance_term
from dtguided.guidance.knowledge import DTAction, Knowledge
from dtguided.guidance.priors import LOG_FLOOR, Prior
from dtguided.guidance.schedules import GuidanceSchedule, constant, exponential, linear, per_call
from dtguided.guidance.utilities import Utility, check_utility, stateless

__all__ = [
    "LOG_FLOOR",
    "DTAction",
    "GuidanceSchedule",
    "Knowledge",
    "Prior",
    "Utility",
    "check_utility",
    "constant",
    "exponential",
    "fuse",
    "guidance_term",
    "linear",
    "per_call",
    "stateless",
]
