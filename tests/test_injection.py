"""The injection methods' cores against hand-computed cases, PBRS's policy invariance by value
iteration on a small maze, and every method training end to end."""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dtguided.algos import configure, train
from dtguided.algos.acting import Agent
from dtguided.algos.methods.hurl_ppo import mixing, reshaped_reward
from dtguided.algos.methods.jsrl_ppo import (
    Curriculum,
    evaluated,
    guide_share,
    guide_steps,
    measured,
    observe,
    start_curriculum,
    start_horizon,
)
from dtguided.algos.methods.mask_ppo import MASKED_LOGIT, mask_term
from dtguided.algos.methods.pbrs_ppo import shaped_reward
from dtguided.algos.networks import actor_logits, init_actor_critic
from dtguided.algos.ppo import prior_kl
from dtguided.algos.train import env_step, init_runs, iteration, stack_runs
from dtguided.envs.maze import MOVES, Maze, generate_maze
from dtguided.experiments.artifacts import policy_of
from dtguided.guidance.heuristic import state_value, value_scale
from dtguided.guidance.priors import Prior
from dtguided.guidance.schedules import constant
from dtguided.guidance.utilities import stateless
from dtguided.problems import get_problem
from dtguided.problems.cartpole import cartpole_utility
from dtguided.problems.maze import EXIT_UTILITY, maze_utility

INJECTION = ("pbrs-ppo", "hurl-ppo", "jsrl-ppo", "kl-ppo", "mask-ppo", "bc-dt-ppo")


def test_the_state_value_is_the_expected_utility_mapped_onto_the_return_range():
    u = jnp.array([0.2, -0.4])
    p = np.exp([0.4, -0.8]) / np.exp([0.4, -0.8]).sum()  # softmax(U / 0.5)
    expected = 0.0 + (p @ [0.2, -0.4] + 1.0) * 50.0  # cart pole: U in (-1, 1), R in (0, 100)
    assert value_scale(cartpole_utility, (0.0, 100.0)) == 50.0
    value = state_value(u, Prior(), cartpole_utility, (0.0, 100.0))
    np.testing.assert_allclose(value, expected, rtol=1e-6)
    # Past the declared range (a pole beyond the failure angle), clipped to the return range.
    assert float(state_value(jnp.array([-3.0, 3.0]), Prior(), cartpole_utility, (0, 100))) == 100
    with pytest.raises(ValueError, match="declares no range"):
        value_scale(stateless(lambda o, p: o, "bare"), (0.0, 1.0))


@pytest.mark.parametrize("name", ["pbrs-ppo", "hurl-ppo"])
def test_the_potential_spans_one_steps_reward_unless_asked_for_the_return(name):
    cartpole = get_problem("cartpole")
    method = configure(name, cartpole)
    assert (method.potential, method.value_range) == ("reward", (0.0, 1.0))
    u = jnp.array([0.2, -0.4])  # h on the reward's scale is h on the return's / 100 here
    on_reward, _ = method.values(u, u, jnp.bool_(False))
    on_return, _ = replace(method, potential="return").values(u, u, jnp.bool_(False))
    np.testing.assert_allclose(on_reward * 100.0, on_return, rtol=1e-6)
    assert float(on_return) == pytest.approx(
        float(state_value(u, Prior(), cartpole_utility, (0.0, 100.0)))
    )

    # A problem that declares no reward range keeps the return's scale, and says so when asked.
    class Bare(type(cartpole)):
        reward_range = None

    assert configure(name, Bare()).potential == "return"
    with pytest.raises(ValueError, match="declares no reward_range"):
        replace(configure(name, Bare()), potential="reward")
    with pytest.raises(ValueError, match="potential must be one of"):
        replace(method, potential="episode")


