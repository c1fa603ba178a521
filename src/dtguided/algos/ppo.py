"""PPO with Stable-Baselines3's defaults, every detail in this one file.

The guidance term ``w * log p_DT(s)`` is stored with each transition and added to the actor's
logits again when the update recomputes log-probs, so the PPO ratio measures only the network's
change. Plain PPO is the same code with that term zero.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dtguided.algos.networks import (
    Params,
    actor_logits,
    critic_value,
    init_actor_critic,
    over_sequence,
    stack_runs,
)
from dtguided.guidance.fusion import fuse, guidance_term


@dataclass(frozen=True)
class PPOConfig:
    """SB3's PPO defaults (the paper's Table 1), one environment per run."""

    learning_rate: float = 3e-4
    n_steps: int = 2048
    batch_size: int = 64
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    normalize_advantage: bool = True
    adam_eps: float = 1e-5
    hidden: tuple[int, ...] = (64, 64)
    #: SB3 adds gamma * V(final obs) to the reward of a truncated step; the authors' code
    #: treated truncation as termination.
    bootstrap_truncation: bool = True

    def __post_init__(self) -> None:
        if self.n_steps % self.batch_size:
            raise ValueError(
                f"n_steps ({self.n_steps}) must be a multiple of batch_size ({self.batch_size})"
            )

    @property
    def minibatches_per_update(self) -> int:
        return self.n_epochs * (self.n_steps // self.batch_size)


def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    """Global-norm gradient clipping, then Adam (eps 1e-5), over actor and critic together."""
    return optax.chain(
        optax.clip_by_global_norm(config.max_grad_norm),
        optax.adam(config.learning_rate, eps=config.adam_eps),
    )


def init_learners(seeds: Sequence[int], env, config: PPOConfig) -> LearnerState:
    """Each seed's fresh weights (NumPy init: no QR in jit) and optimiser state, stacked."""
    obs_dim, actions = env.obs_shape[0], env.num_actions
    params = stack_runs([init_actor_critic(s, obs_dim, actions, config.hidden) for s in seeds])
    return LearnerState(params, jax.vmap(make_optimizer(config).init)(params))


class Transition(NamedTuple):
    """One environment step as PPO needs it (arrays gain a leading time axis in a rollout)."""

    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    reward: jax.Array  # the environment's reward
    done: jax.Array  # the episode ended after this step (terminated or truncated)
    truncated: jax.Array  # it ended by the step cap, not in a terminal state
    next_obs: jax.Array  # the observation the step led to, before any reset
    guidance: jax.Array  # [num_actions]: w * log p_DT(obs), added to the actor's logits
    extras: Any = ()  # what the method keeps from the step for its own update (Method.record)


def policy_logits(params: Params, obs: jax.Array, guidance: jax.Array) -> jax.Array:
    """The fused policy (paper §3.3): network logits plus the stored guidance term."""
    return fuse(actor_logits(params, obs), guidance)


