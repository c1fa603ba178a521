"""Corrupted utilities against hand-computed values: each corruption's rule, inverted twice is
the identity, the same seed gives the same draws and another seed others, and the command
line's flags."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import corridor_maze

from dtguided import cli
from dtguided.envs.maze import MOVES
from dtguided.guidance.corruption import (
    IMPOSSIBLE,
    STATE_VALUE,
    Corruption,
    corrupt,
    corrupt_values,
    keeps,
    parse,
    state_key,
)
from dtguided.guidance.corruption import VALUES as ACTION_VALUES
from dtguided.guidance.heuristic import state_value
from dtguided.guidance.priors import Prior
from dtguided.guidance.utilities import stateless
from dtguided.problems import get_problem
from dtguided.problems.maze import EXIT_UTILITY

VALUES = jnp.array([0.1, -0.3, 0.7, 0.2])
OBS = jnp.array([1.5, -2.0])
KEY = jax.random.key(7)


def _fixed(obs, params):
    del params
    return jnp.array([0.1, -0.3, 0.7, 0.2]) + 0.0 * obs[0]


FIXED = stateless(_fixed, "fixed", range=(-1.0, 1.0))


def test_inverted_scales_by_one_minus_twice_the_level():
    for level, scale in ((1.0, -1.0), (0.5, 0.0), (0.25, 0.5), (0.0, 1.0)):
        out = corrupt_values(Corruption("inverted", level), VALUES, KEY, OBS)
        np.testing.assert_allclose(out, scale * np.asarray(VALUES), rtol=1e-6)
    once = corrupt(FIXED, Corruption("inverted"))
    twice = corrupt(once, Corruption("inverted"))
    belief = twice.run_belief(None, 3)
    np.testing.assert_array_equal(twice(belief, OBS, None), FIXED((), OBS, None))
    assert once.range == (-1.0, 1.0) and corrupt(FIXED, Corruption("inverted", 0.25)).range == (
        -0.5,
        0.5,
    )


@pytest.mark.slow
def test_shuffled_permutes_the_actions_of_a_share_of_the_states():
    full = corrupt_values(Corruption("shuffled", 1.0), VALUES, KEY, OBS)
    assert sorted(np.asarray(full).tolist()) == sorted(np.asarray(VALUES).tolist())
    # The permutation is the one drawn from the state's key (hand-derived here).
    _, permute_key = jax.random.split(state_key(KEY, OBS))
    order = np.asarray(jax.random.permutation(permute_key, 4))
    if np.array_equal(order, np.arange(4)):  # never the identity: rolled by one instead
        order = np.roll(order, 1)
    np.testing.assert_array_equal(full, np.asarray(VALUES)[order])
    # Two actions: every shuffled state has them swapped.
    pair = corrupt_values(Corruption("shuffled", 1.0), jnp.array([1.0, 2.0]), KEY, OBS)
    np.testing.assert_array_equal(pair, [2.0, 1.0])
    np.testing.assert_array_equal(
        corrupt_values(Corruption("shuffled", 0.0), VALUES, KEY, OBS), VALUES
    )
    # At level 0.3, about 30% of 400 states are permuted (binomial: 3 standard deviations).
    states = jax.random.normal(jax.random.key(1), (400, 2))
    shuffle = jax.vmap(lambda o: corrupt_values(Corruption("shuffled", 0.3), VALUES, KEY, o))
    changed = np.any(np.asarray(shuffle(states)) != np.asarray(VALUES), axis=1)
    assert abs(changed.mean() - 0.3) < 3 * np.sqrt(0.3 * 0.7 / 400)


def test_noisy_adds_gaussian_noise_of_the_level_times_the_states_spread():
    out = corrupt_values(Corruption("noisy", 0.5), VALUES, KEY, OBS)
    draw_key, _ = jax.random.split(state_key(KEY, OBS))
    noise = np.asarray(jax.random.normal(draw_key, (4,)))
    np.testing.assert_allclose(out, np.asarray(VALUES) + 0.5 * 1.0 * noise, rtol=1e-6)  # spread 1
    flat = jnp.zeros(4)
    np.testing.assert_array_equal(corrupt_values(Corruption("noisy", 1.0), flat, KEY, OBS), flat)


def test_a_corruption_is_fixed_per_state_and_seed_and_differs_between_seeds():
    noisy = corrupt(FIXED, Corruption("noisy", 1.0))
    same = [noisy(noisy.run_belief(None, 11), OBS, None) for _ in range(2)]
    np.testing.assert_array_equal(*same)
    other = noisy(noisy.run_belief(None, 12), OBS, None)
    assert not np.allclose(same[0], other)
    elsewhere = noisy(noisy.run_belief(None, 11), OBS + 1.0, None)
    assert not np.allclose(same[0], elsewhere)


def test_the_maze_utility_by_its_corrupted_name_keeps_its_belief_and_walls():
    maze = get_problem("maze")
    utility = maze.utility_named("maze-manhattan-learned-walls/inverted@1")
    assert utility.name == "maze-manhattan-learned-walls/inverted@1" and utility.learns
    plain = maze.utility_named("maze-manhattan-learned-walls")
    env = maze.env((4,))
    params = maze.params(env, 4, 0)
    belief, base = utility.run_belief(params, 0), plain.init(params)
    obs = jnp.array([0.0, 0.0])
    np.testing.assert_allclose(utility(belief, obs, params), -plain(base, obs, params))
    with pytest.raises(ValueError, match="unknown utility corruption 'upside-down'"):
        maze.utility_named("maze-euclidean/upside-down")


@pytest.mark.slow
def test_train_with_an_inverted_utility_and_the_flags_errors(capsys):
    assert (
        cli.main(
            [
                "train",
                "--env",
                "maze",
                "--maze-size",
                "3",
                "--agent",
                "dt",
                "--utility-corruption",
                "inverted",
                "--seeds",
                "2",
                "--episodes",
                "3",
            ]
        )
        == 0
    )
    # The inverted DT agent walks into walls (utility 0 now beats every open move's negative).
    assert "first 3 episodes: -1.000" in capsys.readouterr().out
    for argv, message in (
        (["--agent", "ppo", "--utility-corruption", "noisy"], "does not apply to ppo"),
        (["--agent", "dt", "--corruption-level", "0.3"], "needs --utility-corruption"),
        (["--agent", "dt", "--utility-corruption", "noisy", "--corruption-level", "2"], "[0, 1]"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            cli.main(["train", "--env", "maze", *argv])
        assert exit_info.value.code == 2
        assert message in capsys.readouterr().err


def test_a_corruption_of_a_corruption_draws_per_seed_too():
    twice = corrupt(corrupt(FIXED, Corruption("noisy", 1.0)), Corruption("inverted", 0.25))
    first, second = (twice(twice.run_belief(None, seed), OBS, None) for seed in (1, 2))
    assert not np.allclose(first, second)


@pytest.mark.slow
def test_a_noisy_run_gives_the_same_numbers_alone_and_in_a_batch():
    from dtguided.algos import configure, train

    maze = get_problem("maze")
    method = configure("dt", maze)
    method = type(method)(maze.utility_named("maze-euclidean/noisy@0.5"), dt_action="sample")
    together = train(maze.runs(method, (0, 1, 2, 3, 4), 12, (4,)))
    alone = train(maze.runs(method, (3,), 12, (4,)))
    np.testing.assert_array_equal(together.returns[3], alone.returns[0])
    assert len({tuple(r) for r in together.returns}) > 1
    plain = train(maze.runs(configure("dt", maze), (3,), 12, (4,)))
    assert not np.array_equal(plain.returns[0], alone.returns[0])


@pytest.mark.slow
def test_wrong_goal_aims_every_maze_utility_at_a_cell_the_level_away(shortest_paths):
    """Hand-worked on the corridor maze (at level 1 the goal is (1, 2), 7 moves from the exit);
    level 0 is the exit itself: the true utility; on random mazes the goal's distance from the
    exit is round(P * D) by BFS (the independent reference), the same for the same seed."""
    maze, params = get_problem("maze"), corridor_maze()
    at_start = jnp.array([0, 0])
    u = maze.utility_named("maze-euclidean/wrong-goal@1")
    # From (0, 0): N and W are walls; E leads to (1, 0), 2 from (1, 2); S to (0, 1), sqrt 2.
    # The shortest path to (1, 2) is S S E: 3 moves from here, 2 after S, 4 after E.
    np.testing.assert_allclose(
        u(u.run_belief(params, 0), at_start, params), [0, 1 / np.sqrt(2), 1 / 2, 0], rtol=1e-6
    )
    perfect = maze.utility_named("maze-shortest-path/wrong-goal@1")
    np.testing.assert_array_equal(
        perfect(perfect.run_belief(params, 0), at_start, params), [-3, -2, -4, -3]
    )
    learned = maze.utility_named("maze-manhattan-learned-walls/wrong-goal@1")
    belief = learned.run_belief(params, 0)  # no walls known yet: only the border
    np.testing.assert_allclose(
        learned(belief, at_start, params), [0, 1 / 2.001, 1 / 2.001, 0], rtol=1e-6
    )
    for name in maze.utilities():
        true, zero = maze.utilities()[name], maze.utility_named(f"{name}/wrong-goal@0")
        for cell in ([0, 0], [1, 1], [2, 1]):
            obs = jnp.array(cell)
            np.testing.assert_array_equal(
                zero(zero.run_belief(params, 5), obs, params),
                true(true.run_belief(params, 5), obs, params),
            )
    env = maze.env((6,))
    aimed = maze.utility_named  # the goal is where a move earns EXIT_UTILITY
    spread = 0
    for maze_seed in (0, 1):
        params = maze.params(env, 6, maze_seed)
        from_exit = shortest_paths(np.asarray(params.openings)[:6, :6], start=(5, 5))
        farthest = max(len(path) for path in from_exit.values())
        for level in (0.3, 0.5, 0.7, 1.0):
            goals = set()
            utility = aimed(f"maze-euclidean/wrong-goal@{level}")
            for seed in range(8):
                table = np.asarray(utility.run_belief(params, seed))
                y, x, a = np.argwhere(table == EXIT_UTILITY)[0]
                goal = (int(x + MOVES[a][0]), int(y + MOVES[a][1]))
                assert len(from_exit[goal]) == round(level * farthest), (seed, level, goal)
                again = aimed(f"maze-euclidean/wrong-goal@{level}").run_belief(params, seed)
                np.testing.assert_array_equal(table, again)  # the same seed, the same goal
                goals.add(goal)
            spread = max(spread, len(goals))
    assert spread > 1  # where several cells are that far, the seeds draw different ones


@pytest.mark.slow
def test_wrong_goal_trains_on_a_maze_and_doorkey_and_is_refused_where_there_is_no_goal(capsys):
    argv = ["train", "--agent", "dt", "--utility-corruption", "wrong-goal", "--seeds", "2"]
    assert cli.main([*argv, "--env", "maze", "--maze-size", "3", "--episodes", "3"]) == 0
    assert "first 3 episodes:" in capsys.readouterr().out
    assert cli.main([*argv, "--env", "doorkey", "--episodes", "2"]) == 0
    assert "first 2 episodes:" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:
        cli.main([*argv, "--env", "cartpole", "--episodes", "3"])
    assert exit_info.value.code == 2
    assert "'wrong-goal' moves a goal that cartpole's utilities do not have" in (
        capsys.readouterr().err
    )
    with pytest.raises(ValueError, match="moves a problem's goal"):
        corrupt(FIXED, Corruption("wrong-goal"))


def test_what_a_corruption_keeps_by_rule():
    """``keeps``: by hand, per corruption and what a method reads of its utility."""
    table = {
        "inverted@1": {IMPOSSIBLE},
        "inverted@0.75": {IMPOSSIBLE},
        "inverted@0.5": set(),  # flat: no impossible action is marked any more
        "shuffled@0.5": {STATE_VALUE},
        "shuffled@1": {STATE_VALUE},
        "noisy@0.5": set(),
        "wrong-goal@1": {IMPOSSIBLE},
        "noisy@0": {ACTION_VALUES, STATE_VALUE, IMPOSSIBLE},  # level 0: the true utility
    }
    for corruption, kept in table.items():
        for reading in (ACTION_VALUES, STATE_VALUE, IMPOSSIBLE):
            assert keeps(parse(corruption), reading) == (reading in kept), (corruption, reading)


def _on_every_cell(utility, params, seed):
    """The utility's values at every cell of the maze, ``[cells, actions]``, for a run of
    ``seed`` (its corruption's and its wrong goal's draws)."""
    size = int(params.size)
    cells = jnp.array([(x, y) for y in range(size) for x in range(size)])
    belief = utility.run_belief(params, seed)
    return jax.vmap(lambda obs: utility(belief, obs, params))(cells)


@pytest.mark.slow
def test_what_keeps_says_a_corruption_keeps_it_keeps_on_the_maze_and_cart_pole():
    """Against the true utility's own values: the impossible actions (what masking reads) under
    ``inverted`` and ``wrong-goal``, the state value (what PBRS and HuRL read, under both
    priors) under ``shuffled``, on every cell of two 5x5 mazes, with both walls' utilities;
    and that ``noisy``, which keeps neither, changes both. Cart pole's ``shuffled@1`` gives
    bit for bit ``inverted@1``'s values on 500 random states."""
    maze = get_problem("maze")
    env = maze.env((5,))
    priors = (Prior(), Prior("linear"))
    for name in ("maze-euclidean", "maze-manhattan-learned-walls"):
        true = maze.utilities()[name]
        for maze_seed, run in ((0, 3), (1, 4)):
            params = maze.params(env, 5, maze_seed)
            values = _on_every_cell(true, params, run)
            for corruption in ("inverted@0.75", "inverted@1", "wrong-goal@0.5", "wrong-goal@1"):
                wrong = maze.utility_named(f"{name}/{corruption}")
                np.testing.assert_array_equal(
                    wrong.impossible(_on_every_cell(wrong, params, run)), true.impossible(values)
                )
            for corruption in ("shuffled@0.5", "shuffled@1", "noisy@0.5"):
                wrong = maze.utility_named(f"{name}/{corruption}")
                bad = _on_every_cell(wrong, params, run)
                assert not np.array_equal(bad, values)  # it does change the values
                for prior in priors:
                    kept = state_value(bad, prior, true, (0.0, 1000.0))
                    same = state_value(values, prior, true, (0.0, 1000.0))
                    if corruption.startswith("shuffled"):
                        np.testing.assert_allclose(kept, same, rtol=1e-6, atol=1e-4)
                    else:
                        assert np.max(np.abs(kept - same)) > 0.1
            noisy = maze.utility_named(f"{name}/noisy@0.5")
            assert noisy.impossible is None  # a noisy zero no longer marks a wall
    cartpole = get_problem("cartpole")
    states = jax.random.uniform(jax.random.key(0), (500, 4), minval=-0.3, maxval=0.3)
    for preset in ("paper", "original-code"):
        utility = cartpole.knowledge(preset).utility
        swapped, negated = (corrupt(utility, parse(c)) for c in ("shuffled@1", "inverted@1"))
        assert swapped.range == negated.range
        for seed in (0, 7):
            np.testing.assert_array_equal(
                jax.vmap(lambda s, u=swapped, k=seed: u(u.run_belief(None, k), s, None))(states),
                jax.vmap(lambda s, u=negated, k=seed: u(u.run_belief(None, k), s, None))(states),
            )
    assert cartpole.same_corruptions == (("shuffled@1", "inverted@1"),)
