"""The reproduction report: every number of the paper's figures beside ours, with 95% CIs.

Definitions used throughout (the paper gives none):
- *initial phase*: the first 50 training episodes; *after convergence*: the last 50;
- a *gain* of DT-guided PPO (``paper_values.TREATMENT``) over PPO (``paper_values.BASELINE``)
  is ``(R_dt_ppo - R_ppo) / (R_ppo - R_worst)``, returns measured above the worst possible
  return of the problem (its ``return_range``: 0 on cart pole, -1 on the maze) so that a
  percentage of a negative maze return means something; it is reported only where R_ppo is
  clearly above R_worst (``GAIN_FLOOR``), the difference alone elsewhere;
- intervals are 95% percentile bootstraps over seeds (10,000 resamples, seeded), paired by seed
  where two methods are compared (seed k is the same maze for every method).

Sections are per preset and per problem, read from the store and the registries; a problem or
method of a plugin that is not loaded here is reported under its name, and skipped (with one
sentence) where its return range is needed.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from dtguided.analysis import figures, paper_values
from dtguided.analysis.cold_start import cold_start_figure
from dtguided.analysis.results import (
    Cell,
    as_variant,
    cell_name,
    find,
    interaction_budget,
    load_cells,
    method_baseline,
    method_label,
    method_order,
    preset_order,
    problem_label,
    problem_order,
    return_range,
    select,
    split_corruption,
    variant_axis,
    variant_order,
    variants_of,
)
from dtguided.analysis.statistics import (
    bootstrap_dip,
    bootstrap_mean,
    budget_means,
    interquartile_mean,
    probability_of_improvement,
    score_profile,
    window_means,
)
from dtguided.experiments.provenance import load_recorded_plugins, stale_in
from dtguided.experiments.store import Store, opened_source
from dtguided.experiments.store import cell_name as store_cell_name

PHASE = 50
WINDOW = 10  # episodes averaged around each of the paper's read-off points
#: A gain is reported only where the baseline's mean return is at least this share of the
#: return range above the worst return (its 95% interval's low end): nearer, the ratio's
#: denominator can come near 0 in the bootstrap and the interval means nothing.
GAIN_FLOOR = 0.05
DIP_WINDOW = 10  # episodes in the moving mean of the withdrawal dip
RLIABLE_REPS = 1000


@dataclass
class Table:
    header: list[str]
    rows: list[list[str]]
    caption: str = ""  # written just before the table: what its numbers are


@dataclass
class Section:
    title: str
    text: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)


#: How far, as a share of the range's span, stored returns may leave the declared range: a
#: return is a float32 sum of an episode's rewards, whose rounding grows with its length (a
#: maze's capped episode, -1 in exact arithmetic, sums to -1.00003 in some of the injection
#: study's runs).
RANGE_SLACK = 1e-4


def checked_range(cells: list[Cell], problem: str) -> tuple[tuple[float, float] | None, str]:
    """The problem's declared return range, and None with the reason where it cannot be used
    to normalise: the problem is not registered here, or its stored returns leave the range
    (a wrong ``return_range`` would give scores outside [0, 1] and gains of any size)."""
    bounds = return_range(problem)
    if bounds is None:
        return None, "its plugin is not loaded here (no return range to measure from)"
    returns = [c.returns for c in cells if c.problem == problem]
    if not all(np.isfinite(r).all() for r in returns):
        return None, "some of its stored returns are not finite"
    low = min(float(r.min()) for r in returns) if returns else bounds[0]
    high = max(float(r.max()) for r in returns) if returns else bounds[1]
    slack = RANGE_SLACK * (bounds[1] - bounds[0])
    if low < bounds[0] - slack or high > bounds[1] + slack:
        return None, (
            f"its stored returns reach [{low:g}, {high:g}], outside its declared return range "
            f"[{bounds[0]:g}, {bounds[1]:g}] (fix the problem's return_range)"
        )
    return bounds, ""


def skipped(problem: str, what: str, reason: str) -> str:
    return f"{problem_label(problem)}: {what} skipped, {reason}."


def _methods(cells: list[Cell]) -> list[str]:
    return sorted({c.method for c in cells}, key=method_order)


def problems_of(cells: list[Cell]) -> list[str]:
    return sorted({c.problem for c in cells}, key=problem_order)


def _row_header(cells: list[Cell], problem: str) -> str:
    return variant_axis(problem) if variants_of(cells) != [None] else "problem"


def _row_label(problem: str, variant: int | None) -> str:
    return cell_name(problem, variant) if variant is None else str(variant)


def _dip_table(cells: list[Cell], problem: str, preset: str) -> Table:
    """The withdrawal dip (``statistics.withdrawal_dip``) of every method, by variant."""
    methods = _methods(cells)
    rows = []
    for variant in variants_of(cells):
        row = [_row_label(problem, variant)]
        for method in methods:
            cell = find(cells, problem, method, preset, variant)
            dip = (
                None
                if cell is None
                else bootstrap_dip(cell.returns, cell.guidance_weights, DIP_WINDOW)
            )
            row.append("-" if dip is None else dip.text())
        rows.append(row)
    caption = (
        f"Withdrawal dip [95% CI over seeds]: the largest drop of the mean curve's "
        f"{DIP_WINDOW}-episode moving mean below its running maximum, from the first full "
        "window once the mean guidance weight is below 1 (from the start for methods without "
        "guidance); bias-corrected bootstrap."
    )
    header = [_row_header(cells, problem), *(method_label(m) for m in methods)]
    return Table(header, rows, caption)


def _mean_table(cells: list[Cell], problem: str, preset: str) -> Table:
    """Fig. 4's numbers: variants (rows) x methods (cols), the paper's value beside ours
    for the methods that the paper reports on this problem."""
    paper = paper_values.PAPER_MEANS.get(problem, {})
    header = [_row_header(cells, problem)]
    for method in _methods(cells):
        if method in paper:
            header.append(f"{method_label(method)} (paper)")
        header.append(f"{method_label(method)} (ours)")
    rows = []
    for variant in variants_of(cells):
        row = [_row_label(problem, variant)]
        for method in _methods(cells):
            if method in paper:
                value = paper[method].get(variant)
                row.append("-" if value is None else f"{value:.2f}")
            cell = find(cells, problem, method, preset, variant)
            row.append("-" if cell is None else bootstrap_mean(cell.run_means()).text())
        rows.append(row)
    return Table(header, rows, _mean_caption(problem, variants_of(cells)))


def _curve_table(cells: list[Cell], problem: str) -> Table | None:
    """Fig. 2's read-off points: our mean return over ``[e, e + WINDOW)`` beside the paper's
    return at episode e."""
    paper = paper_values.PAPER_CURVES.get(problem)
    episodes = min(c.returns.shape[1] for c in cells)
    points = [e for e in paper_values.CURVE_EPISODES if e < episodes]
    if paper is None or not points:
        return None
    header = ["method"] + [f"{kind} ep. {e}" for e in points for kind in ("paper", "ours")]
    rows = []
    for cell in cells:
        label = method_label(cell.method)
        row = [label if cell.variant is None else f"{label}, {cell.name}"]
        values = paper.get(cell.method)
        for i, e in enumerate(points):
            window = cell.returns[:, e : e + WINDOW].mean(axis=1)
            row += [str(values[i]) if values else "-", bootstrap_mean(window).text(".1f")]
        rows.append(row)
    caption = (
        f"Fig. 2's read-off points. Ours: mean return over episodes [e, e+{WINDOW}) with a 95% "
        "CI over seeds; the paper's values are read off its figure."
    )
    return Table(header, rows, caption)


#: The early and final windows of the phases table: (label, first episode, end), negative
#: from the end of the run.
PHASES = (("first 50", 0, 50), ("first 100", 0, 100), ("last 50", -50, None))


def _phases_table(
    cells: list[Cell], problem: str, preset: str, everything: list[Cell]
) -> Table | None:
    """Early and final returns of every method with the paired difference from its baseline's
    (:attr:`Method.baseline`: PPO's, or DQN's for DT-guided DQN; of the problem with its true
    utility, for a corrupted one: ``everything`` holds it)."""
    methods = _methods(cells)
    if len(methods) < 3:
        return None
    rows = []
    for variant in variants_of(cells):
        for method in methods:
            cell = find(cells, problem, method, preset, variant)
            if cell is None:
                continue
            reference = method_baseline(method)
            base = None
            if reference is not None and reference != method:
                base = find(everything, split_corruption(problem)[0], reference, preset, variant)
            row = [_row_label(problem, variant), method_label(method)]
            for _, start, end in PHASES:
                ours = window_means(cell.returns, start, end)
                row.append(bootstrap_mean(ours).text())
                if base is not None and np.array_equal(base.seeds, cell.seeds):
                    row.append(bootstrap_mean(ours - window_means(base.returns, start, end)).text())
                else:
                    row.append("-")
            rows.append(row)
    paired = {b for m in methods if (b := method_baseline(m)) not in (None, m)}
    references = sorted(paired, key=method_order) or [paper_values.BASELINE]
    labels = [f"{method_label(r)}'s" for r in references]
    whose = (
        labels[0] if len(labels) == 1 else "each method's baseline's (" + ", ".join(labels) + ")"
    )
    column = f"- {method_label(references[0])}" if len(labels) == 1 else "- baseline"
    header = [_row_header(cells, problem), "method"]
    for label, _, _ in PHASES:
        header += [label, column]
    caption = (
        "Early and final returns: each run's mean return over its first 50 and 100 and its "
        f"last 50 episodes (all of a shorter run), mean over seeds [95% CI], and the "
        f"difference from {whose}, paired by seed [95% CI]."
    )
    return Table(header, rows, caption)


#: The interaction table's budgets, as shares of the fewest environment steps any run of a
#: learning method took in all on the problem (so that every learner's run reaches each).
INTERACTION_SHARES = (0.25, 0.5, 1.0)


def interaction_budgets(cells: list[Cell]) -> list[int]:
    """The environment steps at which :func:`interaction_table` compares the cells' returns:
    :data:`INTERACTION_SHARES` of :func:`interaction_budget` (the shortest learning run's
    total), rounded down to two digits."""
    shortest = interaction_budget(cells)
    return [_two_digits(share * shortest) for share in INTERACTION_SHARES]


def _two_digits(steps: float) -> int:
    """``steps`` rounded down to its two leading digits (48,317 -> 48,000)."""
    unit = 10 ** max(0, len(str(int(steps))) - 2)
    return int(steps) // unit * unit


def interaction_table(cells: list[Cell], problem: str, preset: str) -> Table | None:
    """Returns at equal interaction: per method, each run's mean return over the episodes that
    ended within each of :func:`interaction_budgets` environment steps, its warm start's steps
    counted first (:func:`budget_means`); None where the cells hold no episode lengths."""
    chosen = [c for c in select(cells, problem, preset) if c.lengths is not None]
    if not chosen:
        return None
    budgets = interaction_budgets(chosen)
    rows = []
    for variant in variants_of(chosen):
        for method in _methods(chosen):
            cell = find(chosen, problem, method, preset, variant)
            if cell is None:
                continue
            ends = cell.interaction()
            row = [_row_label(problem, variant), method_label(method)]
            warm = 0 if cell.pretrain_steps is None else np.median(cell.pretrain_steps)
            row.append(f"{warm:,.0f}")
            for budget in budgets:
                means = budget_means(cell.returns, ends, budget)
                row.append("-" if np.isnan(means).any() else bootstrap_mean(means).text())
            rows.append(row)
    header = [_row_header(chosen, problem), "method", "warm start (steps)"]
    header += [f"first {b:,} steps" for b in budgets]
    caption = (
        "Returns at equal interaction: each run's mean return over the episodes that ended "
        "within the first N environment steps, counting first the steps its warm start used "
        "before its first episode (the third column: the median over runs), mean over seeds "
        "[95% CI]; N a quarter, a half and all of the total steps of the shortest run of a "
        "method that learns; '-' where a run has no episode by then (its warm start used "
        "them) or has stopped before (the DT agent's runs are shorter than a learner's)."
    )
    return Table(header, rows, caption)


def _problem_figures(cells, cell_table, problem: str, preset: str, folder: Path) -> list[Path]:
    paths = figures.learning_curves(cells, folder, problem, preset)
    paths += figures.mean_by_variant(cells, folder, problem, preset)
    paths += figures.time_per_step(cell_table, folder, problem, preset)
    return [p for p in paths if p.suffix == ".png"]


def _problem_text(problem: str, variants: list[int | None]) -> str:
    """Which paper figure the section is, and what its figures show."""
    figure = paper_values.PAPER_FIGURES.get(problem)
    where = f"The paper's {figure}." if figure else "The paper has no figure of it."
    if variants == [None]:
        return f"{where} Figure: learning curves."
    axis = variant_axis(problem)
    shown = f"; the mean return and the running time per step by {axis}"
    return f"{where} Figures: learning curves (one panel per {axis}){shown * (len(variants) > 1)}."


def _mean_caption(problem: str, variants: list[int | None]) -> str:
    paper = (
        "; the paper's values (Fig. 4) are read off its figure"
        if problem in paper_values.PAPER_MEANS
        else ""
    )
    return (
        "Mean return over all training episodes of a run, mean over seeds [95% CI], by "
        f"{'' if variants == [None] else variant_axis(problem) + ' and '}method{paper}."
    )


def _problem_section(everything, cell_table, problem: str, preset: str, folder: Path) -> Section:
    """One problem under one preset: its numbers beside the paper's, and its figures."""
    cells = select(everything, problem, preset)
    figure = paper_values.PAPER_FIGURES.get(problem)
    title = problem_label(problem) + (f", {figure}" if figure else "")
    section = Section(f"{title} ({preset})", [_problem_text(problem, variants_of(cells))])
    section.tables.append(_mean_table(cells, problem, preset))
    curve = _curve_table(cells, problem)
    if curve is not None:
        section.tables.append(curve)
    phases = _phases_table(cells, problem, preset, everything)
    if phases is not None:
        section.tables.append(phases)
    section.tables.append(_dip_table(cells, problem, preset))
    section.figures += _problem_figures(cells, cell_table, problem, preset, folder)
    return section


