"""The decision-theory agent alone: it acts from p_DT and never learns (except its belief)."""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp

DTAction = Literal["sample", "argmax"]


def dt_logits(utilities: jax.Array, log_prior: jax.Array, action: DTAction) -> jax.Array:
    """Logits of the DT agent's action distribution.

    ``sample`` draws from p_DT itself (paper Fig. 1: the DT agent outputs Prob_DT);
    ``argmax`` picks a utility-maximising action, ties broken uniformly at random.
    """
    if action == "sample":
        return log_prior
    return jnp.where(utilities == jnp.max(utilities), 0.0, -jnp.inf)
