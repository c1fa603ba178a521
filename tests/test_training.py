"""Training end to end: PPO learns, guidance helps early, and seeds determine the numbers.

Statistical claims are checked over 8 seeds with the margins stated in each test; the paper's
values (Fig. 2) are about 22 (PPO) and 49 (DT-guided PPO) at the first episode of cart pole.
"""

from __future__ import annotations

import numpy as np
import pytest

from dtguided.algos import AgentConfig, train
from dtguided.analysis.statistics import phase_means
from dtguided.envs import Maze
from dtguided.experiments.problems import make_problem
from dtguided.guidance import maze_utility

SEEDS = list(range(8))


def _train(problem, kind, episodes, seeds=SEEDS, **agent):
    config = AgentConfig(kind, utility=problem.utility, **agent)
    return train(problem.env, config, seeds, problem.params_for(seeds), episodes)


@pytest.fixture(scope="module")
def cartpole_runs():
    problem = make_problem("cartpole")
    return {kind: _train(problem, kind, 500) for kind in ("ppo", "dt-ppo")}


def test_ppo_learns_cartpole(cartpole_runs):
    _, last = phase_means(cartpole_runs["ppo"].returns)
    assert (last >= 95).sum() >= 6, last


def test_guidance_beats_ppo_early_on_cartpole(cartpole_runs):
    ppo, _ = phase_means(cartpole_runs["ppo"].returns)
    guided, _ = phase_means(cartpole_runs["dt-ppo"].returns)
    assert guided.mean() - ppo.mean() >= 10.0, (guided.mean(), ppo.mean())


def test_guidance_weight_decays_from_one_to_zero(cartpole_runs):
    weights = cartpole_runs["dt-ppo"].weights
    assert np.all(weights[:, 0] > 0.99) and np.all(weights[:, -1] == 0.0)
    assert np.all(np.diff(weights, axis=1) <= 0)
    assert np.all(cartpole_runs["ppo"].weights == 0.0)


def test_guidance_beats_ppo_early_on_a_5x5_maze():
    problem = make_problem("maze", 5)
    ppo, _ = phase_means(_train(problem, "ppo", 50).returns)
    guided, _ = phase_means(_train(problem, "dt-ppo", 50).returns)
    assert guided.mean() - ppo.mean() >= 0.2, (guided.mean(), ppo.mean())


def test_dt_agent_on_cartpole_sits_near_the_paper():
    dt = _train(make_problem("cartpole"), "dt", 50).returns
    assert 30 <= dt.mean() <= 60  # the paper's DT curve: about 42


def test_same_seed_same_numbers():
    problem = make_problem("cartpole")
    a = _train(problem, "dt-ppo", 30, seeds=[3, 4])
    b = _train(problem, "dt-ppo", 30, seeds=[3, 4])
    for field in ("returns", "lengths", "weights", "end_steps"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_a_run_does_not_depend_on_its_batch():
    problem = make_problem("cartpole")
    alone = _train(problem, "dt-ppo", 30, seeds=[5])
    batch = _train(problem, "dt-ppo", 30, seeds=[1, 5, 9])
    np.testing.assert_array_equal(alone.returns[0], batch.returns[1])
    np.testing.assert_array_equal(alone.weights[0], batch.weights[1])


def test_maze_sizes_share_one_program_without_changing_runs():
    env = Maze(8)
    agent = AgentConfig("dt-ppo", utility=maze_utility(walls="learned"))
    mixed = train(env, agent, [0, 1], [env.params(3, 0), env.params(6, 1)], 10)
    alone = train(Maze(3), agent, [0], [Maze(3).params(3, 0)], 10)
    np.testing.assert_array_equal(mixed.lengths[0], alone.lengths[0])
    assert mixed.lengths[1].max() <= 10 * 36


def test_bad_training_arguments():
    problem = make_problem("cartpole")
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        _train(problem, "ppo", 0)
    with pytest.raises(ValueError, match="unknown agent"):
        AgentConfig("sarsa")
