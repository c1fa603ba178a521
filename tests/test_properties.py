"""Property-based tests (hypothesis): environment and prior invariants over random inputs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from dtguided.algos.networks import actor_logits, init_actor_critic
from dtguided.algos.ppo import policy_logits
from dtguided.envs import CartPole, Maze
from dtguided.guidance import Prior

settings.register_profile("dtguided", max_examples=40, deadline=None)
settings.load_profile("dtguided")

cartpole, maze = CartPole(), Maze(8)
cart_step = jax.jit(cartpole.step)
maze_step = jax.jit(maze.step)


@given(st.integers(0, 2**31 - 1), st.lists(st.integers(0, 1), min_size=1, max_size=120))
def test_cartpole_state_stays_finite_and_return_is_bounded(seed, actions):
    params = cartpole.default_params()
    _, state = cartpole.reset(jax.random.key(seed), params)
    total = 0.0
    for action in actions:
        ts = cart_step(jax.random.key(0), state, jnp.int32(action), params)
        assert np.all(np.isfinite(ts.obs))
        total += float(ts.reward)
        state = ts.state
        if ts.terminated or ts.truncated:
            break
    assert 0 <= total <= params.max_steps


@given(
    st.integers(2, 8), st.integers(0, 10**6), st.lists(st.integers(0, 3), min_size=1, max_size=300)
)
def test_maze_position_stays_in_grid_and_return_is_bounded(size, seed, actions):
    params = maze.params(size, seed)
    _, state = maze.reset(jax.random.key(0), params)
    total = 0.0
    for action in actions:
        ts = maze_step(jax.random.key(0), state, jnp.int32(action), params)
        assert np.all((np.asarray(ts.obs) >= 0) & (np.asarray(ts.obs) < size))
        total += float(ts.reward)
        state = ts.state
        if ts.terminated or ts.truncated:
            break
    assert -1.0 - 1e-5 <= total <= 1.0


utilities = st.lists(st.floats(-50, 50), min_size=2, max_size=6).map(
    lambda xs: jnp.asarray(xs, jnp.float32)
)


@given(utilities, st.floats(0.01, 10.0), st.sampled_from(["softmax", "linear"]))
def test_priors_are_probability_vectors(u, temperature, kind):
    p = np.exp(np.asarray(Prior(kind, temperature).log_prob(u), dtype=np.float64))
    assert np.all(p >= 0) and abs(p.sum() - 1.0) < 1e-3 + len(p) * 1e-10


@given(utilities)
def test_low_temperature_approaches_argmax(u):
    top_two = np.sort(np.asarray(u))[-2:]
    assume(top_two[1] - top_two[0] >= 0.5)  # a clear best action (ties share the mass)
    p = np.exp(np.asarray(Prior("softmax", 0.01).log_prob(u)))
    assert p[int(np.argmax(np.asarray(u)))] > 0.99


@given(
    st.integers(0, 1000),
    st.lists(st.floats(-1, 1), min_size=4, max_size=4),
    utilities.filter(lambda u: u.shape[0] == 2),
)
def test_weight_zero_leaves_the_network_distribution(seed, obs, u):
    params = init_actor_critic(seed, 4, 2)
    obs = jnp.asarray(obs, jnp.float32)
    guidance = 0.0 * Prior().log_prob(u)
    np.testing.assert_array_equal(policy_logits(params, obs, guidance), actor_logits(params, obs))
