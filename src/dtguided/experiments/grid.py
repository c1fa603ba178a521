"""The experiment grid: which cells to run, in which order, into the results store, resumable.

The driver plans the jobs (:mod:`dtguided.experiments.jobs`), skips the cells already stored,
hands the rest to an executor, and writes each cell in its own transaction as its job
completes; rerunning the same grid skips the cells already stored.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

from dtguided.algos.method import (
    ARM_SEPARATOR,
    get_method,
    method_names,
    reads_utility,
    split_arm,
)
from dtguided.algos.presets import check_preset
from dtguided.experiments.artifacts import agents_file, write_agents
from dtguided.experiments.executors import Executor, InProcessExecutor
from dtguided.experiments.jobs import (
    Job,
    cell_key,
    chunks,
    configured,
    expected_cost,
    merge_cells,
    prior_notices,
    setting,
)
from dtguided.experiments.provenance import Provenance, current
from dtguided.experiments.store import CellData, CellKey, Store, StoreError
from dtguided.plugins import loaded_plugins
from dtguided.problems.corrupted import CorruptedProblem
from dtguided.problems.problem import SEPARATOR, Problem, get_problem

#: The paper's problems, each with its variants at the full scale (the maze sizes 3..8).
PAPER_PROBLEMS = ("cartpole", "maze")
#: A grid's scales: ``quick`` (4 seeds x 100 episodes, the problems' quick variants) and
#: ``full`` (100 x 500, their full variants).
SCALES = ("quick", "full")


def variants_of(problem: Problem, scale: str) -> tuple[int | None, ...]:
    """A problem's own variants at ``scale`` (``(None,)`` for a problem without variants)."""
    if problem.variants is None:
        return (None,)
    return problem.variants.quick if scale == "quick" else problem.variants.grid


def named(problem: str) -> tuple[str, str]:
    """A problem's name and its base's (the same for a problem as designed)."""
    return problem, problem.partition(SEPARATOR)[0]


def default_problems(names: Sequence[str], scale: str = "full") -> dict[str, tuple]:
    """``{problem: variants}`` with each problem's own variants for ``scale``."""
    return {name: variants_of(get_problem(name), scale) for name in names}