@pytest.mark.parametrize("preset", ["paper", "original-code"])
def test_only_a_terminal_next_state_has_potential_zero(preset):
    # Three steps: one that goes on, one truncated by the cap, one terminal.
    method = configure("pbrs-ppo", get_problem("cartpole"), preset)
    u, next_u = jnp.array([[0.1, -0.1]] * 3), jnp.array([[0.3, -0.3]] * 3)
    terminated = jnp.array([False, False, True])
    truncated = jnp.array([False, True, False])
    _, there = jax.vmap(method.values)(u, next_u, terminated)
    h = float(state_value(next_u[0], method.prior, method.utility, method.value_range))
    np.testing.assert_allclose(there, [h, h, 0.0], rtol=1e-6)
    rollout = SimpleNamespace(truncated=truncated)
    # PPO that does not bootstrap truncation (original-code) ends the return there.
    cut = 0.0 if preset == "original-code" else h
    np.testing.assert_allclose(method.bootstrapped(rollout, there), [h, cut, 0.0], rtol=1e-6)


def test_the_shaped_reward_of_a_two_step_episode():
    # Potentials 2 -> 5 -> terminal (0), rewards 1 then 3, gamma 0.9.
    method = configure("pbrs-ppo", get_problem("cartpole"))
    phi, next_phi = method.values(jnp.array([-0.04, 0.04]), jnp.array([-0.1, 0.1]), jnp.bool_(True))
    assert float(next_phi) == 0.0 and float(phi) > 0
    shaped = shaped_reward(jnp.array([1.0, 3.0]), jnp.array([2.0, 5.0]), jnp.array([5.0, 0.0]), 0.9)
    np.testing.assert_allclose(shaped, [1.0 + 0.9 * 5 - 2, 3.0 + 0.0 - 5], rtol=1e-6)
    # The discounted shaped return is the original's minus Phi(start): the telescoping sum.
    assert float(shaped[0] + 0.9 * shaped[1]) == pytest.approx(1.0 + 0.9 * 3.0 - 2.0)


def test_hurl_lambda_follows_the_tanh_schedule_and_reshapes_reward_and_discount():
    assert float(mixing(0, 0.95, 1000)) == pytest.approx(0.95)
    assert float(mixing(1000, 0.95, 1000)) == pytest.approx(1.0)
    assert float(mixing(5000, 0.95, 1000)) == pytest.approx(1.0)
    half = math.tanh(0.5 * math.atanh(0.99)) / 0.99
    assert float(mixing(500, 0.95, 1000)) == pytest.approx(0.95 + 0.05 * half, rel=1e-6)
    # r + (1 - lambda) gamma h(s'): lambda 0.9, gamma 0.99, h(s') = 10 -> 1 + 0.1 * 0.99 * 10.
    assert float(reshaped_reward(1.0, 10.0, 0.9, 0.99)) == pytest.approx(1.99)


def test_jsrl_hands_over_at_ceil_w_times_the_horizon():
    assert [int(guide_steps(jnp.float32(w), 100)) for w in (1.0, 0.5, 0.011, 0.0)] == [
        100,
        50,
        2,
        0,
    ]
    method = replace(configure("jsrl-ppo", get_problem("cartpole")), handover="schedule")
    params = init_actor_critic(0, 4, 2)
    obs, u = jnp.array([0.0, 0.0, 0.05, 0.0]), jnp.array([-1.0, 1.0])
    # After 5,000 of the schedule's 10,000 steps w = 0.5: the guide takes steps 0..49.
    for episode_step, guide in ((0, True), (49, True), (50, False)):
        clock = jnp.int32(5000), 0, jnp.int32(episode_step)
        decision = method.decide(params, obs, u, *clock, method.start_adaptation(100))
        assert bool(decision.extras) is guide
        expected = method.prior.log_prob(u) if guide else actor_logits(params, obs)
        np.testing.assert_allclose(decision.logits, expected, rtol=1e-6)


