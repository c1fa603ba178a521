"""IL PPO: behaviour cloning on an expert's demonstrations, then normal PPO.

The expert is the policy the paper describes for cart pole, a PPO trained until its greedy
policy scores the maximum (trained once per configuration and cached on disk); for mazes it is
the shortest-path policy computed by BFS on the known maze, which is optimal and needs no
training. Each run clones its expert from ``DEMO_EPISODES`` demonstration episodes: cross-entropy
on the expert's actions, and the critic fitted to the demonstrations' discounted returns.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import dtguided
from dtguided.algos.agents import AgentConfig
from dtguided.algos.networks import (
    Params,
    actor_logits,
    critic_value,
    init_actor_critic,
    over_sequence,
)
from dtguided.algos.ppo import LearnerState, PPOConfig, make_optimizer
from dtguided.algos.train import TrainResult, init_learners, stack_runs, train
from dtguided.envs.base import Env
from dtguided.envs.cartpole import CartPole
from dtguided.envs.maze import MOVES, OPPOSITE, Maze, MazeParams

DEMO_EPISODES = 300
BC_STEPS = 10_000
EXPERT_SEEDS = (0, 1, 2, 3)
EXPERT_EPISODES = 500
_DEMO_STREAM = 0x64656D6F

#: ``expert(data, obs) -> action``: ``data`` is one run's expert (weights or a policy table).
ExpertFn = Callable[[Any, jax.Array], jax.Array]


class Demonstrations(NamedTuple):
    """A fixed-length buffer of expert steps ``[T]``; ``mask`` marks the steps that happened."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    done: jax.Array
    mask: jax.Array


def network_expert(params: Params, obs: jax.Array) -> jax.Array:
    """The greedy action of a trained actor."""
    return jnp.argmax(actor_logits(params, obs))


def table_expert(table: jax.Array, obs: jax.Array) -> jax.Array:
    """A policy table ``[y, x] -> action``."""
    return table[obs[1], obs[0]]


def shortest_path_table(params: MazeParams) -> np.ndarray:
    """For every cell, a first move of a shortest path to the exit (BFS back from the exit)."""
    openings = np.asarray(params.openings)
    size = int(params.size)
    table = np.zeros(openings.shape[:2], dtype=np.int32)
    seen = {(size - 1, size - 1)}
    queue = deque(seen)
    while queue:
        x, y = queue.popleft()
        for a, (dx, dy) in enumerate(MOVES):
            nx, ny = x + dx, y + dy
            if openings[y, x, a] and (nx, ny) not in seen:
                seen.add((nx, ny))
                table[ny, nx] = OPPOSITE[a]  # from the neighbour, step back towards the exit
                queue.append((nx, ny))
    return table


def demonstrate(
    key: jax.Array,
    data: Any,
    env_params: Any,
    env: Env,
    expert: ExpertFn,
    episodes: int,
    steps: int,
) -> Demonstrations:
    """Run ``expert`` for ``episodes`` episodes (within a buffer of ``steps`` steps)."""

    def step(carry, step_key):
        obs, state, done_episodes = carry
        action_key, reset_key = jax.random.split(step_key)
        action = expert(data, obs)
        ts = env.step(action_key, state, action, env_params)
        done = ts.terminated | ts.truncated
        reset_obs, reset_state = env.reset(reset_key, env_params)
        next_obs = jnp.where(done, reset_obs, ts.obs)
        next_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, ts.state)
        record = Demonstrations(obs, action, ts.reward, done, done_episodes < episodes)
        return (next_obs, next_state, done_episodes + done.astype(jnp.int32)), record

    reset_key, run_key = jax.random.split(key)
    obs, state = env.reset(reset_key, env_params)
    _, demos = jax.lax.scan(step, (obs, state, jnp.int32(0)), jax.random.split(run_key, steps))
    return demos


def discounted_returns(demos: Demonstrations, gamma: float) -> jax.Array:
    def backwards(future, inputs):
        reward, done = inputs
        value = reward + gamma * future * (1.0 - done.astype(jnp.float32))
        return value, value

    _, returns = jax.lax.scan(backwards, jnp.float32(0.0), (demos.reward, demos.done), reverse=True)
    return returns


def clone_loss(params: Params, obs, action, returns, weight, config: PPOConfig) -> jax.Array:
    log_probs = jax.nn.log_softmax(actor_logits(params, obs))
    cross_entropy = -jnp.take_along_axis(log_probs, action[:, None], axis=-1)[:, 0]
    value_error = (critic_value(params, obs) - returns) ** 2
    return jnp.sum(weight * (cross_entropy + config.vf_coef * value_error)) / jnp.sum(weight)


def behaviour_clone(
    learner: LearnerState,
    demos: Demonstrations,
    key: jax.Array,
    config: PPOConfig,
    steps: int = BC_STEPS,
) -> LearnerState:
    """``steps`` Adam steps on minibatches drawn uniformly from the demonstrated steps."""
    returns = discounted_returns(demos, config.gamma)
    p = demos.mask / jnp.sum(demos.mask)
    optimizer = make_optimizer(config)

    def step(learner, step_key):
        index = jax.random.choice(step_key, p.shape[0], (config.batch_size,), p=p)
        grads = jax.grad(clone_loss)(
            learner.params,
            demos.obs[index],
            demos.action[index],
            returns[index],
            jnp.ones(config.batch_size),
            config,
        )
        updates, opt_state = optimizer.update(grads, learner.opt_state, learner.params)
        return LearnerState(jax.tree.map(jnp.add, learner.params, updates), opt_state), None

    learner, _ = jax.lax.scan(step, learner, jax.random.split(key, steps))
    return learner


