"""Statistics over independent runs: means with percentile-bootstrap confidence intervals."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Estimate:
    mean: float
    low: float
    high: float

    def text(self, spec: str = ".2f") -> str:
        """``mean [low, high]``, each in the format ``spec`` (``"+.2f"``, ``".0%"``), as the
        report and the summaries print it."""
        return f"{self.mean:{spec}} [{self.low:{spec}}, {self.high:{spec}}]"

    def __str__(self) -> str:
        return self.text(".3f")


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


def window_means(returns: np.ndarray, start: int, end: int | None) -> np.ndarray:
    """Each run's mean return over ``returns[:, start:end]`` (``[runs, E]``; negative indices
    from the end; slicing clamps: the whole run where it is shorter)."""
    return returns[:, start:end].mean(axis=1)


def budget_means(returns: np.ndarray, ends: np.ndarray, budget: float) -> np.ndarray:
    """Each run's mean return over the episodes that ended within ``budget`` environment
    steps (``ends``: :meth:`Cell.interaction`), for returns compared at equal interaction;
    NaN for a run with no episode by then (its warm start used the budget) or that stopped
    before it (its episodes do not reach it)."""
    within = ends <= budget
    reached = np.max(np.nan_to_num(ends, nan=-np.inf), axis=1) >= budget
    total = np.where(within, returns, 0.0).sum(axis=1)
    count = within.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = total / count
    return np.where(reached & (count > 0), means, np.nan)


def at_steps(values: np.ndarray, ends: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """``[runs, len(steps)]``: each run's value of the last episode that had ended by each of
    ``steps`` environment steps (``values`` and ``ends`` ``[runs, E]``, ``ends`` increasing
    along a run, NaN past its last episode); NaN where a run had ended no episode yet, and
    past its last episode's end (the run did not go on)."""
    out = np.full((values.shape[0], len(steps)), np.nan)
    for run in range(values.shape[0]):
        known = ~np.isnan(ends[run])
        last = np.searchsorted(ends[run][known], steps, side="right") - 1
        within = (last >= 0) & (steps <= ends[run][known].max(initial=-np.inf))
        out[run, within] = values[run][known][last[within]]
    return out


