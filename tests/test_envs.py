"""The JAX environments against independent references: gymnasium's CartPole and a BFS."""

from __future__ import annotations

import random

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dtguided.envs import CartPole, Maze, generate_maze
from dtguided.envs.maze import MOVES, OPPOSITE

cartpole = CartPole()
cartpole_step = jax.jit(cartpole.step)


@pytest.mark.parametrize("seed", range(8))
def test_cartpole_matches_gymnasium_step_for_step(seed):
    params = cartpole.default_params()
    obs, state = cartpole.reset(jax.random.key(seed), params)
    reference = gym.make("CartPole-v1").unwrapped
    reference.gravity = 9.81
    reference.reset(seed=seed)
    reference.state = np.asarray(obs, dtype=np.float64)
    actions = np.random.default_rng(seed).integers(0, 2, 200)
    for t, action in enumerate(actions):
        ref_obs, ref_reward, ref_terminated, _, _ = reference.step(int(action))
        ts = cartpole_step(jax.random.key(0), state, jnp.int32(action), params)
        np.testing.assert_allclose(ts.obs, ref_obs, rtol=1e-4, atol=1e-5)
        assert float(ts.reward) == ref_reward
        assert bool(ts.terminated) == ref_terminated
        assert bool(ts.truncated) == (t + 1 == 100 and not ref_terminated)
        if ts.terminated or ts.truncated:
            break
        state = ts.state
    assert t < 100


def test_cartpole_reset_is_uniform_in_bounds():
    obs = jax.vmap(lambda k: cartpole.reset(k, cartpole.default_params())[0])(
        jax.random.split(jax.random.key(0), 2000)
    )
    assert np.all(np.abs(obs) <= 0.05)
    assert np.all(np.abs(np.asarray(obs).mean(axis=0)) < 0.005)


@pytest.mark.slow
@pytest.mark.parametrize("generator", ["gym-maze", "perfect"])
@pytest.mark.parametrize("size", [2, 3, 5, 8, 12, 16, 32, 64])
def test_generated_mazes_are_connected_and_perfect_or_one_loop_short(
    size, generator, shortest_paths
):
    loops = 0
    for seed in range(10):
        openings = generate_maze(size, seed, generator)
        passages = openings.sum() // 2  # each opening seen from both sides
        assert passages == size * size - 1 or (generator == "gym-maze" and passages == size**2)
        loops += passages == size * size
        assert len(shortest_paths(openings)) == size * size
        for y in range(size):
            for x in range(size):
                for a, (dx, dy) in enumerate(MOVES):
                    if openings[y, x, a]:
                        assert 0 <= x + dx < size and 0 <= y + dy < size
                        assert openings[y + dy, x + dx, OPPOSITE[a]]
    assert (loops > 0) == (generator == "gym-maze")


def _gym_maze_reference(size: int, rng: random.Random) -> np.ndarray:
    """gym-maze's generator as its own data structure describes it, for comparison: a cell's
    bits are the walls broken *into* it, a passage is open if either side's bit is, a cell
    with no bit is unvisited, and the backtracker starts at a random cell."""
    compass = [(0, -1), (1, 0), (0, 1), (-1, 0)]  # gym-maze's order: N, E, S, W
    bits = np.zeros((size, size), dtype=int)  # [x, y]
    start = (rng.randint(0, size - 1), rng.randint(0, size - 1))
    stack = [start]
    while stack:
        x, y = stack.pop()
        fresh = [
            d
            for d, (dx, dy) in enumerate(compass)
            if 0 <= x + dx < size and 0 <= y + dy < size and bits[x + dx, y + dy] == 0
        ]
        if fresh:
            d = rng.choice(fresh)
            bits[x + compass[d][0], y + compass[d][1]] |= 1 << ((d + 2) % 4)
            stack += [(x, y), (x + compass[d][0], y + compass[d][1])]
    openings = np.zeros((size, size, 4), dtype=bool)
    ours = {(0, -1): 0, (0, 1): 1, (1, 0): 2, (-1, 0): 3}  # our action of each move
    for x in range(size):
        for y in range(size):
            for d, (dx, dy) in enumerate(compass):
                if 0 <= x + dx < size and 0 <= y + dy < size:
                    opened = bits[x, y] >> d & 1 or bits[x + dx, y + dy] >> ((d + 2) % 4) & 1
                    openings[y, x, ours[(dx, dy)]] = bool(opened)
    return openings


