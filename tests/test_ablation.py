"""The temperature and decay ablation: its settings as arms of DT-guided PPO, and its report
section's table and heat maps on cells whose every number is known."""

from __future__ import annotations

import numpy as np
import pytest

from dtguided.analysis.results import Cell
from dtguided.experiments.jobs import configured
from dtguided.problems import get_problem
from dtguided.studies import get_study
from dtguided.studies.ablation import DECAYS, TEMPERATURES, Setting, arms, settings


def test_the_settings_are_arms_of_dt_guided_ppo():
    every = settings()
    assert len(every) == len(TEMPERATURES) * len(DECAYS) + len(DECAYS)  # linear: no T
    assert Setting("softmax", 0.25, 5_000).arm == "dt-ppo+T0.25-decay5000"
    changes = arms()["dt-ppo+linear-decay40000"]
    method = configured(get_problem("maze"), "dt-ppo", "paper", tuple(changes.items()))
    assert (method.prior.kind, method.schedule.kind, method.schedule.steps) == (
        "linear",
        "linear",
        40_000,
    )
    assert method.utility.name == "maze-euclidean" and method.distillation == 0.3
    spec = get_study("ablation").spec("full", problems=["cartpole"])
    assert len(spec.seeds) == 20 and spec.episodes == 500
    problem = get_problem("cartpole")
    assert spec.methods_on(problem, None) == ("ppo", *arms())


def _cell(method: str, returns: np.ndarray) -> Cell:
    seeds = np.arange(returns.shape[0])
    return Cell("cartpole", None, method, "paper", seeds, returns, np.zeros_like(returns))


@pytest.mark.slow
def test_the_section_on_known_cells(tmp_path):
    """PPO returns 0 for the first 50 episodes and 1 after; softmax T = 0.5 with the 10,000-step
    decay returns 1 for the first 50 episodes and 3 after; the linear prior with 2,500 steps 2
    throughout."""
    import pandas as pd

    runs, episodes = 6, 100
    ppo = np.concatenate([np.zeros((runs, 50)), np.ones((runs, 50))], axis=1)
    late = np.concatenate([np.ones((runs, 50)), np.full((runs, 50), 3.0)], axis=1)
    cells = [
        _cell("ppo", ppo),
        _cell("dt-ppo+T0.5-decay10000", late),
        _cell("dt-ppo+linear-decay2500", np.full((runs, episodes), 2.0)),
    ]
    study = get_study("ablation")
    assert study.sections(cells[:1], pd.DataFrame(), "paper", tmp_path) == []
    (section,) = study.sections(cells, pd.DataFrame(), "paper", tmp_path)
    (table,) = section.tables
    assert table.caption.startswith(
        "PPO on the same seeds: first 50 0.00 [0.00, 0.00], last 50 1.00 [1.00, 1.00]."
    )
    assert table.rows == [
        ["softmax", "0.5", "10,000", "1.00 [1.00, 1.00]", "3.00 [3.00, 3.00]", "0.00 [0.00, 0.00]"],
        ["linear", "-", "2,500", "2.00 [2.00, 2.00]", "2.00 [2.00, 2.00]", "0.00 [0.00, 0.00]"],
    ]
    (figure,) = section.figures
    assert figure.exists() and figure.name == "ablation-cartpole-paper.png"
