"""Corrupted utilities: the same heuristic made wrong on purpose, to measure what a bad one
costs (``docs/robustness.md``).

A corruption wraps any utility and is a pure function of the state and the run's seed, so a
corrupted utility is a fixed (wrong) heuristic, the same for the same seed:

- ``inverted`` at level P: ``(1 - 2P) * U`` (P = 1: ``-U``, the heuristic's worst advice;
  P = 0.5: flat, no advice);
- ``shuffled`` at level P: in a share P of the states (drawn per state), the values of a random
  permutation of the actions (another per state);
- ``noisy`` at level P: ``U`` plus Gaussian noise of P times U's spread in that state (max -
  min over the actions), drawn once per state: a state where the utility has no preference
  stays flat.

"Per state" means per observation: the draws are keyed by the observation's bits and the
run's seed. The belief of the wrapped utility (learned walls, say) is kept and revised as it
would be; the corruption applies to the values it gives.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

from dtguided.guidance.utilities import Utility

CORRUPTIONS = ("none", "inverted", "shuffled", "noisy")
#: Keeps a run's corruption draws apart from its other random streams.
CORRUPTION_STREAM = 0x636F7272


@dataclass(frozen=True)
class Corruption:
    """Which corruption, at which level P in [0, 1]."""

    kind: str = "none"
    level: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in CORRUPTIONS:
            expected = ", ".join(CORRUPTIONS)
            raise ValueError(f"unknown utility corruption {self.kind!r}; expected {expected}")
        if not 0 <= self.level <= 1:
            raise ValueError(f"corruption level must be in [0, 1], got {self.level}")


def state_key(key: jax.Array, obs: jax.Array) -> jax.Array:
    """A key for this observation: ``key`` with each of its float32 bits folded in."""
    bits = jax.lax.bitcast_convert_type(jnp.ravel(obs).astype(jnp.float32), jnp.uint32)
    return jax.lax.fori_loop(0, bits.size, lambda i, k: jax.random.fold_in(k, bits[i]), key)


def corrupt_values(
    corruption: Corruption, values: jax.Array, key: jax.Array, obs: jax.Array
) -> jax.Array:
    """The corrupted ``values`` (``[num_actions]``) of one observation under the run's key."""
    if corruption.kind == "none":
        return values
    if corruption.kind == "inverted":
        return (1.0 - 2.0 * corruption.level) * values
    draw_key, permute_key = jax.random.split(state_key(key, obs))
    if corruption.kind == "shuffled":
        permuted = values[jax.random.permutation(permute_key, values.shape[-1])]
        return jnp.where(jax.random.uniform(draw_key) < corruption.level, permuted, values)
    noise = jax.random.normal(draw_key, values.shape)
    return values + corruption.level * (jnp.max(values) - jnp.min(values)) * noise


def _corrupted_range(corruption: Corruption, utility: Utility):
    """The declared range still holds for ``inverted`` (mirrored and shrunk) and ``shuffled``;
    noise can leave it, so a noisy utility declares none."""
    if utility.range is None or corruption.kind == "noisy":
        return None if corruption.kind == "noisy" else utility.range
    if corruption.kind == "inverted" and corruption.level > 0:
        scale = 1.0 - 2.0 * corruption.level
        low, high = sorted((scale * utility.range[0], scale * utility.range[1]))
        return (low, high) if low < high else None
    return utility.range


def parse(text: str) -> Corruption:
    """``"inverted@0.5"`` (or ``"inverted"``, level 1) as a :class:`Corruption`."""
    kind, _, level = text.partition("@")
    try:
        return Corruption(kind, float(level) if level else 1.0)
    except ValueError as error:
        raise ValueError(f"bad utility corruption {text!r}: {error}") from error


def corrupt(utility: Utility, corruption: Corruption) -> Utility:
    """``utility`` under ``corruption``: its belief becomes ``(belief, key)``, the key set per
    run by ``Utility.per_run`` (the training loop's seed) and fixed for the run."""
    if corruption.kind == "none":
        return utility

    def init(env_params: Any):
        return utility.init(env_params), jax.random.key(0)

    def fn(belief, obs, env_params):
        inner, key = belief
        values = utility(inner, obs, env_params)
        return corrupt_values(corruption, values, key, obs)

    def update(belief, obs, action, next_obs, env_params):
        inner, key = belief
        return utility.update(inner, obs, action, next_obs, env_params), key

    def per_run(belief, key):
        inner, _ = belief
        return inner, jax.random.fold_in(key, CORRUPTION_STREAM)

    name = f"{utility.name}/{corruption.kind}@{corruption.level:g}"
    learning = {"update": update} if utility.learns else {}  # else the belief is kept as is
    return Utility(
        name,
        fn,
        init,
        range=_corrupted_range(corruption, utility),
        impossible=utility.impossible if corruption.kind == "inverted" else None,
        per_run=per_run,
        **learning,
    )
