"""Any Gymnax environment in this package's env API (needs the optional extra ``dtguided[gymnax]``).

Gymnax's own ``step`` resets an ended episode itself and reports ``terminated`` and
``truncated`` together with the fresh episode's first observation; the engine resets where an
episode ended by itself and bootstraps a truncated episode from its last observation, so the
adapter calls Gymnax's ``step_env`` (no reset) and its ``is_truncated`` (the step cap) apart:
``terminated`` is Gymnax's terminal test, ``truncated`` the step cap reached without it.
Observations are flattened to float32 vectors (the networks are MLPs).
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp

from dtguided.envs.base import TimeStep

EXTRA = "gymnax"


def import_gymnax():
    """The ``gymnax`` module, or ImportError naming the extra that installs it."""
    try:
        import gymnax
    except ImportError as error:
        raise ImportError(
            f"this problem needs Gymnax: pip install 'dtguided[{EXTRA}]' ({error})"
        ) from error
    return gymnax


def _strong(tree: Any) -> Any:
    """Leaves as arrays of fixed dtype: Gymnax resets some counters to Python ints, whose weak
    type would differ from the stepped state's in the training loop's carry."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.asarray(x).dtype), tree)


class GymnaxEnv:
    """The Gymnax environment ``env_id`` (``gymnax.make(env_id, **kwargs)``)."""

    def __init__(self, env_id: str, **kwargs: Any):
        gymnax = import_gymnax()
        self.gymnax_env, self._params = gymnax.make(env_id, **kwargs)
        self.name, self.env_id, self.kwargs = env_id, env_id, kwargs
        self.num_actions = int(self.gymnax_env.num_actions)
        obs = jax.eval_shape(self.gymnax_env.reset_env, jax.random.key(0), self._params)[0]
        self.raw_obs_shape = tuple(obs.shape)
        self.obs_shape = (math.prod(obs.shape),)

    def default_params(self) -> Any:
        return self._params

    def episode_cap(self, params: Any) -> int:
        return int(params.max_steps_in_episode)

    def _obs(self, obs: jax.Array) -> jax.Array:
        return jnp.ravel(obs).astype(jnp.float32)

    def reset(self, key: jax.Array, params: Any) -> tuple[jax.Array, Any]:
        obs, state = self.gymnax_env.reset_env(key, params)
        return self._obs(obs), _strong(state)

    def step(self, key: jax.Array, state: Any, action: jax.Array, params: Any) -> TimeStep:
        obs, state, reward, terminated, _ = self.gymnax_env.step_env(key, state, action, params)
        terminated = jnp.asarray(terminated, dtype=bool)
        truncated = jnp.asarray(self.gymnax_env.is_truncated(state, params), bool) & ~terminated
        reward = jnp.asarray(reward, dtype=jnp.float32)
        return TimeStep(self._obs(obs), _strong(state), reward, terminated, truncated)
