"""The cold start, seen: PPO's and DT-guided PPO's first training episodes on the same mazes.

The report's picture of what the paper measures: for the same seeds (so the same mazes and the
same keys), before any update, PPO's network wandering against DT-guided PPO's fused policy at
w = 1. The episodes are replayed with training's own step function
(``animation.first_training_episode``), so the report needs no saved network.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dtguided.algos.method import configure
from dtguided.analysis.animation import caption, first_training_episodes, tiled, write_png
from dtguided.analysis.paper_values import PAPER_CELLS
from dtguided.analysis.results import Cell, method_label
from dtguided.problems.problem import find_problem

PROBLEM = "maze"
PAIR = ("ppo", "dt-ppo")
SEEDS = 4  # the cells' first seeds shown


def cold_start_figure(
    cells: list[Cell], configs: dict[tuple, str], folder: Path
) -> tuple[str, Path] | None:
    """A caption and a picture of the last frame (the whole path) of PPO's (top row) and
    DT-guided PPO's (bottom row) first episode on the largest of the paper's mazes (3..8) the
    store holds both on (the ``paper`` preset where it can), for the cells' first
    :data:`SEEDS` seeds; None where there is no such pair or its configuration is not what
    this dtguided builds. Bigger mazes are left out: their first episodes run to caps of
    thousands of steps, each one drawn (gigabytes of frames on the 32x32).
    ``configs``: the stored configuration JSON of each (problem, variant, method, preset)."""
    problem = find_problem(PROBLEM)
    if problem is None:
        return None
    have = {
        (c.variant, c.method, c.preset): c
        for c in cells
        if c.problem == PROBLEM and (PROBLEM, c.variant) in PAPER_CELLS
    }
    pairs = sorted(
        {(v, p) for v, m, p in have if all((v, other, p) in have for other in PAIR)},
        key=lambda vp: (vp[1] == "paper", vp[0]),
    )
    if not pairs:
        return None
    variant, preset = pairs[-1]
    seeds = [int(seed) for seed in have[(variant, PAIR[0], preset)].seeds[:SEEDS]]
    rows, summary = [], []
    for name in PAIR:
        method = configure(name, problem, preset)
        if method.describe() != json.loads(configs[(PROBLEM, variant, name, preset)]):
            return None
        label, row, returns = method_label(name), [], []
        for seed, (frames, rewards) in zip(
            seeds, first_training_episodes(problem, method, variant, seeds), strict=True
        ):
            returns.append(float(np.sum(rewards)))
            row.append(
                caption(
                    frames[-1],
                    [f"{label}, seed {seed}", f"{len(rewards)} steps, return {returns[-1]:.2f}"],
                )
            )
        rows.append(row)
        summary.append(f"{label} {np.mean(returns):.2f}")
    path = write_png(tiled(rows), folder / f"cold-start-maze{variant}-{preset}.png")
    text = (
        f"The first training episode of seeds {seeds[0]}-{seeds[-1]} on their "
        f"{variant}x{variant} mazes ({preset} preset), before any update, each cell visited "
        f"shaded: PPO above, DT-guided PPO below; mean return of these episodes: "
        f"{', '.join(summary)}. Replayed with the training step on these seeds."
    )
    return text, path
