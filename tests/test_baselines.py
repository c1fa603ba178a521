"""The comparison methods: FPER by hand, TL's transfer, behaviour cloning, and the presets."""

from __future__ import annotations

from dataclasses import fields, replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import paper_runs

from dtguided.algos import ILPPO, PPOConfig, configure, train
from dtguided.algos.fper import (
    INITIAL_PRIORITY,
    FPERConfig,
    fresh_replay,
    importance_weights,
    probabilities,
    reprioritise,
)
from dtguided.algos.imitation import DEMO_EPISODES
from dtguided.algos.networks import critic_value
from dtguided.algos.ppo import rollout_batch
from dtguided.algos.presets import PRESETS
from dtguided.algos.train import env_step, init_runs, stack_runs, train_from
from dtguided.analysis.statistics import phase_means
from dtguided.guidance import Prior, Utility
from dtguided.problems import get_problem

SEEDS = range(8)


@pytest.mark.slow
def test_fper_priorities_counts_and_weights_by_hand():
    config = FPERConfig(mu=0.9, alpha=0.6, beta=0.4, eps=0.01)
    replay = fresh_replay(4, config.alpha)
    np.testing.assert_allclose(probabilities(replay), [0.25] * 4)
    # Replay samples 1 and 3 (sample 3 twice) with TD errors -2 and 0.5.
    replay = reprioritise(replay, jnp.array([1, 3]), jnp.array([-2.0, 0.5]), config)
    replay = reprioritise(replay, jnp.array([3]), jnp.array([0.5]), config)
    expected = np.array([INITIAL_PRIORITY, 2 * 0.9 + 0.01, INITIAL_PRIORITY, 0.5 * 0.81 + 0.01])
    np.testing.assert_allclose(replay.priorities, expected, rtol=1e-6)
    np.testing.assert_array_equal(replay.counts, [0, 1, 0, 2])
    scaled = expected**0.6
    np.testing.assert_allclose(probabilities(replay), scaled / scaled.sum(), rtol=1e-6)
    config = FPERConfig(mu=1.0, alpha=0.5, eps=0.0)
    replay = reprioritise(fresh_replay(3, 0.5), jnp.arange(3), jnp.array([1.0, 2.0, 4.0]), config)
    probs = probabilities(replay)
    np.testing.assert_allclose(probs, np.sqrt([1, 2, 4]) / np.sqrt([1, 2, 4]).sum(), rtol=1e-6)
    replay = reprioritise(replay, jnp.array([1, 1]), jnp.array([5.0, 7.0]), config)
    np.testing.assert_array_equal(replay.scaled, replay.priorities**0.5)
    weights = importance_weights(probs, jnp.array([0, 2]), 0.4)
    raw = (3 * np.asarray(probs)) ** -0.4
    np.testing.assert_allclose(weights, raw[[0, 2]] / raw.max(), rtol=1e-6)


def test_fper_with_mu_one_and_alpha_zero_is_uniform():
    config = FPERConfig(mu=1.0, alpha=0.0, eps=0.0)
    replay = reprioritise(fresh_replay(5, 0.0), jnp.array([0, 4]), jnp.array([3.0, 0.1]), config)
    probs = probabilities(replay)
    np.testing.assert_allclose(probs, [0.2] * 5, rtol=1e-6)
    np.testing.assert_allclose(importance_weights(probs, jnp.arange(5), 0.4), [1.0] * 5)


def test_original_code_fper_uses_a_decaying_eps():
    config = FPERConfig(priority="loss", importance_weights=False)
    replay = fresh_replay(3, config.alpha)._replace(draws=jnp.int32(50))
    replay = reprioritise(replay, jnp.array([0]), jnp.array([2.0]), config)
    assert float(replay.priorities[0]) == pytest.approx(2.0 * 0.9 + 0.5, rel=1e-6)


