"""What a problem's designer states is what every method, the DT agent included, acts on."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from dtguided.algos import configure
from dtguided.experiments.jobs import Job, cell_key, prior_notices
from dtguided.guidance import Knowledge, Prior
from dtguided.guidance.priors import near_uniform_notice, sharpness, temperature_for
from dtguided.problems import get_problem

RESULTS = Path(__file__).resolve().parents[1] / "results"


class _Sharp:
    """A problem whose designer chose T = 0.05 (its utility's gaps are small)."""

    def knowledge(self, preset: str) -> Knowledge:
        return Knowledge(get_problem("cartpole").knowledge(preset).utility, Prior("softmax", 0.05))


def test_the_dt_agent_acts_from_the_problems_prior_as_the_methods_that_fuse_it():
    for method in ("dt", "dt-ppo", "kl-ppo", "bc-dt-ppo"):
        assert configure(method, _Sharp(), "paper").prior == Prior("softmax", 0.05), method


def test_the_authors_maze_keeps_its_dt_agents_softmax_beside_the_linear_fusion():
    maze = get_problem("maze")
    assert configure("dt-ppo", maze, "original-code").prior == Prior("linear")
    assert configure("dt", maze, "original-code").prior == Prior("softmax", 0.5)


def test_the_paper_problems_dt_cells_keep_their_keys():
    """The committed DT cells of both paper problems are the cells this code would run: the
    DT agent's configuration did not move on them."""
    stored = {path.name.rsplit("-", 1)[1] for path in (RESULTS / "paper" / "cells").iterdir()}
    for problem, variant in (("cartpole", None), ("maze", 3), ("maze", 8)):
        variants = (variant,) if variant is None else (3, 4, 5, 6, 7, 8)
        job = Job(problem, "dt", "paper", variants, (variant,), tuple(range(100)), 500)
        assert cell_key(job, variant).hash in stored, (problem, variant)


def test_decisiveness_by_hand_and_the_temperature_that_restores_it():
    gaps = np.array([[0.0, 0.125, 0.25, 0.375]])  # a utility whose actions differ a little
    best = math.exp(0.75) / (1 + math.exp(0.25) + math.exp(0.5) + math.exp(0.75))  # T = 0.5
    assert sharpness(Prior("softmax", 0.5), gaps) == pytest.approx((best - 0.25) / 0.75)
    assert sharpness(Prior("softmax", 1e-3), gaps) == pytest.approx(1.0)
    one_best = np.array([[0.125, 0.0, 0.0, 0.0]])
    assert near_uniform_notice(Prior("softmax", 0.5), one_best, "mine") is not None
    suggested = temperature_for(one_best)
    assert sharpness(Prior("softmax", suggested), one_best) == pytest.approx(0.5, abs=1e-3)
    tied = np.array([[1.0, 1.0, 0.0, 0.0]])  # two best actions: at most 1/3 decisive
    assert sharpness(Prior("softmax", temperature_for(tied)), tied) == pytest.approx(1 / 6)
    assert temperature_for(np.zeros((3, 4))) is None  # flat: no temperature helps
    assert "flat on these states" in near_uniform_notice(Prior(), np.zeros((3, 4)), "flat")


def test_a_near_uniform_prior_is_named_before_training_and_a_decisive_one_is_not():
    """The paper's 8x8 maze at T = 0.5 is close to uniform on its first observations (its
    distances differ little between neighbouring cells); the 3x3 maze and cart pole are not."""

    def notices(problem: str, variants: tuple, method: str = "dt") -> list[str]:
        job = Job(problem, method, "paper", variants, variants, (0, 1, 2, 3), 1)
        return prior_notices(job)

    (eight,) = notices("maze", (3, 8))
    assert eight.startswith("dt on maze8 (paper): p_DT is close to uniform")
    assert "temperature of about" in eight
    assert notices("maze", (3,)) == notices("cartpole", (None,)) == []
    assert notices("maze", (8,), "ppo") == []  # a method without a prior


def test_the_sb3_heuristic_warns_once_about_a_near_uniform_prior():
    pytest.importorskip("stable_baselines3")
    from dtguided.integrations.sb3 import Heuristic

    heuristic = Heuristic(lambda obs: np.tile([0.125, 0.0, 0.0, 0.0], (len(obs), 1)))
    with pytest.warns(UserWarning, match="close to uniform"):
        heuristic.log_prior(np.zeros((2, 3)), 4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        heuristic.log_prior(np.zeros((2, 3)), 4)
