"""The decision-theory side: utilities, priors and guidance weight schedules."""

from dtguided.guidance.priors import LOG_FLOOR, Prior
from dtguided.guidance.schedules import GuidanceSchedule, constant, exponential, linear, per_call
from dtguided.guidance.utilities import (
    EXIT_UTILITY,
    Utility,
    cartpole_utility,
    check_utility,
    maze_utility,
    stateless,
)

__all__ = [
    "EXIT_UTILITY",
    "LOG_FLOOR",
    "GuidanceSchedule",
    "Prior",
    "Utility",
    "cartpole_utility",
    "check_utility",
    "constant",
    "exponential",
    "linear",
    "maze_utility",
    "per_call",
    "stateless",
]
