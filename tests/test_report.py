"""The report's rules on synthetic stores, where every number is known in advance."""

from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pytest

from dtguided.analysis.cold_start import cold_start_figure
from dtguided.analysis.report import build, interaction_table
from dtguided.analysis.results import Cell, interaction_budget, load_cells, return_range
from dtguided.analysis.statistics import at_steps, budget_means
from dtguided.experiments.store import CellData, CellKey, Store
from dtguided.studies import report_sections


def _cell(
    method: str,
    returns: np.ndarray,
    variant: int | None = 5,
    problem: str = "maze",
    seeds: tuple[int, ...] | None = None,
    weights: np.ndarray | None = None,
) -> CellData:
    runs, episodes = returns.shape
    seeds = tuple(range(runs)) if seeds is None else seeds
    key = CellKey(problem, variant, method, "paper", seeds, episodes, "{}")
    lengths = np.ones_like(returns, dtype=int)
    steps = np.tile(np.arange(1, episodes + 1), (runs, 1))
    return CellData(
        key,
        returns,
        lengths,
        np.zeros_like(returns) if weights is None else weights,
        steps,
        np.zeros_like(returns),
        steps[:, -1],
        np.zeros(runs),
        1.0,
        0.0,
        0.0,
        {},
    )


def test_cells_are_read_back_as_written_one_at_a_time(tmp_path):
    """Each cell's ``[runs, episodes]`` matrices, rows in seed order, cells in the report's
    order (problems and methods by registration, not by name), against the arrays written; a
    NULL return and a run one episode short read back as NaN."""
    rng = np.random.default_rng(3)
    written = {
        ("cartpole", None, "ppo"): (rng.normal(size=(3, 4)), rng.uniform(size=(3, 4)), (9, 2, 5)),
        ("maze", 5, "dt-ppo"): (rng.normal(size=(2, 6)), rng.uniform(size=(2, 6)), (0, 1)),
        ("maze", 5, "ppo"): (rng.normal(size=(2, 6)), np.zeros((2, 6)), (0, 1)),
        ("maze", 3, "ppo"): (rng.normal(size=(2, 5)), np.zeros((2, 5)), (4, 7)),
    }
    written["cartpole", None, "ppo"][0][1, 2] = np.nan  # seed 2's third episode
    with Store(tmp_path) as store:
        for (problem, variant, method), (returns, weights, seeds) in written.items():
            store.write_cell(_cell(method, returns, variant, problem, seeds, weights))
        store.con.execute(
            "DELETE FROM episodes WHERE episode = 4 AND run_id IN "
            "(SELECT run_id FROM runs WHERE problem = 'maze' AND variant = 3 AND seed = 7)"
        )
    with Store(tmp_path, read_only=True) as store:
        cells = load_cells(store)
    keys = [(c.problem, c.variant, c.method) for c in cells]
    assert keys == [
        ("cartpole", None, "ppo"),
        ("maze", 3, "ppo"),
        ("maze", 5, "ppo"),
        ("maze", 5, "dt-ppo"),
    ]
    returns, weights, _ = written["maze", 3, "ppo"]
    returns[1, 4] = weights[1, 4] = np.nan  # the deleted episode
    for cell in cells:
        returns, weights, seeds = written[(cell.problem, cell.variant, cell.method)]
        order = np.argsort(seeds)
        np.testing.assert_array_equal(cell.seeds, np.sort(seeds))
        np.testing.assert_array_equal(cell.returns, returns[order])
        np.testing.assert_array_equal(cell.guidance_weights, weights[order])


def _claims_rows(tmp_path, guided: np.ndarray, baseline: np.ndarray) -> list[list[str]]:
    with Store(tmp_path) as store:
        store.write_cell(_cell("dt-ppo", guided))
        store.write_cell(_cell("ppo", baseline))
    with Store(tmp_path, read_only=True) as store:
        sections = build(store, tmp_path, report_sections())
    claims = next(s for s in sections if s.title.startswith("The headline claims"))
    return claims.tables[0].rows


@pytest.mark.slow
def test_a_gain_is_reported_only_away_from_the_worst_return(tmp_path):
    rng = np.random.default_rng(0)
    near_worst = -1.0 + np.abs(rng.normal(0.0, 0.02, (20, 60)))  # PPO stuck at about -0.98
    guided = near_worst + 0.5
    row = _claims_rows(tmp_path / "near", guided, near_worst)[0]
    assert row[0] == "maze5" and row[2] == row[4] == "n/a"
    assert row[1].startswith("0.50 [")  # the difference is still there
    healthy = np.full((20, 60), 0.0) + rng.normal(0.0, 0.01, (20, 60))  # 1.0 above R_worst
    row = _claims_rows(tmp_path / "healthy", healthy + 0.5, healthy)[0]
    assert row[2].startswith("+50% [") and row[4].startswith("+50% [")  # 0.5 / 1.0


