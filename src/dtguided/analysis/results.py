"""The store's episodes as arrays (one ``[runs, episodes]`` matrix of returns per cell), and
what the analysis needs to know of each problem and method, read from their registries.

A store may hold problems or methods of a user plugin that is not loaded in this process: they
get fallbacks here (their name as label, a colour from :data:`FALLBACK_COLOURS`, no return
range) so that the report never fails on them.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

import dtguided.problems  # noqa: F401 (registers the paper's problems)
from dtguided.algos.method import Method, get_method, method_names, reads_utility, split_arm
from dtguided.algos.presets import PRESETS
from dtguided.analysis import paper_values
from dtguided.problems.problem import SEPARATOR, find_problem, problem_names

if TYPE_CHECKING:
    from dtguided.experiments.store import Store

#: Colours of the methods that are not registered here, chosen by a checksum of the name
#: (none is a built-in method's colour: ``tests/test_report.py``).
FALLBACK_COLOURS = ("navy", "teal", "salmon", "darkkhaki", "chocolate")
#: Colours of arms (``dt-ppo+current``) in one figure (:func:`method_colours`), in this order,
#: those near a colour already in the figure skipped.
ARM_COLOURS = (
    "black",
    "gold",
    "deepskyblue",
    "magenta",
    "darkgreen",
    "sienna",
    "slategray",
    "lime",
    "indigo",
    "darkorange",
    "turquoise",
    "crimson",
    "olive",
    "hotpink",
    "steelblue",
    "tan",
)


def _method(name: str) -> type[Method] | None:
    try:
        return get_method(name)
    except ValueError:
        return None


def method_learns(name: str) -> bool:
    """Whether the method learns (a DT agent's runs do not); an unregistered one counts as
    learning."""
    method = _method(name)
    return method is None or method.learns


def method_label(name: str) -> str:
    """The method's legend label (an arm's: its base's, with the arm: ``DT-guided PPO
    [current]``); its name where it is not registered here."""
    method = _method(name)
    if method is None:
        return name
    arm = split_arm(name)[1]
    return method.label if arm is None else f"{method.label} [{arm}]"


def method_baseline(name: str) -> str | None:
    """The method the report pairs it with (:attr:`Method.baseline`; none for a method that
    does not learn); PPO where it is not registered here."""
    method = _method(name)
    if method is None:
        return paper_values.BASELINE
    return method.baseline if method.learns else None


def method_reads(name: str) -> str | None:
    """What the method reads of its utility (:attr:`Method.reads`); None where it reads no
    utility or is not registered here."""
    method = _method(name)
    return None if method is None or not reads_utility(method) else method.reads


def method_colour(name: str) -> str:
    """The method's registered colour (an arm's: its base's); else one of the fallback colours
    chosen by a checksum of its name, so a name keeps its colour across figures, reports and
    processes. A figure with arms takes :func:`method_colours`."""
    method = _method(name)
    if method is not None and method.colour is not None:
        return method.colour
    return FALLBACK_COLOURS[zlib.crc32(name.encode()) % len(FALLBACK_COLOURS)]


def method_colours(names: Iterable[str]) -> dict[str, str]:
    """The colours of one figure's methods: each method its own (:func:`method_colour`), each
    arm the next of :data:`ARM_COLOURS` (in legend order) not near a colour already taken, so
    that no two lines of the figure share one (cycling where a figure has more arms)."""
    from matplotlib.colors import to_rgb

    names = sorted(set(names), key=method_order)
    colours = {n: method_colour(n) for n in names if split_arm(n)[1] is None}
    taken = [np.array(to_rgb(c)) for c in colours.values()]
    free = [
        c
        for c in ARM_COLOURS
        if all(np.linalg.norm(np.array(to_rgb(c)) - t) >= 0.25 for t in taken)
    ]
    arms = [n for n in names if split_arm(n)[1] is not None]
    colours.update({arm: free[i % len(free)] for i, arm in enumerate(arms)})
    return colours


def method_hatch(name: str) -> str:
    method = _method(name)
    return "" if method is None else method.hatch


def method_order(name: str) -> tuple[int, int, str]:
    """Sort key: registration order (the paper's legend order), each method followed by its
    arms (by name), then unregistered methods by name."""
    names = method_names()
    base, arm = split_arm(name)
    return (0, names.index(base), arm or "") if base in names else (1, 0, name)


def problem_order(name: str) -> tuple[int, int, str]:
    """Sort key: registration order, each problem followed by its corrupted ones (by their
    corruption), then unregistered problems by name."""
    names = problem_names()
    base, corruption = split_corruption(name)
    return (0, names.index(base), corruption or "") if base in names else (1, 0, name)


def split_corruption(name: str) -> tuple[str, str | None]:
    """A problem's name as (the problem it corrupts, the corruption): ``("maze",
    "inverted@1")`` for ``maze+inverted@1``, ``(name, None)`` for a problem as designed."""
    base, separator, corruption = name.partition(SEPARATOR)
    return (base, corruption) if separator else (name, None)


def preset_order(preset: str) -> tuple[int, int, str]:
    """Sort key: the presets' own order (``paper`` first), then unknown ones by name."""
    return (0, PRESETS.index(preset), "") if preset in PRESETS else (1, 0, preset)


