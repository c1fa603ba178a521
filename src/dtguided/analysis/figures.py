"""The paper's four figures from the store, with 95% bootstrap bands and intervals.

Colours, hatches and legend order follow the paper (``fig-legend.png``): DT blue, PPO orange,
TL PPO brown, SE PPO green, DT-guided PPO red, and IL PPO purple.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # figures are files; no display is needed or assumed
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from dtguided.analysis.results import AGENT_LABELS, AGENT_ORDER, Cell
from dtguided.analysis.statistics import bootstrap_curve, bootstrap_mean

COLOURS = {
    "dt": "tab:blue",
    "ppo": "tab:orange",
    "tl-ppo": "tab:brown",
    "se-ppo": "tab:green",
    "il-ppo": "tab:purple",
    "dt-ppo": "tab:red",
}
HATCHES = {"dt": "|", "ppo": "\\", "tl-ppo": "/", "se-ppo": ".", "il-ppo": "x", "dt-ppo": "-"}
SMOOTHING = 10  # episodes in the moving average of each run's curve (as the paper's look)


def _smooth(returns: np.ndarray, window: int = SMOOTHING) -> np.ndarray:
    window = max(1, min(window, returns.shape[1]))
    cumulative = np.cumsum(np.pad(returns, ((0, 0), (1, 0))), axis=1)
    head = cumulative[:, 1:window] / np.arange(1, window)
    tail = (cumulative[:, window:] - cumulative[:, :-window]) / window
    return np.concatenate([head, tail], axis=1)


def _save(fig, folder: Path, name: str) -> list[Path]:
    paths = [folder / f"{name}.png", folder / f"{name}.pdf"]
    for path in paths:
        fig.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(fig)
    return paths


def _curves(ax, cells: list[Cell], title: str) -> None:
    for cell in cells:
        mean, low, high = bootstrap_curve(_smooth(cell.returns))
        x = np.arange(mean.size)
        ax.plot(x, mean, color=COLOURS[cell.agent], label=AGENT_LABELS[cell.agent], lw=1.4)
        ax.fill_between(x, low, high, color=COLOURS[cell.agent], alpha=0.2, lw=0)
    ax.set_title(title)
    ax.set_xlabel("Training episode")
    ax.set_ylabel("Accumulated reward")
    ax.grid(alpha=0.3)


def learning_curves(cells: list[Cell], folder: Path, preset: str) -> list[Path]:
    """Fig. 2 (cart pole) and Fig. 3 (one panel per maze size)."""
    paths = []
    cart = [c for c in cells if c.env == "cartpole" and c.preset == preset]
    if cart:
        fig, ax = plt.subplots(figsize=(6, 4))
        _curves(ax, cart, f"Cart pole ({preset})")
        ax.legend(fontsize=8)
        paths += _save(fig, folder, f"fig2-cartpole-{preset}")
    sizes = sorted({c.maze_size for c in cells if c.env == "maze" and c.preset == preset})
    if sizes:
        cols = min(3, len(sizes))
        rows = -(-len(sizes) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.6 * rows), squeeze=False)
        for ax, size in zip(axes.flat, sizes, strict=False):
            maze = [c for c in cells if c.maze_size == size and c.preset == preset]
            _curves(ax, maze, f"m = {size}")
        for ax in axes.flat[len(sizes) :]:
            ax.axis("off")
        axes.flat[0].legend(fontsize=8)
        fig.suptitle(f"Maze ({preset}): mean over seeds, 95% bootstrap band")
        fig.tight_layout()
        paths += _save(fig, folder, f"fig3-maze-curves-{preset}")
    return paths


def _grouped_bars(ax, table: dict[str, dict[int, tuple[float, float, float]]], sizes) -> None:
    agents = [a for a in AGENT_ORDER if a in table]
    width = 0.8 / max(len(agents), 1)
    for i, agent in enumerate(agents):
        values = [table[agent].get(s, (np.nan, np.nan, np.nan)) for s in sizes]
        mean = np.array([v[0] for v in values])
        err = np.array([[v[0] - v[1] for v in values], [v[2] - v[0] for v in values]])
        ax.bar(
            np.arange(len(sizes)) + (i - (len(agents) - 1) / 2) * width,
            mean,
            width,
            yerr=err,
            capsize=2,
            color=COLOURS[agent],
            hatch=HATCHES[agent],
            edgecolor="black",
            lw=0.4,
            label=AGENT_LABELS[agent],
        )
    ax.set_xticks(np.arange(len(sizes)), [str(s) for s in sizes])
    ax.set_xlabel("Maze size m")
    ax.grid(axis="y", alpha=0.3)


def reward_by_size(cells: list[Cell], folder: Path, preset: str) -> list[Path]:
    """Fig. 4: mean return over all training episodes by maze size, 95% CIs over seeds."""
    maze = [c for c in cells if c.env == "maze" and c.preset == preset]
    if not maze:
        return []
    table: dict[str, dict[int, tuple[float, float, float]]] = {}
    for cell in maze:
        estimate = bootstrap_mean(cell.returns.mean(axis=1))
        table.setdefault(cell.agent, {})[cell.maze_size] = (
            estimate.mean,
            estimate.low,
            estimate.high,
        )
    sizes = sorted({c.maze_size for c in maze})
    fig, ax = plt.subplots(figsize=(7, 4))
    _grouped_bars(ax, table, sizes)
    ax.set_ylabel("Mean accumulated reward over training")
    ax.set_title(f"Maze ({preset}): mean over episodes, 95% CI over seeds")
    ax.legend(fontsize=8, ncol=3)
    return _save(fig, folder, f"fig4-maze-reward-by-size-{preset}")


def time_per_step(cells_table: pd.DataFrame, folder: Path, preset: str) -> list[Path]:
    """Fig. 5: the paper's running time per step (a cell's wall time / one run's env steps)."""
    maze = cells_table[(cells_table["env"] == "maze") & (cells_table["preset"] == preset)]
    if maze.empty:
        return []
    table: dict[str, dict[int, tuple[float, float, float]]] = {}
    for row in maze.itertuples():
        per_run_steps = row.env_steps / row.seeds
        value = row.wall_seconds / per_run_steps
        table.setdefault(row.agent, {})[int(row.maze_size)] = (value, value, value)
    fig, ax = plt.subplots(figsize=(7, 4))
    _grouped_bars(ax, table, sorted({s for t in table.values() for s in t}))
    ax.set_ylabel("Seconds per step (all seeds in parallel)")
    ax.set_yscale("log")
    ax.set_title(f"Maze ({preset}): running time per step")
    ax.legend(fontsize=8, ncol=3)
    return _save(fig, folder, f"fig5-maze-time-per-step-{preset}")