def _claims(tmp_path, *variants: int):
    rng = np.random.default_rng(1)
    baseline = rng.normal(0.0, 0.01, (20, 60))
    with Store(tmp_path) as store:
        for variant in variants:
            guided = min(0.9 + 0.01 * variant, 0.96)  # within the maze's returns, [-1, 1]
            store.write_cell(_cell("dt-ppo", baseline + guided, variant))
            store.write_cell(_cell("ppo", baseline, variant))
    with Store(tmp_path, read_only=True) as store:
        sections = build(store, tmp_path, report_sections())
    return next(s for s in sections if s.title.startswith("The headline claims"))


@pytest.mark.slow
def test_the_papers_claims_are_judged_on_the_papers_cells_only(tmp_path):
    """A gain on the 5x5 maze judges the paper's claim; on a 16x16 maze (the beyond study's)
    a gain is tabled but judges nothing, alone or beside the paper's cells."""
    paper = _claims(tmp_path / "paper", 5)
    assert any(text.startswith("initial phase: the largest gain is +95%") for text in paper.text)
    mixed = _claims(tmp_path / "mixed", 5, 16)  # maze16's larger gain judges nothing
    assert any(text.startswith("initial phase: the largest gain is +95%") for text in mixed.text)
    assert any(text.startswith("maze16: beyond the paper's cells") for text in mixed.text)
    beyond = _claims(tmp_path / "beyond", 16)
    assert beyond.tables[0].rows[0][2].startswith("+96% [")
    assert not any(text.startswith("initial phase") for text in beyond.text)
    assert any("not tested" in text for text in beyond.text)


@pytest.mark.slow
def test_the_phases_table_and_the_optimality_gap_on_known_returns(tmp_path):
    # Runs of 120 episodes: 0 for the first 60, then 1 (PPO), and 0.5 throughout (KL PPO).
    ppo = np.concatenate([np.zeros((10, 60)), np.ones((10, 60))], axis=1) - 1.0
    with Store(tmp_path) as store:
        store.write_cell(_cell("ppo", ppo))
        store.write_cell(_cell("kl-ppo", np.full((10, 120), -0.5)))
        store.write_cell(_cell("dt-ppo", np.zeros((10, 120))))
    with Store(tmp_path, read_only=True) as store:
        sections = build(store, tmp_path, report_sections())
    maze = next(s for s in sections if s.title.startswith("Maze"))
    phases = next(t for t in maze.tables if t.caption.startswith("Early and final"))
    kl = next(r for r in phases.rows if r[1] == "KL PPO")
    # first 50: -0.5 vs -1 (+0.5); first 100: -0.5 vs -0.6 (+0.1); last 50: -0.5 vs 0 (-0.5).
    assert [c.split(" [")[0] for c in kl[2:]] == [
        "-0.50",
        "0.50",
        "-0.50",
        "0.10",
        "-0.50",
        "-0.50",
    ]
    ppo_row = next(r for r in phases.rows if r[1] == "PPO")
    assert ppo_row[3] == ppo_row[5] == ppo_row[7] == "-"
    rliable = next(s for s in sections if s.title.startswith("Aggregate"))
    gaps = {r[0]: r[2] for r in rliable.tables[0].rows}
    # Normalised to [0, 1] over the return range [-1, 1]: KL PPO's runs score 0.25, gap 0.75.
    assert gaps["KL PPO"].startswith("0.750 [0.750, 0.750]")
    assert gaps["DT-guided PPO"].startswith("0.500 [")


@pytest.mark.slow
def test_each_method_is_paired_with_its_own_baseline(tmp_path):
    """DT-guided DQN against DQN, DT-guided PPO against PPO, in one table (a merged store of
    the DQN and injection studies); the DT agent has no baseline."""
    with Store(tmp_path) as store:
        store.write_cell(_cell("dqn", np.full((10, 120), -0.6)))
        store.write_cell(_cell("dt-dqn", np.full((10, 120), -0.2)))
        store.write_cell(_cell("ppo", np.full((10, 120), 0.1)))
        store.write_cell(_cell("dt-ppo", np.full((10, 120), 0.4)))
        store.write_cell(_cell("dt", np.full((10, 120), 0.0)))
    with Store(tmp_path, read_only=True) as store:
        sections = build(store, tmp_path, report_sections())
    maze = next(s for s in sections if s.title.startswith("Maze"))
    phases = next(t for t in maze.tables if t.caption.startswith("Early and final"))
    assert phases.header[3] == "- baseline"
    assert "each method's baseline's (PPO's, DQN's)" in phases.caption
    differences = {row[1]: row[3].split(" [")[0] for row in phases.rows}
    assert differences == {
        "DT": "-",
        "PPO": "-",
        "DT-guided PPO": "0.30",
        "DQN": "-",
        "DT-guided DQN": "0.40",
    }