def variant_order(variant: int | None) -> int:
    return -1 if variant is None else variant


def problem_label(name: str) -> str:
    """The problem's label ("Cart pole"); its name where it is not registered here."""
    problem = find_problem(name)
    return name if problem is None else problem.label


def return_range(name: str) -> tuple[float, float] | None:
    """The worst and best returns of an episode; None where the problem is not registered."""
    problem = find_problem(name)
    return None if problem is None else tuple(problem.return_range)


def variant_label(name: str, variant: int | None) -> str:
    """A variant as figure titles write it: "size = 5" ("" for a problem without variants)."""
    return "" if variant is None else f"{variant_axis(name)} = {variant}"


def variant_axis(name: str) -> str:
    """What the problem's variants are ("size"), for axis labels and table headers."""
    problem = find_problem(name)
    return problem.variants.name if problem is not None and problem.variants else "variant"


def cell_name(name: str, variant: int | None) -> str:
    """A cell's short name ("cartpole", "maze5"), for unregistered problems too."""
    problem = find_problem(name)
    if problem is not None:
        return problem.cell_name(variant)
    return name if variant is None else f"{name}{variant}"


def as_variant(value) -> int | None:
    """A stored variant (NULL reads back as None, NaN or <NA>) as an int or None."""
    return None if pd.isna(value) else int(value)


@dataclass(frozen=True)
class Cell:
    problem: str
    variant: int | None
    method: str
    preset: str
    seeds: np.ndarray  # [runs]
    returns: np.ndarray  # [runs, episodes]
    guidance_weights: np.ndarray  # [runs, episodes]: w at each episode's last action
    lengths: np.ndarray | None = None  # [runs, episodes]: environment steps of each episode
    #: [runs]: environment steps a run's warm start used before its first episode
    pretrain_steps: np.ndarray | None = None

    @property
    def name(self) -> str:
        return cell_name(self.problem, self.variant)

    def interaction(self) -> np.ndarray:
        """``[runs, episodes]``: the environment steps a run had used when each episode
        ended, its warm start's first (cloning data, pretraining, expert episodes: what the
        episode axis leaves out); NaN where a run lacks the episode."""
        if self.lengths is None:
            raise ValueError(f"cell {self.name} {self.method} holds no episode lengths")
        before = 0 if self.pretrain_steps is None else self.pretrain_steps[:, None]
        ends = before + np.cumsum(np.nan_to_num(self.lengths), axis=1)
        return np.where(np.isnan(self.lengths), np.nan, ends)

    def run_means(self) -> np.ndarray:
        """Each run's mean return over all its training episodes (``[runs]``)."""
        return self.returns.mean(axis=1)

    def normalised(self) -> np.ndarray:
        """Returns mapped to [0, 1] by the problem's return range; a ValueError where the
        problem is not registered here (there is no range to normalise by)."""
        bounds = return_range(self.problem)
        if bounds is None:
            raise ValueError(
                f"problem {self.problem!r} is not registered (its plugin is not loaded): "
                "no return range to normalise by"
            )
        worst, best = bounds
        return (self.returns - worst) / (best - worst)


