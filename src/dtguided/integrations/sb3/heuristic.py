"""One heuristic for every Stable-Baselines3 method: the utility and what it may declare.

A :class:`Heuristic` is the utility ``U(obs) -> [B, num_actions]`` (a NumPy or JAX function of
a batch of observations, as the environment gives them) with the DT agent's prior over it
(``p_DT = softmax(U / T)``), and what the methods other than guidance need: its ``range``
(``(U_min, U_max)``, read by the shaping methods as a state value, ``guidance.heuristic``) and
``impossible`` (a function of the values ``[B, A] -> bool [B, A]``: the actions masking
removes). Every method of ``dtguided.integrations.sb3`` takes one; each checks what it needs
and says so where the heuristic lacks it. The values are checked at every call: a wrong shape
or a non-finite value is an error that names the observation.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from dtguided.guidance.heuristic import state_value
from dtguided.guidance.priors import Prior, near_uniform_notice
from dtguided.guidance.utilities import Utility

BatchUtility = Callable[[np.ndarray], Any]


class batched:
    """A dtguided :class:`Utility` (one observation) as a batch function, for SB3.

    Utilities whose belief is learned from experience are refused: SB3's collection has no
    place to carry it. A fixed belief (such as the known-walls maze table) is built once.
    """

    def __init__(self, utility: Utility, env_params: Any = None):
        if utility.per_run is not None:
            raise ValueError(
                f"utility {utility.name!r} draws per run (a corruption): the SB3 integration "
                "has no run seed for it; corrupt the utility in your own function instead"
            )
        if utility.learns:
            raise ValueError(
                f"utility {utility.name!r} learns a belief; the SB3 integration takes "
                "utilities without a learned belief only"
            )
        self.utility, self.env_params, self._fn = utility, env_params, None
        self.__name__ = utility.name

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if self._fn is None:
            belief = self.utility.init(self.env_params)
            self._fn = jax.jit(jax.vmap(lambda o: self.utility(belief, o, self.env_params)))
        return np.asarray(self._fn(jnp.asarray(obs)))

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_fn": None}  # a jitted function does not pickle


@dataclass
class Heuristic:
    """The utility, its prior and what it declares (module docstring).

    ``temperature`` and ``prior`` make ``p_DT`` (``Prior``: ``softmax`` or the authors'
    ``linear``); ``range`` is what the utility's values span; ``impossible`` marks, from the
    values, the actions that cannot be right (a move into a known wall)."""

    utility: BatchUtility
    temperature: float = 0.5
    prior: str = "softmax"
    range: tuple[float, float] | None = None
    impossible: Callable[[np.ndarray], Any] | None = None
    name: str = ""

    def __post_init__(self) -> None:
        self._log_prob: Any = None  # the prior's jitted log-probs, built at the first call
        self._checked = False  # p_DT's sharpness, warned about on the first observations
        self.name = self.name or getattr(self.utility, "__name__", repr(self.utility))
        if self.range is not None:
            low, high = (float(v) for v in self.range)
            if not low < high:
                raise ValueError(f"heuristic {self.name!r}: range must be (low, high), low < high")
            self.range = (low, high)
        self.dt_prior = Prior(self.prior, self.temperature)

    @classmethod
    def from_utility(
        cls, utility: Utility, env_params: Any = None, temperature: float = 0.5, prior="softmax"
    ) -> Heuristic:
        """A dtguided :class:`Utility` with its declared range and impossible actions."""
        return cls(
            batched(utility, env_params),
            temperature,
            prior,
            utility.range,
            utility.impossible,
            utility.name,
        )

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_log_prob": None}  # a jitted function does not pickle

    def require(self, declared: str, method: str) -> None:
        """Refuse, naming the method, a heuristic that lacks what the method reads (``range``
        or ``impossible``)."""
        if getattr(self, declared) is None:
            example = {"range": "(U_min, U_max)", "impossible": "lambda values: ..."}[declared]
            raise ValueError(
                f"heuristic {self.name!r} declares no {declared}: {method} needs "
                f"Heuristic(..., {declared}={example})"
            )

    def values(self, obs: np.ndarray, num_actions: int) -> np.ndarray:
        """``U`` of ``obs [B, ...]``, float32 ``[B, num_actions]``, checked."""
        u = np.asarray(self.utility(obs), dtype=np.float32)
        if u.shape != (obs.shape[0], num_actions):
            raise ValueError(
                f"utility {self.name!r} returned shape {u.shape} for {obs.shape[0]} observations; "
                f"expected ({obs.shape[0]}, {num_actions})"
            )
        if not np.all(np.isfinite(u)):
            bad = obs[~np.all(np.isfinite(u), axis=-1)][0]
            raise ValueError(
                f"utility {self.name!r} returned non-finite values on observation {bad}"
            )
        if not self._checked:
            self._checked = True
            notice = near_uniform_notice(self.dt_prior, u, f"utility {self.name!r}")
            if notice is not None:
                warnings.warn(notice, UserWarning, stacklevel=3)
        return u

    def log_prior(self, obs: np.ndarray, num_actions: int) -> np.ndarray:
        """``log p_DT`` of ``obs``, float32 ``[B, num_actions]``."""
        if self._log_prob is None:
            self._log_prob = jax.jit(self.dt_prior.log_prob)
        return np.array(self._log_prob(self.values(obs, num_actions)), dtype=np.float32)

    def act(self, obs: np.ndarray, num_actions: int, rng: np.random.Generator) -> np.ndarray:
        """The DT agent's actions on ``obs``: drawn from ``p_DT``."""
        p = np.exp(self.log_prior(obs, num_actions).astype(np.float64))
        p /= p.sum(axis=-1, keepdims=True)
        return np.array([rng.choice(num_actions, p=row) for row in p])

    def state_value(
        self, obs: np.ndarray, num_actions: int, value_range: tuple[float, float]
    ) -> np.ndarray:
        """``h(s)`` of ``obs`` (``guidance.heuristic``): the utility's mean under ``p_DT``
        mapped from its ``range`` onto ``value_range``, float ``[B]``."""
        self.require("range", "shaping (the utility read as a state value)")
        u = self.values(obs, num_actions)
        return np.asarray(state_value(jnp.asarray(u), self.dt_prior, self, value_range))

    def possible(self, obs: np.ndarray, num_actions: int) -> np.ndarray:
        """``bool [B, num_actions]``: the actions not marked impossible (every action where
        all would be)."""
        self.require("impossible", "masking")
        ruled_out = np.asarray(self.impossible(self.values(obs, num_actions)), dtype=bool)
        return ~ruled_out | np.all(ruled_out, axis=-1, keepdims=True)


