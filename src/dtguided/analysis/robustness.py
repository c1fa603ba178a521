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
from dtguided.analysis.statistics import bootstrap_mean, paired_gain_share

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


#: The adaptive schedule's method, the fixed one's and the corruption its second goal is on.
ADAPTIVE, FIXED, INVERTED = "dt-ppo-adaptive", "dt-ppo", "inverted@1"
#: The first goal: the share of the fixed schedule's early gain the adaptive one keeps.
KEPT_GAIN = 0.9


def goals_table(cells: list[Cell], preset: str) -> tuple[str, list[str], list] | None:
    """(caption, header, rows) of the goals, one row per task with the cells they need."""
    baseline = paper_values.BASELINE
    rows = []
    for base, variant in sorted({(split_corruption(c.problem)[0], c.variant) for c in cells}):
        ppo, fixed, adaptive = (
            find(cells, base, m, preset, variant) for m in (baseline, FIXED, ADAPTIVE)
        )
        wrong = f"{base}+{INVERTED}"
        row = [cell_name(base, variant)]
        if ppo is not None and fixed is not None and adaptive is not None:
            first = [_window(c.returns, 0, 50) for c in (adaptive, fixed, ppo)]
            kept = paired_gain_share(*first)
            verdict = "met" if kept.mean >= KEPT_GAIN else "not met"
            row.append(f"{kept.mean:.0%} [{kept.low:.0%}, {kept.high:.0%}]: {verdict}")
        else:
            row.append("-")
        bound = bootstrap_mean(_window(ppo.returns, -50, None)) if ppo is not None else None
        row.append(
            "-" if bound is None else f"{bound.mean:.2f} [{bound.low:.2f}, {bound.high:.2f}]"
        )
        for method in (ADAPTIVE, FIXED):
            cell = find(cells, wrong, method, preset, variant)
            if cell is None or bound is None:
                row.append("-")
                continue
            mean = float(_window(cell.returns, -50, None).mean())
            within = "within" if bound.low <= mean <= bound.high else "outside"
            row.append(f"{mean:.2f}: {within}")
        if row[1:] != ["-"] * 4:
            rows.append(row)
    if not rows:
        return None
    header = [
        "task",
        "early gain kept (first 50)",
        f"{method_label(baseline)} last 50",
        f"adaptive, {INVERTED}, last 50",
        f"fixed, {INVERTED}, last 50",
    ]
    caption = (
        "The adaptive schedule's goals: the share of the fixed schedule's gain over "
        f"{method_label(baseline)} in the first 50 episodes that it keeps with the true utility "
        f"(goal: at least {KEPT_GAIN:.0%}; paired by seed, 95% CI), and with the inverted "
        f"utility its mean return over the last 50 episodes against "
        f"{method_label(baseline)}'s 95% CI (goal: within), the fixed schedule's beside it."
    )
    return caption, header, rows