def gae(
    rewards: jax.Array,
    values: jax.Array,
    dones: jax.Array,
    last_value: jax.Array,
    gamma: float,
    gae_lambda: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation over a rollout ``[T]``; returns (advantages, returns).

    ``dones[t]`` cuts the recursion after step t; ``last_value`` is V of the observation that
    follows the rollout.
    """
    next_values = jnp.append(values[1:], last_value)
    not_done = 1.0 - dones.astype(jnp.float32)
    deltas = rewards + gamma * next_values * not_done - values

    def backwards(advantage, inputs):
        delta, keep = inputs
        advantage = delta + gamma * gae_lambda * keep * advantage
        return advantage, advantage

    _, advantages = jax.lax.scan(backwards, jnp.float32(0.0), (deltas, not_done), reverse=True)
    return advantages, advantages + values


class Batch(NamedTuple):
    """A minibatch for the PPO loss."""

    obs: jax.Array
    action: jax.Array
    old_log_prob: jax.Array
    advantage: jax.Array
    returns: jax.Array
    guidance: jax.Array
    importance: jax.Array  # per-sample importance weight (1 for plain PPO)
    #: [num_actions]: log-probs of the policy that collected the sample (distillation's target)
    collected: jax.Array | None = None
    #: [num_actions]: log p_DT of the sample's state (the target of :func:`prior_kl`)
    log_prior: jax.Array | None = None
    #: per-sample weight of :func:`distillation_loss` (None: 1 for every sample)
    distillation_weight: jax.Array | None = None


#: What the distillation pulls the network toward (:func:`distillation_loss`).
DISTILLATION_TARGETS = ("collected", "fused")


def check_distillation(coefficient: float, target: str) -> None:
    """Refuse a negative distillation coefficient or an unknown target."""
    if coefficient < 0:
        raise ValueError(f"distillation must be >= 0, got {coefficient}")
    if target not in DISTILLATION_TARGETS:
        raise ValueError(f"unknown distillation_target {target!r}; expected collected or fused")


def distillation_loss(params: Params, batch: Batch) -> jax.Array:
    """``KL(target || pi_net)`` on the minibatch: pulls the network's own logits toward the
    guided policy, so that it has absorbed the prior's behaviour when the guidance weight
    reaches 0 (``docs/method.md``). The target is ``batch.collected`` where the batch has it:
    the guided policy that collected the rollout, fixed for the update. Without, it is the
    fused policy rebuilt from the network at every step, which never settles while w > 0 and
    sharpens the network toward the prior's argmax. ``batch.distillation_weight`` weighs each
    sample's KL where the batch has it."""
    net = actor_logits(params, batch.obs)
    if batch.collected is None:
        target = jax.nn.log_softmax(jax.lax.stop_gradient(fuse(net, batch.guidance)))
    else:
        target = batch.collected
    kl = jnp.sum(jnp.exp(target) * (target - jax.nn.log_softmax(net)), axis=-1)
    if batch.distillation_weight is not None:
        kl = batch.distillation_weight * kl
    return jnp.mean(kl)


def prior_kl(log_probs: jax.Array, log_prior: jax.Array) -> jax.Array:
    """``KL(pi || p_DT)`` averaged over a minibatch: the behaviour-prior penalty of KL-PPO."""
    return jnp.mean(jnp.sum(jnp.exp(log_probs) * (log_probs - log_prior), axis=-1))


#: A term a method adds to PPO's loss: ``(params, minibatch, log_probs) -> scalar``, with
#: ``log_probs`` the acting policy's over every action (Rejax's pieces to override, as terms).
LossTerm = Callable[[Params, "Batch", jax.Array], jax.Array]


def distillation_term(coefficient: float) -> LossTerm:
    """``coefficient * KL(target || pi_net)`` (:func:`distillation_loss`): DT-guided PPO's."""

    def term(params: Params, batch: Batch, log_probs: jax.Array) -> jax.Array:
        del log_probs
        return coefficient * distillation_loss(params, batch)

    return term


def prior_term(weight: jax.Array | float) -> LossTerm:
    """``weight * KL(pi || p_DT)`` (:func:`prior_kl`, the batch's ``log_prior``): KL-PPO's."""

    def term(params: Params, batch: Batch, log_probs: jax.Array) -> jax.Array:
        del params
        return weight * prior_kl(log_probs, batch.log_prior)

    return term


def ppo_loss(
    params: Params, batch: Batch, config: PPOConfig, terms: Sequence[LossTerm] = ()
) -> tuple[jax.Array, dict]:
    """Clipped surrogate + vf_coef * value MSE + ent_coef * (-entropy), as SB3 computes them,
    plus each of a method's ``terms`` in order."""
    logits = policy_logits(params, batch.obs, batch.guidance)
    log_probs = jax.nn.log_softmax(logits)
    log_prob = jnp.take_along_axis(log_probs, batch.action[:, None], axis=-1)[:, 0]
    advantage = batch.advantage
    if config.normalize_advantage:
        advantage = (advantage - advantage.mean()) / (advantage.std(ddof=1) + 1e-8)
    ratio = jnp.exp(log_prob - batch.old_log_prob)
    clipped = jnp.clip(ratio, 1.0 - config.clip_range, 1.0 + config.clip_range)
    policy_loss = -jnp.mean(batch.importance * jnp.minimum(advantage * ratio, advantage * clipped))
    value = critic_value(params, batch.obs)
    value_loss = jnp.mean(batch.importance * (batch.returns - value) ** 2)
    entropy = -jnp.mean(jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1))
    loss = policy_loss + config.vf_coef * value_loss - config.ent_coef * entropy
    for term in terms:
        loss = loss + term(params, batch, log_probs)
    td_error = batch.returns - value
    return loss, {
        "loss": loss,
        "policy_loss": policy_loss,
        "value_loss": value_loss,
        "td_error": td_error,
    }


