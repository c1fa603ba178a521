"""The withdrawal study: how DT-guided PPO's update uses the guidance term, and what that does
when the guidance weight reaches 0 (``dtguided reproduce --study withdrawal``;
``results/withdrawal/README.md``).

Each arm is DT-guided PPO as a preset configures it with its update changed
(``update_guidance``, ``distillation``), beside PPO on the same seeds. The study keeps every
run's network every 40 episodes, and probes it alone (w = 0, no more learning) on 10 fresh
episodes after 40, 80, ..., 200 training episodes (the store's evaluation stream): whether the
network has taken over the prior's behaviour before the prior is withdrawn. Its report
section: per cell, the curve, the mean return, the withdrawal dip, the network alone, and the
early gain over PPO over the :data:`WINDOWS`.
"""

from __future__ import annotations

from pathlib import Path

from dtguided.algos.method import configure, split_arm
from dtguided.analysis.figures import learning_curves
from dtguided.analysis.report import Section, Table
from dtguided.analysis.results import find, method_label, method_order, paired
from dtguided.analysis.statistics import bootstrap_dip, bootstrap_mean, paired_relative_gain
from dtguided.experiments.evaluation import Probe
from dtguided.experiments.jobs import configured
from dtguided.problems.problem import get_problem
from dtguided.studies.study import Study, register_study, restricted


def _distilled(target: str, coefficient: float, update: str = "stored") -> dict:
    return {
        "update_guidance": update,
        "distillation": coefficient,
        "distillation_target": target,
    }


#: DT-guided PPO's update variants: the guidance term as stored at collection, recomputed at
#: the update's weight (the authors' ``current``), or with the old log-probs recomputed too
#: (``consistent``); and distillation toward the fused policy rebuilt at the update
#: (``fused``) or as collected (``collected``), at coefficients 0.3, 1 and 3.
ARMS = {
    "dt-ppo+stored": {"update_guidance": "stored", "distillation": 0.0},
    "dt-ppo+current": {"update_guidance": "current", "distillation": 0.0},
    "dt-ppo+consistent": {"update_guidance": "consistent", "distillation": 0.0},
    **{f"dt-ppo+fused-{c:g}": _distilled("fused", c) for c in (0.3, 1.0, 3.0)},
    **{f"dt-ppo+collected-{c:g}": _distilled("collected", c) for c in (0.3, 1.0, 3.0)},
    "dt-ppo+current-collected-1": _distilled("collected", 1.0, "current"),
}
#: The early-phase windows whose gains over PPO are reported (the paper never defines its own).
WINDOWS = (50, 100, 150)
#: The episodes after which each run's network is probed alone.
PROBED = (40, 80, 120, 160, 200)
#: Each run's network alone (w = 0) on fresh episodes at :data:`PROBED`.
PROBE = Probe(PROBED, guidance_weight=0.0, episodes=10, methods=("dt-ppo",))
#: The curve's columns: the mean return over the 20 episodes from each of these.
POINTS = tuple(range(0, 240, 20))


class WithdrawalStudy(Study):
    name = "withdrawal"
    summary = (
        "DT-guided PPO's update variants (the guidance term stored or recomputed, "
        "distillation) and the withdrawal dip, with each network probed alone "
        "(results/withdrawal/README.md)"
    )
    checkpoints = 40
    probes = (PROBE,)

    def cells(self, scale, problems, variants):
        quick = scale == "quick"
        chosen = {"cartpole": (None,), "maze": (3,) if quick else (6,)}
        episodes = {} if quick else {("cartpole", None): 300}
        return restricted(chosen, problems, scale), episodes

    def methods(self, scale):
        return ("ppo", *ARMS)

    def arms(self, scale):
        return ARMS

    def sections(self, cells, evaluations, preset, folder):
        ours = [c for c in cells if c.preset == preset and c.method in ARMS]
        settings = sorted({(c.problem, c.variant) for c in ours}, key=str)
        return [
            _section(cells, evaluations, problem, variant, preset, folder)
            for problem, variant in settings
        ]