@pytest.mark.slow
def test_se_ppo_trains_with_prioritized_replay():
    runs = paper_runs("cartpole", "se-ppo", [0, 1, 2, 3], 300)
    assert runs.method.ppo.n_epochs == 20
    _, last = phase_means(train(runs).returns)
    # Random play scores about 22; SE PPO's curve (paper Fig. 2) is near 75 by episode 200.
    assert last.mean() >= 80, last


@pytest.mark.slow
def test_tl_ppo_pretrains_on_3x3_and_continues_from_those_weights():
    runs = paper_runs("maze", "tl-ppo", SEEDS, 3, variant=6)
    assert runs.method.pretrain_episodes == 100
    transfer = train(runs)
    # The pretraining by hand: 100 episodes on each seed's 3x3 maze, in the target's env.
    source = tuple(runs.env.params(3, seed) for seed in SEEDS)
    pretrain = train_from(replace(runs, env_params=source, episodes=100))
    reached = pretrain.returns[:, -20:] > 0
    assert reached.mean() > 0.5, reached.mean()
    np.testing.assert_array_equal(transfer.pretrain_steps, pretrain.env_steps)
    # Re-running the target phase from the pretrained learners alone gives the same numbers.
    again = train_from(runs, pretrain.learners)
    np.testing.assert_array_equal(again.returns, transfer.returns)
    fresh = train_from(runs)
    assert not np.array_equal(fresh.returns, transfer.returns)


@pytest.fixture(scope="module")
def cartpole_imitation(tmp_path_factory):
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DTGUIDED_CACHE", str(tmp_path_factory.mktemp("cache")))
        return train(paper_runs("cartpole", "il-ppo", SEEDS, 50))


@pytest.mark.slow
def test_behaviour_cloning_agrees_with_the_expert(cartpole_imitation):
    agreement = cartpole_imitation.notes["agreement"]
    assert agreement.shape == (len(SEEDS),) and np.all(agreement >= 0.95), agreement


@pytest.mark.slow
def test_il_ppo_reports_its_warm_start_cost(cartpole_imitation):
    # Demonstrations are whole expert episodes (the expert balances to the cap of 100 steps).
    assert np.all(cartpole_imitation.pretrain_steps == DEMO_EPISODES * 100)
    assert cartpole_imitation.pretrain_seconds > 0


@pytest.mark.slow
def test_il_ppo_beats_ppo_early_on_cartpole(cartpole_imitation):
    ppo = train(paper_runs("cartpole", "ppo", SEEDS, 50))
    il, _ = phase_means(cartpole_imitation.returns)
    base, _ = phase_means(ppo.returns)
    assert il.mean() - base.mean() >= 20, (il.mean(), base.mean())


def test_the_authors_warm_start_stores_the_experts_action_with_the_learners_log_prob():
    """The expert samples its policy (utilities 5 and -5: action 0 nearly always); the stored
    log-prob is that of the learner's own sample, action 1 with probability softmax(-1, 2)[1]
    = 0.953, whatever the expert did (over 4,000 keys, within 0.01: 3 binomial sd)."""
    import jax
    import jax.numpy as jnp

    from dtguided.algos.method import Decision
    from dtguided.algos.methods.il_ppo import ExpertActs

    logits, utilities = jnp.array([-1.0, 2.0]), jnp.array([5.0, -5.0])
    decision = Decision(logits, jnp.zeros(2), jnp.float32(0.0))
    log_pi = np.asarray(jax.nn.log_softmax(logits))
    keys = jax.random.split(jax.random.key(0), 4000)
    for sample_expert in (True, False):
        acting = ExpertActs(utility=None, sample_expert=sample_expert)

        def step(key, acting=acting):
            action = acting.choose(key, decision, utilities)
            return action, acting.log_prob(key, decision, action)

        actions, stored = map(np.asarray, jax.vmap(step)(keys))
        assert actions.mean() < 0.01  # the expert's action 0
        assert np.isin(stored, log_pi).all()
        assert abs(np.mean(stored == log_pi[1]) - np.exp(log_pi[1])) < 0.01


