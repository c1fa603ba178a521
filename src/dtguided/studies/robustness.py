"""What a wrong utility costs: DT-guided PPO with the fixed and the adaptive schedule, the
other ways to inject the utility and the references, with the true utility and each
corruption (``docs/robustness.md``, ``results/robustness/README.md``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from dtguided.analysis import paper_values
from dtguided.analysis.report import Section, Table
from dtguided.analysis.results import Cell, method_label
from dtguided.analysis.robustness import goals_table, robustness_figures, robustness_tables
from dtguided.experiments.grid import variants_of
from dtguided.problems.corrupted import CorruptedProblem
from dtguided.problems.problem import SEPARATOR, get_problem
from dtguided.studies.beyond import beyond_cells
from dtguided.studies.injection import ALTERNATIVES
from dtguided.studies.study import Study, register_study

METHODS = ("dt", "ppo", "dt-ppo", "dt-ppo-adaptive", *ALTERNATIVES)
#: Its corruptions, each at two levels: ``inverted`` at 1 (the sign wrong) and 0.75 (the sign
#: wrong at half the strength; 0.5 would be a flat utility, which PBRS and HuRL cannot read as
#: a value); ``wrong-goal`` where the problem has a goal to move.
CORRUPTIONS = (
    "inverted@0.75",
    "inverted@1",
    "shuffled@0.5",
    "shuffled@1",
    "noisy@0.5",
    "noisy@1",
    "wrong-goal@0.5",
    "wrong-goal@1",
)
#: The quick study: the fixed and adaptive schedules and the references...
QUICK_METHODS = ("dt", "ppo", "dt-ppo", "dt-ppo-adaptive")
#: ... with the inverted utilities.
QUICK_CORRUPTIONS = ("inverted@1",)
#: Its problems, with their variants at each scale: cart pole and one maze (the 5x5 at full
#: scale; every corruption of every maze size would be six times the study's cost).
PROBLEMS = {
    "cartpole": {"quick": (None,), "full": (None,)},
    "maze": {"quick": (3,), "full": (5,)},
}


def corrupted_cells(
    names: Sequence[str],
    scale: str,
    corruptions: Sequence[str],
    beyond: Mapping[str, tuple],
) -> dict[str, tuple]:
    """Each named problem with the study's variants (else the ``beyond`` study's, else the
    scale's) and, for a problem named without a corruption, the same problem under each of
    ``corruptions`` that it can take (``wrong-goal`` only where it has a goal to move)."""
    chosen: dict[str, tuple] = {}
    for name in names:
        problem = get_problem(name)
        base = problem.base.name if isinstance(problem, CorruptedProblem) else problem.name
        own = PROBLEMS.get(base, {}).get(scale) or beyond.get(base)
        chosen[problem.name] = tuple(own or variants_of(problem, scale))
        if base != problem.name:
            continue
        for corruption in corruptions:
            try:
                wrong = get_problem(f"{base}{SEPARATOR}{corruption}")
            except ValueError:
                continue
            chosen[wrong.name] = chosen[base]
    return chosen


class RobustnessStudy(Study):
    name = "robustness"
    summary = (
        "DT-guided PPO with the fixed and the adaptive schedule, PPO and the other injection "
        "methods on cart pole and the 5x5 maze, with the true utility and each corruption at "
        "two levels (results/robustness/README.md)"
    )

    def cells(self, scale, problems, variants):
        corruptions = QUICK_CORRUPTIONS if scale == "quick" else CORRUPTIONS
        beyond, episodes = beyond_cells(scale == "quick")  # a beyond problem: its cells
        return corrupted_cells(problems or tuple(PROBLEMS), scale, corruptions, beyond), episodes

    def methods(self, scale):
        return QUICK_METHODS if scale == "quick" else METHODS

    def sections(self, cells, evaluations, preset, folder):
        section = _robustness_section(cells, preset, folder)
        return [] if section is None else [section]


def _robustness_section(cells: list[Cell], preset: str, folder: Path) -> Section | None:
    tables = robustness_tables(cells, preset)
    if not tables:
        return None
    goals = goals_table(cells, preset)
    tables = tables if goals is None else [goals, *tables]
    section = Section(f"What a wrong utility costs ({preset})")
    section.text.append(
        "Each problem whose utility is corrupted (NAME+KIND@LEVEL, docs/robustness.md) against "
        "the same problem with its true utility: per method, the mean return under the "
        "corruption minus the method's own with the true utility (what the wrong heuristic "
        f"takes away), and minus {method_label(paper_values.BASELINE)}'s (whether the method "
        "still does as well as ignoring the heuristic)."
    )
    section.tables += [Table(header, rows, caption) for caption, header, rows in tables]
    section.text.append(
        "Figures: per task, each method's mean return minus "
        f"{method_label(paper_values.BASELINE)}'s (paired by seed, mean over seeds) with the "
        "true utility and under each corruption, over all episodes and the last 50."
    )
    section.figures += robustness_figures(cells, preset, folder)
    return section


register_study(RobustnessStudy())
