"""The temperature and decay ablation the paper lacks (``dtguided reproduce --study ablation``;
``results/ablation/README.md``).

The paper runs one temperature (T = 0.5) and one decay (w reaches 0 at 10,000 steps). Here
DT-guided PPO, as each preset configures it with every other setting unchanged, runs at every
:data:`TEMPERATURES` x :data:`DECAYS` with the softmax prior, and at every decay with the linear
prior (which has no temperature): one arm each (:func:`arms`), beside PPO on the same seeds,
on cart pole and the 5x5 maze, 20 seeds x 500 episodes. Its report section gives PPO's first
and last 50 episodes and, per setting, the early gain over PPO (first 50, paired by seed), the
final return (last 50) and the withdrawal dip, each with its 95% CI, drawn as heat maps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dtguided.analysis.figures import heat_maps
from dtguided.analysis.report import Section, Table
from dtguided.analysis.results import Cell, find, paired
from dtguided.analysis.statistics import Estimate, bootstrap_dip, bootstrap_mean, window_means
from dtguided.guidance.priors import Prior
from dtguided.guidance.schedules import linear
from dtguided.problems.problem import get_problem
from dtguided.studies.study import Study, register_study, restricted

TEMPERATURES = (0.1, 0.25, 0.5, 1.0, 2.0)
DECAYS = (2_500, 5_000, 10_000, 20_000, 40_000)
#: The section's measures of a setting, beside PPO on the same seeds (:func:`measures`).
MEASURES = ("early gain (first 50)", "final return (last 50)", "withdrawal dip")


@dataclass(frozen=True)
class Setting:
    """One point of the ablation: the prior's kind, its temperature and the decay's length."""

    prior: str
    temperature: float
    decay: int

    @property
    def arm(self) -> str:
        if self.prior == "linear":
            return f"dt-ppo+linear-decay{self.decay}"
        return f"dt-ppo+T{self.temperature:g}-decay{self.decay}"

    @property
    def changes(self) -> dict:
        """The arm's changes to DT-guided PPO's fields."""
        return {"prior": Prior(self.prior, self.temperature), "schedule": linear(self.decay)}


def settings() -> list[Setting]:
    """Every softmax temperature at every decay, then the linear prior at every decay."""
    grid = [Setting("softmax", t, d) for t in TEMPERATURES for d in DECAYS]
    return grid + [Setting("linear", 1.0, d) for d in DECAYS]


def arms() -> dict[str, dict]:
    return {s.arm: s.changes for s in settings()}


class AblationStudy(Study):
    name = "ablation"
    summary = (
        "DT-guided PPO at every prior temperature and decay length, beside PPO, on cart pole "
        "and the 5x5 maze (results/ablation/README.md)"
    )
    full_seeds = 20

    def cells(self, scale, problems, variants):
        chosen = {"cartpole": (None,), "maze": (3,) if scale == "quick" else (5,)}
        return restricted(chosen, problems, scale), {}

    def methods(self, scale):
        return ("ppo", *arms())

    def arms(self, scale):
        return arms()

    def sections(self, cells, evaluations, preset, folder):
        mine = {s.arm for s in settings()}
        found = sorted(
            {(c.problem, c.variant) for c in cells if c.preset == preset and c.method in mine},
            key=str,
        )
        return [_section(cells, problem, variant, preset, folder) for problem, variant in found]


def first_and_last(returns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each run's mean return over its first 50 and over its last 50 episodes."""
    return window_means(returns, 0, 50), window_means(returns, -50, None)


def measures(cell: Cell, baseline: Cell) -> tuple[Estimate, Estimate, Estimate]:
    """A setting's early gain over PPO (paired by seed), final return and withdrawal dip."""
    first, last = first_and_last(cell.returns)
    early = first - first_and_last(baseline.returns)[0]
    return (
        bootstrap_mean(early),
        bootstrap_mean(last),
        bootstrap_dip(cell.returns, cell.guidance_weights),
    )


def _section(cells, problem: str, variant, preset: str, folder: Path) -> Section:
    """The table of every setting measured, and the heat maps' figure."""
    shown = get_problem(problem).cell_name(variant)
    title = f"Ablation: temperature and decay, {shown} ({preset})"
    baseline = find(cells, problem, "ppo", preset, variant)
    found = {
        s: cell
        for s in settings()
        if paired(cell := find(cells, problem, s.arm, preset, variant), baseline)
    }
    if not found:
        return Section(title, text=["No PPO cell on the same seeds: nothing to compare with."])
    table = {s: measures(cell, baseline) for s, cell in found.items()}
    first, last = map(bootstrap_mean, first_and_last(baseline.returns))
    rows = []
    for s, values in table.items():
        temperature = "-" if s.prior == "linear" else f"{s.temperature:g}"
        rows.append([s.prior, temperature, f"{s.decay:,}", *(e.text() for e in values)])
    grids = {}
    for index, measure in enumerate(MEASURES):
        grid = np.full((len(TEMPERATURES) + 1, len(DECAYS)), np.nan)
        for s, values in table.items():
            row = len(TEMPERATURES) if s.prior == "linear" else TEMPERATURES.index(s.temperature)
            grid[row, DECAYS.index(s.decay)] = values[index].mean
        grids[measure] = grid
    name = f"ablation-{problem}{variant or ''}-{preset}"
    figure = heat_maps(
        grids,
        [f"T = {t:g}" for t in TEMPERATURES] + ["linear"],
        [f"{d:,}" for d in DECAYS],
        title=f"{shown}: DT-guided PPO's temperature and decay",
        xlabel="decay: steps until w = 0",
        folder=folder,
        name=name,
    )
    caption = (
        f"PPO on the same seeds: first 50 {first.text()}, last 50 {last.text()}. Per setting "
        "of DT-guided PPO, 95% CIs over seeds:"
    )
    header = ["prior", "T", "decay (steps)", *MEASURES]
    return Section(title, tables=[Table(header, rows, caption)], figures=[figure])


register_study(AblationStudy())