def _section(cells, evaluations, problem: str, variant, preset: str, folder: Path) -> Section:
    source = get_problem(problem)
    worst, best = source.return_range
    digits = 0 if best - worst >= 50 else 2  # cart pole's 0..100, or the maze's -1..1
    chosen = [
        c
        for c in cells
        if (c.problem, c.variant, c.preset) == (problem, variant, preset)
        and (c.method in ARMS or c.method == "ppo")
    ]
    chosen.sort(key=lambda c: method_order(c.method))
    baseline = find(cells, problem, "ppo", preset, variant)
    default = configure("dt-ppo", source, preset).describe()
    episodes = min(c.returns.shape[1] for c in chosen)
    points = [e for e in POINTS if e + 20 <= episodes]
    header = [
        "arm",
        *(f"ep. {e}" for e in points),
        "mean [95% CI]",
        "dip [95% CI]",
        f"network alone after {', '.join(map(str, PROBED))} episodes",
        f"gain over PPO, first {' / '.join(map(str, WINDOWS))}",
    ]
    rows = []
    for cell in chosen:
        curve = cell.returns.mean(axis=0)
        name = method_label(cell.method)
        if cell.method in ARMS and _arm_config(source, cell.method, preset) == default:
            name += f" (the {preset} default)"
        gains = "-"
        if paired(cell, baseline) and cell.method != "ppo":
            gains = " / ".join(
                paired_relative_gain(
                    cell.returns[:, :w].mean(axis=1), baseline.returns[:, :w].mean(axis=1), worst
                ).text("+.0%")
                for w in WINDOWS
            )
        rows.append(
            [
                name,
                *(f"{curve[e : e + 20].mean():.{digits}f}" for e in points),
                bootstrap_mean(cell.run_means()).text(f".{digits + 1}f"),
                bootstrap_dip(cell.returns, cell.guidance_weights).text(f".{digits + 1}f"),
                _network_alone(evaluations, cell, digits),
                gains,
            ]
        )
    shown = source.cell_name(variant)
    figures = learning_curves(chosen, folder, problem, preset, name=f"withdrawal-{shown}-{preset}")
    caption = (
        f"DT-guided PPO's update variants on {shown} ({preset} preset), "
        f"{len(chosen[0].seeds)} seeds: the mean return over the 20 episodes from each column's, "
        "the mean over all episodes and the withdrawal dip (95% CIs over seeds), each run's "
        f"network alone (w = 0) on {PROBE.episodes} fresh episodes after that many training "
        "episodes (mean over runs), and the gain over PPO, paired by seed ('-' where PPO ran "
        "other seeds)."
    )
    return Section(
        f"Withdrawal: {shown} ({preset})",
        tables=[Table(header, rows, caption)],
        figures=[p for p in figures if p.suffix == ".png"],
    )


def _arm_config(problem, arm: str, preset: str) -> dict:
    return configured(problem, split_arm(arm)[0], preset, tuple(ARMS[arm].items())).describe()


def _network_alone(evaluations, cell, digits: int) -> str:
    """The mean over runs of each run's network alone at :data:`PROBED` ('-' where none)."""
    if evaluations.empty:
        return "-"
    mine = evaluations[
        (evaluations.problem == cell.problem)
        & (evaluations.method == cell.method)
        & (evaluations.preset == cell.preset)
        & (
            evaluations.variant.isna()
            if cell.variant is None
            else evaluations.variant == cell.variant
        )
        & (evaluations.guidance_weight == 0.0)
        & ~evaluations.greedy
    ]
    means = mine.groupby(["checkpoint", "seed"])["return"].mean().groupby("checkpoint").mean()
    shown = [f"{means[c]:.{digits}f}" for c in PROBED if c in means.index]
    return ", ".join(shown) or "-"


register_study(WithdrawalStudy())
