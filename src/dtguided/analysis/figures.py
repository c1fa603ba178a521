"""The paper's figures, per problem, from the store, with 95% bootstrap bands and intervals.

Every problem gets its learning curves (one panel per variant: the paper's Figs. 2 and 3); a
problem with more than one variant also gets its mean return by variant (Fig. 4) and its
running time per step by variant (Fig. 5). Colours, hatches and legend order are the methods'
registered ones (the paper's ``fig-legend.png`` for the built-ins: DT blue, PPO orange, TL PPO
brown, SE PPO green, DT-guided PPO red, IL PPO purple).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from dtguided.analysis.results import (
    Cell,
    as_variant,
    interaction_budget,
    method_colours,
    method_hatch,
    method_label,
    method_order,
    problem_label,
    select,
    variant_axis,
    variant_label,
    variant_order,
    variants_of,
)
from dtguided.analysis.statistics import at_steps, bootstrap_curve, bootstrap_mean, moving_mean

SMOOTHING = 10  # episodes in the moving average of each run's curve (as the paper's look)

#: Bars of a grouped-bar figure: method -> variant -> (value, low, high).
Bars = dict[str, dict[int | None, tuple[float, float, float]]]


def _pyplot():
    """matplotlib's pyplot on the Agg backend (figures are files; no display is needed or
    assumed), imported where a figure is drawn, so that a command that draws none does not
    import it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, folder: Path, name: str) -> list[Path]:
    paths = [folder / f"{name}.png", folder / f"{name}.pdf"]
    for path in paths:
        fig.savefig(path, dpi=150, bbox_inches="tight")
    _pyplot().close(fig)
    return paths


#: Points of a curve on the environment-step axis (:func:`learning_curves`).
STEP_POINTS = 200


def _curves(ax, cells: list[Cell], title: str, steps: bool = False) -> None:
    """One panel: each cell's mean return over seeds with a 95% band, smoothed over
    :data:`SMOOTHING` episodes, against the training episode or (``steps``) the environment
    steps used so far, a warm start's counted, up to the panel's interaction budget (a
    curve starts once every run has ended an episode, and ends where its shortest run does)."""
    colours = method_colours(c.method for c in cells)
    budget = interaction_budget(cells) if steps else None
    for cell in sorted(cells, key=lambda c: method_order(c.method)):
        smoothed = moving_mean(cell.returns, SMOOTHING)
        if steps:
            x = np.linspace(0.0, budget, STEP_POINTS + 1)[1:]
            smoothed = at_steps(smoothed, cell.interaction(), x)
            started = ~np.isnan(smoothed).any(axis=0)
            x, smoothed = x[started], smoothed[:, started]
            if not x.size:
                continue
        else:
            x = np.arange(smoothed.shape[1])
        mean, low, high = bootstrap_curve(smoothed)
        colour = colours[cell.method]
        ax.plot(x, mean, color=colour, label=method_label(cell.method), lw=1.4)
        ax.fill_between(x, low, high, color=colour, alpha=0.2, lw=0)
    ax.set_title(title)
    ax.set_xlabel("Environment steps, warm start included" if steps else "Training episode")
    ax.set_ylabel("Accumulated reward")
    ax.grid(alpha=0.3)


