"""What a wrong utility costs each method: the robustness report (``--study robustness``).

For every problem whose utility is corrupted (``maze+inverted@1``: ``problems.corrupted``)
beside the same problem with its true utility, two tables per task and phase: each method's
mean return under the corruption minus its own with the true utility, and minus PPO's (which
reads no utility, so it is the same under any corruption), paired by seed, with 95% bootstrap
CIs. The first says how much of a method's performance a wrong heuristic takes away; the
second whether the method still does as well as ignoring the heuristic would.

And the wrong-utility issue's two goals for the adaptive schedule, where their cells are
stored: with the true utility it keeps at least 90% of the fixed schedule's early gain over
PPO; with the inverted one, its mean over the last 50 episodes is within PPO's 95% CI.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dtguided.analysis import paper_values
from dtguided.analysis.figures import heat_maps
from dtguided.analysis.results import (
    Cell,
    cell_name,
    find,
    method_label,
    method_order,
    method_reads,
    problem_label,
    split_corruption,
)
from dtguided.analysis.statistics import bootstrap_mean, paired_gain_share, window_means
from dtguided.problems.corrupted import CorruptedProblem
from dtguided.problems.problem import SEPARATOR, find_problem

#: The tables of each task: (phase, first episode, end, reference), the end negative from the
#: end of the run; the reference is the method itself with the true utility, or PPO.
TABLES = (
    ("all episodes", 0, None, "true"),
    ("first 50", 0, 50, "ppo"),
    ("last 50", -50, None, "true"),
    ("last 50", -50, None, "ppo"),
)


def _difference(cell: Cell | None, reference: Cell | None, start: int, end: int | None) -> str:
    """``cell``'s mean return minus ``reference``'s over the phase, paired by seed [95% CI];
    "-" where either is missing or their seeds differ."""
    if cell is None or reference is None or not np.array_equal(cell.seeds, reference.seeds):
        return "-"
    gap = bootstrap_mean(
        window_means(cell.returns, start, end) - window_means(reference.returns, start, end)
    )
    return gap.text("+.2f")


def _cell_or_repeated(
    cells: list[Cell], problem: str, method: str, preset: str, variant: int | None
) -> tuple[Cell | None, str]:
    """``method``'s cell on the corrupted ``problem`` and "" or, where the grid does not run
    it because it would repeat another (``CorruptedProblem.repeats``), that one and a mark
    that says whose utility it has ("" and None where neither is stored)."""
    cell = find(cells, problem, method, preset, variant)
    wrong, reads = find_problem(problem), method_reads(method)
    if cell is not None or not isinstance(wrong, CorruptedProblem) or reads is None:
        return cell, ""
    repeated = wrong.repeats(reads)
    source = None if repeated is None else find(cells, repeated[0], method, preset, variant)
    if source is None:
        return None, ""
    corruption = split_corruption(source.problem)[1]
    return source, f" (= {'the true utility' if corruption is None else f'`{corruption}`'})"


def _corrupted(cells: list[Cell], preset: str) -> dict[tuple[str, int | None], list[str]]:
    """Per (base problem, variant) with a corrupted cell under ``preset``, its corrupted
    problems, by their corruption."""
    tasks: dict[tuple[str, int | None], set[str]] = {}
    for cell in cells:
        base, corruption = split_corruption(cell.problem)
        if cell.preset == preset and corruption is not None:
            tasks.setdefault((base, cell.variant), set()).add(cell.problem)
    order = sorted(tasks, key=lambda t: (t[0], -1 if t[1] is None else t[1]))
    return {t: sorted(tasks[t], key=lambda n: split_corruption(n)[1]) for t in order}


def robustness_tables(cells: list[Cell], preset: str) -> list[tuple[str, list[str], list]]:
    """(caption, header, rows) of each of :data:`TABLES` per task: one row per corruption,
    one column per method that ran under it or would have repeated a stored cell there."""
    baseline = paper_values.BASELINE
    tables = []
    for (base, variant), wrong in _corrupted(cells, preset).items():
        methods = sorted(
            {
                c.method
                for c in cells
                if (c.preset, c.variant) == (preset, variant)
                and any(
                    _cell_or_repeated(cells, n, c.method, preset, variant)[0] is not None
                    for n in wrong
                )
            },
            key=method_order,
        )
        ppo = find(cells, base, baseline, preset, variant)
        for phase, start, end, against in TABLES:
            rows = []
            for name in wrong:
                row = [f"`{split_corruption(name)[1]}`"]
                for method in methods:
                    true = find(cells, base, method, preset, variant)
                    reference = true if against == "true" else ppo
                    cell, mark = _cell_or_repeated(cells, name, method, preset, variant)
                    row.append(_difference(cell, reference, start, end) + mark)
                rows.append(row)
            what = (
                "its own with the true utility"
                if against == "true"
                else f"{method_label(baseline)}'s (which reads no utility)"
            )
            caption = (
                f"{problem_label(base)} ({cell_name(base, variant)}), {phase}: each method's "
                f"mean return under the corruption minus {what}, paired by seed [95% CI]. "
                "(= X): the method reads only what the corruption leaves unchanged, or the "
                "corrupted utility gives X's values, so its cell would repeat its cell with X "
                "and is not run; that one is shown."
            )
            tables.append((caption, ["corruption", *map(method_label, methods)], rows))
    return tables


#: The heat maps of each task: (measure, first episode, end), each a difference from PPO's.
FIGURE_MEASURES = (
    ("all episodes: mean return minus PPO's", 0, None),
    ("last 50 episodes: mean return minus PPO's", -50, None),
)


def _mean_difference(cell: Cell | None, ppo: Cell, start: int, end: int | None) -> float:
    """The mean over seeds of ``cell``'s mean return over the phase minus PPO's, paired by
    seed; NaN where the cell is missing or its seeds differ."""
    if cell is None or not np.array_equal(cell.seeds, ppo.seeds):
        return np.nan
    gap = window_means(cell.returns, start, end) - window_means(ppo.returns, start, end)
    return float(gap.mean())


def robustness_grids(cells: list[Cell], preset: str) -> list[tuple]:
    """Per task with corrupted cells and a PPO cell: (base problem, variant, grids, rows,
    methods): for each of :data:`FIGURE_MEASURES` a ``[rows, methods]`` grid of the method's
    difference from PPO, the first row with the true utility and one row per corruption (a
    cell that would repeat another shown as that one, as in the tables). PPO, which reads no
    utility, is not a column."""
    baseline = paper_values.BASELINE
    out = []
    for (base, variant), wrong in _corrupted(cells, preset).items():
        ppo = find(cells, base, baseline, preset, variant)
        if ppo is None:
            continue
        methods = sorted(
            {
                c.method
                for c in cells
                if (c.preset, c.variant, split_corruption(c.problem)[0]) == (preset, variant, base)
                and c.method != baseline
            },
            key=method_order,
        )
        table = [
            [_cell_or_repeated(cells, name, m, preset, variant)[0] for m in methods]
            for name in (base, *wrong)
        ]
        grids = {
            measure: np.array([[_mean_difference(c, ppo, start, end) for c in r] for r in table])
            for measure, start, end in FIGURE_MEASURES
        }
        rows = ["true utility", *(split_corruption(name)[1] for name in wrong)]
        out.append((base, variant, grids, rows, methods))
    return out


def robustness_figures(cells: list[Cell], preset: str, folder: Path) -> list[Path]:
    """One figure per task of :func:`robustness_grids`, its measures side by side."""
    paths = []
    for base, variant, grids, rows, methods in robustness_grids(cells, preset):
        name = cell_name(base, variant)
        paths.append(
            heat_maps(
                grids,
                rows,
                [method_label(m) for m in methods],
                title=f"{problem_label(base)} ({name}, {preset}): what a wrong utility costs",
                xlabel="method",
                folder=folder,
                name=f"robustness-{name}-{preset}",
                centred=True,
            )
        )
    return paths


#: The methods of the goals: the adaptive schedule, the fixed one; the corruption of the second.
ADAPTIVE_METHOD, FIXED_METHOD, INVERTED = "dt-ppo-adaptive", "dt-ppo", "inverted@1"
#: The first goal: the share of the fixed schedule's early gain the adaptive one keeps.
KEPT_GAIN = 0.9


def _paired(*cells: Cell | None) -> bool:
    return all(c is not None for c in cells) and all(
        np.array_equal(c.seeds, cells[0].seeds) for c in cells
    )


def _kept_gain(adaptive: Cell, fixed: Cell, ppo: Cell) -> str:
    """The share of the fixed schedule's first-50 gain over PPO that the adaptive one keeps,
    where the fixed schedule's gain is clearly above 0 (else the share means nothing)."""
    first = [window_means(c.returns, 0, 50) for c in (adaptive, fixed, ppo)]
    if bootstrap_mean(first[1] - first[2]).low <= 0:
        return "n/a (no early gain to keep)"
    kept = paired_gain_share(*first)
    verdict = "met" if kept.mean >= KEPT_GAIN else "not met"
    return f"{kept.text('.0%')}: {verdict}"


