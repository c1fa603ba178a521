"""dtguided: Decision-Theory-guided deep reinforcement learning in JAX."""

__version__ = "0.1.0"