def test_jsrls_horizon_starts_at_each_runs_episode_cap_unless_set():
    problem = get_problem("maze")
    method = configure("jsrl-ppo", problem)
    runs = problem.runs(method, (0, 1), 1, variants=(3, 5))
    state = init_runs(runs, stack_runs(runs.env_params))
    assert state.adaptation.horizon.cap.tolist() == [90, 90, 250, 250]  # 10 steps a cell
    assert int(method.horizon_of(method.acting_adaptation(250))) == 250  # a saved agent
    fixed = replace(method, horizon=40)
    assert int(fixed.horizon_of(fixed.start_adaptation(jnp.int32(250)))) == 40
    for bad in (0, "episode"):
        with pytest.raises(ValueError, match="horizon must be 'guide', 'cap' or >= 1"):
            replace(method, horizon=bad)
    with pytest.raises(ValueError, match="calibration must be >= 1"):
        replace(method, calibration=0)


def test_jsrls_horizon_is_the_mean_of_the_first_episodes_the_guide_played_whole():
    # Cap 100, two episodes to calibrate. Steps (guided, done): an episode of 3 guide steps,
    # one of 2 guide steps and a network step (not whole: not counted), one of 5 guide steps;
    # then the horizon is (3 + 5) / 2 = 4 and a later whole episode of 7 changes nothing.
    horizon = start_horizon(100)
    episodes = [[True] * 3, [True, True, False], [True] * 5, [True] * 7]
    seen = []
    for steps in episodes:
        for i, guided in enumerate(steps):
            done = jnp.bool_(i == len(steps) - 1)
            horizon = observe(horizon, jnp.bool_(guided), done, 2)
        seen.append(float(measured(horizon, 2)))
    assert seen == [100.0, 100.0, 4.0, 4.0]
    assert (int(horizon.total), int(horizon.counted)) == (8, 2)
    assert int(guide_steps(jnp.float32(0.5), measured(horizon, 2))) == 2


def test_jsrls_curriculum_moves_on_when_the_moving_average_holds_up():
    # Three stages, a window of 2 evaluations, 10% tolerance. Returns and what they do:
    # 10, 12 fill stage 0's window (mean 11 > -inf): stage 1, best 11. 9, 10: mean 9.5 is
    # below 11 - 1.1 = 9.9, so stage 1 stays; 10, 11: the window (11, 10) has mean 10.5 >= 9.9:
    # stage 2, best still 11. 30, 30: stage 3 (the network alone), best 30; 1, 1: it stays
    # there (no stage 4), best 30.
    curriculum = start_curriculum(2)
    stages, bests = [], []
    for score in (10, 12, 9, 10, 11, 30, 30, 1, 1):
        curriculum = evaluated(curriculum, jnp.float32(score), 3, 0.1)
        stages.append(int(curriculum.stage))
        bests.append(float(curriculum.best))
    assert stages == [0, 1, 1, 1, 2, 2, 3, 3, 3]
    assert bests == [-math.inf, 11.0, 11.0, 11.0, 11.0, 11.0, 30.0, 30.0, 30.0]
    assert [float(guide_share(Curriculum(jnp.int32(s), *curriculum[1:]), 3)) for s in (0, 3)] == [
        1.0,
        0.0,
    ]
    # A negative best is tolerated by its magnitude: -100 lets -110 through, not -111.
    for score, stage in ((-111, 0), (-110, 1)):
        at_best = Curriculum(jnp.int32(0), jnp.float32(-100.0), jnp.full(2, -100.0), jnp.int32(1))
        assert int(evaluated(at_best, jnp.float32(2 * score + 100), 3, 0.1).stage) == stage