def rollout_batch(
    rollout: Transition,
    params: Params,
    last_obs: jax.Array,
    config: PPOConfig,
    gamma: jax.Array | float | None = None,
) -> Batch:
    """The whole rollout as one batch with its advantages and returns.

    The critic is evaluated here, on the whole rollout at once, rather than once per step of
    the collection loop: the weights do not change during a rollout. A truncated step's reward
    gets ``gamma * V(next_obs)`` added (SB3's bootstrap) when ``bootstrap_truncation`` is set.
    ``gamma`` replaces ``config.gamma`` (HuRL's shorter horizon, which changes during training).
    """
    gamma = config.gamma if gamma is None else gamma
    values = over_sequence(critic_value, params, rollout.obs)
    rewards = rollout.reward
    if config.bootstrap_truncation:
        final_values = over_sequence(critic_value, params, rollout.next_obs)
        rewards = rewards + jnp.where(rollout.truncated, gamma * final_values, 0.0)
    advantages, returns = gae(
        rewards,
        values,
        rollout.done,
        critic_value(params, last_obs),
        gamma,
        config.gae_lambda,
    )
    return Batch(
        rollout.obs,
        rollout.action,
        rollout.log_prob,
        advantages,
        returns,
        rollout.guidance,
        jnp.ones_like(advantages),
    )


class LearnerState(NamedTuple):
    params: Params
    opt_state: optax.OptState


def gradient_step(
    learner: LearnerState, batch: Batch, config: PPOConfig, terms: Sequence[LossTerm] = ()
) -> tuple[LearnerState, dict]:
    """One optimiser step on one minibatch, of PPO's loss with ``terms``."""
    (_, aux), grads = jax.value_and_grad(ppo_loss, has_aux=True)(
        learner.params, batch, config, terms
    )
    updates, opt_state = make_optimizer(config).update(grads, learner.opt_state, learner.params)
    return LearnerState(optax.apply_updates(learner.params, updates), opt_state), aux


def gradient_norms(
    params: Params, batch: Batch, config: PPOConfig, terms: Sequence[LossTerm] = ()
) -> tuple[jax.Array, jax.Array]:
    """The global norms of the actor's and the critic's parts of PPO's loss gradient on one
    minibatch, before the clip (``max_grad_norm`` bounds the two together): a diagnostic of
    which part dominates the step."""
    grads = jax.grad(lambda p: ppo_loss(p, batch, config, terms)[0])(params)
    return optax.global_norm(grads["actor"]), optax.global_norm(grads["critic"])


#: The longest sequence whose rank and index :func:`stable_order` packs into one int32.
MAX_STABLE_ORDER = math.isqrt(np.iinfo(np.int32).max)


def stable_order(sort_keys: jax.Array) -> jax.Array:
    """The indices that sort ``sort_keys`` (uint32 ``[n]``) stably: ties keep their order.

    Equal to ``lax.sort_key_val(sort_keys, arange(n))[1]`` but 2-3x faster on XLA:CPU, where
    a sort carrying a second array goes through a slow generic comparator while a sort of one
    integer array does not. Each key is replaced by its rank among the distinct keys (a
    searchsorted in the sorted keys), which fits beside the index in one int32: sorting
    ``rank * n + index`` orders by (key, index).
    """
    n = sort_keys.shape[0]
    if n > MAX_STABLE_ORDER:
        raise ValueError(f"stable_order packs rank and index in int32: n={n} is too large")
    rank = jnp.searchsorted(jnp.sort(sort_keys), sort_keys, side="left").astype(jnp.int32)
    return jnp.sort(rank * n + jnp.arange(n, dtype=jnp.int32)) % n


