"""Property-based tests (hypothesis): environment, prior and fusion invariants over random
inputs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from dtguided.algos import DTGuidedPPO
from dtguided.algos.networks import init_actor_critic
from dtguided.algos.ppo import policy_logits
from dtguided.envs import CartPole, Maze
from dtguided.guidance import Prior, constant
from dtguided.problems import cartpole_utility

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


def _softmax64(x: np.ndarray) -> np.ndarray:
    z = np.exp(x - x.max())
    return z / z.sum()


def _prior64(u: np.ndarray, temperature: float) -> np.ndarray:
    """p_DT = softmax(U / T) in float64, floored at 1e-10 as log p_DT is (LOG_FLOOR)."""
    return np.maximum(_softmax64(u / temperature), 1e-10)


@st.composite
def guided_decisions(draw):
    """Network logits and utilities over 2..6 actions, a weight in [0, 1], a temperature."""
    n = draw(st.integers(2, 6))
    values = st.lists(st.floats(-10, 10), min_size=n, max_size=n).map(np.asarray)
    return draw(values), draw(values), draw(st.floats(0.0, 1.0)), draw(st.floats(0.1, 5.0))


def _network_with_logits(logits: np.ndarray):
    """A network whose actor outputs ``logits`` on every observation (zero last weights)."""
    params = init_actor_critic(0, 2, len(logits))
    last = {"w": jnp.zeros_like(params["actor"][-1]["w"]), "b": jnp.asarray(logits, jnp.float32)}
    return {**params, "actor": [*params["actor"][:-1], last]}


def _fused(logits, u, w, temperature) -> np.ndarray:
    """The distribution the engine's DT-guided PPO acts from at guidance weight ``w``."""
    # The utility's values are handed to decide(); the utility itself is not called.
    method = DTGuidedPPO(
        cartpole_utility, Prior("softmax", temperature), constant(w), update_guidance="stored"
    )
    params, obs = _network_with_logits(logits), jnp.zeros(2)
    decision = method.decide(params, obs, jnp.asarray(u, jnp.float32), 0, 0, 0, ())
    assert float(decision.weight) == np.float32(w)
    # With the term stored as acted with, the update recomputes the same logits from it.
    np.testing.assert_array_equal(policy_logits(params, obs, decision.guidance), decision.logits)
    return np.exp(np.asarray(jax.nn.log_softmax(decision.logits), dtype=np.float64))


@given(guided_decisions())
def test_fused_policy_is_the_normalised_product_of_network_and_prior(decision):
    logits, u, w, temperature = decision
    product = _softmax64(logits) * _prior64(u, temperature) ** w  # paper section 3.3
    np.testing.assert_allclose(
        _fused(logits, u, w, temperature), product / product.sum(), atol=2e-6
    )


@given(guided_decisions())
def test_full_weight_on_a_uniform_network_is_the_prior(decision):
    _, u, _, temperature = decision
    p_dt = _prior64(u, temperature)
    fused = _fused(np.zeros_like(u), u, 1.0, temperature)
    np.testing.assert_allclose(fused, p_dt / p_dt.sum(), atol=2e-6)