def _interval(point, interval) -> str:
    """rliable's point estimate and ``[2, 1]`` (or ``[2]``) interval as text."""
    low, high = np.ravel(interval)
    return f"{np.ravel(point)[0]:.3f} [{low:.3f}, {high:.3f}]"


@contextmanager
def _seeded_bootstrap():
    """rliable's bootstraps, seeded.

    rliable's ``StratifiedBootstrap`` draws its resamples from NumPy's global generator and
    ignores the ``random_state`` it is given (rliable 1.2), so the global generator is seeded
    here, and restored after: the same store gives the same intervals and bands.
    """
    state = np.random.get_state()
    np.random.seed(0)
    try:
        yield
    finally:
        np.random.set_state(state)


def _estimates(scores, func):
    """rliable's stratified-bootstrap interval estimates, seeded."""
    from rliable import library as rly  # its import takes seconds: only where a report needs it

    with _seeded_bootstrap():
        return rly.get_interval_estimates(scores, func, reps=RLIABLE_REPS)


def _scores(cells: list[Cell], equal_interaction: bool = False) -> dict[str, np.ndarray]:
    """Per method that ran on every task (problem variant) with the same number of runs, its
    ``[runs, tasks]`` normalised scores (each run's mean over all its training episodes, or,
    ``equal_interaction``, over those that ended within the task's
    :func:`~dtguided.analysis.results.interaction_budget`, its warm start's steps counted:
    a method with a run that has no episode by then is left out); cells of one preset."""
    tasks = list(dict.fromkeys((c.problem, c.variant) for c in cells))
    by_key = {(c.method, c.problem, c.variant): c for c in cells}
    budgets = {}
    if equal_interaction:
        for task in tasks:
            timed = [c for c in cells if (c.problem, c.variant) == task and c.lengths is not None]
            budgets[task] = interaction_budget(timed) if timed else None
    scores = {}
    for method in _methods(cells):
        runs = []
        for task in tasks:
            cell = by_key.get((method, *task))
            if cell is None or (equal_interaction and (cell.lengths is None or not budgets[task])):
                break
            score = cell.normalised()
            if equal_interaction:
                runs.append(budget_means(score, cell.interaction(), budgets[task]))
            else:
                runs.append(score.mean(1))
        complete = len(runs) == len(tasks) and not any(np.isnan(r).any() for r in runs)
        if complete and len({r.size for r in runs}) == 1:
            scores[method] = np.stack(runs, 1)
    return scores