def test_a_jsrl_run_moves_through_its_stages_on_its_own_episodes():
    # Cart pole, 2 stages, window 1, no tolerance: the guide's first episode moves the run on
    # at once; the guide takes half the horizon while the return keeps to its best.
    problem = get_problem("cartpole")
    method = replace(configure("jsrl-ppo", problem), stages=2, window=1, tolerance=0.0)
    adaptation = method.start_adaptation(100)
    params = init_actor_critic(0, 4, 2)
    obs, u = jnp.array([0.0, 0.0, 0.05, 0.0]), jnp.array([-1.0, 1.0])
    decision = method.decide(params, obs, u, jnp.int32(0), 0, jnp.int32(99), adaptation)
    assert bool(decision.extras) and float(decision.weight) == 1.0
    ended = method.adapt(adaptation, decision, jnp.bool_(True), jnp.float32(40.0))
    going_on = method.adapt(adaptation, decision, jnp.bool_(False), jnp.float32(40.0))
    assert (int(ended.curriculum.stage), int(going_on.curriculum.stage)) == (1, 0)
    decision = method.decide(params, obs, u, jnp.int32(0), 0, jnp.int32(50), ended)
    assert not bool(decision.extras) and float(decision.weight) == 0.5
    # A saved agent under the curriculum is the network alone.
    alone = method.decide(
        params, obs, u, jnp.int32(0), 0, jnp.int32(0), method.acting_adaptation(100)
    )
    assert not bool(alone.extras)
    # Exactly 0 as the jitted loop logs it (XLA may turn a division into a reciprocal product).
    jitted = jax.jit(lambda a: method.decide(params, obs, u, jnp.int32(0), 0, jnp.int32(0), a))
    assert float(jitted(method.acting_adaptation(100)).weight) == 0.0
    with pytest.raises(ValueError, match="handover must be one of"):
        replace(method, handover="time")
    with pytest.raises(ValueError, match="stages and window must be >= 1"):
        replace(method, window=0)


@pytest.mark.slow
def test_a_jsrl_run_measures_the_guides_first_episodes():
    # Cart pole's DT agent lasts about 50 of the cap's 100 steps: its first five episodes,
    # which it plays whole, set H, and the network takes over at ceil(share * H) after that.
    problem = get_problem("cartpole")
    method = configure("jsrl-ppo", problem)
    runs = problem.runs(method, (0, 1), 8)
    state = init_runs(runs, stack_runs(runs.env_params))
    after = jax.jit(jax.vmap(lambda s, p: iteration(s, p, runs.env, method)))(
        state, stack_runs(runs.env_params)
    )
    first = np.asarray(after.log.lengths)[:, :5]
    np.testing.assert_array_equal(after.adaptation.horizon.counted, [5, 5])
    np.testing.assert_array_equal(after.adaptation.horizon.total, first.sum(axis=1))
    assert np.all(first < 100)


def test_a_saved_jsrl_agent_hands_over_at_its_runs_episode_cap():
    """Acting apart at the start of training (w = 1) on the 5x5 maze (cap 250): the guide
    acts through step 249, the network from step 250, as in the run (the schedule's
    handover; under the curriculum a saved agent is the network alone)."""
    problem = get_problem("maze")
    method = replace(configure("jsrl-ppo", problem), handover="schedule")
    env = problem.env((5,))
    env_params = problem.params(env, 5, 0)
    belief = method.utility.run_belief(env_params, 0)
    params = init_actor_critic(0, 2, 4)
    agent = Agent(
        policy_of(problem, method, "paper", None), env, env_params, params, 0, 0, 0, belief
    )
    obs = env.reset(jax.random.key(0), env_params)[0]
    guided = method.prior.log_prob(method.utility(belief, obs, env_params))
    np.testing.assert_allclose(agent.logits(obs, 249), guided, rtol=1e-6)
    np.testing.assert_allclose(agent.logits(obs, 250), actor_logits(params, obs), rtol=1e-6)


@pytest.mark.slow
def test_an_update_on_guide_steps_only_leaves_the_network_unchanged():
    problem = get_problem("cartpole")
    # w held at 1 and H the cap: the guide acts every step of the (100-step-capped) episodes.
    method = replace(
        configure("jsrl-ppo", problem), handover="schedule", schedule=constant(1.0), horizon="cap"
    )
    runs = problem.runs(method, (0,), 1)
    one = jax.tree.map(lambda x: x[0], init_runs(runs, stack_runs(runs.env_params)))
    after = jax.jit(lambda s: iteration(s, runs.env_params[0], runs.env, method))(one)
    for before, now in zip(
        jax.tree.leaves(one.learner.params), jax.tree.leaves(after.learner.params), strict=True
    ):
        np.testing.assert_array_equal(before, now)