@pytest.mark.slow
def test_expert_rollouts_act_with_the_expert(shortest_paths):
    method = ILPPO(imitation="expert-rollouts")
    # Two seeds' mazes of sizes 3 and 5, in one 5x5-padded env.
    runs = get_problem("maze").runs(method, (0, 1), 1, variants=(3, 5))
    shortest = [
        len(shortest_paths(np.asarray(p.openings))[(int(p.size) - 1, int(p.size) - 1)])
        for p in runs.env_params
    ]
    warm = method.warm_start(runs)
    # No episode is shorter than the shortest path, so these totals say that every one of the
    # warm start's episodes followed it.
    np.testing.assert_array_equal(warm.steps, DEMO_EPISODES * np.array(shortest))


def _knobs(method) -> dict:
    """A method's fields, its PPO's and FPER's one by one, utilities by their names."""
    knobs = {}
    for field in fields(method):
        value = getattr(method, field.name)
        if isinstance(value, PPOConfig | FPERConfig):
            knobs.update({f"{field.name}.{f.name}": getattr(value, f.name) for f in fields(value)})
        else:
            knobs[field.name] = value.name if isinstance(value, Utility) else value
    return knobs


@pytest.mark.parametrize(
    ("problem", "method", "expected"),
    [
        ("cartpole", "ppo", {"ppo.bootstrap_truncation"}),
        (
            "cartpole",
            "dt-ppo",
            {"ppo.bootstrap_truncation", "schedule", "update_guidance", "distillation"},
        ),
        ("cartpole", "dt", {"dt_action"}),
        ("cartpole", "il-ppo", {"ppo.bootstrap_truncation", "imitation"}),
        (
            "maze",
            "dt-ppo",
            {
                "ppo.bootstrap_truncation",
                "schedule",
                "utility",
                "prior",
                "update_guidance",
                "distillation",
            },
        ),
        ("maze", "dt", {"utility"}),
        ("maze", "tl-ppo", {"ppo.bootstrap_truncation"}),
        (
            "maze",
            "se-ppo",
            {"ppo.bootstrap_truncation", "fper.priority", "fper.importance_weights"},
        ),
    ],
)
def test_presets_change_exactly_their_knobs(problem, method, expected):
    registered = get_problem(problem)
    paper = configure(method, registered, "paper")
    original = configure(method, registered, "original-code")
    assert type(paper) is type(original)
    a, b = _knobs(paper), _knobs(original)
    assert a.keys() == b.keys()
    assert {knob for knob in a if a[knob] != b[knob]} == expected
    if "prior" in expected:
        assert original.prior == Prior("linear")
    if "utility" in expected:
        assert original.utility.name == "maze-manhattan-learned-walls"


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown preset 'sb3'"):
        configure("ppo", get_problem("cartpole"), "sb3")


@pytest.mark.slow
def test_original_code_treats_truncation_as_termination():
    returns = {}
    for preset in PRESETS:
        runs = paper_runs("cartpole", "ppo", [0], 5, preset=preset)
        (params,) = runs.env_params
        state = jax.tree.map(lambda x: x[0], init_runs(runs, stack_runs(runs.env_params)))
        state = state._replace(env_state=state.env_state._replace(time=jnp.int32(99)))
        next_state, transition = env_step(state, runs.env, params, runs.method)
        assert bool(transition.done) and bool(transition.truncated)
        rollout = jax.tree.map(lambda x: x[None], transition)
        batch = rollout_batch(rollout, state.learner.params, next_state.obs, runs.method.ppo)
        returns[preset] = float(batch.returns[0])
        bootstrap = 0.99 * float(critic_value(state.learner.params, transition.next_obs))
    assert returns["original-code"] == pytest.approx(1.0)
    assert returns["paper"] == pytest.approx(1.0 + bootstrap, rel=1e-5)
    assert abs(bootstrap) > 1e-4  # the two presets really differ here
