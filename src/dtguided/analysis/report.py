"""The reproduction report: every number of the paper's figures beside ours, with 95% CIs.

Definitions used throughout (the paper gives none):
- *initial phase*: the first 50 training episodes; *after convergence*: the last 50;
- a *gain* of DT-guided PPO over PPO is ``(R_dt_ppo - R_ppo) / (R_ppo - R_worst)``, returns
  measured above the worst possible return (0 on cart pole, -1 on the maze) so that a
  percentage of a negative maze return means something;
- intervals are 95% percentile bootstraps over seeds (10,000 resamples, seeded), paired by seed
  where two agents are compared (seed k is the same maze for every agent).
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rliable import library as rly
from rliable import metrics

from dtguided.analysis import figures, paper_values
from dtguided.analysis.results import (
    AGENT_LABELS,
    AGENT_ORDER,
    RETURN_RANGE,
    Cell,
    cells_from,
    find,
)
from dtguided.analysis.statistics import bootstrap_mean, paired_relative_gain
from dtguided.experiments.store import Store

PHASE = 50
WINDOW = 10  # episodes averaged around each of the paper's read-off points
LARGE_MAZE = 6
RLIABLE_REPS = 1000  # probability of improvement costs a Mann-Whitney U test per resample


@dataclass
class Table:
    header: list[str]
    rows: list[list[str]]


@dataclass
class Section:
    title: str
    text: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)


def _fmt(estimate, digits: int = 2) -> str:
    return f"{estimate.mean:.{digits}f} [{estimate.low:.{digits}f}, {estimate.high:.{digits}f}]"


def _pct(estimate) -> str:
    return f"{estimate.mean:+.0%} [{estimate.low:+.0%}, {estimate.high:+.0%}]"


def _cartpole_section(cells: list[Cell], preset: str, folder: Path) -> Section | None:
    cart = [c for c in cells if c.env == "cartpole" and c.preset == preset]
    if not cart:
        return None
    section = Section(f"Cart pole, Fig. 2 ({preset})")
    episodes = cart[0].returns.shape[1]
    points = [e for e in paper_values.CARTPOLE_EPISODES if e < episodes]
    header = ["agent"] + [f"{kind} ep. {e}" for e in points for kind in ("paper", "ours")]
    rows = []
    for cell in cart:
        row = [AGENT_LABELS[cell.agent]]
        paper = paper_values.CARTPOLE_CURVE.get(cell.agent)
        for i, e in enumerate(points):
            window = cell.returns[:, e : e + WINDOW].mean(axis=1)
            row += [str(paper[i]) if paper else "-", _fmt(bootstrap_mean(window), 1)]
        rows.append(row)
    section.text.append(
        f"Ours: mean return over episodes [e, e+{WINDOW}) with a 95% CI over "
        f"{cart[0].returns.shape[0]} seeds; the paper's values are read off its figure."
    )
    section.tables.append(Table(header, rows))
    section.figures += [
        p for p in figures.learning_curves(cart, folder, preset) if p.suffix == ".png"
    ]
    return section


def _maze_section(cells: list[Cell], cell_table, preset: str, folder: Path) -> Section | None:
    maze = [c for c in cells if c.env == "maze" and c.preset == preset]
    if not maze:
        return None
    section = Section(f"Maze, Fig. 3-5 ({preset})")
    sizes = sorted({c.maze_size for c in maze})
    agents = [a for a in AGENT_ORDER if any(c.agent == a for c in maze)]
    header = ["m"] + [f"{AGENT_LABELS[a]} ({k})" for a in agents for k in ("paper", "ours")]
    rows = []
    for size in sizes:
        row = [str(size)]
        for agent in agents:
            cell = find(maze, "maze", agent, preset, size)
            paper = paper_values.MAZE_MEAN.get(agent, {}).get(size)
            row.append("-" if paper is None else f"{paper:.2f}")
            row.append("-" if cell is None else _fmt(bootstrap_mean(cell.returns.mean(axis=1))))
        rows.append(row)
    section.text.append(
        "Fig. 4: mean return over all training episodes of a run, mean over seeds [95% CI]."
    )
    section.tables.append(Table(header, rows))
    paths = figures.learning_curves(maze, folder, preset)
    paths += figures.reward_by_size(maze, folder, preset)
    paths += figures.time_per_step(cell_table, folder, preset)
    section.figures += [p for p in paths if p.suffix == ".png"]
    return section


def _claims_section(cells: list[Cell], preset: str) -> Section | None:
    pairs = []
    for cell in cells:
        if cell.agent == "dt-ppo" and cell.preset == preset:
            base = find(cells, cell.env, "ppo", preset, cell.maze_size)
            if base is not None and np.array_equal(base.seeds, cell.seeds):
                pairs.append((cell, base))
    if not pairs:
        return None
    section = Section(f"The headline claims ({preset})")
    rows, initial, converged = [], [], []
    for guided, base in pairs:
        worst = RETURN_RANGE[guided.env][0]
        window = min(PHASE, guided.returns.shape[1])
        first = paired_relative_gain(
            guided.returns[:, :window].mean(1), base.returns[:, :window].mean(1), worst
        )
        last = paired_relative_gain(
            guided.returns[:, -window:].mean(1), base.returns[:, -window:].mean(1), worst
        )
        initial.append((first, guided.problem))
        if guided.env == "maze" and guided.maze_size >= LARGE_MAZE:
            converged.append((last, guided.problem))
        diff_first = bootstrap_mean(
            guided.returns[:, :window].mean(1) - base.returns[:, :window].mean(1)
        )
        diff_last = bootstrap_mean(
            guided.returns[:, -window:].mean(1) - base.returns[:, -window:].mean(1)
        )
        rows.append([guided.problem, _fmt(diff_first), _pct(first), _fmt(diff_last), _pct(last)])
    section.tables.append(
        Table(
            [
                "problem",
                f"difference, first {PHASE}",
                f"gain, first {PHASE}",
                f"difference, last {PHASE}",
                f"gain, last {PHASE}",
            ],
            rows,
        )
    )
    section.text.append(_verdict("initial phase", initial, paper_values.INITIAL_GAIN))
    if converged:
        section.text.append(
            _verdict(
                f"after convergence, mazes m >= {LARGE_MAZE}",
                converged,
                paper_values.CONVERGED_GAIN,
            )
        )
    else:
        section.text.append(
            f"No maze of size >= {LARGE_MAZE} in the store: the paper's "
            "'after convergence in large mazes' claim is not tested here."
        )
    return section


def _verdict(phase: str, gains, claimed: float) -> str:
    best, problem = max(gains, key=lambda g: g[0].mean)
    if best.high < claimed:
        finding = f"our interval lies below the paper's 'up to {claimed:.0%}': not reproduced"
    elif best.low > claimed:
        finding = f"our interval lies above the paper's 'up to {claimed:.0%}': reproduced"
    else:
        finding = (
            f"our interval contains the paper's 'up to {claimed:.0%}': consistent, not rejected"
        )
    return f"{phase}: the largest gain is {_pct(best)} ({problem}); {finding}."


def _interval(point, interval) -> str:
    """rliable's point estimate and ``[2, 1]`` (or ``[2]``) interval as text."""
    low, high = np.ravel(interval)
    return f"{np.ravel(point)[0]:.3f} [{low:.3f}, {high:.3f}]"


