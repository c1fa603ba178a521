"""Saved agents: checkpoints, the agents file, evaluate and render (issue: agents as artifacts)."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

import dtguided
from dtguided.algos.checkpoints import checkpoint_episodes
from dtguided.algos.networks import init_actor_critic
from dtguided.algos.train import train
from dtguided.analysis.animation import agent_episode, first_training_episodes
from dtguided.cli import main
from dtguided.envs.pictures import _PATH
from dtguided.experiments.artifacts import find_agents, read_agents, write_agents
from dtguided.experiments.evaluation import episode_keys, evaluate
from dtguided.experiments.jobs import Job, execute, job_runs
from dtguided.experiments.store import Store
from dtguided.guidance.priors import Prior
from dtguided.problems.problem import get_problem

JOB = Job("maze", "dt-ppo", "paper", (3,), (3,), (0, 1), 6, checkpoints=3)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A two-seed DT-guided PPO cell on the 3x3 maze, written and read back."""
    (cell,) = execute(JOB)
    folder = tmp_path_factory.mktemp("agents")
    return cell, read_agents(write_agents(folder, cell))


def test_checkpoint_episodes():
    assert checkpoint_episodes(10, None).tolist() == [10]
    assert checkpoint_episodes(10, 3).tolist() == [0, 3, 6, 9, 10]
    assert checkpoint_episodes(10, 10).tolist() == [0, 10]
    with pytest.raises(ValueError, match=">= 1"):
        checkpoint_episodes(10, 0)


@pytest.mark.slow
def test_the_file_holds_the_training_networks(saved):
    """The final networks are the training program's own, checkpoint 0 the fresh init, and
    the clock is that of the iteration in which the episode count was reached."""
    cell, agents = saved
    result = train(job_runs(JOB), checkpoint_every=3)
    final = jax.tree.leaves(agents.checkpoints.take([0, 1]).params)
    for leaf, trained in zip(final, jax.tree.leaves(result.learners.params), strict=True):
        np.testing.assert_array_equal(leaf[:, -1], np.asarray(trained))
    for run, seed in enumerate(agents.seeds):
        start, *_ = agents.checkpoints.at(run, 0)
        for a, b in zip(
            jax.tree.leaves(start), jax.tree.leaves(init_actor_critic(seed, 2, 4)), strict=True
        ):
            np.testing.assert_array_equal(a, b)
    assert agents.checkpoints.episodes.tolist() == [0, 3, 6]
    clock = agents.checkpoints.env_steps
    assert (clock[:, 0] == 0).all() and (clock[:, -1] >= cell.env_steps).all()
    assert (clock % JOB_STEPS == 0).all()


JOB_STEPS = 2048  # the rollout length: checkpoints fall at iteration ends


@pytest.mark.slow
def test_a_reloaded_agent_acts_as_at_the_end_of_training(saved):
    """Same key, same actions: the reloaded agent against the method's own decision from the
    trained weights and the run's final clock."""
    _, agents = saved
    result = train(job_runs(JOB))
    problem, env, method = agents.setting()
    for run, seed in enumerate(agents.seeds):
        agent, reloaded = agents.agent(seed), agents.agent(seed)
        params = jax.tree.map(lambda x, run=run: x[run], result.learners.params)
        env_params = problem.params(env, 3, seed)
        for x, y in [(0, 0), (1, 0), (2, 1), (1, 2)]:
            obs = jnp.array([x, y])
            utilities = method.utility(agent.belief, obs, env_params)
            expected = method.decide(
                params, obs, utilities, agent.env_steps, agent.minibatches, 0, ()
            ).logits
            # jitted alone, not in training's vmapped program: equal to float rounding
            np.testing.assert_allclose(agent.logits(obs), expected, rtol=1e-6, atol=1e-6)
            keys = [jax.random.fold_in(jax.random.key(7), i) for i in range(50)]
            actions = [agent.act(obs, key) for key in keys]
            assert actions == [int(jax.random.categorical(key, expected)) for key in keys]
            assert actions == [reloaded.act(obs, key) for key in keys]


@pytest.mark.slow
def test_greedy_evaluation_against_a_hand_run_loop(saved):
    """Greedy returns against a plain Python loop over env.reset/env.step (the maze and the
    paper's known-walls utility are deterministic)."""
    _, agents = saved
    evaluation = evaluate(agents, 3, greedy=True)
    for run, seed in enumerate(agents.seeds):
        agent = agents.agent(seed)
        obs, state = agent.env.reset(jax.random.key(0), agent.env_params)
        total, steps = 0.0, 0
        while True:
            action = agent.act(obs, jax.random.key(0), greedy=True, episode_step=steps)
            ts = agent.env.step(jax.random.key(0), state, jnp.int32(action), agent.env_params)
            obs, state, total, steps = ts.obs, ts.state, total + float(ts.reward), steps + 1
            if bool(ts.terminated | ts.truncated):
                break
        assert evaluation.lengths[run].tolist() == [steps] * 3
        np.testing.assert_allclose(evaluation.returns[run], total, rtol=1e-5)


