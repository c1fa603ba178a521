"""The paper's grid: cart pole (DT, PPO, SE PPO, IL PPO, DT-guided PPO) and the mazes m = 3..8
(DT, PPO, TL PPO, SE PPO, DT-guided PPO), each problem's ``grid_methods``; its report section
judges the abstract's headline claims (``paper_values``) on every cell where DT-guided PPO and
PPO ran on the same seeds."""

from __future__ import annotations

import numpy as np

from dtguided.analysis import paper_values
from dtguided.analysis.report import (
    GAIN_FLOOR,
    PHASE,
    Section,
    Table,
    checked_range,
    problems_of,
    skipped,
)
from dtguided.analysis.results import Cell, find, method_label, problem_label, variant_axis
from dtguided.analysis.statistics import Estimate, bootstrap_mean, paired_relative_gain
from dtguided.experiments.grid import PAPER_PROBLEMS, default_problems
from dtguided.studies.study import Study, register_study


class PaperStudy(Study):
    name = "paper"
    summary = (
        "the paper's grid: cart pole and the mazes, every method of the paper "
        "(results/paper/README.md)"
    )

    def cells(self, scale, problems, variants):
        """The paper's problems, and any problem whose variants are given by name."""
        names = problems or tuple(dict.fromkeys((*PAPER_PROBLEMS, *variants)))
        return default_problems(names, scale), {}

    def sections(self, cells, evaluations, preset, folder):
        claims = _claims_section(cells, preset)
        return [] if claims is None else [claims]


def _pairs(cells: list[Cell], preset: str) -> list[tuple[Cell, Cell]]:
    """(treatment, baseline) cells of every problem and variant where both ran, same seeds."""
    pairs = []
    for cell in cells:
        if cell.method == paper_values.TREATMENT and cell.preset == preset:
            base = find(cells, cell.problem, paper_values.BASELINE, preset, cell.variant)
            if base is not None and np.array_equal(base.seeds, cell.seeds):
                pairs.append((cell, base))
    return pairs


def _phase(returns: np.ndarray, initial: bool) -> np.ndarray:
    """Each run's mean return over the initial phase, or after convergence."""
    window = min(PHASE, returns.shape[1])
    return (returns[:, :window] if initial else returns[:, -window:]).mean(axis=1)


def _gain(treated: np.ndarray, baseline: np.ndarray, bounds) -> tuple[Estimate | None, str]:
    """The relative gain and its text: "-" without a return range; "n/a" where the baseline's
    mean is too close to the worst return for a ratio to mean anything (its interval's low end
    less than ``GAIN_FLOOR`` of the return range above R_worst), where only the difference is
    reported."""
    if bounds is None:
        return None, "-"
    worst, best = bounds
    if bootstrap_mean(baseline).low - worst < GAIN_FLOOR * (best - worst):
        return None, "n/a"
    gain = paired_relative_gain(treated, baseline, worst)
    return gain, gain.text("+.0%")


def _pair_row(guided: Cell, base: Cell, bounds) -> tuple[list[str], list[Estimate | None]]:
    """A pair's differences and gains in both phases (None where a gain is not reported)."""
    row, gains = [guided.name], []
    for initial in (True, False):
        treated, baseline = _phase(guided.returns, initial), _phase(base.returns, initial)
        gain, text = _gain(treated, baseline, bounds)
        row += [bootstrap_mean(treated - baseline).text(), text]
        gains.append(gain)
    return row, gains


def _claims_header() -> list[str]:
    return ["cell"] + [
        f"{kind}, {phase} {PHASE}" for phase in ("first", "last") for kind in ("difference", "gain")
    ]


def _large(cell: Cell) -> bool:
    """Whether the "after convergence in large mazes" claim is about this cell (one of
    ``paper_values.CONVERGED_CLAIM``'s problem, of at least its variant)."""
    problem, smallest = paper_values.CONVERGED_CLAIM
    return cell.problem == problem and cell.variant is not None and cell.variant >= smallest


def _claims_section(cells: list[Cell], preset: str) -> Section | None:
    pairs = _pairs(cells, preset)
    if not pairs:
        return None
    treated, base = (method_label(m) for m in (paper_values.TREATMENT, paper_values.BASELINE))
    section = Section(f"The headline claims ({preset})")
    caption = (
        f"{treated} against {base}, paired by seed, on every cell where both ran: difference "
        f"of returns and gain (R_{treated} - R_{base}) / (R_{base} - R_worst) [95% CI]; "
        f"n/a: {base}'s mean is within {GAIN_FLOOR:.0%} of the return range of R_worst (its "
        "interval's low end), where a ratio is not reported and the difference alone is."
    )
    rows, initial, converged = [], [], []
    ranges = {p: checked_range(cells, p) for p in problems_of([g for g, _ in pairs])}
    for guided, baseline in pairs:
        row, (first, last) = _pair_row(guided, baseline, ranges[guided.problem][0])
        rows.append(row)
        if (guided.problem, guided.variant) not in paper_values.PAPER_CELLS:
            continue  # the claims are about the paper's cells
        if first is not None:
            initial.append((first, guided.name))
        if last is not None and _large(guided):
            converged.append((last, guided.name))
    section.tables.append(Table(_claims_header(), rows, caption))
    section.text += [skipped(p, "gains", why) for p, (b, why) in ranges.items() if b is None]
    if not any((g.problem, g.variant) in paper_values.PAPER_CELLS for g, _ in pairs):
        section.text.append(
            "The paper's claims are about its cells (cart pole, mazes 3..8); there is none "
            "here, so they are not tested: the table gives the gains on these cells."
        )
        return section
    if initial:
        section.text.append(_verdict("initial phase", initial, paper_values.INITIAL_GAIN))
    section.text.append(_converged_verdict(converged))
    beyond = [g.name for g, _ in pairs if (g.problem, g.variant) not in paper_values.PAPER_CELLS]
    if beyond:
        section.text.append(
            f"{', '.join(beyond)}: beyond the paper's cells, in the table but not in the verdicts."
        )
    return section


def _converged_verdict(converged: list[tuple[Estimate, str]]) -> str:
    problem, smallest = paper_values.CONVERGED_CLAIM
    where = f"{problem_label(problem)} {variant_axis(problem)} >= {smallest}"
    if converged:
        return _verdict(f"after convergence, {where}", converged, paper_values.CONVERGED_GAIN)
    return (
        f"No cell of {where} among the paper's cells here: its 'after convergence in large "
        "mazes' claim is not tested."
    )


def _verdict(phase: str, gains: list[tuple[Estimate, str]], claimed: float) -> str:
    best, name = max(gains, key=lambda g: g[0].mean)
    if best.high < claimed:
        finding = f"our interval lies below the paper's 'up to {claimed:.0%}': not reproduced"
    elif best.low > claimed:
        finding = f"our interval lies above the paper's 'up to {claimed:.0%}': reproduced"
    else:
        finding = (
            f"our interval contains the paper's 'up to {claimed:.0%}': consistent, not rejected"
        )
    return f"{phase}: the largest gain is {best.text('+.0%')} ({name}); {finding}."


register_study(PaperStudy())