@dataclass(frozen=True)
class GridSpec:
    """Which cells to run: seeds, episodes, problems with their variants, methods, presets.

    ``methods`` None: on each problem, the methods it names for the grid (the paper's), or
    every registered method it supports; otherwise those of ``methods`` that it supports.
    """

    seeds: tuple[int, ...] = tuple(range(100))
    episodes: int = 500
    problems: Mapping[str, tuple[int | None, ...]] = field(
        default_factory=lambda: default_problems(PAPER_PROBLEMS)
    )
    methods: tuple[str, ...] | None = None
    presets: tuple[str, ...] = ("paper",)
    #: ``{(problem, variant): episodes}`` for the cells that run another number than
    #: ``episodes`` (a study over problems whose episodes differ in length); a corrupted
    #: problem (``catch+inverted@1``) runs its base problem's unless it is named itself.
    cell_episodes: Mapping[tuple[str, int | None], int] = field(default_factory=dict)
    #: ``{"dt-ppo+current": {"update_guidance": "current"}}``: arms (``algos.method.split_arm``),
    #: each its base method with these changes to its fields; an arm runs where it is named
    #: in ``methods`` (or, with ``methods`` None, wherever its base runs).
    arms: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.seeds:
            raise ValueError("the grid needs at least one seed")
        for episodes in (self.episodes, *self.cell_episodes.values()):
            if episodes < 1:
                raise ValueError(f"episodes must be >= 1, got {episodes}")
        for preset in self.presets:
            check_preset(preset)
        for arm, changes in self.arms.items():
            base, name = split_arm(arm)
            if name is None:
                raise ValueError(f"an arm's name is METHOD{ARM_SEPARATOR}NAME; got {arm!r}")
            known = {f.name for f in fields(get_method(base))}
            unknown = sorted(c for c in changes if c.partition(".")[0] not in known)
            if unknown:
                raise ValueError(f"arm {arm!r} changes {unknown}, not fields of {base}")
        for method in self.methods or ():
            if split_arm(method)[1] is not None and method not in self.arms:
                known = f"this study's: {', '.join(self.arms)}" if self.arms else "it has none"
                raise ValueError(f"unknown arm {method!r} ({known})")
            get_method(method)
        problems = {}
        for name, variants in self.problems.items():
            if not variants:
                raise ValueError(f"problem {name!r} needs at least one variant")
            problem = get_problem(name)  # by its own name: cartpole+inverted@1.0 is ...@1
            problem.check_available()
            problems[problem.name] = tuple(problem.check_variant(v) for v in variants)
        object.__setattr__(self, "problems", problems)
        for arm in self.arms:
            _check_arm(arm, self.options(arm), problems, self.presets)
        for method in self.methods or ():
            _check_runs_somewhere(method, problems, self.presets, self.arms)

    def episodes_of(self, problem: str, variant: int | None) -> int:
        for name in named(problem):
            if (name, variant) in self.cell_episodes:
                return self.cell_episodes[name, variant]
        return self.episodes

    def methods_on(
        self, problem: Problem, variant: int | None, preset: str = "paper"
    ) -> tuple[str, ...]:
        """The methods (and arms) of this grid that run on ``problem`` at ``variant`` under
        ``preset``."""
        wanted = self.methods or problem.grid_methods or method_names()
        if self.methods is None:  # an arm wherever its base runs
            wanted = (*wanted, *(arm for arm in self.arms if split_arm(arm)[0] in wanted))
        chosen = []
        for name in self.candidates():
            if name not in wanted:
                continue
            if _refusal(name, problem, variant, preset, self.options(name)) is None:
                chosen.append(name)
        return tuple(chosen)

    def candidates(self) -> tuple[str, ...]:
        """Every registered method, then the arms: the order of the jobs."""
        return (*method_names(), *self.arms)

    def options(self, method: str) -> tuple[tuple[str, Any], ...]:
        return arm_options(self.arms, method)


def arm_options(arms: Mapping[str, Mapping[str, Any]], method: str) -> tuple[tuple[str, Any], ...]:
    """An arm's changes to its base method's fields, as a job's options (none for a method)."""
    return tuple(arms.get(method, {}).items())


def _check_arm(arm: str, options, problems: Mapping[str, tuple], presets: Sequence[str]) -> None:
    """Build ``arm`` once, on the first cell its base method takes, so that a change its base
    refuses (an unknown value, a field of a field that is not there) is an error, not an arm
    that silently runs nowhere."""
    base = get_method(split_arm(arm)[0])
    for name, variants in problems.items():
        problem = get_problem(name)
        for variant in variants:
            try:
                base.check(problem, variant)
            except ValueError:
                continue
            try:
                configured(problem, arm, presets[0], options)
            except (TypeError, ValueError, AttributeError) as error:
                raise ValueError(f"arm {arm!r} cannot be built: {error}") from None
            return


def _check_runs_somewhere(
    method: str, problems: Mapping[str, tuple], presets: Sequence[str], arms: Mapping
) -> None:
    """Refuse a method asked for by name that none of the grid's cells can run, with the
    method's own reason (rather than a grid of 0 cells)."""
    reasons = list(_refusals(method, problems, presets, arm_options(arms, method)))
    if None not in reasons:
        raise ValueError(f"{method} runs on no cell of this grid: {reasons[0]}")


def _refusals(
    method: str, problems: Mapping[str, tuple], presets: Sequence[str], options=()
) -> Iterator[str | None]:
    """:func:`_refusal` of ``method`` on every cell of the problems, under every preset."""
    for name, variants in problems.items():
        for variant in variants:
            for preset in presets:
                yield _refusal(method, get_problem(name), variant, preset, options)


def runnable(
    methods: Sequence[str],
    problems: Mapping[str, tuple],
    presets: Sequence[str],
    arms: Mapping[str, Mapping[str, Any]],
) -> tuple[str, ...]:
    """A study's own methods (and arms) that run on some cell of its problems (a method asked
    for by name and running nowhere is refused instead: :func:`_check_runs_somewhere`)."""
    return tuple(
        m for m in methods if None in _refusals(m, problems, presets, arm_options(arms, m))
    )


