"""Statistics over independent runs: means with percentile-bootstrap confidence intervals."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Estimate:
    mean: float
    low: float
    high: float

    def __str__(self) -> str:
        return f"{self.mean:.3f} [{self.low:.3f}, {self.high:.3f}]"


def bootstrap_mean(
    values: np.ndarray, confidence: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> Estimate:
    """Mean of per-run values with a percentile bootstrap CI over runs (seeded, reproducible)."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or values.size == 0:
        raise ValueError("bootstrap_mean needs a non-empty 1-d array of per-run values")
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, values.size, (resamples, values.size))].mean(axis=1)
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(means, [tail, 1.0 - tail])
    return Estimate(float(values.mean()), float(low), float(high))


def phase_means(returns: np.ndarray, window: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Per-run mean return over the first and the last ``window`` episodes (``[runs, E]``)."""
    window = min(window, returns.shape[1])
    return returns[:, :window].mean(axis=1), returns[:, -window:].mean(axis=1)