def _estimates(scores, func):
    """rliable's stratified bootstrap, seeded.

    rliable's ``StratifiedBootstrap`` draws its resamples from NumPy's global generator and
    ignores the ``random_state`` it is given (rliable 1.2), so the global generator is seeded
    here, and restored after: the same store gives the same intervals.
    """
    state = np.random.get_state()
    np.random.seed(0)
    try:
        return rly.get_interval_estimates(scores, func, reps=RLIABLE_REPS)
    finally:
        np.random.set_state(state)


def _rliable_section(cells: list[Cell], preset: str) -> Section | None:
    groups = {}
    for cell in cells:
        if cell.preset == preset:
            groups.setdefault(cell.env, {}).setdefault(cell.agent, {})[cell.maze_size] = cell
    section = Section(f"Aggregate statistics with rliable ({preset})")
    section.text.append(
        "Score of a run: its mean return over all training episodes, normalised to [0, 1] by "
        "the worst and best possible returns. Tasks: cart pole alone, or every maze size. "
        "IQM and probability of improvement with 95% stratified-bootstrap CIs "
        f"({RLIABLE_REPS} resamples)."
    )
    for env, by_agent in groups.items():
        tasks = sorted({size for agent in by_agent.values() for size in agent}, key=str)
        scores = {}
        for agent, by_size in by_agent.items():
            if all(t in by_size for t in tasks):
                scores[agent] = np.stack([by_size[t].normalised().mean(1) for t in tasks], 1)
        if not scores:
            continue
        point, interval = _estimates(
            scores,
            lambda x: np.array([metrics.aggregate_iqm(x)]),
        )
        rows = [
            [
                AGENT_LABELS[a],
                _interval(point[a], interval[a]),
            ]
            for a in AGENT_ORDER
            if a in scores
        ]
        section.tables.append(Table([f"{env}: agent", "IQM [95% CI]"], rows))
        if "dt-ppo" in scores:
            pairs = {
                a: (scores["dt-ppo"], scores[a])
                for a in AGENT_ORDER
                if a in scores and a != "dt-ppo"
            }
            if pairs:
                point, interval = _estimates(
                    pairs,
                    metrics.probability_of_improvement,
                )
                rows = [
                    [
                        AGENT_LABELS[a],
                        _interval(point[a], interval[a]),
                    ]
                    for a in pairs
                ]
                section.tables.append(
                    Table([f"{env}: P(DT-guided PPO > X)", "probability [95% CI]"], rows)
                )
    return section


