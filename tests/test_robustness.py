"""The robustness study's pieces: problems with a corrupted utility (``NAME+KIND@LEVEL``),
the study's grid, and the report's cost-of-a-wrong-utility tables on known returns."""

from __future__ import annotations

import numpy as np
import pytest
from test_report import _cell

from dtguided import cli
from dtguided.algos import configure
from dtguided.analysis.report import build
from dtguided.analysis.results import Cell
from dtguided.analysis.robustness import FIGURE_MEASURES, robustness_figures, robustness_grids
from dtguided.experiments.grid import count_cells, jobs
from dtguided.experiments.store import Store
from dtguided.problems import get_problem
from dtguided.problems.problem import find_problem
from dtguided.studies import get_study, report_sections


def test_a_corrupted_problem_is_its_base_with_every_presets_utility_corrupted():
    maze, wrong = get_problem("maze"), get_problem("maze+inverted@1.0")
    assert wrong is get_problem("maze+inverted@1")  # one instance per corruption
    assert (wrong.name, wrong.cell_name(5)) == ("maze+inverted@1", "maze5+inverted@1")
    assert wrong.label == "Maze, inverted utility (P = 1)"
    assert (wrong.return_range, wrong.variants, wrong.version) == (
        maze.return_range,
        maze.variants,
        maze.version,
    )
    for preset in ("paper", "original-code"):
        true, bad = maze.knowledge(preset), wrong.knowledge(preset)
        assert bad.utility.name == f"{true.utility.name}/inverted@1"
        assert (bad.fusion_prior, bad.dt_action) == (true.fusion_prior, true.dt_action)
    env = wrong.env((5,))
    np.testing.assert_array_equal(
        wrong.params(env, 5, 3).openings, maze.params(maze.env((5,)), 5, 3).openings
    )
    assert configure("dt-ppo", wrong).utility.name == "maze-euclidean/inverted@1"
    with pytest.raises(ValueError, match="'wrong-goal' moves a goal"):
        get_problem("cartpole+wrong-goal@1")
    with pytest.raises(ValueError, match="nothing to corrupt"):
        get_problem("cartpole+none")
    with pytest.raises(ValueError, match=r"unknown problem 'corridor'.*NAME\+KIND@LEVEL"):
        get_problem("corridor+inverted@1")
    assert find_problem("corridor+inverted@1") is None


def test_the_robustness_grid_runs_only_the_methods_a_corruption_changes():
    quick = get_study("robustness").spec("quick")
    assert dict(quick.problems) == {
        "cartpole": (None,),
        "cartpole+inverted@1": (None,),
        "maze": (3,),
        "maze+inverted@1": (3,),
    }
    assert count_cells(quick) == 14  # 4 methods on each true problem, 3 (not PPO) corrupted
    full = get_study("robustness").spec("full")
    assert {name for name in full.problems if name.startswith("cartpole+")} == {
        f"cartpole+{c}"
        for c in (
            "inverted@0.75",
            "inverted@1",
            "shuffled@0.5",
            "shuffled@1",
            "noisy@0.5",
            "noisy@1",
        )
    }  # no wrong-goal: cart pole has no goal to move
    assert full.problems["maze+wrong-goal@1"] == (5,)
    ran = {(job.problem, job.method) for job in jobs(full)}
    assert ("maze", "ppo") in ran and ("maze+inverted@1", "ppo") not in ran
    assert ("maze+inverted@1", "pbrs-ppo") in ran
    assert ("maze+noisy@1", "pbrs-ppo") not in ran  # a noisy utility has no range to read
    assert ("maze+noisy@1", "mask-ppo") not in ran  # ... and marks no impossible action
    assert ("maze", "mask-ppo") in ran and ("cartpole", "mask-ppo") not in ran
    # Cells that would repeat another (``CorruptedProblem.repeats``) are not run: masking reads
    # only the impossible actions, which inverted and wrong-goal keep; PBRS and HuRL only the
    # state value, which shuffled keeps (and cart pole's inverted@1, which is its shuffled@1);
    # on cart pole shuffled@1 is inverted@1 for every method.
    repeats = {("maze+inverted@0.75", "mask-ppo"), ("maze+wrong-goal@1", "mask-ppo")}
    repeats |= {
        (f"{p}+{c}", m)
        for p in ("cartpole", "maze")
        for c in ("shuffled@0.5", "shuffled@1")
        for m in ("pbrs-ppo", "hurl-ppo")
    }
    repeats |= {("cartpole+inverted@1", "pbrs-ppo"), ("cartpole+inverted@1", "hurl-ppo")}
    repeats |= {("cartpole+shuffled@1", m) for m in ("dt", "dt-ppo", "jsrl-ppo", "bc-dt-ppo")}
    assert not repeats & ran
    assert {("cartpole+inverted@1", "dt-ppo"), ("maze+shuffled@1", "dt-ppo")} <= ran
    assert count_cells(full) == 107
    with pytest.raises(ValueError, match=r"would repeat its cell on cartpole\+inverted@1"):
        get_study("robustness").spec("full", problems=["cartpole+shuffled@1"], methods=["dt"])
    sized = get_study("robustness").spec(
        "full", problems=["maze+shuffled@1"], variants={"maze": (3, 4)}
    )
    assert dict(sized.problems) == {"maze+shuffled@1": (3, 4)}
    assert "ppo" not in sized.methods  # a study's own method that runs nowhere is left out
    with pytest.raises(ValueError, match="reads no utility"):
        get_study("robustness").spec("quick", problems=["cartpole+inverted@1"], methods=["ppo"])


