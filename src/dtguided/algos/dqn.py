"""DQN as Stable-Baselines3 runs it, every detail in this one file: a replay buffer inside the
jitted state (a ring buffer per run), a target network, the Huber loss, Adam, gradient
clipping, linear epsilon decay.

One training iteration (``algos.train``) collects ``train_freq`` environment steps, then
:func:`update` adds them to the buffer and, once ``learning_starts`` steps are behind, takes
``gradient_steps`` minibatch steps. The target network is SB3's: copied from the online one
every ``target_update_interval`` environment steps; since the weights change only in updates,
a copy falls at the start of the first update after each multiple of that interval.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dtguided.algos.networks import Params

_INIT_STREAM = 0x71696E69  # "qini": keeps Q-network seeds apart from the other streams


@dataclass(frozen=True)
class DQNConfig:
    """rl-baselines3-zoo's tuned CartPole-v1 DQN (the defaults); SB3's names and meanings.

    ``exploration_steps``: the steps over which epsilon falls from 1 to
    ``exploration_final_eps`` (the zoo's ``exploration_fraction`` 0.16 of its 50,000 steps:
    training here is counted in episodes, so the length is given in steps).
    """

    learning_rate: float = 2.3e-3
    batch_size: int = 64
    buffer_size: int = 100_000
    learning_starts: int = 1_000
    gamma: float = 0.99
    target_update_interval: int = 10
    train_freq: int = 256
    gradient_steps: int = 128
    exploration_steps: int = 8_000
    exploration_final_eps: float = 0.04
    max_grad_norm: float = 10.0
    hidden: tuple[int, ...] = (256, 256)

    def __post_init__(self) -> None:
        for name in ("batch_size", "buffer_size", "train_freq", "target_update_interval"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.buffer_size < self.train_freq:
            raise ValueError("buffer_size must hold at least one rollout (train_freq steps)")
        if not 0 <= self.exploration_final_eps <= 1:
            raise ValueError("exploration_final_eps must be in [0, 1]")


#: The settings of a problem without tuned ones (every problem but cart pole): the zoo's with a
#: 64x64 network and 64 gradient steps per rollout, a ninth of the compute, no worse on the 5x5
#: and 8x8 mazes within what 8 seeds can tell (docs/dqn.md).
COMPACT = DQNConfig(hidden=(64, 64), gradient_steps=64)


class Replay(NamedTuple):
    """A ring buffer of transitions ``[capacity, ...]``: ``position`` is the next slot written,
    ``size`` the slots filled (at most the capacity)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminal: jax.Array  # the step reached a terminal state (a truncation is not one)
    position: jax.Array
    size: jax.Array


class DQNState(NamedTuple):
    """What DQN learns and keeps across iterations (stacked over runs by the training loop)."""

    params: Params  # the online Q-network
    target: Params
    opt_state: optax.OptState
    replay: Replay


def init_q_network(seed: int, obs_dim: int, num_actions: int, hidden: tuple[int, ...]) -> Params:
    """torch's default ``nn.Linear`` init (as SB3's QNetwork), U(+-1/sqrt(fan_in)) for weights
    and biases, with NumPy outside jit."""
    rng = np.random.default_rng([_INIT_STREAM, seed])
    sizes = (obs_dim, *hidden, num_actions)
    layers = []
    for fan_in, fan_out in itertools.pairwise(sizes):
        bound = 1.0 / math.sqrt(fan_in)
        layers.append(
            {
                "w": rng.uniform(-bound, bound, (fan_in, fan_out)).astype(np.float32),
                "b": rng.uniform(-bound, bound, fan_out).astype(np.float32),
            }
        )
    return {"q": layers}


def q_values(params: Params, obs: jax.Array) -> jax.Array:
    """ReLU hidden layers (SB3's DQN default), linear output: Q(obs, .)."""
    x = obs.astype(jnp.float32)
    for layer in params["q"][:-1]:
        x = jax.nn.relu(x @ layer["w"] + layer["b"])
    return x @ params["q"][-1]["w"] + params["q"][-1]["b"]


def make_optimizer(config: DQNConfig) -> optax.GradientTransformation:
    """Gradient clipping at ``max_grad_norm``, then Adam with torch's eps (1e-8)."""
    return optax.chain(
        optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.learning_rate)
    )