def _iqm_and_gap(scores: np.ndarray) -> np.ndarray:
    """rliable's IQM and optimality gap (the mean shortfall below a normalised score of 1)."""
    from rliable import metrics

    return np.array([interquartile_mean(scores), metrics.aggregate_optimality_gap(scores)])


def _rliable_tables(cells: list[Cell], label: str, equal_interaction: bool = False) -> list[Table]:
    """IQM per method, and P(TREATMENT > X) for every other method, over the tasks of
    ``cells`` (one problem's, or all problems'), on the scores of :func:`_scores`."""
    scores = _scores(cells, equal_interaction)
    if not scores:
        return []
    point, interval = _estimates(scores, _iqm_and_gap)
    rows = [
        [method_label(m), *(_interval(point[m][i], interval[m][:, i]) for i in range(2))]
        for m in scores
    ]
    tables = [Table([f"{label}: method", "IQM [95% CI]", "optimality gap [95% CI]"], rows)]
    treatment = paper_values.TREATMENT
    if treatment not in scores or len(scores) < 2:
        return tables
    pairs = {m: (scores[treatment], scores[m]) for m in scores if m != treatment}
    point, interval = _estimates(pairs, probability_of_improvement)
    rows = [[method_label(m), _interval(point[m], interval[m])] for m in pairs]
    header = [f"{label}: P({method_label(treatment)} > X)", "probability [95% CI]"]
    return [*tables, Table(header, rows)]


