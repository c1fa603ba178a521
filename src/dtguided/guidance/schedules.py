"""Guidance weight schedules: w starts at 1 and decays to 0 as the network takes over."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class GuidanceSchedule:
    """The guidance weight w as a pure function of a run's progress.

    ``linear``: ``1 - t / steps`` down to 0 at ``steps`` environment steps.
    ``exponential``: ``0.5 ** (t / steps)`` (``steps`` is the half-life).
    ``constant``: ``value`` throughout.
    ``per-call``: the authors' code, ``1 - decrement`` per action selection and per PPO
    minibatch, so it counts both environment steps and minibatches done.
    """

    kind: Literal["linear", "exponential", "constant", "per-call"] = "linear"
    steps: int = 10_000
    value: float = 1.0
    decrement: float = 1e-4

    def __post_init__(self) -> None:
        if self.kind not in ("linear", "exponential", "constant", "per-call"):
            raise ValueError(
                f"unknown schedule {self.kind!r}; "
                "expected linear, exponential, constant or per-call"
            )
        if self.kind in ("linear", "exponential") and not self.steps > 0:
            raise ValueError(f"schedule length must be > 0 steps, got {self.steps}")
        if not 0 <= self.value <= 1:
            raise ValueError(f"a constant guidance weight must be in [0, 1], got {self.value}")
        if self.decrement < 0:
            raise ValueError(f"decrement must be >= 0, got {self.decrement}")

    def weight(self, env_steps, minibatches):
        """w after ``env_steps`` environment steps and ``minibatches`` PPO minibatches.

        Pure jnp inside jitted code; plain NumPy for Python numbers (SB3's per-step calls).
        """
        xp = jnp if isinstance(env_steps, jax.Array) else np
        t = xp.asarray(env_steps, dtype=xp.float32)
        if self.kind == "linear":
            w = 1.0 - t / self.steps
        elif self.kind == "exponential":
            w = 0.5 ** (t / self.steps)
        elif self.kind == "constant":
            w = xp.full_like(t, self.value)
        else:
            w = 1.0 - self.decrement * (t + xp.asarray(minibatches, dtype=xp.float32))
        return xp.clip(w, 0.0, 1.0).astype(xp.float32)


def linear(steps: int = 10_000) -> GuidanceSchedule:
    return GuidanceSchedule("linear", steps=steps)


def exponential(half_life: int) -> GuidanceSchedule:
    return GuidanceSchedule("exponential", steps=half_life)


def constant(value: float) -> GuidanceSchedule:
    return GuidanceSchedule("constant", value=value)


def per_call(decrement: float = 1e-4) -> GuidanceSchedule:
    return GuidanceSchedule("per-call", decrement=decrement)