def _cost_section(cell_table) -> Section:
    rows = []
    for row in cell_table.itertuples():
        per_run = row.env_steps / row.seeds
        rows.append(
            [
                row.env if row.env == "cartpole" else f"maze{int(row.maze_size)}",
                row.agent,
                row.preset,
                str(row.seeds),
                f"{row.wall_seconds:.1f}",
                f"{row.compile_seconds:.1f}",
                f"{row.env_steps:,}",
                f"{row.wall_seconds / per_run:.2e}",
                f"{row.env_steps / row.wall_seconds:,.0f}",
            ]
        )
    total = cell_table["wall_seconds"].sum()
    return Section(
        "Cost",
        [
            f"Total wall time of the stored cells: {total:.0f} s. "
            "A job trains all maze sizes of an agent in one program; its wall time "
            "(compile included) is shared among its cells in proportion to their env steps. "
            "Time per step is the paper's definition: a cell's wall time divided by "
            "one run's env steps (all seeds run in parallel)."
        ],
        [
            Table(
                [
                    "problem",
                    "agent",
                    "preset",
                    "seeds",
                    "wall s",
                    "compile s",
                    "env steps",
                    "s per step (paper's def.)",
                    "steps/s",
                ],
                rows,
            )
        ],
    )


def build(store: Store, folder: Path) -> list[Section]:
    cells = cells_from(store.episodes())
    cell_table = store.cells()
    presets = [p for p in ("paper", "original-code") if any(c.preset == p for c in cells)]
    sections = [
        Section(
            "Setup",
            [
                f"{len(cell_table)} cells, presets: {', '.join(presets)}; seeds per cell: "
                f"{', '.join(sorted({str(s) for s in cell_table['seeds']}))}; episodes per run: "
                f"{', '.join(sorted({str(e) for e in cell_table['episodes']}))}.",
                "Definitions: initial phase = first 50 episodes, after convergence = last 50; "
                "gain = (R_DT-guided - R_PPO) / (R_PPO - R_worst) with R_worst the worst "
                "possible return; "
                "95% percentile bootstrap CIs over seeds, paired by seed between agents.",
            ],
        )
    ]
    for preset in presets:
        for part in (
            _cartpole_section(cells, preset, folder),
            _maze_section(cells, cell_table, preset, folder),
            _claims_section(cells, preset),
            _rliable_section(cells, preset),
        ):
            if part is not None:
                sections.append(part)
    sections.append(_cost_section(cell_table))
    return sections


def to_markdown(sections: list[Section]) -> str:
    lines = ["# dtguided: reproduction report", ""]
    for section in sections:
        lines += [f"## {section.title}", ""]
        for paragraph in section.text:
            lines += [paragraph, ""]
        for table in section.tables:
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


def write_report(folder: Path) -> list[Path]:
    """Figures, ``report.md`` and ``report.html`` in ``folder``, from its results store."""
    with Store(folder, read_only=True) as store:
        sections = build(store, folder)
    markdown, page = folder / "report.md", folder / "report.html"
    markdown.write_text(to_markdown(sections))
    page.write_text(to_html(sections))
    return [markdown, page]