#: Normalised scores at which the performance profiles are read (rliable's tau).
PROFILE_TAUS = np.linspace(0.0, 1.0, 41)


def _profile_figure(cells: list[Cell], folder: Path, preset: str) -> list[Path]:
    """rliable's performance profiles over every task of ``cells``: the share of runs whose
    normalised score exceeds tau, for each method, with 95% bootstrap bands."""
    from rliable import library as rly

    scores = _scores(cells)
    if len(scores) < 2:
        return []
    with _seeded_bootstrap():
        profiles, bands = rly.create_performance_profile(
            scores, PROFILE_TAUS, custom_profile_func=score_profile, reps=RLIABLE_REPS
        )
    paths = figures.performance_profiles(profiles, bands, PROFILE_TAUS, folder, preset)
    return [p for p in paths if p.suffix == ".png"]


def rliable_section(
    cells: list[Cell], preset: str, folder: Path, equal_interaction: bool = False
) -> Section | None:
    """rliable's aggregates per problem and over all problems (and, on the episode axis, the
    performance profiles); ``equal_interaction``: of each run's returns within the
    environment steps every learning run of its task reached, its warm start's counted."""
    cells = [c for c in cells if c.preset == preset]
    if not cells:
        return None
    if equal_interaction:
        section = Section(f"Aggregate statistics with rliable at equal interaction ({preset})")
        scored = (
            "its mean return over the training episodes that ended within the task's budget of "
            "environment steps (the total of the shortest run of a method that learns, with "
            "the steps its warm start used before its first episode counted: cloning data, "
            "pretraining, expert episodes), normalised to [0, 1] by the problem's worst and "
            "best possible returns; a method with a run that has no episode within the budget, "
            "or that stops before it (the DT agent's runs, shorter than a learner's), is left "
            "out of that problem"
        )
    else:
        section = Section(f"Aggregate statistics with rliable ({preset})")
        scored = (
            "its mean return over all training episodes, normalised to [0, 1] by the "
            "problem's worst and best possible returns"
        )
    section.text.append(
        f"Score of a run: {scored}. Tasks: a problem's variants (a problem without variants is "
        "one task). IQM and probability of improvement with 95% stratified-bootstrap CIs "
        f"({RLIABLE_REPS} resamples)."
    )
    loaded = []
    for problem in problems_of(cells):
        if split_corruption(problem)[1] is not None:
            continue  # a wrong utility's cells are the robustness section's
        bounds, why = checked_range(cells, problem)
        if bounds is None:
            section.text.append(skipped(problem, "aggregate statistics", why))
        else:
            chosen = select(cells, problem, preset)
            loaded += chosen
            section.tables += _rliable_tables(chosen, problem_label(problem), equal_interaction)
    if len({c.problem for c in loaded}) > 1:
        section.text.append(
            "All problems: every task of every problem above, for the methods that ran on all "
            "of them with the same number of runs."
        )
        section.tables += _rliable_tables(loaded, "All problems", equal_interaction)
        if not equal_interaction:
            section.figures += _profile_figure(loaded, folder, preset)
        if section.figures:
            section.text.append(
                "Figure: performance profiles over all problems' tasks (the share of runs "
                "whose score exceeds tau, 95% bands)."
            )
    return section


