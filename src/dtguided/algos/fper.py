"""SE PPO's replay: freshness prioritized experience replay within each rollout (Ma et al. 2022).

Minibatches are drawn with replacement with probability ``P(i) ∝ p_i ** alpha``, where after
each replay ``p_i = |delta_i| * mu ** n_i + eps`` (``delta_i`` the sample's own TD error,
``n_i`` how often it has been replayed in this rollout). Priorities start at
``INITIAL_PRIORITY``, far above any replayed sample's, so every sample is drawn before any is
drawn twice (in expectation); they reset with each rollout. Importance-sampling weights
``(N * P(i)) ** -beta`` are normalised by their maximum.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp

from dtguided.algos.ppo import Batch, LearnerState, PPOConfig, gradient_step

INITIAL_PRIORITY = 1e6


@dataclass(frozen=True)
class FPERConfig:
    """``priority="td"`` (the method) or ``"loss"`` (the authors' code: the scalar minibatch
    loss as delta for every drawn sample, no importance weights, eps 1.0 down 0.01 a draw)."""

    mu: float = 0.9
    alpha: float = 0.6
    beta: float = 0.4
    eps: float = 1e-6
    priority: Literal["td", "loss"] = "td"
    importance_weights: bool = True
    eps_start: float = 1.0
    eps_decay: float = 0.01
    eps_end: float = 0.1


class Replay(NamedTuple):
    priorities: jax.Array  # [N]
    scaled: jax.Array  # [N]: priorities ** alpha, updated with them where they change
    counts: jax.Array  # int32 [N]: replays of each sample in this rollout
    draws: jax.Array  # int32: minibatches drawn so far in this rollout


def fresh_replay(n: int, alpha: float) -> Replay:
    priorities = jnp.full(n, INITIAL_PRIORITY, jnp.float32)
    return Replay(priorities, priorities**alpha, jnp.zeros(n, jnp.int32), jnp.int32(0))


def probabilities(replay: Replay) -> jax.Array:
    """``P(i) = p_i ** alpha / sum_k p_k ** alpha``."""
    return replay.scaled / replay.scaled.sum()


def importance_weights(probs: jax.Array, index: jax.Array, beta: float) -> jax.Array:
    """``(N * P(i)) ** -beta`` of the drawn samples, divided by the largest over all N."""
    n = probs.shape[0]
    weights = (n * probs) ** -beta
    return weights[index] / weights.max()


def replay_eps(replay: Replay, config: FPERConfig) -> jax.Array:
    if config.priority == "td":
        return jnp.float32(config.eps)
    return jnp.maximum(config.eps_start - config.eps_decay * replay.draws, config.eps_end)


def reprioritise(replay: Replay, index: jax.Array, delta: jax.Array, config: FPERConfig) -> Replay:
    """Count the replay of ``index`` and set ``|delta| * mu ** n + eps`` as its priority.

    Only the drawn samples' ``p ** alpha`` are recomputed, not a power of all N priorities at
    every draw. (``index`` may repeat a sample; its ``scaled`` is taken from the priority that
    the scatter kept.)
    """
    counts = replay.counts.at[index].add(1)
    priority = jnp.abs(delta) * config.mu ** counts[index] + replay_eps(replay, config)
    priorities = replay.priorities.at[index].set(priority)
    scaled = replay.scaled.at[index].set(priorities[index] ** config.alpha)
    return Replay(priorities, scaled, counts, replay.draws + 1)


def fper_update(
    learner: LearnerState, batch: Batch, key: jax.Array, config: PPOConfig, fper: FPERConfig
) -> LearnerState:
    """``n_epochs * n_steps / batch_size`` prioritized minibatches over one rollout."""
    n = config.n_steps
    draws = config.n_epochs * (n // config.batch_size)

    def step(carry, draw_key):
        learner, replay = carry
        probs = probabilities(replay)
        index = jax.random.choice(draw_key, n, (config.batch_size,), p=probs)
        minibatch = jax.tree.map(lambda x: x[index], batch)
        if fper.importance_weights:
            minibatch = minibatch._replace(importance=importance_weights(probs, index, fper.beta))
        learner, aux = gradient_step(learner, minibatch, config)
        delta = aux["td_error"] if fper.priority == "td" else jnp.full(index.shape, aux["loss"])
        return (learner, reprioritise(replay, index, delta, fper)), None

    (learner, _), _ = jax.lax.scan(
        step, (learner, fresh_replay(n, fper.alpha)), jax.random.split(key, draws)
    )
    return learner