def learning_curves(
    cells: list[Cell],
    folder: Path,
    problem: str,
    preset: str,
    name: str | None = None,
    steps: bool = False,
) -> list[Path]:
    """Figs. 2 and 3: ``curves-{problem}-{preset}`` (or ``name``), one panel per variant of
    the problem; ``steps``: against the environment steps (``steps-{problem}-{preset}``),
    for the cells that hold episode lengths."""
    cells = select(cells, problem, preset)
    if steps:
        cells = [c for c in cells if c.lengths is not None]
    if not cells:
        return []
    variants = variants_of(cells)
    cols = min(3, len(variants))
    rows = -(-len(variants) // cols)
    size = (5 * cols, 3.6 * rows) if cols > 1 else (6, 4)
    fig, axes = _pyplot().subplots(rows, cols, figsize=size, squeeze=False)
    for ax, variant in zip(axes.flat, variants, strict=False):
        panel = [c for c in cells if c.variant == variant]
        _curves(ax, panel, variant_label(problem, variant), steps)
    for ax in axes.flat[len(variants) :]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    sep = ": " if cols > 1 else "\n"  # one panel is too narrow for the title on one line
    fig.suptitle(
        f"{problem_label(problem)} ({preset}){sep}mean over seeds, smoothed over {SMOOTHING} "
        "episodes, 95% bootstrap band"
    )
    fig.tight_layout()
    default = f"{'steps' if steps else 'curves'}-{problem}-{preset}"
    return _save(fig, folder, name or default)


def _grouped_bars(ax, table: Bars, variants: list[int | None], axis: str) -> None:
    methods = sorted(table, key=method_order)
    colours = method_colours(methods)
    width = 0.8 / max(len(methods), 1)
    for i, method in enumerate(methods):
        values = [table[method].get(v, (np.nan, np.nan, np.nan)) for v in variants]
        mean = np.array([v[0] for v in values])
        err = np.array([[v[0] - v[1] for v in values], [v[2] - v[0] for v in values]])
        ax.bar(
            np.arange(len(variants)) + (i - (len(methods) - 1) / 2) * width,
            mean,
            width,
            yerr=err,
            capsize=2,
            color=colours[method],
            hatch=method_hatch(method),
            edgecolor="black",
            lw=0.4,
            label=method_label(method),
        )
    ax.set_xticks(np.arange(len(variants)), [str(v) for v in variants])
    ax.set_xlabel(axis)
    ax.grid(axis="y", alpha=0.3)


def mean_by_variant(cells: list[Cell], folder: Path, problem: str, preset: str) -> list[Path]:
    """Fig. 4: ``mean-by-variant-{problem}-{preset}``, the mean return over all training
    episodes by variant with 95% CIs over seeds; none for a problem with one variant."""
    cells = select(cells, problem, preset)
    variants = variants_of(cells)
    if len(variants) < 2:
        return []
    table: Bars = {}
    for cell in cells:
        estimate = bootstrap_mean(cell.run_means())
        table.setdefault(cell.method, {})[cell.variant] = (
            estimate.mean,
            estimate.low,
            estimate.high,
        )
    fig, ax = _pyplot().subplots(figsize=(7, 4))
    _grouped_bars(ax, table, variants, f"{problem_label(problem)} {variant_axis(problem)}")
    ax.set_ylabel("Mean accumulated reward over training")
    ax.set_title(f"{problem_label(problem)} ({preset}): mean over episodes, 95% CI over seeds")
    ax.legend(fontsize=8, ncol=3)
    return _save(fig, folder, f"mean-by-variant-{problem}-{preset}")


def time_per_step(cell_table: pd.DataFrame, folder: Path, problem: str, preset: str) -> list[Path]:
    """Fig. 5: ``time-per-step-{problem}-{preset}``, the paper's running time per step (a
    cell's wall time / one run's env steps) by variant; none for a problem with one variant."""
    rows = cell_table[(cell_table["problem"] == problem) & (cell_table["preset"] == preset)]
    table: Bars = {}
    for row in rows.itertuples():
        value = row.wall_seconds / (row.env_steps / row.seeds)
        table.setdefault(row.method, {})[as_variant(row.variant)] = (value, value, value)
    variants = sorted({v for by_variant in table.values() for v in by_variant}, key=variant_order)
    if len(variants) < 2:
        return []
    fig, ax = _pyplot().subplots(figsize=(7, 4))
    _grouped_bars(ax, table, variants, f"{problem_label(problem)} {variant_axis(problem)}")
    ax.set_ylabel("Seconds per step (all seeds in parallel)")
    ax.set_yscale("log")
    ax.set_title(f"{problem_label(problem)} ({preset}): running time per step")
    ax.legend(fontsize=8, ncol=3)
    return _save(fig, folder, f"time-per-step-{problem}-{preset}")


def performance_profiles(
    profiles: dict[str, np.ndarray],
    bands: dict[str, np.ndarray],
    taus: np.ndarray,
    folder: Path,
    preset: str,
) -> list[Path]:
    """rliable's performance profiles (share of runs with a normalised score above tau), one
    line per method with its 95% band, in the methods' registered colours and order."""
    fig, ax = _pyplot().subplots(figsize=(6, 4))
    colours = method_colours(profiles)
    for method in sorted(profiles, key=method_order):
        colour = colours[method]
        ax.plot(taus, profiles[method], color=colour, label=method_label(method), lw=1.4)
        low, high = bands[method]
        ax.fill_between(taus, low, high, color=colour, alpha=0.2, lw=0)
    ax.set_xlabel("Normalised score tau")
    ax.set_ylabel("Fraction of runs with score > tau")
    ax.set_title("Performance profiles, all problems")
    ax.legend(fontsize=7, frameon=False)
    return _save(fig, folder, f"profiles-{preset}")


def heat_maps(
    grids: dict[str, np.ndarray],
    rows: list[str],
    columns: list[str],
    *,
    title: str,
    xlabel: str,
    folder: Path,
    name: str,
    centred: bool = False,
) -> Path:
    """One heat map per measure (``grids[measure]``: ``[rows, columns]``, NaN where not
    measured), the value written in each cell. ``centred``: a diverging map with 0 at its
    middle (differences: red below 0, blue above); else viridis."""
    fig, axes = _pyplot().subplots(
        1, len(grids), figsize=(max(4.2, 0.8 * len(columns) + 1.5) * len(grids), 3.6)
    )
    for ax, (measure, grid) in zip(np.atleast_1d(axes), grids.items(), strict=True):
        finite = grid[np.isfinite(grid)]
        if centred:
            reach = float(np.abs(finite).max()) if finite.size else 0.0
            reach = reach or 1.0  # all zero: any symmetric range shows it as the middle
            image = ax.imshow(grid, cmap="RdBu", vmin=-reach, vmax=reach, aspect="auto")
        else:
            image = ax.imshow(grid, cmap="viridis", aspect="auto")
        for (i, j), value in np.ndenumerate(grid):
            if np.isfinite(value):
                colour = "k" if centred else "w"
                ax.text(j, i, f"{value:.2f}", ha="center", va="center", fontsize=7, color=colour)
        ax.set_xticks(range(len(columns)), columns, fontsize=7, rotation=30, ha="right")
        ax.set_yticks(range(len(rows)), rows, fontsize=7)
        ax.set_xlabel(xlabel)
        ax.set_title(measure, fontsize=9)
        fig.colorbar(image, ax=ax, shrink=0.8)
    fig.suptitle(title, fontsize=10)
    paths = _save(fig, folder, name)
    return next(p for p in paths if p.suffix == ".png")
