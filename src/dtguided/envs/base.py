"""The functional environment API shared by every JAX environment (the Gymnax convention).

An environment is a stateless object with pure ``reset(key, params)`` and
``step(key, state, action, params)`` functions: all that changes lives in ``state`` and all that
configures lives in ``params`` (a pytree), so both can be jitted and vmapped over many runs.
``step`` does not reset: the training loop decides what happens at an episode's end.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import jax


class TimeStep(NamedTuple):
    """What one environment step returns.

    ``terminated``: the episode reached a terminal state (no bootstrapping past it).
    ``truncated``: the episode hit its step cap without terminating.
    """

    obs: jax.Array
    state: Any
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array


class Env(Protocol):
    """A JAX environment: discrete actions, a fixed observation shape."""

    name: str
    num_actions: int
    obs_shape: tuple[int, ...]

    def default_params(self) -> Any: ...

    def episode_cap(self, params: Any) -> int: ...

    def reset(self, key: jax.Array, params: Any) -> tuple[jax.Array, Any]: ...

    def step(self, key: jax.Array, state: Any, action: jax.Array, params: Any) -> TimeStep: ...