def test_the_kl_term_against_numpy():
    logits = np.array([[0.3, -0.2, 1.0], [0.0, 0.0, 0.0]])
    prior = np.array([[0.5, 0.25, 0.25], [0.1, 0.1, 0.8]])
    pi = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    expected = np.mean(np.sum(pi * (np.log(pi) - np.log(prior)), axis=1))
    log_pi = jax.nn.log_softmax(jnp.asarray(logits, jnp.float32))
    assert float(prior_kl(log_pi, jnp.log(jnp.asarray(prior, jnp.float32)))) == pytest.approx(
        expected, rel=1e-5
    )


def test_a_masked_logit():
    u = jnp.array([0.0, 0.5, 0.0, EXIT_UTILITY])
    np.testing.assert_array_equal(
        mask_term(maze_utility().impossible(u)), [MASKED_LOGIT, 0.0, MASKED_LOGIT, 0.0]
    )
    # Nothing is masked where every action would be.
    np.testing.assert_array_equal(mask_term(jnp.array([True, True])), [0.0, 0.0])
    logits = jax.nn.log_softmax(jnp.array([5.0, 0.0, 2.0, 0.0]) + mask_term(u == 0))
    probs = jnp.exp(logits)
    assert float(probs[0]) == 0.0 and float(probs[2]) == 0.0
    entropy = -float(jnp.sum(probs * logits))  # over the valid actions only
    assert entropy == pytest.approx(math.log(2), rel=1e-6)


def _maze_mdp(openings: np.ndarray):
    """A maze as a deterministic MDP: next cell, reward and terminal flag per (cell, action)."""
    size = openings.shape[0]
    n = size * size
    next_cell = np.zeros((n, 4), dtype=int)
    for y in range(size):
        for x in range(size):
            for a, (dx, dy) in enumerate(MOVES):
                nx, ny = (x + dx, y + dy) if openings[y, x, a] else (x, y)
                next_cell[y * size + x, a] = ny * size + nx
    exit_cell = n - 1
    terminal = next_cell == exit_cell
    reward = np.where(terminal, 1.0, -0.1 / n)
    return next_cell, reward, terminal


def _optimal_actions(next_cell, reward, terminal, gamma=0.99):
    q = np.zeros(next_cell.shape)
    for _ in range(2000):
        v = q.max(1)
        q = reward + gamma * np.where(terminal, 0.0, v[next_cell])
    return [set(np.flatnonzero(np.isclose(row, row.max(), atol=1e-9))) for row in q]


