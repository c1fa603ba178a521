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
- ``wrong-goal`` at level P (problems whose utility aims at a goal: the mazes, four rooms,
  DoorKey): the same utility aimed at a wrong goal P of the way from the true goal to the
  farthest cell (drawn per run where several cells are that far); the problem builds it
  (``Problem.wrong_goal``), since only it knows where its goal is.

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

CORRUPTIONS = ("none", "inverted", "shuffled", "noisy", "wrong-goal")
#: What a method reads of its utility (``Method.reads``): the actions' values; only the state
#: value of ``guidance.heuristic`` (their mean under the prior, as PBRS and HuRL do); only the
#: actions it marks impossible (as masking does).
VALUES, STATE_VALUE, IMPOSSIBLE = "values", "state value", "impossible actions"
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


def keeps(corruption: Corruption, reading: str) -> bool:
    """Whether ``corruption`` leaves what a method that reads ``reading`` of a utility sees as
    it was (then that method's run under it repeats its run with the true utility): any
    corruption at level 0; ``shuffled``, the state value (a mean over the actions, which a
    permutation of their values does not change but for the order of a float sum);
    ``inverted`` but flat and ``wrong-goal`` (which moves the goal, not the walls:
    ``Problem.wrong_goal``), the impossible actions."""
    if corruption.level == 0:
        return True
    if corruption.kind == "shuffled":
        return reading == STATE_VALUE
    if corruption.kind == "inverted":
        return reading == IMPOSSIBLE and corruption.level != 0.5
    return corruption.kind == "wrong-goal" and reading == IMPOSSIBLE


def _words(obs: jax.Array) -> jax.Array:
    """The observation's bits as uint32 words: integers as they are, floats as float32 with
    -0.0 read as 0.0 (equal states, equal keys)."""
    flat = jnp.ravel(obs)
    if jnp.issubdtype(flat.dtype, jnp.integer):
        return flat.astype(jnp.int32).view(jnp.uint32)
    flat = flat.astype(jnp.float32)
    return jax.lax.bitcast_convert_type(jnp.where(flat == 0, 0.0, flat), jnp.uint32)


def _hash(words: jax.Array, multiplier: int) -> jax.Array:
    """One vectorised 32-bit hash of the words (each mixed with its position, then summed)."""
    position = jnp.arange(words.size, dtype=jnp.uint32) * jnp.uint32(0x9E3779B9)
    mixed = (words ^ position) * jnp.uint32(multiplier)
    mixed = mixed ^ (mixed >> jnp.uint32(15))
    return jnp.sum(mixed * jnp.uint32(0x2C1B3C6D), dtype=jnp.uint32)


def state_key(key: jax.Array, obs: jax.Array) -> jax.Array:
    """A key for this observation: ``key`` with two independent hashes of its bits folded in."""
    words = _words(obs)
    key = jax.random.fold_in(key, _hash(words, 0x85EBCA6B))
    return jax.random.fold_in(key, _hash(words, 0xC2B2AE35))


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
        order = jax.random.permutation(permute_key, values.shape[-1])
        identity = jnp.all(order == jnp.arange(order.size))
        order = jnp.where(identity, jnp.roll(order, 1), order)  # never the identity
        permuted = values[order]
        return jnp.where(jax.random.uniform(draw_key) < corruption.level, permuted, values)
    noise = jax.random.normal(draw_key, values.shape)
    return values + corruption.level * (jnp.max(values) - jnp.min(values)) * noise


def _corrupted_range(corruption: Corruption, utility: Utility):
    """The declared range still holds for ``inverted`` (mirrored and shrunk; none when flat)
    and ``shuffled``; noise can leave it, so a noisy utility declares none."""
    if utility.range is None or corruption.level == 0 or corruption.kind == "shuffled":
        return utility.range
    if corruption.kind == "noisy":
        return None
    scale = 1.0 - 2.0 * corruption.level
    low, high = sorted((scale * utility.range[0], scale * utility.range[1]))
    return (low, high) if low < high else None


def _corrupted_impossible(corruption: Corruption, utility: Utility):
    """``inverted`` keeps the impossible actions, read from the values before the scaling
    (none when the utility is flat); the other corruptions move or blur them."""
    if utility.impossible is None or corruption.level == 0:
        return utility.impossible
    scale = 1.0 - 2.0 * corruption.level
    if corruption.kind != "inverted" or scale == 0:
        return None
    return lambda values: utility.impossible(values / scale)


def level_text(level: float) -> str:
    """The level as a name shows it: exact (the shortest text that reads back as it), "1" for 1."""
    text = repr(float(level))
    return text[:-2] if text.endswith(".0") else text


def wrong_goal_name(name: str, level: float) -> str:
    """The name of utility ``name`` aimed at a wrong goal at ``level``, which must be in [0, 1]
    (each problem with a goal builds the utility itself: ``Problem.wrong_goal``)."""
    if not 0 <= level <= 1:
        raise ValueError(f"wrong-goal level must be in [0, 1], got {level}")
    return f"{name}/wrong-goal@{level_text(level)}"


def parse(text: str) -> Corruption:
    """``"inverted@0.5"`` (or ``"inverted"``, level 1) as a :class:`Corruption`."""
    kind, _, level = text.partition("@")
    if "/" in level:
        raise ValueError(f"bad utility corruption {text!r}: one corruption per name")
    try:
        return Corruption(kind, float(level) if level else 1.0)
    except ValueError as error:
        raise ValueError(f"bad utility corruption {text!r}: {error}") from error


def corrupt(utility: Utility, corruption: Corruption) -> Utility:
    """``utility`` under ``corruption``: its belief becomes ``(belief, key)``, the key set per
    run by ``Utility.per_run`` (the training loop's seed) and fixed for the run."""
    if corruption.kind == "none":
        return utility
    if corruption.kind == "wrong-goal":
        raise ValueError(
            "utility corruption 'wrong-goal' moves a problem's goal: build it with the "
            "problem's utility_named('NAME/wrong-goal@P') (or its wrong_goal)"
        )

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
        if utility.per_run is not None:  # a corruption of a corrupted utility
            inner = utility.per_run(inner, jax.random.fold_in(key, CORRUPTION_STREAM))
        return inner, jax.random.fold_in(key, CORRUPTION_STREAM)

    name = f"{utility.name}/{corruption.kind}@{level_text(corruption.level)}"
    learning = {"update": update} if utility.learns else {}  # else the belief is kept as is
    return Utility(
        name,
        fn,
        init,
        range=_corrupted_range(corruption, utility),
        impossible=_corrupted_impossible(corruption, utility),
        per_run=per_run,
        **learning,
    )