@pytest.mark.slow
def test_the_cost_tables_on_known_returns(tmp_path):
    """Maze 5, 10 runs of 100 episodes: PPO returns 0 throughout; DT-guided PPO 0.5 with the
    true utility and -0.5 inverted for the first 50 episodes, 0.5 after; with the adaptive
    schedule 0.46 with the true utility and 0 inverted; Mask PPO 0.7 with the true utility,
    the cell its inverted one would repeat (shown as that one, marked so)."""
    from dataclasses import replace

    inverted = np.concatenate([np.full((10, 50), -0.5), np.full((10, 50), 0.5)], axis=1)

    def wrong(method, returns):
        cell = _cell(method, returns)
        return replace(cell, key=replace(cell.key, problem="maze+inverted@1"))

    with Store(tmp_path) as store:
        store.write_cell(_cell("ppo", np.zeros((10, 100))))
        store.write_cell(_cell("dt-ppo", np.full((10, 100), 0.5)))
        store.write_cell(wrong("dt-ppo", inverted))
        store.write_cell(_cell("dt-ppo-adaptive", np.full((10, 100), 0.46)))
        store.write_cell(wrong("dt-ppo-adaptive", np.zeros((10, 100))))
        store.write_cell(_cell("mask-ppo", np.full((10, 100), 0.7)))
    with Store(tmp_path, read_only=True) as store:
        sections = build(store, tmp_path, report_sections())
    section = next(s for s in sections if s.title.startswith("What a wrong utility costs"))
    goals, *tables = section.tables
    # 0.46 of the fixed schedule's 0.5 over PPO's 0: 92% kept; inverted, the adaptive
    # schedule's last 50 (0) is within PPO's interval ([0, 0]), the fixed one's (0.5) is not.
    assert goals.rows == [
        [
            "maze5",
            "92% [92%, 92%]: met",
            "0.00 [0.00, 0.00]",
            "0.00 (within; +0.00 [+0.00, +0.00])",
            "0.50 (outside; +0.50 [+0.50, +0.50])",
        ]
    ]
    cost = {t.caption.split(":")[0]: t for t in tables}
    assert tables[0].header == [
        "corruption",
        "DT-guided PPO",
        "DT-guided PPO (adaptive)",
        "Mask PPO",
    ]
    # all episodes: a mean of 0 against the true utility's 0.5; first 50: -0.5 against PPO's 0
    flat = "-0.46 [-0.46, -0.46]"  # the adaptive schedule: 0 under the corruption, 0.46 not
    zero, same = "+0.00 [+0.00, +0.00]", " (= the true utility)"
    mask = "+0.70 [+0.70, +0.70]" + same  # Mask PPO's 0.7 against PPO's 0
    assert cost["Maze (maze5), all episodes"].rows == [
        ["`inverted@1`", "-0.50 [-0.50, -0.50]", flat, zero + same]
    ]
    assert cost["Maze (maze5), first 50"].rows == [
        ["`inverted@1`", "-0.50 [-0.50, -0.50]", zero, mask]
    ]
    last = [t for t in tables if t.caption.startswith("Maze (maze5), last 50")]
    assert [t.rows for t in last] == [
        [["`inverted@1`", zero, flat, zero + same]],
        [["`inverted@1`", "+0.50 [+0.50, +0.50]", zero, mask]],
    ]
    # The corrupted maze has its own section; rliable's aggregates leave it out.
    assert any(s.title.startswith("Maze, inverted utility (P = 1)") for s in sections)
    aggregate = next(s for s in sections if s.title.startswith("Aggregate"))
    assert not any("inverted" in t.header[0] for t in aggregate.tables)