def _refusal(
    method: str, problem: Problem, variant: int | None, preset: str = "paper", options=()
) -> str | None:
    """Why ``method`` does not run on the cell (None: it does): its ``check`` refuses it; or
    the problem's utility is corrupted and the method reads none (its cell would repeat the
    true problem's) or not what the corruption changes (its cell would repeat another:
    ``CorruptedProblem.repeats``), or cannot take the corrupted one (PBRS a utility without
    a range)."""
    corrupted = isinstance(problem, CorruptedProblem)
    if corrupted and not reads_utility(get_method(method)):
        return f"{method} reads no utility, so {problem.name}'s corruption changes nothing"
    try:
        get_method(method).check(problem, variant)
        if corrupted or options:
            configured(problem, method, preset, options)
    except ValueError as error:
        return str(error)
    repeated = problem.repeats(get_method(method).reads) if corrupted else None
    if repeated is not None:
        source, why = repeated
        return f"{method}'s cell on {problem.name} would repeat its cell on {source}: {why}"
    return None


def jobs(spec: GridSpec) -> Iterator[Job]:
    """Per preset, problem and group of variants that share an env, one job per method (and
    number of episodes), with the variants of the group it supports."""
    plugins = loaded_plugins()
    for preset in spec.presets:
        for name, variants in spec.problems.items():
            problem = get_problem(name)
            for group in problem.env_groups(variants):
                running = {v: spec.methods_on(problem, v, preset) for v in group}
                for method in spec.candidates():
                    supported = tuple(v for v in group if method in running[v])
                    by_episodes: dict[int, list] = {}
                    for variant in supported:
                        by_episodes.setdefault(spec.episodes_of(name, variant), []).append(variant)
                    for episodes, pending in by_episodes.items():
                        yield Job(
                            name,
                            method,
                            preset,
                            group,
                            tuple(pending),
                            spec.seeds,
                            episodes,
                            plugins,
                            spec.options(method),
                        )


def count_cells(spec: GridSpec) -> int:
    return sum(len(job.pending) for job in jobs(spec))


def plan(
    spec: GridSpec, store: Store, keep_stale: bool = False
) -> tuple[list[Job], list[CellKey], dict[CellKey, list[str]]]:
    """The jobs still to run (their pending cells only), largest :func:`expected_cost` first,
    the keys of the cells already stored, and the stored cells that other code made, each with
    what changed (:mod:`~dtguided.experiments.provenance`): these are pending too, to be
    rerun in place, unless ``keep_stale`` (then they count as stored). A store migrated from
    an older schema, or one that holds a pending cell's problem, variant, method and preset
    under another key, is refused (StoreError): a cell cannot be matched to this code's
    configuration, or the report could not tell two apart."""
    if not store.resumable:
        raise StoreError(
            f"results store {str(store.file)!r} was migrated from an older dtguided: it can be "
            "reported and exported, but a grid cannot resume into it; use another --out folder"
        )
    made_by = store.provenances()
    todo, done, stale = [], [], {}
    for job in jobs(spec):
        method = setting(job)[2]  # configured once per job, not once per cell
        now = current(job.problem, job.method)
        keys = {variant: cell_key(job, variant, method) for variant in job.pending}
        pending = []
        for variant in job.pending:
            key = keys[variant]
            if key.hash not in made_by:
                if store.holds_another(key):
                    raise StoreError(
                        f"results store {str(store.file)!r} already holds {key.name} from "
                        "another configuration, seeds or episodes (an earlier dtguided, or "
                        "another command); use another --out folder"
                    )
                pending.append(variant)
                continue
            changes = Provenance.from_json(made_by[key.hash]).changes(now)
            if changes:
                stale[key] = changes
            if changes and not keep_stale:
                pending.append(variant)
            else:
                done.append(key)
        if pending:
            todo.append(replace(job, pending=tuple(pending)))
    todo.sort(key=expected_cost, reverse=True)
    return todo, done, stale