def agreement(params: Params, demos: Demonstrations) -> jax.Array:
    """Fraction of demonstrated steps where the clone's greedy action is the expert's."""
    greedy = jnp.argmax(over_sequence(actor_logits, params, demos.obs), axis=-1)
    return jnp.sum((greedy == demos.action) * demos.mask) / jnp.sum(demos.mask)


def _cache_dir() -> Path:
    return Path(os.environ.get("DTGUIDED_CACHE", Path.home() / ".cache" / "dtguided"))


def cartpole_expert(env: CartPole, config: PPOConfig) -> Params:
    """A PPO whose greedy policy balances the pole for the whole episode, cached on disk.

    Trains PPO on ``EXPERT_SEEDS`` and keeps the first run whose greedy policy scores the
    maximum on 20 evaluation episodes; raises RuntimeError if none does.
    """
    params = env.default_params()
    recipe = {
        "ppo": asdict(config),
        "env": params._asdict(),
        "seeds": EXPERT_SEEDS,
        "episodes": EXPERT_EPISODES,
        "version": dtguided.__version__,
    }
    digest = hashlib.sha256(json.dumps(recipe, sort_keys=True).encode()).hexdigest()[:16]
    path = _cache_dir() / "experts" / f"cartpole-{digest}.npz"
    template = init_actor_critic(0, env.obs_shape[0], env.num_actions, config.hidden)
    leaves, treedef = jax.tree.flatten(template)
    if path.exists():
        with np.load(path) as stored:
            return jax.tree.unflatten(
                treedef, [jnp.asarray(stored[f"a{i}"]) for i in range(len(leaves))]
            )
    runs = train(
        env,
        AgentConfig("ppo", ppo=config),
        EXPERT_SEEDS,
        [params] * len(EXPERT_SEEDS),
        EXPERT_EPISODES,
    )
    steps = 20 * params.max_steps
    for run in range(len(EXPERT_SEEDS)):
        candidate = jax.tree.map(lambda x, run=run: x[run], runs.learners.params)
        demos = jax.jit(demonstrate, static_argnums=(3, 4, 5, 6))(
            jax.random.key(run), candidate, params, env, network_expert, 20, steps
        )
        score = float(jnp.sum(demos.reward * demos.mask)) / 20
        if score >= params.max_steps:
            path.parent.mkdir(parents=True, exist_ok=True)
            temporary = path.with_suffix(".tmp.npz")
            np.savez(
                temporary,
                **{f"a{i}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(candidate))},
            )
            os.replace(temporary, path)
            return candidate
    raise RuntimeError(
        f"il-ppo: no PPO expert reached the maximum return {params.max_steps} on cart pole "
        f"after {EXPERT_EPISODES} episodes (seeds {EXPERT_SEEDS})"
    )


@dataclass
class ImitationResult:
    target: TrainResult  # the PPO episodes after cloning: these count in the results
    agreement: np.ndarray  # [runs]: the clone's agreement with its expert on the demos
    demo_steps: np.ndarray  # [runs]: environment steps spent on demonstrations
    pretrain_seconds: float  # expert (training or cache), demonstrations and cloning


def train_imitation(
    env: Env,
    agent: AgentConfig,
    seeds: Sequence[int],
    env_params: Sequence[Any],
    episodes: int,
    progress: Callable[[int, int], None] | None = None,
) -> ImitationResult:
    """Warm-start from the expert, then train with PPO from the warm weights.

    ``agent.imitation == "clone"``: behaviour cloning on ``DEMO_EPISODES`` demonstrations.
    ``"expert-rollouts"`` (the authors' code): ``DEMO_EPISODES`` episodes in which the expert
    acts while PPO updates the learner on those rollouts; agreement is then not measured (NaN).
    """
    config = agent.ppo
    start = time.perf_counter()
    if isinstance(env, Maze):
        expert, data = table_expert, [jnp.asarray(shortest_path_table(p)) for p in env_params]
        steps = DEMO_EPISODES * env.max_size**2
    elif isinstance(env, CartPole):
        expert, shared = network_expert, cartpole_expert(env, config)
        data = [shared] * len(seeds)
        steps = DEMO_EPISODES * int(env_params[0].max_steps)
    else:
        raise ValueError(f"il-ppo has no expert for env {env.name!r}")
    if agent.imitation == "expert-rollouts":
        warm = train(
            env,
            replace(agent, behaviour=expert),
            seeds,
            env_params,
            DEMO_EPISODES,
            expert=stack_runs(data),
        )
        seconds = time.perf_counter() - start
        target = train(env, agent, seeds, env_params, episodes, progress, initial=warm.learners)
        return ImitationResult(target, np.full(len(seeds), np.nan), warm.env_steps, seconds)
    keys = jnp.stack([jax.random.fold_in(jax.random.key(s), _DEMO_STREAM) for s in seeds])
    learners = init_learners(seeds, env, config)
    stacked_params = stack_runs(env_params)

    @jax.jit
    def prepare(keys, data, stacked_params, learners):
        def one(key, data, env_params, learner):
            demo_key, clone_key = jax.random.split(key)
            demos = demonstrate(demo_key, data, env_params, env, expert, DEMO_EPISODES, steps)
            learner = behaviour_clone(learner, demos, clone_key, config)
            return learner, agreement(learner.params, demos), jnp.sum(demos.mask)

        return jax.vmap(one)(keys, data, stacked_params, learners)

    learners, agree, demo_steps = prepare(keys, stack_runs(data), stacked_params, learners)
    learners = jax.block_until_ready(learners)
    seconds = time.perf_counter() - start
    target = train(env, agent, seeds, env_params, episodes, progress, initial=learners)
    return ImitationResult(target, np.asarray(agree), np.asarray(demo_steps), seconds)