def test_the_cost_heat_maps_on_known_returns(tmp_path):
    """The returns of the cost tables' test: each method's difference from PPO (0), with the
    true utility in the first row; Mask PPO's inverted cell is its true one's (it would repeat
    it); a column per method but PPO, and a figure per task."""
    seeds, zeros = np.arange(10), np.zeros((10, 100))
    inverted = np.concatenate([np.full((10, 50), -0.5), np.full((10, 50), 0.5)], axis=1)

    def cell(problem, method, returns):
        return Cell(problem, 5, method, "paper", seeds, returns, zeros)

    cells = [
        cell("maze", "ppo", zeros),
        cell("maze", "dt-ppo", zeros + 0.5),
        cell("maze+inverted@1", "dt-ppo", inverted),
        cell("maze", "dt-ppo-adaptive", zeros + 0.46),
        cell("maze+inverted@1", "dt-ppo-adaptive", zeros),
        cell("maze", "mask-ppo", zeros + 0.7),
    ]
    [(base, variant, grids, rows, methods)] = robustness_grids(cells, "paper")
    assert (base, variant, rows) == ("maze", 5, ["true utility", "inverted@1"])
    assert methods == ["dt-ppo", "dt-ppo-adaptive", "mask-ppo"]
    whole, last = (grids[measure] for measure, _, _ in FIGURE_MEASURES)
    np.testing.assert_allclose(whole, [[0.5, 0.46, 0.7], [0.0, 0.0, 0.7]])
    np.testing.assert_allclose(last, [[0.5, 0.46, 0.7], [0.5, 0.0, 0.7]])
    [figure] = robustness_figures(cells, "paper", tmp_path)
    assert figure == tmp_path / "robustness-maze5-paper.png" and figure.stat().st_size > 0


@pytest.mark.slow
def test_reproduce_the_robustness_study_on_a_tiny_grid(tmp_path, capsys):
    out = tmp_path / "robust"
    argv = [
        "reproduce",
        "--study",
        "robustness",
        "--problems",
        "maze+inverted@1",
        "--sizes",
        "3",
        "--agents",
        "dt,dt-ppo-adaptive",
        "--seeds",
        "2",
        "--episodes",
        "3",
        "--out",
        str(out),
    ]
    assert cli.main(argv) == 0
    report = (out / "report.md").read_text()
    assert "## Maze, inverted utility (P = 1) (paper)" in report
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["reproduce", "--problems", "maze+upside-down", "--out", str(tmp_path / "x")])
    assert exit_info.value.code == 2
    assert "unknown utility corruption 'upside-down'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_a_corrupted_problems_cell_is_train_with_the_corrupted_utility():
    """The grid's cell of ``maze+inverted@1`` and ``dtguided train --utility-corruption
    inverted`` on the maze are one training program: the same returns, bit for bit."""
    from dataclasses import replace

    from dtguided.algos import train

    maze, wrong = get_problem("maze"), get_problem("maze+inverted@1")
    method = configure("dt-ppo-adaptive", maze)
    by_option = replace(method, utility=maze.utility_named(f"{method.utility.name}/inverted@1"))
    seeds = (0, 1)  # the tiny robustness grid's runs: its program, compiled once
    grid = train(wrong.runs(configure("dt-ppo-adaptive", wrong), seeds, 3, (3,)))
    option = train(maze.runs(by_option, seeds, 3, (3,)))
    np.testing.assert_array_equal(grid.returns, option.returns)
    np.testing.assert_array_equal(grid.guidance_weights, option.guidance_weights)