def run_grid(
    spec: GridSpec,
    store: Store,
    executor: Executor | None = None,
    on_cell: Callable[[CellKey, bool], None] | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    keep_networks: bool = True,
    checkpoints: int | None = None,
    keep_stale: bool = False,
    on_stale: Callable[[CellKey, list[str]], None] | None = None,
    on_notice: Callable[[str], None] | None = None,
) -> None:
    """Run every cell of ``spec`` not yet in ``store``, and every stored one that other code
    made (in place of it) unless ``keep_stale``; only this process writes the store.

    Jobs run as chunks of seeds (:func:`~dtguided.experiments.jobs.chunks`), largest first; a
    cell is written, in one transaction, once all its chunks are back. ``on_stale(key,
    changes)`` is called first for each stale cell found, and ``on_notice(text)`` for each
    warning about a cell to run (``jobs.prior_notices``); ``on_cell(key, ran)`` once per cell
    (``ran`` False when it was already stored, or kept stale), right after a ran cell is
    committed; ``progress(label, episodes_done, episodes)`` reports the chunks in flight.
    With ``keep_networks``, each cell's runs' networks (final, and every ``checkpoints``
    episodes) are written to the agents file beside the store before the cell is committed.
    """
    todo, done, stale = plan(spec, store, keep_stale)
    for key, changes in stale.items():
        if on_stale is not None:
            on_stale(key, changes)
    for key in done:
        if on_cell is not None:
            on_cell(key, False)
    for job in todo if on_notice is not None else ():
        for notice in prior_notices(job):
            on_notice(notice)
    costs = {job: expected_cost(job) for job in todo}
    pieces = [
        (costs[job] * len(piece.seeds) / len(job.seeds), piece)
        for job in todo
        for piece in chunks(replace(job, checkpoints=checkpoints))
    ]
    pieces = [piece for _, piece in sorted(pieces, key=lambda p: p[0], reverse=True)]
    collect = CellCollector(todo)
    for cells in (executor or InProcessExecutor()).run(pieces, progress):
        for cell in collect.add(cells):
            if keep_networks:
                write_agents(store.file.parent, cell)
            elif cell.key in stale:  # the other code's networks are not this cell's
                agents_file(store.file.parent, cell.key.hash).unlink(missing_ok=True)
            store.write_cell(cell, replace=cell.key in stale)
            if on_cell is not None:
                on_cell(cell.key, True)


class CellCollector:
    """Joins the chunks' partial cells of ``jobs`` into whole cells as the last chunk of each
    arrives (chunks come back in any order)."""

    def __init__(self, jobs: Sequence[Job]):
        self.parts: dict[CellKey, list[CellData]] = {}
        self.expected: dict[CellKey, int] = {}
        self.order: dict[CellKey, tuple[int, ...]] = {}
        for job in jobs:
            method = setting(job)[2]
            for variant in job.pending:
                whole = _without_seeds(cell_key(job, variant, method))
                self.expected[whole] = len(chunks(job))
                self.order[whole] = job.seeds

    def add(self, cells: Sequence[CellData]) -> list[CellData]:
        """The cells that ``cells`` (one chunk's) complete, whole."""
        finished = []
        for cell in cells:
            whole = _without_seeds(cell.key)
            self.parts.setdefault(whole, []).append(cell)
            if len(self.parts[whole]) == self.expected[whole]:
                position = self.order[whole].index
                parts = sorted(self.parts.pop(whole), key=lambda c: position(c.key.seeds[0]))
                finished.append(merge_cells(parts))
        return finished


def _without_seeds(key: CellKey) -> CellKey:
    return replace(key, seeds=())


def parse_variants(text: str) -> tuple[int, ...]:
    """``"3,4,5"`` or ``"3-8"`` to a tuple of variants; ValueError where it names none."""
    if "-" in text:
        low, high = (int(t) for t in text.split("-", 1))
        variants = tuple(range(low, high + 1))
    else:
        variants = tuple(int(t) for t in text.split(",") if t)
    if not variants:
        raise ValueError(f"no variants in {text!r}")
    return variants