def as_heuristic(
    utility: Heuristic | BatchUtility, temperature: float | None, prior: str | None
) -> Heuristic:
    """A heuristic as given (its own prior: a ``temperature`` or ``prior`` beside it is an
    error), or a bare utility function with the prior's settings (default softmax at 0.5)."""
    if isinstance(utility, Heuristic):
        if temperature is not None or prior is not None:
            raise ValueError(
                f"heuristic {utility.name!r} carries its own prior: set temperature and prior "
                "on the Heuristic, not beside it"
            )
        return utility
    return Heuristic(utility, 0.5 if temperature is None else temperature, prior or "softmax")


def require_heuristic(given: object, kwargs: dict, method: str) -> None:
    """Refuse a missing heuristic, except in SB3's ``load`` (``_init_setup_model=False``),
    which restores the saved one after the constructor."""
    if given is None and kwargs.get("_init_setup_model", True):
        raise ValueError(f"{method} needs a heuristic")


def check_env(space: gym.spaces.Space, method: str) -> None:
    """Refuse, naming the method, an action space that is not ``Discrete``."""
    if not isinstance(space, gym.spaces.Discrete):
        raise ValueError(f"{method} needs a Discrete action space, not {space}")


def batch_of(obs: np.ndarray, space: gym.spaces.Space) -> np.ndarray:
    """A batch of observations ``[B, *space.shape]``: SB3's buffers keep a ``Discrete``
    observation as ``[1]``, where the environment (and acting) gives a scalar; the utility
    sees one form."""
    return np.asarray(obs).reshape(-1, *space.shape)