def _cost_row(row) -> list[str]:
    per_run = row.env_steps / row.seeds
    return [
        cell_name(row.problem, as_variant(row.variant)),
        row.method,
        row.preset,
        str(row.seeds),
        f"{row.wall_seconds:.1f}",
        f"{row.compile_seconds:.1f}",
        f"{row.pretrain_seconds:.1f}",
        f"{row.env_steps:,}",
        f"{row.wall_seconds / per_run:.2e}",
        f"{row.env_steps / row.wall_seconds:,.0f}",
    ]


def _cost_order(row) -> tuple:
    return (
        preset_order(row.preset),
        problem_order(row.problem),
        variant_order(as_variant(row.variant)),
        method_order(row.method),
    )


COST_HEADER = [
    "cell",
    "method",
    "preset",
    "seeds",
    "wall s",
    "compile s",
    "pretrain s",
    "env steps",
    "s per step (paper's def.)",
    "steps/s",
]


def _cost_section(cell_table: pd.DataFrame) -> Section:
    rows = [_cost_row(r) for r in sorted(cell_table.itertuples(), key=_cost_order)]
    total = cell_table["wall_seconds"].sum()
    text = (
        f"Worker time of the stored cells: {total:.0f} s (summed over workers: the grid's wall "
        "time is shorter where workers ran in parallel). A job trains the variants of a problem "
        "that share an env for one method in one program, in chunks of at most 50 seeds; each "
        "chunk's time (compile and pretraining included) is shared among its cells in "
        "proportion to their env steps, and a cell's is the sum over its chunks. Time per step "
        "is the paper's definition: a cell's time divided by one run's env steps (the seeds of "
        "a chunk run in parallel)."
    )
    by_method = cell_table.groupby("method")[["wall_seconds", "pretrain_seconds"]].sum()
    method_rows = [
        [method_label(m), f"{row.wall_seconds:.0f}", f"{row.pretrain_seconds:.0f}"]
        for m, row in sorted(by_method.iterrows(), key=lambda item: method_order(item[0]))
    ]
    per_method = Table(
        ["method", "worker s", "of which pretraining s"],
        method_rows,
        "Worker time per method, summed over its cells.",
    )
    return Section("Cost", [text], [per_method, Table(COST_HEADER, rows)])


