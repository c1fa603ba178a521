"""Behaviour cloning on an expert's demonstrations (IL PPO's warm start).

An *expert* is a utility whose argmax is the expert's action (a trained network's logits, or
minus the shortest-path distance on a known maze): the problem supplies it, so this module
knows no environment. Each run clones its expert from ``DEMO_EPISODES`` demonstration episodes:
cross-entropy on the expert's actions, and the critic fitted to the demonstrations' discounted
returns.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from dtguided.algos.networks import Params, actor_logits, critic_value, over_sequence
from dtguided.algos.ppo import LearnerState, PPOConfig, make_optimizer
from dtguided.envs.base import Env
from dtguided.guidance.utilities import Belief, Utility

DEMO_EPISODES = 300
BC_STEPS = 10_000


@dataclass(frozen=True)
class Expert:
    """A demonstrator: it acts by the argmax of ``utility``, and none of its episodes takes
    more than ``episode_steps`` steps (the demonstration buffer is sized from it).
    ``policy``: the utility is a trained policy's logits, which the authors' IL PPO samples
    (their SB3 expert's ``predict``); else it is a heuristic only its argmax follows."""

    utility: Utility
    episode_steps: int
    policy: bool = False


class Demonstrations(NamedTuple):
    """A fixed-length buffer of expert steps ``[T]``; ``mask`` marks the steps that happened."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    done: jax.Array
    mask: jax.Array


#: ``act(key, utilities) -> action``: how a demonstrator picks its action from its utility.
Act = Callable[[jax.Array, jax.Array], jax.Array]


def greedy(key: jax.Array, utilities: jax.Array) -> jax.Array:
    """The expert's rule: the utility's argmax."""
    del key
    return jnp.argmax(utilities)


def demonstrate(
    key: jax.Array,
    belief: Belief,
    env_params: Any,
    env: Env,
    expert: Utility,
    episodes: int | None,
    steps: int,
    act: Act = greedy,
) -> Demonstrations:
    """Run ``expert`` (its belief revised after every step) for ``episodes`` episodes (None:
    the whole ``steps`` buffer, however many episodes that is), acting by ``act`` (the argmax
    unless told otherwise)."""
    limit = jnp.iinfo(jnp.int32).max if episodes is None else episodes

    def step(carry, step_key):
        obs, state, belief, done_episodes = carry
        action_key, reset_key = jax.random.split(step_key)
        # The action's key is folded from the step's, so the env's and the reset's keys are
        # those of an expert that needs none (IL PPO's demonstrations, unchanged).
        action = act(jax.random.fold_in(step_key, 1), expert(belief, obs, env_params))
        ts = env.step(action_key, state, action, env_params)
        belief = expert.update(belief, obs, action, ts.obs, env_params)
        done = ts.terminated | ts.truncated
        reset_obs, reset_state = env.reset(reset_key, env_params)
        next_obs = jnp.where(done, reset_obs, ts.obs)
        next_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, ts.state)
        record = Demonstrations(obs, action, ts.reward, done, done_episodes < limit)
        return (next_obs, next_state, belief, done_episodes + done.astype(jnp.int32)), record

    reset_key, run_key = jax.random.split(key)
    obs, state = env.reset(reset_key, env_params)
    start = (obs, state, belief, jnp.int32(0))
    _, demos = jax.lax.scan(step, start, jax.random.split(run_key, steps))
    if episodes is None:
        # Whole episodes only (where one ended): the unfinished last one's discounted returns
        # would be cut short as if it had terminated.
        complete = jnp.cumsum(demos.done[::-1])[::-1] > 0
        demos = demos._replace(mask=jnp.where(jnp.any(complete), complete, demos.mask))
    return demos


def discounted_returns(demos: Demonstrations, gamma: float) -> jax.Array:
    def backwards(future, inputs):
        reward, done = inputs
        value = reward + gamma * future * (1.0 - done.astype(jnp.float32))
        return value, value

    _, returns = jax.lax.scan(backwards, jnp.float32(0.0), (demos.reward, demos.done), reverse=True)
    return returns


def clone_loss(params: Params, obs, action, returns, weight, config: PPOConfig) -> jax.Array:
    log_probs = jax.nn.log_softmax(actor_logits(params, obs))
    cross_entropy = -jnp.take_along_axis(log_probs, action[:, None], axis=-1)[:, 0]
    value_error = (critic_value(params, obs) - returns) ** 2
    return jnp.sum(weight * (cross_entropy + config.vf_coef * value_error)) / jnp.sum(weight)


def behaviour_clone(
    learner: LearnerState,
    demos: Demonstrations,
    key: jax.Array,
    config: PPOConfig,
    steps: int = BC_STEPS,
) -> LearnerState:
    """``steps`` Adam steps on minibatches drawn uniformly from the demonstrated steps."""
    returns = discounted_returns(demos, config.gamma)
    p = demos.mask / jnp.sum(demos.mask)
    optimizer = make_optimizer(config)

    def step(learner, step_key):
        index = jax.random.choice(step_key, p.shape[0], (config.batch_size,), p=p)
        grads = jax.grad(clone_loss)(
            learner.params,
            demos.obs[index],
            demos.action[index],
            returns[index],
            jnp.ones(config.batch_size),
            config,
        )
        updates, opt_state = optimizer.update(grads, learner.opt_state, learner.params)
        return LearnerState(jax.tree.map(jnp.add, learner.params, updates), opt_state), None

    learner, _ = jax.lax.scan(step, learner, jax.random.split(key, steps))
    return learner


def agreement(params: Params, demos: Demonstrations) -> jax.Array:
    """Fraction of demonstrated steps where the clone's greedy action is the expert's."""
    greedy = jnp.argmax(over_sequence(actor_logits, params, demos.obs), axis=-1)
    return jnp.sum((greedy == demos.action) * demos.mask) / jnp.sum(demos.mask)
