"""What a wrong utility costs each method: the robustness report (``--study robustness``).

For every problem whose utility is corrupted (``maze+inverted@1``: ``problems.corrupted``)
beside the same problem with its true utility, two tables per task and phase: each method's
mean return under the corruption minus its own with the true utility, and minus PPO's (which
reads no utility, so it is the same under any corruption), paired by seed, with 95% bootstrap
CIs. The first says how much of a method's performance a wrong heuristic takes away; the
second whether the method still does as well as ignoring the heuristic would.
"""

from __future__ import annotations

import numpy as np

from dtguided.analysis import paper_values
from dtguided.analysis.results import (
    Cell,
    cell_name,
    find,
    method_label,
    method_order,
    problem_label,
    split_corruption,
)
from dtguided.analysis.statistics import bootstrap_mean

#: The tables of each task: (phase, first episode, end, reference), the end negative from the
#: end of the run; the reference is the method itself with the true utility, or PPO.
TABLES = (
    ("all episodes", 0, None, "true"),
    ("first 50", 0, 50, "ppo"),
    ("last 50", -50, None, "true"),
    ("last 50", -50, None, "ppo"),
)


def _window(returns: np.ndarray, start: int, end: int | None) -> np.ndarray:
    return returns[:, start:end].mean(axis=1)


def _difference(cell: Cell | None, reference: Cell | None, start: int, end: int | None) -> str:
    """``cell``'s mean return minus ``reference``'s over the phase, paired by seed [95% CI];
    "-" where either is missing or their seeds differ."""
    if cell is None or reference is None or not np.array_equal(cell.seeds, reference.seeds):
        return "-"
    gap = bootstrap_mean(_window(cell.returns, start, end) - _window(reference.returns, start, end))
    return f"{gap.mean:+.2f} [{gap.low:+.2f}, {gap.high:+.2f}]"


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
    one column per method that ran under it."""
    baseline = paper_values.BASELINE
    tables = []
    for (base, variant), wrong in _corrupted(cells, preset).items():
        methods = sorted(
            {c.method for c in cells if c.problem in wrong and c.preset == preset},
            key=method_order,
        )
        ppo = find(cells, base, baseline, preset, variant)
        for phase, start, end, against in TABLES:
            rows = []
            for name in wrong:
                row = [split_corruption(name)[1]]
                for method in methods:
                    true = find(cells, base, method, preset, variant)
                    reference = true if against == "true" else ppo
                    row.append(
                        _difference(
                            find(cells, name, method, preset, variant), reference, start, end
                        )
                    )
                rows.append(row)
            what = (
                "its own with the true utility"
                if against == "true"
                else f"{method_label(baseline)}'s (which reads no utility)"
            )
            caption = (
                f"{problem_label(base)} ({cell_name(base, variant)}), {phase}: each method's "
                f"mean return under the corruption minus {what}, paired by seed [95% CI]."
            )
            tables.append((caption, ["corruption", *map(method_label, methods)], rows))
    return tables