def _setup_section(cells: list[Cell], cell_table: pd.DataFrame, presets: list[str]) -> Section:
    problems = []
    for problem in problems_of(cells):
        variants = variants_of([c for c in cells if c.problem == problem])
        problems.append(
            f"{problem_label(problem)} ({', '.join(cell_name(problem, v) for v in variants)})"
        )
    treated, base = (method_label(m) for m in (paper_values.TREATMENT, paper_values.BASELINE))
    return Section(
        "Setup",
        [
            f"{len(cell_table)} cells, presets: {', '.join(presets)}; seeds per cell: "
            f"{', '.join(sorted({str(s) for s in cell_table['seeds']}))}; episodes per run: "
            f"{', '.join(sorted({str(e) for e in cell_table['episodes']}))}.",
            f"Problems: {'; '.join(problems)}. Methods: "
            f"{', '.join(method_label(m) for m in _methods(cells))}.",
            f"Definitions: initial phase = first {PHASE} episodes, after convergence = last "
            f"{PHASE}; gain = (R_{treated} - R_{base}) / (R_{base} - R_worst) with R_worst the "
            "problem's worst possible return; 95% percentile bootstrap CIs over seeds, paired "
            "by seed between methods.",
        ],
    )


#: A study's sections of a report (``studies.Study.sections``): ``(cells, evaluations,
#: preset, folder) -> sections``, called per preset; none where the store holds nothing of it.
SectionsOf = Callable[[list[Cell], pd.DataFrame, str, Path], list[Section]]