def empty_replay(capacity: int, obs_shape: tuple[int, ...], obs_dtype) -> Replay:
    return Replay(
        jnp.zeros((capacity, *obs_shape), obs_dtype),
        jnp.zeros(capacity, jnp.int32),
        jnp.zeros(capacity, jnp.float32),
        jnp.zeros((capacity, *obs_shape), obs_dtype),
        jnp.zeros(capacity, jnp.bool_),
        jnp.int32(0),
        jnp.int32(0),
    )


def add(replay: Replay, obs, action, reward, next_obs, terminal) -> Replay:
    """Write a sequence of transitions ``[T, ...]`` at the ring's position, wrapping around."""
    capacity = replay.action.shape[0]
    count = action.shape[0]
    slots = (replay.position + jnp.arange(count)) % capacity
    return Replay(
        replay.obs.at[slots].set(obs),
        replay.action.at[slots].set(action),
        replay.reward.at[slots].set(reward),
        replay.next_obs.at[slots].set(next_obs),
        replay.terminal.at[slots].set(terminal),
        (replay.position + count) % capacity,
        jnp.minimum(replay.size + count, capacity),
    )


def sample(replay: Replay, key: jax.Array, batch_size: int) -> Replay:
    """``batch_size`` transitions drawn uniformly, with replacement, from the filled slots."""
    index = jax.random.randint(key, (batch_size,), 0, jnp.maximum(replay.size, 1))
    return jax.tree.map(lambda x: x[index], replay._replace(position=(), size=()))


def td_targets(target: Params, batch: Replay, gamma: float) -> jax.Array:
    """``r + gamma * (1 - terminal) * max_a' Q_target(s', a')``."""
    next_q = jnp.max(q_values(target, batch.next_obs), axis=-1)
    return batch.reward + gamma * (1.0 - batch.terminal.astype(jnp.float32)) * next_q


def loss(params: Params, target: Params, batch: Replay, gamma: float) -> jax.Array:
    """The Huber loss (SB3's smooth L1, delta 1) between Q(s, a) and the TD target."""
    q = jnp.take_along_axis(q_values(params, batch.obs), batch.action[:, None], axis=-1)[:, 0]
    targets = jax.lax.stop_gradient(td_targets(target, batch, gamma))
    return jnp.mean(optax.huber_loss(q, targets, delta=1.0))


def epsilon(config: DQNConfig, env_steps) -> jax.Array:
    """SB3's exploration rate: 1 before ``learning_starts`` (its random warm-up), then the
    linear decay from 1 to ``exploration_final_eps`` over ``exploration_steps`` steps."""
    t = jnp.asarray(env_steps, jnp.float32)
    decay = 1.0 - (1.0 - config.exploration_final_eps) * t / config.exploration_steps
    eps = jnp.maximum(decay, config.exploration_final_eps)
    return jnp.where(t < config.learning_starts, 1.0, eps).astype(jnp.float32)


def update(
    state: DQNState,
    rollout_obs,
    rollout_action,
    rollout_reward,
    rollout_next_obs,
    rollout_terminal,
    key: jax.Array,
    env_steps,
    config: DQNConfig,
) -> DQNState:
    """Add the rollout to the buffer; sync the target if an interval's multiple passed during
    it; then ``gradient_steps`` Adam steps on the Huber loss, if ``learning_starts`` steps are
    behind (``env_steps``: the run's steps after the rollout, as SB3's ``num_timesteps``)."""
    replay = add(
        state.replay,
        rollout_obs,
        rollout_action,
        rollout_reward,
        rollout_next_obs,
        rollout_terminal,
    )
    before = env_steps - rollout_action.shape[0]
    synced = env_steps // config.target_update_interval > before // config.target_update_interval
    target = jax.tree.map(lambda p, t: jnp.where(synced, p, t), state.params, state.target)
    optimizer = make_optimizer(config)

    def gradient_step(carry, step_key):
        params, opt_state = carry
        batch = sample(replay, step_key, config.batch_size)
        grads = jax.grad(loss)(params, target, batch, config.gamma)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), None

    def train(carry):
        keys = jax.random.split(key, config.gradient_steps)
        return jax.lax.scan(gradient_step, carry, keys)[0]

    learning = env_steps > config.learning_starts
    params, opt_state = jax.lax.cond(
        learning, train, lambda carry: carry, (state.params, state.opt_state)
    )
    return DQNState(params, target, opt_state, replay)
