"""The study seam and registry: a study is a named definition of a grid's cells per scale.

As Gymnax's ``register``/``make``: a study is an instance of a :class:`Study` subclass,
registered with :func:`register_study` (the built-in ones in this package, one module each; a
plugin's with ``--plugin``), found by :func:`get_study`. ``dtguided reproduce --study NAME``,
``status --study NAME`` and ``dtguided list`` read the registry. A study says which problems
(with their variants) and methods it runs at each scale (arms too: a method with changes to
its fields, ``dt-ppo+current``), how many episodes a cell runs where that differs from the
scale's, what ``reproduce`` evaluates of the saved agents once the grid is run (its
``probes``), and the sections it adds to a report of a store holding its cells
(:meth:`Study.sections`); :meth:`Study.spec` turns the cells, with the command line's
overrides, into the grid's :class:`~dtguided.experiments.grid.GridSpec`. Its results live in
``results/NAME/`` (its cells and its page, ``README.md``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from dtguided.experiments.evaluation import Probe
from dtguided.experiments.grid import (
    SCALES,
    GridSpec,
    named,
    runnable,
    variants_of,
)
from dtguided.problems.problem import SEPARATOR, get_problem

if TYPE_CHECKING:
    import pandas as pd

    from dtguided.analysis.report import Section
    from dtguided.analysis.results import Cell

#: ``{(problem, variant): episodes}``: a cell's episodes where they are not the scale's.
CellEpisodes = dict[tuple[str, int | None], int]


class Study:
    """A study: ``name``, a one-line ``summary`` (``--study``'s help, ``dtguided list``), and
    the cells it runs at each scale (:meth:`cells`, :meth:`methods`)."""

    name: ClassVar[str]
    summary: ClassVar[str]
    #: Seeds at the full scale (the quick scale's 4 otherwise).
    full_seeds: ClassVar[int] = 100
    #: Keep each run's network every this many episodes (``reproduce --checkpoints``'s
    #: default; None: the final network only).
    checkpoints: ClassVar[int | None] = None
    #: What ``reproduce`` evaluates of the saved agents once the grid is run.
    probes: ClassVar[tuple[Probe, ...]] = ()

    def cells(
        self, scale: str, problems: Sequence[str] | None, variants: Mapping[str, tuple]
    ) -> tuple[dict[str, tuple], CellEpisodes]:
        """Its problems with their variants at ``scale`` (of ``problems`` where given), and
        the episodes of the cells whose number is not the scale's. ``variants`` are the
        command line's (applied after, by :meth:`spec`)."""
        raise NotImplementedError

    def methods(self, scale: str) -> tuple[str, ...] | None:
        """Its own methods (those that run on some of its cells are kept), or None: on each
        problem, the methods the problem names for the grid."""
        return None

    def arms(self, scale: str) -> Mapping[str, Mapping[str, Any]]:
        """Its arms, ``{"dt-ppo+current": {"update_guidance": "current"}}``: each runs where
        :meth:`methods` names it (``GridSpec.arms``)."""
        return {}

    def sections(
        self, cells: list[Cell], evaluations: pd.DataFrame, preset: str, folder: Path
    ) -> list[Section]:
        """The report's sections of its own for ``preset`` (figures written into
        ``folder``), from the store's cells and evaluations; none where they hold nothing
        of the study's."""
        return []

    def spec(
        self,
        scale: str,
        seeds: int | None = None,
        episodes: int | None = None,
        problems: Sequence[str] | None = None,
        variants: Mapping[str, tuple[int, ...]] | None = None,
        methods: Sequence[str] | None = None,
        presets: Sequence[str] = ("paper",),
    ) -> GridSpec:
        """The study's grid at ``quick`` (4 seeds x 100 episodes) or ``full`` scale (100 x
        500), each cell with its own episodes where the study says so, with any part
        overridden (``episodes`` overrides every cell's)."""
        if scale not in SCALES:
            raise ValueError(f"unknown scale {scale!r}; expected one of {', '.join(SCALES)}")
        chosen, cell_episodes = self.cells(scale, problems, variants or {})
        chosen = _with_variants(chosen, variants)
        running = {(n, v) for name, vs in chosen.items() for v in vs for n in named(name)}
        cell_episodes = {cell: e for cell, e in cell_episodes.items() if cell in running}
        own, arms = self.methods(scale), self.arms(scale)
        if not methods and own is not None:
            methods = runnable(own, chosen, presets, arms)
        quick = scale == "quick"
        return GridSpec(
            seeds=tuple(range(seeds or (4 if quick else self.full_seeds))),
            episodes=episodes or (100 if quick else 500),
            problems=chosen,
            methods=tuple(methods) if methods else None,
            presets=tuple(presets),
            cell_episodes={} if episodes else cell_episodes,
            arms=arms,
        )


def restricted(
    chosen: dict[str, tuple], problems: Sequence[str] | None, scale: str
) -> dict[str, tuple]:
    """A study's problems restricted to ``problems`` (all if None), each with the study's
    variants where it has them, else its own at ``scale``."""
    if not problems:
        return chosen
    return {name: chosen.get(name) or variants_of(get_problem(name), scale) for name in problems}


def _with_variants(
    chosen: dict[str, tuple], variants: Mapping[str, tuple[int, ...]] | None
) -> dict[str, tuple]:
    """``chosen`` with the given variants of each problem, on its corrupted forms too."""
    chosen = {get_problem(name).name: given for name, given in chosen.items()}
    for name, given in (variants or {}).items():
        matched = [n for n in chosen if n == name or n.partition(SEPARATOR)[0] == name]
        if not matched:
            raise ValueError(f"variants given for {name!r}, which is not among the problems")
        for problem in matched:
            chosen[problem] = tuple(given)
    return chosen


_STUDIES: dict[str, Study] = {}


def register_study(study: Study) -> Study:
    """Register a study instance under its ``name``."""
    for attribute in ("name", "summary"):
        if not isinstance(getattr(study, attribute, None), str):
            raise ValueError(f"a study needs the attribute {attribute!r} (a string)")
    if study.name in _STUDIES and type(_STUDIES[study.name]) is not type(study):
        raise ValueError(f"a study named {study.name!r} is already registered")
    _STUDIES[study.name] = study
    return study


def study_names() -> tuple[str, ...]:
    return tuple(_STUDIES)


def report_sections() -> list:
    """Every registered study's :meth:`Study.sections`, for ``analysis.report``'s ``extra``:
    a report shows each study's own sections wherever the store holds its cells."""
    return [study.sections for study in _STUDIES.values()]


def get_study(name: str) -> Study:
    if name not in _STUDIES:
        raise ValueError(
            f"unknown study {name!r}; expected one of {', '.join(_STUDIES)} (a study of your "
            "own: register it in a module loaded with --plugin)"
        )
    return _STUDIES[name]