@pytest.mark.slow
def test_evaluation_is_the_same_for_the_same_seed_and_apart_from_training(saved):
    _, agents = saved
    first = evaluate(agents, 4, guidance_weight=0.5, checkpoint=3)
    again = evaluate(agents, 4, guidance_weight=0.5, checkpoint=3)
    np.testing.assert_array_equal(first.returns, again.returns)
    assert first.checkpoint == 3 and first.frame().shape[0] == 8
    with pytest.raises(ValueError, match="no checkpoint at episode 4"):
        evaluate(agents, 4, checkpoint=4)


@pytest.mark.slow
def test_render_frames_are_the_envs_own_renders(saved):
    """Each frame of an episode is the Gymnasium env's rgb_array render of that state, but for
    the shading of the cells already visited."""
    _, agents = saved
    agent = agents.agent(1)
    frames, rewards = agent_episode(get_problem("maze"), agent, episode_keys(1, 1)[0])
    played = jax.tree.map(lambda x: x[0], agent.episodes(episode_keys(1, 1)))
    env = gym.make("dtguided/Maze-v1", size=3, maze_seed=1, render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    assert len(frames) == len(rewards) + 1
    for t, frame in enumerate(frames):
        if t > 0:
            env.step(int(played.actions[t - 1]))
        picture = env.render()
        unshaded = (frame != np.array(_PATH)).any(axis=2)
        np.testing.assert_array_equal(frame[unshaded], picture[unshaded])


def test_cartpole_frames_are_the_envs_own_renders():
    """The cart pole's pictures of the Gymnasium env's own states (read from the wrapper)."""
    problem = get_problem("cartpole")
    env = gym.make("dtguided/CartPole-v0", render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    states, renders = [env._state], [env.render()]
    for action in (0, 1, 1, 0, 0, 0):
        env.step(action)
        states.append(env._state)
        renders.append(env.render())
    stacked = jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *states)
    frames = problem.draw(env.jax_env, env.params, stacked)
    for frame, picture in zip(frames, renders, strict=True):
        np.testing.assert_array_equal(frame, picture)


def test_the_first_training_episode_is_trainings_own(saved):
    """Replayed in the same batch of seeds, the first episodes have the stored lengths and
    returns; DT-guided PPO's acts at w = 1."""
    cell, _ = saved
    problem, method = get_problem("maze"), job_runs(JOB).method
    episodes = first_training_episodes(problem, method, 3, [0, 1])
    for run, (frames, rewards) in enumerate(episodes):
        assert len(rewards) == cell.lengths[run, 0] and len(frames) == len(rewards) + 1
        assert float(rewards.sum()) == pytest.approx(float(cell.returns[run, 0]), abs=1e-5)


def _write_garbage(folder, name, content: bytes):
    (folder / "agents").mkdir(parents=True, exist_ok=True)
    (folder / "agents" / name).write_bytes(content)


@pytest.mark.parametrize(
    "content, message",
    [
        (b"not a zip file", "is not a dtguided agents file"),
        (None, "is not a dtguided agents file"),
    ],
)
def test_a_corrupt_or_foreign_file_exits_2(content, message, tmp_path, capsys):
    if content is None:  # a foreign .npz: NumPy's, without the meta record
        (tmp_path / "agents").mkdir()
        np.savez(tmp_path / "agents" / "foreign.npz", x=np.zeros(3))
    else:
        _write_garbage(tmp_path, "broken.npz", content)
    for command in (
        ["evaluate", str(tmp_path)],
        ["render", str(tmp_path), "--run", "0", "--out", str(tmp_path / "a.gif")],
    ):
        with pytest.raises(SystemExit) as exit_info:
            main(command)
        assert exit_info.value.code == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "a.gif").exists()


def test_an_agents_file_of_the_maze_before_version_1_is_refused(saved):
    """An agent trained on version 0's perfect mazes would act on other mazes now."""
    from dataclasses import replace

    from dtguided.experiments.artifacts import AgentFileError

    _, agents = saved
    assert agents.meta["cell"]["problem_version"] == get_problem("maze").version == 1
    old = dict(agents.meta, cell={**agents.meta["cell"], "problem_version": 0})
    with pytest.raises(AgentFileError, match="trained on version 0 of problem 'maze'"):
        replace(agents, meta=old).setting()


