"""DQN and DT-guided DQN: the core against hand-computed values, and the cold start fixed."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import paper_runs

from dtguided.algos import dqn
from dtguided.algos.methods.dqn import epsilon_greedy_logits
from dtguided.algos.methods.dt_dqn import DTGuidedDQN
from dtguided.algos.train import train
from dtguided.guidance.utilities import stateless


def _linear_q(weights: np.ndarray) -> dict:
    """A Q-network that is one linear layer (no hidden layer): Q(s) = s @ W."""
    return {"q": [{"w": jnp.asarray(weights, jnp.float32), "b": jnp.zeros(weights.shape[1])}]}


def test_the_zoos_settings_on_cart_pole_and_the_compact_ones_elsewhere():
    from dtguided.algos import configure
    from dtguided.problems import get_problem

    zoo = dqn.DQNConfig()
    assert (zoo.hidden, zoo.gradient_steps, zoo.train_freq, zoo.learning_rate) == (
        (256, 256),
        128,
        256,
        2.3e-3,
    )
    assert dqn.DQNConfig(hidden=(64, 64), gradient_steps=64) == dqn.COMPACT
    for method in ("dqn", "dt-dqn", "dt-dqn-boltzmann"):
        assert configure(method, get_problem("cartpole")).dqn == zoo
        assert configure(method, get_problem("maze")).dqn == dqn.COMPACT
        assert configure(method, get_problem("doorkey")).dqn == dqn.COMPACT
    assert configure("dt-dqn", get_problem("cartpole+inverted@1")).dqn == zoo


def test_td_target_and_huber_loss_by_hand():
    target = _linear_q(np.array([[1.0, 2.0], [0.0, -1.0]]))
    batch = dqn.Replay(
        obs=jnp.array([[1.0, 0.0], [0.0, 1.0]]),
        action=jnp.array([1, 0]),
        reward=jnp.array([0.5, 1.0]),
        next_obs=jnp.array([[1.0, 1.0], [2.0, 0.0]]),
        terminal=jnp.array([False, True]),
        position=(),
        size=(),
    )
    # next Q: [1, 1] -> max 1; [2, 4] -> max 4, but terminal
    np.testing.assert_allclose(dqn.td_targets(target, batch, 0.9), [0.5 + 0.9 * 1.0, 1.0])
    online = _linear_q(np.array([[3.0, 0.2], [0.0, 0.0]]))
    # Q(s, a): s0 a1 -> 0.2 (error 1.2: linear part 1.2 - 0.5); s1 a0 -> 0.0 (error 1.0: 0.5)
    expected = np.mean([1.2 - 0.5, 0.5 * 1.0**2])
    assert float(dqn.loss(online, target, batch, 0.9)) == pytest.approx(expected, rel=1e-6)


@pytest.mark.slow
def test_the_ring_buffer_wraps_around_and_samples_filled_slots():
    replay = dqn.empty_replay(5, (1,), jnp.float32)

    def put(replay, values):
        values = jnp.asarray(values, jnp.float32)
        n = len(values)
        return dqn.add(
            replay, values[:, None], jnp.arange(n), values, values[:, None], jnp.zeros(n, bool)
        )

    replay = put(replay, [1, 2, 3])
    assert int(replay.position) == 3 and int(replay.size) == 3
    drawn = dqn.sample(replay, jax.random.key(0), 200)
    assert set(np.asarray(drawn.reward).tolist()) == {1.0, 2.0, 3.0}  # never an empty slot
    replay = put(replay, [4, 5, 6, 7])  # 6 and 7 overwrite the oldest, 1 and 2
    assert int(replay.position) == 2 and int(replay.size) == 5
    np.testing.assert_array_equal(replay.reward, [6, 7, 3, 4, 5])
    drawn = dqn.sample(replay, jax.random.key(1), 500)
    assert set(np.asarray(drawn.reward).tolist()) == {3.0, 4.0, 5.0, 6.0, 7.0}
    np.testing.assert_array_equal(drawn.obs[:, 0], drawn.reward)  # whole transitions


def test_epsilon_follows_sb3s_schedule():
    config = dqn.DQNConfig(learning_starts=1000, exploration_steps=8000, exploration_final_eps=0.04)
    values = [float(dqn.epsilon(config, t)) for t in (0, 999, 1000, 4000, 8000, 20000)]
    np.testing.assert_allclose(
        values, [1.0, 1.0, 1 - 0.96 / 8, 1 - 0.96 / 2, 0.04, 0.04], rtol=1e-6
    )


def test_epsilon_greedy_logits_are_the_mixture():
    q = jnp.array([0.1, 0.9, 0.3])
    explore = jnp.array([0.5, 0.25, 0.25])
    probs = jax.nn.softmax(epsilon_greedy_logits(q, jnp.float32(0.2), explore))
    np.testing.assert_allclose(probs, [0.2 * 0.5, 0.8 + 0.2 * 0.25, 0.2 * 0.25], rtol=1e-6)


@pytest.mark.slow
def test_the_target_network_follows_sb3s_interval():
    """Copied at the first update after each multiple of the interval, kept otherwise."""
    config = dqn.DQNConfig(
        train_freq=4,
        gradient_steps=1,
        batch_size=2,
        learning_starts=0,
        buffer_size=8,
        target_update_interval=10,
        hidden=(),
    )
    params = dqn.init_q_network(0, 2, 2, ())
    state = dqn.DQNState(
        params,
        jax.tree.map(jnp.zeros_like, params),
        dqn.make_optimizer(config).init(params),
        dqn.empty_replay(8, (2,), jnp.float32),
    )
    rollout = (
        jnp.ones((4, 2)),
        jnp.zeros(4, jnp.int32),
        jnp.ones(4),
        jnp.ones((4, 2)),
        jnp.zeros(4, bool),
    )
    synced = []
    for steps in (4, 8, 12, 16, 20, 24):
        before = state.params
        state = dqn.update(state, *rollout, jax.random.key(steps), steps, config)
        synced.append(
            all(
                jnp.array_equal(a, b)
                for a, b in zip(jax.tree.leaves(state.target), jax.tree.leaves(before), strict=True)
            )
        )
    assert synced == [False, False, True, False, True, False]  # 10 in (8, 12], 20 in (16, 20]


def test_dt_dqn_explores_from_the_prior():
    """Exploration draws from w * p_DT + (1 - w) * uniform: at w = 1 and epsilon = 1 (before
    learning starts) the agent is the DT agent."""
    utility = stateless(lambda obs, params: jnp.array([2.0, 0.0]), name="left")
    method = DTGuidedDQN(utility=utility)
    q = jnp.array([0.0, 1.0])
    logits, weight = method.acting_logits(q, jnp.array([2.0, 0.0]), jnp.int32(0), jnp.int32(0))
    p_dt = jax.nn.softmax(jnp.array([2.0, 0.0]) / 0.5)
    np.testing.assert_allclose(jax.nn.softmax(logits), p_dt, rtol=1e-5)
    assert float(weight) == 1.0
    boltzmann = DTGuidedDQN(utility=utility, fusion="boltzmann", tau=0.5)
    logits, _ = boltzmann.acting_logits(q, jnp.array([2.0, 0.0]), jnp.int32(5000), jnp.int32(0))
    expected = q / 0.5 + 0.5 * jnp.log(p_dt)
    np.testing.assert_allclose(logits, expected, rtol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("problem, variant, margin", [("cartpole", None, 10.0), ("maze", 5, 0.1)])
def test_dt_dqn_starts_better_than_dqn(problem, variant, margin):
    """DT-guided DQN's first 50 episodes beat DQN's over 8 seeds by at least ``margin`` in
    mean return (cart pole: DQN about 22, DT-guided about 42; the 5x5 maze's returns are in
    [-1, 1]: on gym-maze's mazes with the compact settings DQN 0.33, DT-guided 0.48; the margin
    was 0.2 on the harder perfect mazes, where DQN starts lower)."""
    seeds = range(8)
    first = {}
    for name in ("dqn", "dt-dqn"):
        runs = paper_runs(problem, name, seeds, 50, variant)
        first[name] = train(runs).returns.mean()
    assert first["dt-dqn"] - first["dqn"] > margin, first