def _final(cell: Cell | None, ppo: Cell, bound) -> str:
    """A cell's last-50 mean against PPO's 95% CI, and their paired difference [95% CI]."""
    if not _paired(cell, ppo):
        return "-"
    last = window_means(cell.returns, -50, None)
    gap = bootstrap_mean(last - window_means(ppo.returns, -50, None))
    within = "within" if bound.low <= last.mean() <= bound.high else "outside"
    return f"{last.mean():.2f} ({within}; {gap.text('+.2f')})"


def goals_table(cells: list[Cell], preset: str) -> tuple[str, list[str], list] | None:
    """(caption, header, rows) of the goals, one row per task with an adaptive cell."""
    baseline = paper_values.BASELINE
    rows = []
    tasks = {(split_corruption(c.problem)[0], c.variant) for c in cells if c.preset == preset}
    for base, variant in sorted(tasks, key=lambda t: (t[0], -1 if t[1] is None else t[1])):

        def at(problem: str, method: str, variant=variant) -> Cell | None:
            return find(cells, problem, method, preset, variant)

        wrong = f"{base}{SEPARATOR}{INVERTED}"
        adaptive, wrong_adaptive = at(base, ADAPTIVE_METHOD), at(wrong, ADAPTIVE_METHOD)
        ppo, fixed = at(base, baseline), at(base, FIXED_METHOD)
        if ppo is None or (adaptive is None and wrong_adaptive is None):
            continue
        bound = bootstrap_mean(window_means(ppo.returns, -50, None))
        rows.append(
            [
                cell_name(base, variant),
                _kept_gain(adaptive, fixed, ppo) if _paired(adaptive, fixed, ppo) else "-",
                bound.text(),
                _final(wrong_adaptive, ppo, bound),
                _final(at(wrong, FIXED_METHOD), ppo, bound),
            ]
        )
    if not rows:
        return None
    header = [
        "task",
        "early gain kept (first 50)",
        f"{method_label(baseline)} last 50",
        f"adaptive, `{INVERTED}`, last 50",
        f"fixed, `{INVERTED}`, last 50",
    ]
    caption = (
        "The adaptive schedule's goals: the share of the fixed schedule's gain over "
        f"{method_label(baseline)} in the first 50 episodes that it keeps with the true utility "
        f"(goal: at least {KEPT_GAIN:.0%}; paired by seed, 95% CI); and with the inverted "
        "utility its mean return over the last 50 episodes, within or outside "
        f"{method_label(baseline)}'s 95% CI (the goal: within), with the paired difference "
        f"from {method_label(baseline)}'s [95% CI]; the fixed schedule's beside it."
    )
    return caption, header, rows
