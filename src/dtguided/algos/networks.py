"""Separate 64x64 tanh actor and critic MLPs, SB3's orthogonal initialisation.

Parameters are initialised with NumPy, outside any jitted function: an orthogonal init (a QR
factorisation) inside a jitted, vmapped program deadlocks XLA's CPU threads on small machines.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

Params = dict[str, list[dict[str, jax.Array]]]
_INIT_STREAM = 0x696E6974  # keeps initialisation seeds apart from the other streams of a run


def orthogonal(rng: np.random.Generator, fan_in: int, fan_out: int, gain: float) -> np.ndarray:
    """A (semi-)orthogonal ``[fan_in, fan_out]`` matrix scaled by ``gain`` (as torch's init)."""
    a = rng.standard_normal((max(fan_in, fan_out), min(fan_in, fan_out)))
    q, r = np.linalg.qr(a)
    q *= np.sign(np.diag(r))
    q = q if fan_in >= fan_out else q.T
    return (gain * q).astype(np.float32)


def init_mlp(
    rng: np.random.Generator, sizes: tuple[int, ...], out_gain: float
) -> list[dict[str, np.ndarray]]:
    """Layers through ``sizes``: gain sqrt(2) hidden, ``out_gain`` last, zero biases (NumPy)."""
    layers = []
    for i, (fan_in, fan_out) in enumerate(itertools.pairwise(sizes)):
        gain = out_gain if i == len(sizes) - 2 else math.sqrt(2)
        layers.append(
            {
                "w": orthogonal(rng, fan_in, fan_out, gain),
                "b": np.zeros(fan_out, dtype=np.float32),
            }
        )
    return layers


def init_actor_critic(
    seed: int, obs_dim: int, num_actions: int, hidden: tuple[int, ...] = (64, 64)
) -> Params:
    """Actor (policy head gain 0.01) and critic (value head gain 1.0) for one run's seed."""
    rng = np.random.default_rng([_INIT_STREAM, seed])
    return {
        "actor": init_mlp(rng, (obs_dim, *hidden, num_actions), 0.01),
        "critic": init_mlp(rng, (obs_dim, *hidden, 1), 1.0),
    }


def mlp(layers: list[dict[str, jax.Array]], x: jax.Array) -> jax.Array:
    """Tanh hidden layers, linear output."""
    for layer in layers[:-1]:
        x = jnp.tanh(x @ layer["w"] + layer["b"])
    return x @ layers[-1]["w"] + layers[-1]["b"]


def actor_logits(params: Params, obs: jax.Array) -> jax.Array:
    return mlp(params["actor"], obs.astype(jnp.float32))


def critic_value(params: Params, obs: jax.Array) -> jax.Array:
    return mlp(params["critic"], obs.astype(jnp.float32))[..., 0]


#: Observations per network evaluation in :func:`over_sequence`.
SEQUENCE_CHUNK = 256


def over_sequence(network, params: Params, obs: jax.Array) -> jax.Array:
    """``network(params, o)`` for every observation of a long sequence ``[T, ...]`` (a rollout,
    a set of demonstrations), in chunks of :data:`SEQUENCE_CHUNK`: the activations of a whole
    sequence, ``[runs, T, 64]`` once vmapped, would dominate a large batch's memory."""
    return jax.lax.map(lambda o: network(params, o), obs, batch_size=SEQUENCE_CHUNK)


def stack_runs(runs: Sequence[Any]) -> Any:
    """Stack per-run pytrees along a new leading axis (on the host: one transfer per leaf)."""
    return jax.tree.map(lambda *xs: jnp.asarray(np.stack(xs)), *runs)