def test_every_method_has_a_colour_of_its_own():
    # The figures tell methods apart by colour: any two registered methods at least 0.25 apart
    # in RGB (KL PPO and DT-guided DQN once shared tab:pink), and no fallback colour of an
    # unregistered method is a registered one's.
    from itertools import combinations

    from matplotlib.colors import to_rgb

    from dtguided.algos.method import method_names
    from dtguided.analysis.results import FALLBACK_COLOURS, method_colour

    colours = {name: np.array(to_rgb(method_colour(name))) for name in method_names()}
    pairs = combinations(colours, 2)
    distance = {(a, b): np.linalg.norm(colours[a] - colours[b]) for a, b in pairs}
    close = [pair for pair, apart in distance.items() if apart < 0.25]
    assert not close, close
    registered = {tuple(rgb) for rgb in colours.values()}
    assert not registered & {to_rgb(colour) for colour in FALLBACK_COLOURS}
    assert method_colour("not-registered") in FALLBACK_COLOURS


def test_a_figures_arms_have_colours_apart_from_each_other_and_its_methods():
    from itertools import combinations

    from matplotlib.colors import to_rgb

    from dtguided.analysis.results import method_colours
    from dtguided.studies.withdrawal import ARMS

    names = ["ppo", "dt-ppo", *ARMS]
    colours = {n: np.array(to_rgb(c)) for n, c in method_colours(names).items()}
    assert sorted(colours) == sorted(names)
    close = [
        (a, b)
        for a, b in combinations(colours, 2)
        if np.linalg.norm(colours[a] - colours[b]) < 0.25
    ]
    assert not close, close


def test_the_cold_start_is_drawn_on_the_papers_mazes_only(tmp_path):
    """A 16x16 maze's first episodes run to a cap of 2,560 steps, each one drawn: no figure."""
    zeros = np.zeros((2, 3))
    cells = [
        Cell(problem, variant, method, "paper", np.arange(2), zeros, zeros)
        for problem, variant in (("maze", 16), ("cartpole", None))
        for method in ("ppo", "dt-ppo")
    ]
    assert cold_start_figure(cells, {}, tmp_path) is None
    assert not list(tmp_path.iterdir())


def test_returns_at_equal_interaction_count_the_warm_starts_steps_first():
    # Two runs of three episodes of 4, 6 and 10 steps (returns 1, 2, 3); the second's warm
    # start used 5 steps. By 10 steps: run 1 has ended episodes 1 and 2 (mean 1.5), run 2
    # only its first (5 + 4 = 9: mean 1). By 15: run 1 still 1.5 (its third ends at 20), run 2
    # 1.5 (5 + 10 = 15). By 3 steps run 1 has no episode; by 22 run 1 has stopped (20 < 22),
    # run 2 not.
    returns = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    lengths = np.array([[4.0, 6.0, 10.0], [4.0, 6.0, 10.0]])
    zeros = np.zeros_like(returns)
    cell = Cell(
        "cartpole",
        None,
        "bc-dt-ppo",
        "paper",
        np.arange(2),
        returns,
        zeros,
        lengths,
        np.array([0.0, 5.0]),
    )
    ends = cell.interaction()
    np.testing.assert_array_equal(ends, [[4, 10, 20], [9, 15, 25]])
    np.testing.assert_array_equal(budget_means(returns, ends, 10), [1.5, 1.0])
    np.testing.assert_array_equal(budget_means(returns, ends, 15), [1.5, 1.5])
    assert np.isnan(budget_means(returns, ends, 3)).all()
    np.testing.assert_array_equal(np.isnan(budget_means(returns, ends, 22)), [True, False])
    # A run that lacks its last episode (NaN) ends where its last one did.
    short = lengths.copy()
    short[1, 2] = np.nan
    partial = replace(cell, lengths=short).interaction()
    assert np.isnan(partial[1, 2]) and partial[1, 1] == 15
    # The table's budgets: a quarter, a half and all of the shortest run's 20 steps. By 5 steps
    # run 2 has no episode; by 10 the runs' means are 1.5 and 1; by 20, 2 and 1.5.
    table = interaction_table([cell], "cartpole", "paper")
    assert table.header[3:] == ["first 5 steps", "first 10 steps", "first 20 steps"]
    assert table.rows[0][3] == "-"
    assert [row.split(" ")[0] for row in table.rows[0][4:]] == ["1.25", "1.75"]