def phase_means(returns: np.ndarray, window: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Per-run mean return over the first and the last ``window`` episodes (``[runs, E]``)."""
    window = min(window, returns.shape[1])
    return returns[:, :window].mean(axis=1), returns[:, -window:].mean(axis=1)


def bootstrap_curve(
    returns: np.ndarray, confidence: float = 0.95, resamples: int = 2000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-episode mean over runs of ``[runs, E]`` with a percentile-bootstrap band.

    Resampling runs with replacement is a multinomial count per run, so each bootstrap mean
    curve is one matrix product instead of a ``[resamples, runs, E]`` gather.
    """
    runs = returns.shape[0]
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(runs, np.full(runs, 1.0 / runs), size=resamples)
    curves = counts @ returns / runs
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(curves, [tail, 1.0 - tail], axis=0)
    return returns.mean(axis=0), low, high


def paired_relative_gain(
    treated: np.ndarray,
    baseline: np.ndarray,
    worst: float,
    confidence: float = 0.95,
    resamples: int = 10_000,
    seed: int = 0,
) -> Estimate:
    """``(mean(treated) - mean(baseline)) / (mean(baseline) - worst)``, bootstrap over paired
    runs (run i of both used the same seed, hence the same maze). A resample whose baseline
    mean is ``worst`` has an infinite gain, or none where the treated mean is the same (with
    few runs, an unbounded interval)."""
    treated, baseline = np.asarray(treated, float), np.asarray(baseline, float)
    rng = np.random.default_rng(seed)
    index = rng.integers(0, treated.size, (resamples, treated.size))

    def gain(t, b):
        difference, room = t.mean(axis=-1) - b.mean(axis=-1), b.mean(axis=-1) - worst
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(difference == 0, 0.0, difference / room)

    samples = gain(treated[index], baseline[index])
    tail = (1.0 - confidence) / 2.0
    method = "linear" if np.all(np.isfinite(samples)) else "inverted_cdf"
    low, high = np.quantile(samples, [tail, 1.0 - tail], method=method)
    return Estimate(float(gain(treated, baseline)), float(low), float(high))


def paired_gain_share(
    candidate: np.ndarray,
    reference: np.ndarray,
    baseline: np.ndarray,
    confidence: float = 0.95,
    resamples: int = 10_000,
    seed: int = 0,
) -> Estimate:
    """``(mean(candidate) - mean(baseline)) / (mean(reference) - mean(baseline))``: the share
    of the reference's gain over the baseline that the candidate keeps, bootstrap over paired
    runs (run i of all three used the same seed)."""
    runs = [np.asarray(a, float) for a in (candidate, reference, baseline)]
    rng = np.random.default_rng(seed)
    index = rng.integers(0, runs[0].size, (resamples, runs[0].size))

    def share(c, r, b):
        return (c.mean(axis=-1) - b.mean(axis=-1)) / (r.mean(axis=-1) - b.mean(axis=-1))

    samples = share(*(a[index] for a in runs))
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(samples, [tail, 1.0 - tail])
    return Estimate(float(share(*runs)), float(low), float(high))


def interquartile_mean(scores: np.ndarray) -> float:
    """The mean of the middle half of all scores (rliable's IQM: SciPy's ``trim_mean`` at 25%
    over every run and task), computed as SciPy does, partition then mean, for the same float
    without SciPy's per-call checks, once per bootstrap resample."""
    flat = np.ravel(scores)
    low = int(0.25 * flat.size)
    high = flat.size - low
    return float(np.mean(np.partition(flat, (low, high - 1))[low:high]))


def score_profile(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """The share of scores above each tau (rliable's run-score distribution, its performance
    profile), for every tau at once."""
    return np.mean(np.asarray(scores)[..., None] > np.asarray(taus), axis=(0, 1))


def probability_of_improvement(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """P(X > Y) averaged over tasks, ties counted half: rliable's metric of the same name
    (scores ``[runs, tasks]``), the Mann-Whitney U of each task over its run pairs, counted
    directly: the same numbers as rliable's, without a SciPy test per bootstrap resample."""
    per_task = []
    for x, y in zip(scores_x.T, scores_y.T, strict=True):
        if np.array_equal(x, y):
            per_task.append(0.5)
            continue
        pairs = x[:, None] - y[None, :]
        wins = np.count_nonzero(pairs > 0) + 0.5 * np.count_nonzero(pairs == 0)
        per_task.append(wins / (x.size * y.size))
    return float(np.mean(per_task))


def moving_mean(values: np.ndarray, window: int) -> np.ndarray:
    """The trailing ``window``-point mean along the last axis (shorter windows at the start)."""
    window = max(1, min(window, values.shape[-1]))
    pad = [(0, 0)] * (values.ndim - 1) + [(1, 0)]
    cumulative = np.cumsum(np.pad(values, pad), axis=-1)
    head = cumulative[..., 1:window] / np.arange(1, window)
    tail = (cumulative[..., window:] - cumulative[..., :-window]) / window
    return np.concatenate([head, tail], axis=-1)


def _dips(curves: np.ndarray, weights: np.ndarray, window: int) -> np.ndarray:
    """The withdrawal dip of each mean curve ``[..., E]`` given its mean guidance weights."""
    smooth = moving_mean(curves, window)
    episode = np.arange(smooth.shape[-1])
    fading = weights < 1.0
    first = np.where(fading.any(axis=-1), fading.argmax(axis=-1), smooth.shape[-1])
    start = np.maximum(min(window, smooth.shape[-1]) - 1, first)[..., None]
    counted = episode >= start
    running = np.maximum.accumulate(np.where(counted, smooth, -np.inf), axis=-1)
    return np.where(counted, running - smooth, 0.0).max(axis=-1)


def withdrawal_dip(returns: np.ndarray, guidance_weights: np.ndarray, window: int = 10) -> float:
    """The *withdrawal dip* of a method's runs ``[runs, E]``: the largest drop of the mean
    curve's ``window``-episode moving mean below its running maximum, from the first full window
    at or after the first episode whose mean guidance weight is below 1 (guidance starts to
    fade; from the start for a method without guidance). Partial windows at the start are left
    out: they are means of a few episodes, not a level the curve fell from. 0 when the curve
    never falls below its best so far."""
    return float(_dips(returns.mean(axis=0), guidance_weights.mean(axis=0), window))


def bootstrap_dip(
    returns: np.ndarray,
    guidance_weights: np.ndarray,
    window: int = 10,
    confidence: float = 0.95,
    resamples: int = 1000,
    seed: int = 0,
) -> Estimate:
    """:func:`withdrawal_dip` with a bias-corrected percentile-bootstrap interval over runs.

    The dip is a maximum over a noisy curve, and a resampled curve is noisier still, so the
    resampled dips sit above the estimate by a bias; the percentile interval is shifted down by
    that bias (the resamples' mean minus the estimate), and clipped at 0. Resampled mean curves
    are counts times runs, as in :func:`bootstrap_curve`.
    """
    runs = returns.shape[0]
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(runs, np.full(runs, 1.0 / runs), size=resamples)
    samples = _dips(counts @ returns / runs, counts @ guidance_weights / runs, window)
    estimate = withdrawal_dip(returns, guidance_weights, window)
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(samples, [tail, 1.0 - tail]) - (samples.mean() - estimate)
    return Estimate(estimate, float(max(low, 0.0)), float(max(high, 0.0)))
