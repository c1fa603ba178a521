"""Priors: turning utilities into the decision-theory action distribution p_DT(a|s)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp

#: log p_DT is floored here (the authors' log(1e-10)), so a zero-probability action keeps a
#: finite logit and the fused policy stays a valid distribution.
LOG_FLOOR = math.log(1e-10)


@dataclass(frozen=True)
class Prior:
    """``softmax``: p_DT = softmax(U / T) (paper §3.3); ``linear``: p_DT = U / sum(U).

    The linear normalisation is the authors' choice for the maze; it needs nonnegative
    utilities (negative values count as 0). Where every utility is 0 both give the uniform
    distribution.
    """

    kind: Literal["softmax", "linear"] = "softmax"
    temperature: float = 0.5

    def __post_init__(self) -> None:
        if self.kind not in ("softmax", "linear"):
            raise ValueError(f"unknown prior {self.kind!r}; expected 'softmax' or 'linear'")
        if not self.temperature > 0:
            raise ValueError(f"temperature must be > 0, got {self.temperature}")

    def log_prob(self, utilities: jax.Array) -> jax.Array:
        """log p_DT over the last axis of ``[..., num_actions]`` utilities, floored at 1e-10."""
        if self.kind == "softmax":
            log_p = jax.nn.log_softmax(utilities / self.temperature, axis=-1)
        else:
            positive = jnp.maximum(utilities, 0.0)
            total = jnp.sum(positive, axis=-1, keepdims=True)
            uniform = jnp.full_like(positive, 1.0 / positive.shape[-1])
            safe = jnp.where(total > 0, total, 1.0)
            log_p = jnp.log(jnp.where(total > 0, positive / safe, uniform))
        return jnp.maximum(log_p, LOG_FLOOR)