def test_a_folder_without_agents_exits_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", str(tmp_path)])
    assert exit_info.value.code == 2
    assert "without saved agents" in capsys.readouterr().err


@pytest.mark.slow
def test_train_evaluate_render_from_the_command_line(tmp_path, capsys):
    """The issue's own command, small: train --out, evaluate into the store, render a GIF
    (:data:`JOB`'s cell: its program is compiled once)."""
    out = tmp_path / "runs"
    train_args = [
        "train",
        "--env",
        "maze",
        "--maze-size",
        "3",
        "--agent",
        "dt-ppo",
        "--seeds",
        "2",
        "--episodes",
        "6",
        "--checkpoints",
        "3",
        "--out",
        str(out),
    ]
    assert main(train_args) == 0
    assert main(train_args) == 0  # the same cell again: replaced, not duplicated
    assert main(["evaluate", str(out), "--episodes", "3"]) == 0
    assert (
        main(
            ["evaluate", str(out), "--episodes", "3", "--checkpoint", "3", "--guidance-weight", "0"]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "dt-ppo on maze 3 (paper), episode 6, 2 runs:" in text
    assert "dt-ppo on maze 3 (paper), episode 3, 2 runs:" in text
    with Store(out, read_only=True) as store:
        assert len(store.cells()) == 1
        evaluations = store.evaluations()
    assert len(evaluations) == 12 and set(evaluations.checkpoint) == {3, 6}
    gif = tmp_path / "maze.gif"
    assert main(["render", str(out), "--run", "1", "--out", str(gif)]) == 0
    steps = int(capsys.readouterr().out.split(": ")[1].split(" steps")[0])
    assert Image.open(gif).n_frames == steps + 1
    with pytest.raises(SystemExit) as exit_info:  # the store holds this cell with 2 seeds
        main([*train_args[:-4], "--seeds", "3", "--out", str(out)])
    assert exit_info.value.code == 2
    (saved,) = find_agents(out)
    assert saved.seeds == (0, 1)
    agent = dtguided.load_agent(out, seed=1, checkpoint=3)
    assert agent.seed == 1 and agent.act(np.array([0, 0]), jax.random.key(0)) in range(4)


@pytest.mark.slow
def test_options_and_a_per_run_belief_survive_the_file(tmp_path):
    """A corrupted utility (its belief holds PRNG keys) and a prior option (a dataclass) are
    rebuilt from the file: the agent uses the run's own belief and the option's prior."""
    options = (("utility", "maze-euclidean/shuffled@0.5"), ("prior", Prior("softmax", 1.0)))
    job = Job("maze", "dt-ppo", "paper", (3,), (3,), (0, 1), 2, options=options)
    (cell,) = execute(job)
    agents = read_agents(write_agents(tmp_path, cell))
    *_, method = agents.setting()
    assert method.prior == Prior("softmax", 1.0) and method.utility.name.endswith("@0.5")
    agent = agents.agent(1)
    own = method.utility.run_belief(agent.env_params, 1)
    for saved, fresh in zip(jax.tree.leaves(agent.belief), jax.tree.leaves(own), strict=True):
        if jax.dtypes.issubdtype(fresh.dtype, jax.dtypes.prng_key):
            saved, fresh = jax.random.key_data(saved), jax.random.key_data(fresh)
        np.testing.assert_array_equal(np.asarray(saved), np.asarray(fresh))
    assert evaluate(agents, 2).returns.shape == (2, 2)


def test_doorkey_pictures_show_the_state():
    """The agent, the goal, the key and the locked door in their cells' colours."""
    from dtguided.envs.doorkey import DoorKey, DoorKeyState
    from dtguided.envs.pictures import _AGENT, _EXIT, _KEY, _LOCKED, DOORKEY_CELL

    env = DoorKey(6)
    state = DoorKeyState(*(np.asarray(v)[None] for v in ([1, 1], 0, [1, 3], False, 3, 2, 0, 0)))
    (frame,) = get_problem("doorkey").draw(env, (), state)
    c = DOORKEY_CELL

    def colour(x, y, inset):
        return tuple(frame[y * c + inset, x * c + inset])

    assert colour(1, 1, 4) == _AGENT and colour(4, 4, 2) == _EXIT
    assert colour(1, 3, 6) == _KEY and colour(3, 2, 2) == _LOCKED
    assert colour(3, 1, 1) == (90, 90, 90)  # the wall column above the door