def test_pbrs_leaves_the_optimal_policy_of_a_small_maze_unchanged():
    size = 5
    params = Maze(8).params(size, 3)
    next_cell, reward, terminal = _maze_mdp(generate_maze(size, 3))
    method = configure("pbrs-ppo", get_problem("maze"))
    table = method.utility.init(params)
    cells = [(c % size, c // size) for c in range(size * size)]
    u = jnp.stack([method.utility(table, jnp.array(xy, jnp.float32), params) for xy in cells])
    phi, _ = jax.vmap(method.values, (0, 0, None))(u, u, jnp.bool_(False))
    phi = np.asarray(phi, dtype=np.float64)
    shaped = reward + 0.99 * np.where(terminal, 0.0, phi[next_cell]) - phi[:, None]
    assert not np.allclose(shaped, reward)  # the shaping is not trivial
    plain = _optimal_actions(next_cell, reward, terminal)
    with_shaping = _optimal_actions(next_cell, shaped, terminal)
    assert with_shaping[:-1] == plain[:-1]  # every cell but the exit


@pytest.mark.slow
@pytest.mark.parametrize("name", INJECTION)
def test_every_method_trains_on_a_maze(name):
    """The 3x3 maze, where every method applies (mask-ppo needs impossible actions): one
    program each, the suite's most costly part being their compiles; cart pole's refusal of
    mask-ppo is checked without training."""
    maze = get_problem("maze")
    result = train(maze.runs(configure(name, maze), (0, 1), 3, (3,)))
    assert result.returns.shape == (2, 3) and np.all(np.isfinite(result.returns))
    if name == "mask-ppo":
        with pytest.raises(ValueError, match="mask-ppo needs a utility that marks impossible"):
            configure(name, get_problem("cartpole"))


def test_masking_is_refused_where_the_utility_marks_nothing_impossible():
    from dtguided.algos.method import get_method

    with pytest.raises(ValueError, match="mask-ppo needs a utility that marks impossible"):
        get_method("mask-ppo").check(get_problem("cartpole"), None)


def test_the_injection_study_runs_each_method_where_its_utility_allows():
    pytest.importorskip("gymnax")  # the study's beyond problems include Gymnax's
    from dtguided.studies import get_study
    from dtguided.studies.injection import METHODS as INJECTION_METHODS

    spec = get_study("injection").spec("quick")
    assert spec.problems == {
        "cartpole": (None,),
        "maze": (3, 5, 16),
        "doorkey": (5,),
        "catch": (None,),
    }
    assert spec.episodes_of("catch", None) == 1000 and spec.episodes_of("maze", 3) == 100
    on = {
        name: set(spec.methods_on(get_problem(name), v)) for name, (v, *_) in spec.problems.items()
    }
    assert on["maze"] == set(INJECTION_METHODS)
    assert on["cartpole"] == on["catch"] == set(INJECTION_METHODS) - {"mask-ppo"}
    # DoorKey's utility declares no range (it grows with the board): no state value from it.
    assert on["doorkey"] == set(INJECTION_METHODS) - {"mask-ppo", "pbrs-ppo", "hurl-ppo"}
    # On cart pole alone the study leaves out masking (it ran nowhere, and was refused once);
    # asked for by name, it is refused with its reason.
    alone = get_study("injection").spec("full", problems=["cartpole"])
    assert set(alone.methods) == set(INJECTION_METHODS) - {"mask-ppo"}
    with pytest.raises(ValueError, match="mask-ppo runs on no cell of this grid"):
        get_study("injection").spec("full", problems=["cartpole"], methods=["mask-ppo"])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--env", "cartpole", "--agent", "mask-ppo"], "marks impossible actions"),
        (["--env", "doorkey", "--agent", "pbrs-ppo"], "declares no range"),
        (["--env", "maze", "--agent", "hurl-ppo", "--utility", "maze-shortest-path"], "no range"),
    ],
)
def test_train_refuses_a_utility_the_method_cannot_use(tmp_path, capsys, argv, message):
    from dtguided import cli

    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["train", *argv, "--seeds", "1", "--episodes", "1", "--out", str(out)])
    assert exit_info.value.code == 2 and not out.exists()
    assert message in capsys.readouterr().err


def test_pbrs_records_each_potential_once_for_the_step_and_again_for_the_next():
    # A rollout on a 4x4 maze with learned walls (original-code): Phi(s') stored at step t is
    # Phi(s) stored at t + 1 wherever the episode did not end, with the belief revised between.
    problem = get_problem("maze")
    method = configure("pbrs-ppo", problem, "original-code")
    runs = problem.runs(method, (0,), 1, (4,))
    one = jax.tree.map(lambda x: x[0], init_runs(runs, stack_runs(runs.env_params)))

    def step(state, _):
        return env_step(state, runs.env, runs.env_params[0], method)

    _, rollout = jax.jit(lambda s: jax.lax.scan(step, s, length=300))(one)
    here, there = (np.asarray(x) for x in rollout.extras)
    going_on = ~np.asarray(rollout.done)[:-1]
    assert going_on.sum() > 100 and np.asarray(rollout.done).any()
    np.testing.assert_array_equal(there[:-1][going_on], here[1:][going_on])
    assert np.all(there[np.asarray(rollout.done) & ~np.asarray(rollout.truncated)] == 0)