def _sort_key(cell: Cell) -> tuple:
    return (
        preset_order(cell.preset),
        problem_order(cell.problem),
        variant_order(cell.variant),
        method_order(cell.method),
    )


def _matrix(shape: tuple[int, int], rows, columns, values) -> np.ndarray:
    """``values`` laid out as a ``[runs, episodes]`` matrix by their row and column indices,
    NaN where a run lacks an episode."""
    matrix = np.full(shape, np.nan)
    matrix[rows, columns] = values
    return matrix


def _values(column: np.ndarray) -> np.ndarray:
    """A fetched column as floats, NaN where the store holds NULL (DuckDB gives a masked
    array there, whose plain values would read as 0)."""
    return np.ma.filled(np.ma.asarray(column, dtype=np.float64), np.nan)


def cell_from(key: tuple[str, int | None, str, str], episodes: dict[str, np.ndarray]) -> Cell:
    """A cell from its key (problem, variant, method, preset) and its episodes' arrays
    (:meth:`Store.cell_episodes`)."""
    seeds, rows = np.unique(episodes["seed"], return_inverse=True)
    numbers, columns = np.unique(episodes["episode"], return_inverse=True)
    returns, weights, lengths = (
        _matrix((len(seeds), len(numbers)), rows, columns, _values(episodes[name]))
        for name in ("return", "guidance_weight", "length")
    )
    pretrain = np.zeros(len(seeds))
    pretrain[rows] = np.nan_to_num(_values(episodes["pretrain_steps"]))
    problem, variant, method, preset = key
    return Cell(
        problem, as_variant(variant), method, preset, seeds, returns, weights, lengths, pretrain
    )


def load_cells(store: Store) -> list[Cell]:
    """The store's cells, ordered by preset, problem, variant and the methods' legend order
    (unregistered methods after the registered ones). Read one cell at a time: a whole
    study's joined episodes would not fit in memory."""
    cells = [cell_from(key, store.cell_episodes(*key)) for key in store.cell_keys()]
    cells.sort(key=_sort_key)
    return cells


def interaction_budget(cells: list[Cell]) -> float:
    """The environment steps every run of ``cells`` reaches: the shortest run's total (its
    warm start's steps counted), over the cells of methods that learn (how long a DT agent's
    runs are says nothing of what a learner gets), over every cell where none learns."""
    learning = [c for c in cells if method_learns(c.method)] or cells
    return min(float(np.min(np.nan_to_num(c.interaction()).max(axis=1))) for c in learning)


def select(cells: list[Cell], problem: str, preset: str) -> list[Cell]:
    return [c for c in cells if c.problem == problem and c.preset == preset]


def variants_of(cells: list[Cell]) -> list[int | None]:
    """The variants the cells cover, in order."""
    return sorted({c.variant for c in cells}, key=variant_order)


def paired(cell: Cell | None, other: Cell | None) -> bool:
    """Whether both cells are there and ran the same seeds (run i of each: seed i's maze),
    so that their runs can be compared pair by pair."""
    return cell is not None and other is not None and np.array_equal(cell.seeds, other.seeds)


def find(
    cells: list[Cell], problem: str, method: str, preset: str, variant: int | None = None
) -> Cell | None:
    for cell in cells:
        if (cell.problem, cell.method, cell.preset, cell.variant) == (
            problem,
            method,
            preset,
            variant,
        ):
            return cell
    return None
