"""The Gymnasium environments: env_checker, and the same trajectories as the JAX envs."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dtguided  # noqa: F401 (registers the ids)
from dtguided.envs import CartPole, Maze
from dtguided.envs.wrappers import CartPoleEnv


@pytest.mark.filterwarnings("ignore:.*infinity.*")
@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [("dtguided/CartPole-v0", {}), ("dtguided/Maze-v1", {"size": 5, "maze_seed": 2})],
)
def test_check_env(env_id, kwargs):
    check_env(gym.make(env_id, **kwargs).unwrapped, skip_render_check=False)


def _jax_trajectory(env, params, seed, actions):
    """The functional env stepped with the key sequence the wrapper documents (jitted, as the
    wrapper is: XLA's fused arithmetic can differ from eager mode in the last bit)."""
    step = jax.jit(env.step)
    key = jax.random.key(seed)
    key, reset_key = jax.random.split(key)
    obs, state = jax.jit(env.reset)(reset_key, params)
    out = [np.asarray(obs)]
    for action in actions:
        key, step_key = jax.random.split(key)
        ts = step(step_key, state, jnp.int32(action), params)
        out.append((np.asarray(ts.obs), float(ts.reward), bool(ts.terminated), bool(ts.truncated)))
        state = ts.state
        if ts.terminated or ts.truncated:
            break
    return out


def _gym_trajectory(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for action in actions:
        obs, reward, terminated, truncated, _ = env.step(int(action))
        out.append((obs, reward, terminated, truncated))
        if terminated or truncated:
            break
    return out


@pytest.mark.parametrize("seed", [0, 7])
def test_cartpole_trajectories_match_the_jax_env(seed):
    actions = np.random.default_rng(seed).integers(0, 2, 150)
    ours = _gym_trajectory(gym.make("dtguided/CartPole-v0"), seed, actions)
    reference = _jax_trajectory(CartPole(), CartPole().default_params(), seed, actions)
    assert len(ours) == len(reference)
    np.testing.assert_array_equal(ours[0], reference[0])
    for a, b in zip(ours[1:], reference[1:], strict=True):
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:] == b[1:]


def test_maze_is_the_same_maze_and_trajectory():
    env = gym.make("dtguided/Maze-v1", size=6, maze_seed=11)
    np.testing.assert_array_equal(env.unwrapped.params.openings, Maze(6).params(6, 11).openings)
    actions = np.random.default_rng(0).integers(0, 4, 400)
    ours = _gym_trajectory(env, 3, actions)
    reference = _jax_trajectory(Maze(6), Maze(6).params(6, 11), 3, actions)
    assert len(ours) == len(reference)
    for a, b in zip(ours[1:], reference[1:], strict=True):
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:] == pytest.approx(b[1:])
    assert env.observation_space.contains(ours[-1][0])


def test_maze_v0_is_the_perfect_maze_and_v1_gym_mazes():
    for version, generator in (("v0", "perfect"), ("v1", "gym-maze")):
        env = gym.make(f"dtguided/Maze-{version}", size=6, maze_seed=11)
        expected = Maze(6, generator).params(6, 11).openings
        np.testing.assert_array_equal(env.unwrapped.params.openings, expected)


def test_renderings():
    maze = gym.make("dtguided/Maze-v1", size=4, maze_seed=0, render_mode="ansi")
    maze.reset(seed=0)
    text = maze.render()
    assert text.count("\n") == 2 * 4 and "A" in text and "E" in text
    picture = gym.make("dtguided/Maze-v1", size=4, render_mode="rgb_array")
    picture.reset(seed=0)
    frame = picture.render()
    assert frame.dtype == np.uint8 and frame.shape == (97, 97, 3)
    cart = gym.make("dtguided/CartPole-v0", render_mode="rgb_array")
    cart.reset(seed=0)
    assert cart.render().shape == (200, 300, 3)
    with pytest.raises(ValueError, match="render_mode must be one of"):
        CartPoleEnv(render_mode="human")


def test_bad_actions_and_order():
    env = gym.make("dtguided/Maze-v1", size=3).unwrapped
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="invalid action 7"):
        env.step(7)
