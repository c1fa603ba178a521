"""The fusion of paper §3.3, defined once: ``logits + w * log p_DT``.

Written with plain arithmetic so that the same two functions serve the JAX engine (jnp arrays)
and the Stable-Baselines3 integration (NumPy arrays and torch tensors).
"""

from __future__ import annotations

from typing import TypeVar

Array = TypeVar("Array")


def guidance_term(weight, log_prior: Array) -> Array:
    """``w * log p_DT(.|s)``: what the DT agent adds to the network's logits."""
    return weight * log_prior


def fuse(logits: Array, guidance: Array) -> Array:
    """The guided policy's logits: the network's logits plus the guidance term."""
    return logits + guidance
