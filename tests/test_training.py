"""Training end to end: PPO learns, guidance helps early, and seeds determine the numbers.

Statistical claims are checked over 8 seeds with the margins stated in each test; the paper's
values (Fig. 2) are about 22 (PPO) and 49 (DT-guided PPO) at the first episode of cart pole.
"""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from conftest import paper_runs

from dtguided import cli
from dtguided.algos import DT, DTGuidedPPO, Runs, get_method, train
from dtguided.algos.train import MIN_BATCH_VARIABLE, _batch_size, compile_iteration, min_batch
from dtguided.analysis.statistics import phase_means
from dtguided.envs import Maze
from dtguided.problems import maze_utility

SEEDS = range(8)


@pytest.fixture(scope="module")
def cartpole_runs():
    return {kind: train(paper_runs("cartpole", kind, SEEDS, 500)) for kind in ("ppo", "dt-ppo")}


@pytest.mark.slow
def test_ppo_learns_cartpole(cartpole_runs):
    _, last = phase_means(cartpole_runs["ppo"].returns)
    assert (last >= 95).sum() >= 6, last


@pytest.mark.slow
def test_guidance_beats_ppo_early_on_cartpole(cartpole_runs):
    ppo, _ = phase_means(cartpole_runs["ppo"].returns)
    guided, _ = phase_means(cartpole_runs["dt-ppo"].returns)
    assert guided.mean() - ppo.mean() >= 10.0, (guided.mean(), ppo.mean())


@pytest.mark.slow
def test_guidance_weight_decays_from_one_to_zero(cartpole_runs):
    weights = cartpole_runs["dt-ppo"].guidance_weights
    assert np.all(weights[:, 0] > 0.99) and np.all(weights[:, -1] == 0.0)
    assert np.all(np.diff(weights, axis=1) <= 0)
    assert np.all(cartpole_runs["ppo"].guidance_weights == 0.0)


@pytest.mark.slow
def test_guidance_beats_ppo_early_on_a_5x5_maze():
    ppo, _ = phase_means(train(paper_runs("maze", "ppo", SEEDS, 50, variant=5)).returns)
    guided, _ = phase_means(train(paper_runs("maze", "dt-ppo", SEEDS, 50, variant=5)).returns)
    assert guided.mean() - ppo.mean() >= 0.2, (guided.mean(), ppo.mean())


@pytest.mark.slow
def test_dt_agent_on_cartpole_sits_near_the_paper():
    dt = train(paper_runs("cartpole", "dt", SEEDS, 50)).returns
    assert 30 <= dt.mean() <= 60  # the paper's DT curve: about 42


@pytest.mark.slow
def test_same_seed_same_numbers():
    a = train(paper_runs("cartpole", "dt-ppo", [1, 5, 9], 30))
    b = train(paper_runs("cartpole", "dt-ppo", [1, 5, 9], 30))
    for field in ("returns", "lengths", "guidance_weights", "end_steps"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


@pytest.mark.slow
def test_a_run_does_not_depend_on_its_batch():
    alone = train(paper_runs("cartpole", "dt-ppo", [5], 30))
    batch = train(paper_runs("cartpole", "dt-ppo", [1, 5, 9], 30))
    np.testing.assert_array_equal(alone.returns[0], batch.returns[1])
    np.testing.assert_array_equal(alone.guidance_weights[0], batch.guidance_weights[1])


@pytest.mark.slow
def test_maze_sizes_share_one_program_without_changing_runs():
    method = DTGuidedPPO(maze_utility(walls="learned"))
    env = Maze(8)
    mixed = train(Runs(env, method, [0, 1], [env.params(3, 0), env.params(6, 1)], 10))
    alone = train(Runs(Maze(3), method, [0], [Maze(3).params(3, 0)], 10))
    np.testing.assert_array_equal(mixed.lengths[0], alone.lengths[0])
    assert mixed.lengths[1].max() <= 10 * 36


def test_the_compaction_floor_and_its_variable(monkeypatch):
    assert [_batch_size(n, 4) for n in (1, 3, 4, 5, 9, 33)] == [4, 4, 4, 8, 16, 64]
    assert _batch_size(5, 64) == 64
    monkeypatch.setenv(MIN_BATCH_VARIABLE, "8")
    assert min_batch() == 8
    for bad in ("0", "-2", "four", ""):
        monkeypatch.setenv(MIN_BATCH_VARIABLE, bad)
        with pytest.raises(ValueError, match=MIN_BATCH_VARIABLE):
            min_batch()
    assert cli.main(["list"]) == 2
    monkeypatch.delenv(MIN_BATCH_VARIABLE)
    assert min_batch() == 4


@pytest.mark.slow
def test_compaction_drops_finished_runs_and_changes_none_of_their_records(monkeypatch):
    # The DT agent on four 3x3 mazes and two 8x8 ones: the 3x3 runs finish first, and with the
    # default floor the batch of 6 is compacted to the 4 runs (2 active, 2 finished as padding).
    env = Maze(8)
    params = [env.params(3, s) for s in range(4)] + [env.params(8, s) for s in range(2)]
    runs = Runs(env, DT(maze_utility()), range(6), params, 40)
    sizes = []

    def recording(env, method, state, env_params):
        sizes.append(len(state.log.count))
        return compile_iteration(env, method, state, env_params)

    training = importlib.import_module("dtguided.algos.train")  # the package's train is a function
    monkeypatch.setattr(training, "compile_iteration", recording)
    monkeypatch.setenv(MIN_BATCH_VARIABLE, "64")
    whole = train(runs)
    assert sizes == [6]
    sizes.clear()
    monkeypatch.setenv(MIN_BATCH_VARIABLE, "4")
    compacted = train(runs)
    assert sizes == [6, 4]
    np.testing.assert_array_equal(whole.lengths[:4], compacted.lengths[:4])
    assert compacted.lengths.shape == (6, 40) and (compacted.lengths > 0).all()  # all finished


def test_bad_training_arguments():
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        paper_runs("cartpole", "ppo", SEEDS, 0)
    with pytest.raises(ValueError, match="unknown method 'sarsa'"):
        get_method("sarsa")
