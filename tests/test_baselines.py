"""The comparison agents: FPER by hand, TL's transfer, behaviour cloning, and the presets."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dtguided.algos import AgentConfig
from dtguided.algos.fper import (
    INITIAL_PRIORITY,
    FPERConfig,
    fresh_replay,
    importance_weights,
    probabilities,
    reprioritise,
)
from dtguided.algos.imitation import train_imitation
from dtguided.algos.networks import critic_value
from dtguided.algos.ppo import rollout_batch
from dtguided.algos.train import env_step, init_run, train
from dtguided.algos.transfer import train_transfer
from dtguided.analysis.statistics import phase_means
from dtguided.envs import Maze
from dtguided.experiments.presets import PRESETS, make_agent
from dtguided.experiments.problems import make_problem
from dtguided.guidance import Prior

SEEDS = list(range(8))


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


def test_se_ppo_trains_with_prioritized_replay():
    problem = make_problem("cartpole")
    agent = make_agent("se-ppo", problem)
    assert agent.ppo.n_epochs == 20
    result = train(problem.env, agent, [0, 1, 2, 3], problem.params_for([0, 1, 2, 3]), 300)
    _, last = phase_means(result.returns)
    # Random play scores about 22; SE PPO's curve (paper Fig. 2) is near 75 by episode 200.
    assert last.mean() >= 80, last


def test_tl_ppo_pretrains_on_3x3_and_continues_from_those_weights():
    env = Maze(6)
    agent = make_agent("tl-ppo", make_problem("maze", 6))
    transfer = train_transfer(env, agent, SEEDS, [env.params(6, s) for s in SEEDS], 3)
    reached = transfer.pretrain.returns[:, -20:] > 0
    assert reached.mean() > 0.5, reached.mean()
    # Re-running the target phase from the pretrained learners alone gives the same numbers.
    again = train(
        env, agent, SEEDS, [env.params(6, s) for s in SEEDS], 3, initial=transfer.pretrain.learners
    )
    np.testing.assert_array_equal(again.returns, transfer.target.returns)
    fresh = train(env, agent, SEEDS, [env.params(6, s) for s in SEEDS], 3)
    assert not np.array_equal(fresh.returns, transfer.target.returns)


@pytest.fixture(scope="module")
def cartpole_imitation(tmp_path_factory):
    import os

    os.environ["DTGUIDED_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    problem = make_problem("cartpole")
    agent = make_agent("il-ppo", problem)
    return train_imitation(problem.env, agent, SEEDS, problem.params_for(SEEDS), 50)


def test_behaviour_cloning_agrees_with_the_expert(cartpole_imitation):
    assert np.all(cartpole_imitation.agreement >= 0.95), cartpole_imitation.agreement


def test_il_ppo_reports_its_warm_start_cost(cartpole_imitation):
    from dtguided.algos.imitation import DEMO_EPISODES

    # Demonstrations are whole expert episodes (the expert balances to the cap of 100 steps).
    assert np.all(cartpole_imitation.demo_steps == DEMO_EPISODES * 100)
    assert cartpole_imitation.pretrain_seconds > 0


def test_il_ppo_beats_ppo_early_on_cartpole(cartpole_imitation):
    problem = make_problem("cartpole")
    ppo = train(problem.env, AgentConfig("ppo"), SEEDS, problem.params_for(SEEDS), 50)
    il, _ = phase_means(cartpole_imitation.target.returns)
    base, _ = phase_means(ppo.returns)
    assert il.mean() - base.mean() >= 20, (il.mean(), base.mean())


def test_expert_rollouts_act_with_the_expert(shortest_paths):
    from dataclasses import replace

    from dtguided.algos.imitation import shortest_path_table, table_expert
    from dtguided.algos.train import stack_runs

    env = Maze(5)
    params = [env.params(5, s) for s in (0, 1)]
    agent = replace(
        make_agent("il-ppo", make_problem("maze", 5), "original-code"), behaviour=table_expert
    )
    tables = stack_runs([jnp.asarray(shortest_path_table(p)) for p in params])
    result = train(env, agent, [0, 1], params, 4, expert=tables)
    for run, p in enumerate(params):
        path = shortest_paths(np.asarray(p.openings))[(4, 4)]
        assert list(result.lengths[run]) == [len(path)] * 4


def _diff(a: AgentConfig, b: AgentConfig) -> set[str]:
    def flat(agent):
        return {
            "utility": agent.utility.name if agent.utility else None,
            "prior": agent.prior,
            "schedule": agent.schedule,
            "dt_action": agent.dt_action,
            "imitation": agent.imitation,
            **{f"ppo.{k}": v for k, v in vars(agent.ppo).items()},
            **{f"fper.{k}": v for k, v in vars(agent.fper).items()},
        }

    fa, fb = flat(a), flat(b)
    return {k for k in fa if fa[k] != fb[k]}


@pytest.mark.parametrize(
    ("env", "kind", "expected"),
    [
        ("cartpole", "ppo", {"ppo.bootstrap_truncation"}),
        ("cartpole", "dt-ppo", {"ppo.bootstrap_truncation", "schedule"}),
        ("cartpole", "dt", {"dt_action"}),
        ("cartpole", "il-ppo", {"ppo.bootstrap_truncation", "imitation"}),
        ("maze", "dt-ppo", {"ppo.bootstrap_truncation", "schedule", "utility", "prior"}),
        ("maze", "dt", {"utility"}),
        ("maze", "tl-ppo", {"ppo.bootstrap_truncation"}),
        (
            "maze",
            "se-ppo",
            {"ppo.bootstrap_truncation", "fper.priority", "fper.importance_weights"},
        ),
    ],
)
def test_presets_change_exactly_their_knobs(env, kind, expected):
    problem = make_problem(env, 5)
    paper, original = make_agent(kind, problem, "paper"), make_agent(kind, problem, "original-code")
    assert _diff(paper, original) == expected
    if "prior" in expected:
        assert original.prior == Prior("linear")
    if "utility" in expected:
        assert original.utility.name == "maze-manhattan-learned-walls"


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown preset 'sb3'"):
        make_agent("ppo", make_problem("cartpole"), "sb3")


def test_original_code_treats_truncation_as_termination():
    problem = make_problem("cartpole")
    params = problem.env.default_params()
    returns = {}
    for preset in PRESETS:
        agent = make_agent("ppo", problem, preset)
        state = init_run(0, problem.env, params, agent, 5)
        state = state._replace(env_state=state.env_state._replace(time=jnp.int32(99)))
        next_state, transition = env_step(state, problem.env, params, agent)
        assert bool(transition.done) and bool(transition.truncated)
        rollout = jax.tree.map(lambda x: x[None], transition)
        batch = rollout_batch(rollout, state.learner.params, next_state.obs, agent.ppo)
        returns[preset] = float(batch.returns[0])
        bootstrap = 0.99 * float(critic_value(state.learner.params, transition.next_obs))
    assert returns["original-code"] == pytest.approx(1.0)
    assert returns["paper"] == pytest.approx(1.0 + bootstrap, rel=1e-5)
    assert abs(bootstrap) > 1e-4  # the two presets really differ here