@pytest.mark.slow
@pytest.mark.parametrize("size", [4, 6, 8])
def test_gym_maze_mazes_have_the_path_lengths_and_loops_of_gym_maze(size, shortest_paths):
    """Over 300 mazes each, the mean shortest path from start to exit and the share of mazes
    with a loop agree with gym-maze's generator within 4 standard errors of the difference
    (the perfect mazes' paths are longer by about 8 of them at size 6)."""
    rng = random.Random(size)

    def stats(mazes):
        mazes = list(mazes)
        paths = [len(shortest_paths(o)[(size - 1, size - 1)]) for o in mazes]
        loops = [o.sum() // 2 == size * size for o in mazes]
        return np.asarray(paths, float), np.asarray(loops, float)

    ours = stats(generate_maze(size, seed) for seed in range(300))
    theirs = stats(_gym_maze_reference(size, rng) for _ in range(300))
    perfect = stats(generate_maze(size, seed, "perfect") for seed in range(300))
    for a, b in zip(ours, theirs, strict=True):
        error = np.sqrt(a.var() / a.size + b.var() / b.size)
        assert abs(a.mean() - b.mean()) < 4 * error + 1e-9
    error = np.sqrt(ours[0].var() / 300 + perfect[0].var() / 300)
    assert perfect[0].mean() - ours[0].mean() > 4 * error


@pytest.mark.parametrize("generator", ["gym-maze", "perfect"])
def test_mazes_are_functions_of_their_seed(generator):
    np.testing.assert_array_equal(generate_maze(6, 3, generator), generate_maze(6, 3, generator))
    distinct = {generate_maze(6, seed, generator).tobytes() for seed in range(10)}
    assert len(distinct) == 10


def test_an_unknown_maze_generator_is_refused():
    with pytest.raises(ValueError, match="unknown maze generator 'kruskal'"):
        generate_maze(5, 0, "kruskal")
    with pytest.raises(ValueError, match="unknown maze generator"):
        Maze(5, "kruskal")


def test_maze_size_out_of_range_is_refused():
    with pytest.raises(ValueError, match="maze size must be in 2"):
        generate_maze(1, 0)


def _run_maze(env, params, actions):
    _, state = env.reset(jax.random.key(0), params)
    steps = []
    for action in actions:
        ts = env.step(jax.random.key(0), state, jnp.int32(action), params)
        steps.append(ts)
        state = ts.state
        if ts.terminated or ts.truncated:
            break
    return steps


@pytest.mark.parametrize("size", [3, 5, 8])
def test_maze_shortest_path_reward_and_termination(size, shortest_paths):
    env = Maze(8)
    params = env.params(size, seed=1)
    path = shortest_paths(np.asarray(params.openings))[(size - 1, size - 1)]
    steps = _run_maze(env, params, path)
    assert len(steps) == len(path)
    assert [bool(s.terminated) for s in steps] == [False] * (len(path) - 1) + [True]
    expected = 1.0 - (len(path) - 1) * 0.1 / size**2
    assert sum(float(s.reward) for s in steps) == pytest.approx(expected, abs=1e-5)


def test_maze_bump_stays_in_place_and_cap_gives_minus_one():
    size = 4
    env = Maze(size)
    params = env.params(size, seed=0)
    steps = _run_maze(env, params, [0] * 1000)  # north from the top row: always a bump
    assert all(np.array_equal(s.obs, [0, 0]) for s in steps)
    assert len(steps) == 10 * size * size == env.episode_cap(params)
    assert bool(steps[-1].truncated) and not bool(steps[-1].terminated)
    assert sum(float(s.reward) for s in steps) == pytest.approx(-1.0, abs=1e-5)


def test_padding_does_not_change_the_maze(shortest_paths):
    small, padded = Maze(5).params(5, 7), Maze(8).params(5, 7)
    np.testing.assert_array_equal(padded.openings[:5, :5], small.openings)
    assert (
        not np.asarray(padded.openings)[5:].any() and not np.asarray(padded.openings)[:, 5:].any()
    )
    # The padding is walled off: from the start, the same 25 cells by the same shortest paths.
    paths = shortest_paths(np.asarray(padded.openings))
    assert paths == shortest_paths(np.asarray(small.openings))
    assert set(paths) == {(x, y) for x in range(5) for y in range(5)}