def permutation(key: jax.Array, n: int) -> jax.Array:
    """``jax.random.permutation(key, n)``, bitwise, computed with :func:`stable_order`.

    JAX shuffles by stable sorts on fresh random 32-bit keys, as many rounds as make key
    collisions negligible; the same rounds on the same bits give the same order (the speed-up
    is measured in ``benchmarks/RESULTS.md``).
    Rollouts too long to pack (``n >`` :data:`MAX_STABLE_ORDER`) take JAX's own, slower path.
    """
    if n > MAX_STABLE_ORDER:
        return jax.random.permutation(key, n)
    order = jnp.arange(n, dtype=jnp.int32)
    rounds = int(np.ceil(3 * np.log(max(1, n)) / np.log(np.iinfo(np.uint32).max)))
    for _ in range(rounds):
        key, subkey = jax.random.split(key)
        order = order[stable_order(jax.random.bits(subkey, (n,), jnp.uint32))]
    return order


def guided_minibatch(minibatch: Batch, weight: jax.Array, old_params: Params | None) -> Batch:
    """A minibatch whose guidance holds ``log p_DT``, evaluated with the guidance weight in
    force now (the authors' code recomputed the prior term at every minibatch). With
    ``old_params`` (the rollout's weights) the old log-probs are recomputed at that weight too,
    so that the ratio is 1 before the first step; without, they stay as collected."""
    minibatch = minibatch._replace(guidance=guidance_term(weight, minibatch.guidance))
    if old_params is None:
        return minibatch
    old = jax.nn.log_softmax(policy_logits(old_params, minibatch.obs, minibatch.guidance))
    old_log_prob = jnp.take_along_axis(old, minibatch.action[:, None], axis=-1)[:, 0]
    return minibatch._replace(old_log_prob=old_log_prob)


#: How a method readies each minibatch before its gradient step, from the minibatch's own
#: value of the method's ``weights`` (DT-guided PPO's guidance weight at that minibatch).
Prepare = Callable[["Batch", jax.Array], "Batch"]


def update(
    learner: LearnerState,
    batch: Batch,
    key: jax.Array,
    config: PPOConfig,
    terms: Sequence[LossTerm] = (),
    prepare: Prepare | None = None,
    weights: jax.Array | None = None,
) -> LearnerState:
    """``n_epochs`` passes over the rollout, each in a fresh random order of minibatches, each
    minibatch one step of PPO's loss plus the method's ``terms``.

    ``prepare`` with ``weights`` ``[n_epochs, n_minibatches]``: each minibatch is readied from
    its own weight before its step (DT-guided PPO's ``current`` and ``consistent`` updates:
    :func:`guided_minibatch`). Without, the minibatch is used as the rollout stored it.
    """
    n_minibatches = config.n_steps // config.batch_size
    guided = prepare is not None

    def epoch(learner, inputs):
        epoch_key, epoch_weights = inputs if guided else (inputs, None)
        order = permutation(epoch_key, config.n_steps)
        minibatches = jax.tree.map(
            lambda x: x[order].reshape(n_minibatches, config.batch_size, *x.shape[1:]), batch
        )

        def step(learner, inputs):
            minibatch, weight = inputs if guided else (inputs, None)
            if guided:
                minibatch = prepare(minibatch, weight)
            learner, _ = gradient_step(learner, minibatch, config, terms)
            return learner, None

        xs = (minibatches, epoch_weights) if guided else minibatches
        learner, _ = jax.lax.scan(step, learner, xs)
        return learner, None

    keys = jax.random.split(key, config.n_epochs)
    learner, _ = jax.lax.scan(epoch, learner, (keys, weights) if guided else keys)
    return learner