def build(store: Store, folder: Path, extra: Sequence[SectionsOf] = ()) -> list[Section]:
    """The report's sections (writing its figures into ``folder``): setup, then per preset
    one section per problem, the ``extra`` sections (the studies': the paper's headline
    claims, what a wrong utility costs, ...) and rliable's aggregates, then the cost."""
    load_recorded_plugins(store)  # labels, ranges and gains of the user's problems too
    cells = load_cells(store)
    evaluations = store.evaluations() if extra else pd.DataFrame()
    cell_table = store.cells()
    presets = sorted({c.preset for c in cells}, key=preset_order)
    sections = [_setup_section(cells, cell_table, presets)]
    stale = _stale_section(store, cell_table)
    sections += [stale] if stale is not None else []
    for preset in presets:
        problems = problems_of([c for c in cells if c.preset == preset])
        sections += [_problem_section(cells, cell_table, p, preset, folder) for p in problems]
        for sections_of in extra:
            sections += sections_of(cells, evaluations, preset, folder)
        aggregates = rliable_section(cells, preset, folder)
        sections += [aggregates] if aggregates is not None else []
    cold = _cold_start_section(cells, cell_table, folder)
    sections += [cold] if cold is not None else []
    sections.append(_cost_section(cell_table))
    return sections


def _stale_section(store: Store, cell_table: pd.DataFrame) -> Section | None:
    """The cells that the code at hand would not make again (``experiments.provenance``),
    reported with the rest but named here."""
    stale = stale_in(store)
    if not stale:
        return None
    rows = [
        [store_cell_name(r.problem, as_variant(r.variant), r.method, r.preset), "; ".join(stale[h])]
        for r, h in ((r, r.cell_hash) for r in cell_table.itertuples())
        if h in stale
    ]
    text = (
        f"{len(rows)} of the {len(cell_table)} cells were made by other code than this "
        "dtguided's: their numbers below may not be what it gives now. 'dtguided reproduce' "
        "into this folder reruns them; 'dtguided status DIR' lists them."
    )
    return Section("Stale cells", [text], [Table(["cell", "what changed"], rows)])


def _cold_start_section(cells: list[Cell], cell_table: pd.DataFrame, folder: Path):
    configs = {
        (row.problem, as_variant(row.variant), row.method, row.preset): row.config
        for row in cell_table.itertuples()
    }
    figure = cold_start_figure(cells, configs, folder)
    if figure is None:
        return None
    caption, path = figure
    return Section("The cold start, seen", [caption], figures=[path])


def to_markdown(sections: list[Section]) -> str:
    lines = ["# dtguided: reproduction report", ""]
    for section in sections:
        lines += [f"## {section.title}", ""]
        for paragraph in section.text:
            lines += [paragraph, ""]
        for table in section.tables:
            lines += [table.caption, ""] if table.caption else []
            lines.append("| " + " | ".join(table.header) + " |")
            lines.append("|" + "---|" * len(table.header))
            lines += ["| " + " | ".join(row) + " |" for row in table.rows]
            lines.append("")
        lines += [f"![{path.stem}]({path.name})" for path in section.figures]
        lines.append("")
    return "\n".join(lines)


def to_html(sections: list[Section]) -> str:
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>dtguided report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-"
        "collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 6px;"
        "font-size:13px}img{max-width:100%}</style></head><body>",
        "<h1>dtguided: reproduction report</h1>",
    ]
    for section in sections:
        parts.append(f"<h2>{html.escape(section.title)}</h2>")
        parts += [f"<p>{html.escape(p)}</p>" for p in section.text]
        for table in section.tables:
            parts += [f"<p>{html.escape(table.caption)}</p>"] if table.caption else []
            head = "".join(f"<th>{html.escape(h)}</th>" for h in table.header)
            body = "".join(
                "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>"
                for row in table.rows
            )
            parts.append(f"<table><tr>{head}</tr>{body}</table>")
        for path in section.figures:
            data = base64.b64encode(path.read_bytes()).decode()
            parts.append(f"<img alt='{path.stem}' src='data:image/png;base64,{data}'>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(
    folder: Path, source: Path | None = None, extra: Sequence[SectionsOf] = ()
) -> list[Path]:
    """Figures, ``report.md`` and ``report.html`` in ``folder``, from its results store (or
    its archive, ``export --format archive``), or from the store in ``source`` where given
    (an archive already restored); with the ``extra`` sections (the studies')."""
    if source is None:
        with opened_source(folder) as opened:
            return write_report(folder, opened, extra)
    with Store(source, read_only=True) as store:
        sections = build(store, folder, extra)
    markdown, page = folder / "report.md", folder / "report.html"
    markdown.write_text(to_markdown(sections))
    page.write_text(to_html(sections))
    return [markdown, page]
