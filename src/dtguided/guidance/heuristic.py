"""A utility read as a state value: the potential of reward shaping and HuRL's heuristic.

``U(s, a)`` ranks actions; the methods that need a value of the state ``h(s)`` take the
utility's soft maximum at the prior's temperature, ``T * logsumexp(U(s, .) / T)`` (the value
of acting by p_DT), scaled so that the utility's declared range (``Utility.range``) spans the
problem's return range. No other knowledge enters: where the utility ranks actions well but
its maximum is no measure of how good the state is (cart pole's lean), the value is poor, and
the injection study shows what that costs (``docs/methods.md``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from dtguided.guidance.utilities import Utility


def value_scale(utility: Utility, return_range: tuple[float, float]) -> float:
    """Return units per utility unit: the return range's span over the utility's."""
    if utility.range is None:
        raise ValueError(
            f"utility {utility.name!r} declares no range (Utility.range): a method that reads "
            "it as a state value needs one"
        )
    low, high = utility.range
    return (return_range[1] - return_range[0]) / (high - low)


def state_value(utilities: jax.Array, temperature: float, scale: float) -> jax.Array:
    """``scale * T * logsumexp(U / T)`` over the last axis."""
    return scale * temperature * jax.nn.logsumexp(utilities / temperature, axis=-1)


def step_values(
    utilities: jax.Array,
    next_utilities: jax.Array,
    terminated: jax.Array,
    temperature: float,
    scale: float,
) -> tuple[jax.Array, jax.Array]:
    """``(h(s), h(s'))`` of one step, ``h(s') = 0`` where ``s'`` is terminal (episodic tasks
    keep PBRS's guarantee only so; a truncated step's ``s'`` keeps its value)."""
    here = state_value(utilities, temperature, scale)
    there = state_value(next_utilities, temperature, scale)
    return here, jnp.where(terminated, 0.0, there)