def test_the_step_axis_and_the_budget_of_the_learning_runs():
    # Runs of episodes ending at steps 4, 10, 20 (values 1, 2, 3) and, after a warm start of
    # 5 steps, 9, 15, 25: by step 3 neither has ended one; by 9 the first's is 1 and the
    # second's 1; by 12, 2 and 1; by 22 the first has stopped (NaN), the second holds 2; by
    # 25 the second's last, 3.
    values = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    ends = np.array([[4.0, 10.0, 20.0], [9.0, 15.0, 25.0]])
    got = at_steps(values, ends, np.array([3.0, 9.0, 12.0, 22.0, 25.0]))
    np.testing.assert_array_equal(got, [[np.nan, 1, 2, np.nan, np.nan], [np.nan, 1, 1, 2, 3]])
    short = ends.copy()
    short[1, 2] = np.nan  # a run that lacks its last episode ends with the one before
    np.testing.assert_array_equal(at_steps(values, short, np.array([15.0, 16.0]))[1], [2, np.nan])
    # The budget: the shortest run's total over the methods that learn; a DT agent's shorter
    # runs do not set it, unless no method learns.
    lengths = np.diff(ends, prepend=0.0, axis=1)
    learner = Cell("cartpole", None, "ppo", "paper", np.arange(2), values, values, lengths)
    dt = replace(learner, method="dt", lengths=lengths / 10)
    assert interaction_budget([learner, dt]) == 20.0
    assert interaction_budget([dt]) == 2.0
    # rliable's scores at equal interaction: within the 20 steps, the first run's episodes
    # 1-3 (mean 2), the second's 1-2 (mean 1.5), normalised by cart pole's return range; a
    # method whose warm start used the whole budget is left out.
    from dtguided.analysis.report import _scores

    low, high = return_range("cartpole")
    warm = replace(learner, method="bc-dt-ppo", pretrain_steps=np.array([20.0, 20.0]))
    scores = _scores([learner, warm], equal_interaction=True)
    assert list(scores) == ["ppo"]
    np.testing.assert_allclose(scores["ppo"][:, 0], (np.array([2.0, 1.5]) - low) / (high - low))


@pytest.mark.slow
def test_a_committed_studys_report_is_rebuilt_byte_for_byte_from_its_cells(tmp_path):
    """The DQN study's committed cells (``results/dqn/cells``) give back its committed report:
    the archive keeps every number the report reads, and the report is a pure function of it."""
    from pathlib import Path

    from dtguided.analysis.report import write_report

    study = Path(__file__).resolve().parents[1] / "results" / "dqn"
    shutil.copytree(study / "cells", tmp_path / "cells")
    write_report(tmp_path, extra=report_sections())
    assert (tmp_path / "report.md").read_text() == (study / "report.md").read_text()


def test_returns_a_float32_sum_rounds_past_the_range_still_normalise():
    from dtguided.analysis.report import checked_range

    capped = np.full((2, 3), -1.00003)  # an 8x8 maze's capped episode, summed in float32
    cell = Cell("maze", 8, "ppo", "paper", np.arange(2), capped, np.zeros_like(capped))
    assert checked_range([cell], "maze") == ((-1.0, 1.0), "")
    below = replace(cell, returns=np.full((2, 3), -1.01))
    assert checked_range([below], "maze")[0] is None


@pytest.mark.slow
def test_returns_outside_the_declared_range_refuse_the_normalised_aggregates(tmp_path, monkeypatch):
    """A problem that declares (0, 1) while its returns reach -1 would get an IQM below 0 and
    an optimality gap above 1: the report refuses its aggregates and gains, and says why."""
    from dtguided.analysis import report

    rng = np.random.default_rng(2)
    baseline = rng.uniform(-1.0, 0.0, (8, 60))
    with Store(tmp_path) as store:
        store.write_cell(_cell("dt-ppo", baseline + 0.5))
        store.write_cell(_cell("ppo", baseline))
    monkeypatch.setattr(report, "return_range", lambda problem: (0.0, 1.0))
    with Store(tmp_path, read_only=True) as store:
        sections = {s.title: s for s in build(store, tmp_path, report_sections())}
    reason = "outside its declared return range [0, 1]"
    aggregates = sections["Aggregate statistics with rliable (paper)"]
    assert aggregates.tables == [] and any(reason in text for text in aggregates.text)
    claims = sections["The headline claims (paper)"]
    assert claims.tables[0].rows[0][2] == "-" and any(reason in text for text in claims.text)
