"""A trained agent apart from training: its policy, an action, a whole episode.

An :class:`Agent` is one run's network with the method that trained it, the run's env params
(its maze) and the guidance schedule's clock at its checkpoint, so that it acts as the method
did at that point (DT-guided PPO at the end of training: the network alone, w having reached
0). ``guidance_weight`` W replaces the method's own policy with the network fused with the
utility at that fixed W (W = 0: the network alone). :func:`episode` is the pure, vmappable
loop that evaluation and rendering share.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from dtguided.algos.method import Method
from dtguided.algos.networks import Params, actor_logits
from dtguided.envs.base import Env
from dtguided.guidance.fusion import fuse, guidance_term
from dtguided.guidance.priors import Prior
from dtguided.guidance.utilities import Utility


@dataclass(frozen=True)
class Policy:
    """How an agent's method turns an observation into logits (hashable: a jit constant).

    ``utility`` and ``prior`` are the method's own where it has them, else the problem's
    (they are only used with a fixed ``guidance_weight`` then).
    """

    method: Method
    utility: Utility | None
    prior: Prior
    guidance_weight: float | None = None

    def logits(
        self, params, obs, belief, env_params, env_steps, minibatches, episode_step, episode_cap
    ):
        utilities = None if self.utility is None else self.utility(belief, obs, env_params)
        if self.guidance_weight is None:
            return self.method.decide(
                params,
                obs,
                utilities if self.method.utility is not None else None,
                env_steps,
                minibatches,
                episode_step,
                self.method.acting_adaptation(episode_cap),
            ).logits
        weight = jnp.float32(self.guidance_weight)
        return fuse(
            actor_logits(params, obs), guidance_term(weight, self.prior.log_prob(utilities))
        )


class Episode(NamedTuple):
    """One episode, padded to the env's step cap: ``states[t]`` before step t (``[cap + 1]``,
    the last after the final step), ``live[t]`` whether step t happened."""

    states: Any
    actions: jax.Array
    rewards: jax.Array
    live: jax.Array

    @property
    def length(self) -> jax.Array:
        return jnp.sum(self.live.astype(jnp.int32), axis=-1)

    @property
    def total(self) -> jax.Array:
        return jnp.sum(jnp.where(self.live, self.rewards, 0.0), axis=-1)


def episode(
    policy: Policy,
    env: Env,
    cap: int,
    greedy: bool,
    params: Params,
    env_params: Any,
    belief: Any,
    env_steps,
    minibatches,
    key: jax.Array,
) -> Episode:
    """One episode from a reset, at most ``cap`` steps (pure: vmap it over runs and keys).
    The schedule's clock stays at ``env_steps``/``minibatches``: evaluation does not train."""
    reset_key, key = jax.random.split(key)
    obs, state = env.reset(reset_key, env_params)

    def step(carry, _):
        state, obs, belief, key, t, over = carry
        key, act_key, step_key = jax.random.split(key, 3)
        logits = policy.logits(params, obs, belief, env_params, env_steps, minibatches, t, cap)
        action = jnp.where(
            greedy, jnp.argmax(logits), jax.random.categorical(act_key, logits)
        ).astype(jnp.int32)
        ts = env.step(step_key, state, action, env_params)
        if policy.utility is not None:
            belief = policy.utility.update(belief, obs, action, ts.obs, env_params)
        live = ~over
        state, obs = _where(live, (ts.state, ts.obs), (state, obs))
        over = over | ts.terminated | ts.truncated
        return (state, obs, belief, key, t + 1, over), (state, action, ts.reward, live)

    start = (state, obs, belief, key, jnp.int32(0), jnp.bool_(False))
    _, (states, actions, rewards, live) = jax.lax.scan(step, start, length=cap)
    states = jax.tree.map(lambda first, rest: jnp.concatenate([first[None], rest]), state, states)
    return Episode(states, actions, rewards, live)


def _where(condition, new, old):
    return jax.tree.map(lambda n, o: jnp.where(condition, n, o), new, old)


@dataclass(frozen=True)
class Agent:
    """One saved run, ready to act (:func:`dtguided.load_agent` builds it from a file)."""

    policy: Policy
    env: Env
    env_params: Any
    params: Params
    seed: int
    env_steps: int = 0
    minibatches: int = 0
    belief: Any = field(default=())

    def logits(self, obs, episode_step: int = 0) -> jax.Array:
        """The logits the agent acts from on ``obs`` (``episode_step``: the steps already
        taken in the episode, for methods whose policy depends on it, such as JSRL's)."""
        clock = (jnp.int32(self.env_steps), jnp.int32(self.minibatches), jnp.int32(episode_step))
        cap = jnp.int32(self.env.episode_cap(self.env_params))
        return _logits(
            self.policy, self.params, jnp.asarray(obs), self.belief, self.env_params, *clock, cap
        )

    def episodes(self, keys: jax.Array, greedy: bool = False) -> Episode:
        """Fresh episodes from ``keys`` ``[N]``, vmapped (:func:`episode`; arrays ``[N, ...]``)."""
        cap = self.env.episode_cap(self.env_params)
        clock = jnp.int32(self.env_steps), jnp.int32(self.minibatches)
        return _episodes(
            self.policy,
            self.env,
            cap,
            greedy,
            self.params,
            self.env_params,
            self.belief,
            *clock,
            keys,
        )

    def act(self, obs, key: jax.Array, greedy: bool = False, episode_step: int = 0) -> int:
        """An action for ``obs``: sampled with ``key`` from the agent's policy, or its most
        likely one (``greedy``)."""
        logits = self.logits(obs, episode_step)
        return int(jnp.argmax(logits) if greedy else jax.random.categorical(key, logits))


@partial(jax.jit, static_argnums=0)
def _logits(policy, params, obs, belief, env_params, env_steps, minibatches, episode_step, cap):
    return policy.logits(params, obs, belief, env_params, env_steps, minibatches, episode_step, cap)


@partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _episodes(policy, env, cap, greedy, params, env_params, belief, env_steps, minibatches, keys):
    play = partial(episode, policy, env, cap, greedy, params, env_params, belief)
    return jax.vmap(lambda key: play(env_steps, minibatches, key))(keys)
