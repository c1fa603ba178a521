"""Training counted in episodes, every seed of a run vmapped into one jitted program.

One *iteration* collects ``n_steps`` environment steps and (for learning agents) runs the PPO
update; the host repeats jitted iterations until every run has completed the requested number of
episodes, reporting progress in between. Each run depends only on its own seed: which other
seeds share the batch, and how long they train, does not change its numbers.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dtguided.algos.agents import AgentConfig
from dtguided.algos.fper import fper_update
from dtguided.algos.networks import actor_logits, init_actor_critic
from dtguided.algos.ppo import (
    LearnerState,
    PPOConfig,
    Transition,
    make_optimizer,
    rollout_batch,
    update,
)
from dtguided.envs.base import Env
from dtguided.guidance.dt_agent import dt_logits
from dtguided.guidance.utilities import check_utility

_RUN_STREAM = 0x72756E  # keeps a run's key apart from its init and maze streams


class EpisodeLog(NamedTuple):
    """Per-episode records, a fixed buffer of the first ``episodes`` episodes of a run."""

    returns: jax.Array  # float32 [E]: undiscounted sum of rewards
    lengths: jax.Array  # int32 [E]
    weights: jax.Array  # float32 [E]: the guidance weight w at the episode's last action
    end_steps: jax.Array  # int32 [E]: the run's environment step count when the episode ended
    count: jax.Array  # int32: episodes completed so far (may exceed E; later ones not kept)


class Health(NamedTuple):
    """The first env step at which something became non-finite (-1: never), and where."""

    utility_step: jax.Array  # the utility returned NaN or inf
    utility_obs: jax.Array  # ... on this observation
    parameters_step: jax.Array  # the weights were non-finite after the update at this step


class TrainingError(RuntimeError):
    """Training hit a non-finite utility or non-finite weights; nothing is trained through."""


class RunState(NamedTuple):
    learner: LearnerState
    env_state: Any
    obs: jax.Array
    belief: Any
    key: jax.Array
    env_steps: jax.Array
    minibatches: jax.Array
    episode_return: jax.Array
    episode_length: jax.Array
    log: EpisodeLog
    health: Health
    expert: Any  # the data of the expert that acts instead of the policy, or ()


def _empty_log(episodes: int) -> EpisodeLog:
    return EpisodeLog(
        jnp.zeros(episodes, jnp.float32),
        jnp.zeros(episodes, jnp.int32),
        jnp.zeros(episodes, jnp.float32),
        jnp.zeros(episodes, jnp.int32),
        jnp.int32(0),
    )


def init_learners(seeds: Sequence[int], env: Env, config: PPOConfig) -> LearnerState:
    """Each seed's fresh weights (NumPy init: no QR in jit) and optimiser state, stacked."""
    params = stack_runs(
        [init_actor_critic(s, env.obs_shape[0], env.num_actions, config.hidden) for s in seeds]
    )
    return LearnerState(params, jax.vmap(make_optimizer(config).init)(params))


def _start(
    learner: LearnerState,
    seed: jax.Array,
    env_params: Any,
    env: Env,
    agent: AgentConfig,
    episodes: int,
) -> RunState:
    """One run's starting state around its fresh learner (pure: vmapped over the runs)."""
    key, reset_key = jax.random.split(jax.random.fold_in(jax.random.key(seed), _RUN_STREAM))
    obs, env_state = env.reset(reset_key, env_params)
    belief = agent.utility.init(env_params) if agent.uses_utility else ()
    zero = jnp.int32(0)
    return RunState(
        learner,
        env_state,
        obs,
        belief,
        key,
        zero,
        zero,
        jnp.float32(0.0),
        zero,
        _empty_log(episodes),
        Health(jnp.int32(-1), jnp.zeros_like(obs, dtype=jnp.float32), jnp.int32(-1)),
        (),
    )


def init_runs(
    seeds: Sequence[int], env: Env, env_params: Any, agent: AgentConfig, episodes: int
) -> RunState:
    """The starting states of one run per seed, stacked; ``env_params`` is stacked likewise.

    Built as whole arrays in one vmapped call: a run at a time would create thousands of small
    arrays, whose allocations cost more memory than the runs themselves (~0.8 MB per run).
    """
    learners = init_learners(seeds, env, agent.ppo)
    start = jax.vmap(lambda lr, s, p: _start(lr, s, p, env, agent, episodes))
    return jax.jit(start)(learners, jnp.asarray(seeds, dtype=jnp.int32), env_params)


def init_run(seed: int, env: Env, env_params: Any, agent: AgentConfig, episodes: int) -> RunState:
    """One run's starting state (unstacked)."""
    state = init_runs([seed], env, stack_runs([env_params]), agent, episodes)
    return jax.tree.map(lambda x: x[0], state)


def _record(log: EpisodeLog, done: jax.Array, ret, length, weight, step) -> EpisodeLog:
    capacity = log.returns.shape[0]
    slot = jnp.where(done & (log.count < capacity), log.count, capacity)  # capacity: dropped
    return EpisodeLog(
        log.returns.at[slot].set(ret, mode="drop"),
        log.lengths.at[slot].set(length, mode="drop"),
        log.weights.at[slot].set(weight, mode="drop"),
        log.end_steps.at[slot].set(step, mode="drop"),
        log.count + done.astype(jnp.int32),
    )


def env_step(
    state: RunState, env: Env, env_params: Any, agent: AgentConfig
) -> tuple[RunState, Transition]:
    """Act, step the environment, update the belief, log the episode and reset where it ended."""
    key, act_key, step_key, reset_key = jax.random.split(state.key, 4)
    params = state.learner.params
    health = state.health
    if agent.uses_utility:
        utilities = agent.utility(state.belief, state.obs, env_params)
        first = (health.utility_step < 0) & ~jnp.all(jnp.isfinite(utilities))
        health = health._replace(
            utility_step=jnp.where(first, state.env_steps, health.utility_step),
            utility_obs=jnp.where(first, state.obs.astype(jnp.float32), health.utility_obs),
        )
        log_prior = agent.prior.log_prob(utilities)
    if agent.kind == "dt":
        weight = jnp.float32(1.0)
        guidance = jnp.zeros(env.num_actions, jnp.float32)
        logits = dt_logits(utilities, log_prior, agent.dt_action)
    else:
        weight = (
            agent.schedule.weight(state.env_steps, state.minibatches)
            if agent.kind == "dt-ppo"
            else jnp.float32(0.0)
        )
        guidance = weight * log_prior if agent.kind == "dt-ppo" else jnp.zeros(env.num_actions)
        logits = actor_logits(params, state.obs) + guidance
    if agent.behaviour is None:
        action = jax.random.categorical(act_key, logits)
    else:  # an expert acts; PPO learns from its actions (the authors' IL PPO)
        action = agent.behaviour(state.expert, state.obs)
    log_prob = jax.nn.log_softmax(logits)[action]

    ts = env.step(step_key, state.env_state, action, env_params)
    belief = (
        agent.utility.update(state.belief, state.obs, action, ts.obs, env_params)
        if agent.uses_utility
        else state.belief
    )
    done = ts.terminated | ts.truncated
    episode_return = state.episode_return + ts.reward
    episode_length = state.episode_length + 1
    env_steps = state.env_steps + 1
    log = _record(state.log, done, episode_return, episode_length, weight, env_steps)

    reset_obs, reset_state = env.reset(reset_key, env_params)
    obs = jnp.where(done, reset_obs, ts.obs)
    env_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, ts.state)
    next_state = RunState(
        state.learner,
        env_state,
        obs,
        belief,
        key,
        env_steps,
        state.minibatches,
        jnp.where(done, 0.0, episode_return),
        jnp.where(done, 0, episode_length),
        log,
        health,
        state.expert,
    )
    transition = Transition(
        state.obs, action, log_prob, ts.reward, done, ts.truncated, ts.obs, guidance
    )
    return next_state, transition


def iteration(state: RunState, env_params: Any, env: Env, agent: AgentConfig) -> RunState:
    """Collect one rollout of ``n_steps``; then one PPO update if the agent learns.

    A run that has completed its episodes is frozen (its state passes through unchanged), so
    its final weights do not depend on how long the other runs of the batch take.
    """

    def step(state, _):
        return env_step(state, env, env_params, agent)

    active = state.log.count < state.log.returns.shape[0]
    new, rollout = jax.lax.scan(step, state, length=agent.ppo.n_steps)
    if agent.learns:
        key, update_key = jax.random.split(new.key)
        batch = rollout_batch(rollout, new.learner.params, new.obs, agent.ppo)
        if agent.kind == "se-ppo":
            learner = fper_update(new.learner, batch, update_key, agent.ppo, agent.fper)
        else:
            learner = update(new.learner, batch, update_key, agent.ppo)
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(learner)]))
        health = new.health._replace(
            parameters_step=jnp.where(
                (new.health.parameters_step < 0) & ~finite,
                new.env_steps,
                new.health.parameters_step,
            )
        )
        new = new._replace(
            learner=learner,
            key=key,
            minibatches=new.minibatches + agent.ppo.minibatches_per_update,
            health=health,
        )
    return jax.tree.map(lambda n, o: jnp.where(active, n, o), new, state)


@dataclass
class TrainResult:
    """Per-run, per-episode records (NumPy arrays ``[runs, episodes]``) and costs."""

    returns: np.ndarray
    lengths: np.ndarray
    weights: np.ndarray
    end_steps: np.ndarray
    wall_times: np.ndarray  # seconds since training began, at the end of the episode's iteration
    env_steps: np.ndarray  # [runs]: steps each run took to finish its episodes
    compile_seconds: float
    train_seconds: float
    iterations: int
    learners: LearnerState  # each run's final weights and optimiser state, stacked over runs

    def take(self, runs: Sequence[int]) -> TrainResult:
        """The records of some runs only (costs are the whole batch's)."""
        index = np.asarray(runs)
        return replace(
            self,
            returns=self.returns[index],
            lengths=self.lengths[index],
            weights=self.weights[index],
            end_steps=self.end_steps[index],
            wall_times=self.wall_times[index],
            env_steps=self.env_steps[index],
            learners=jax.tree.map(lambda x: x[index], self.learners),
        )


def stack_runs(runs: Sequence[Any]) -> Any:
    """Stack per-run pytrees along a new leading axis (on the host: one transfer per leaf)."""
    return jax.tree.map(lambda *xs: jnp.asarray(np.stack(xs)), *runs)


def compile_iteration(env: Env, agent: AgentConfig, state: RunState, env_params: Any):
    """AOT-compile the vmapped iteration for this batch shape; returns (compiled, seconds)."""
    start = time.perf_counter()
    program = jax.jit(jax.vmap(lambda s, p: iteration(s, p, env, agent)), donate_argnums=0)
    compiled = program.lower(state, env_params).compile()
    return compiled, time.perf_counter() - start


#: The batch is compacted (finished runs dropped) when at most half of it is still training,
#: down to this size: runs that finish early stop costing compute, for log2(runs) recompiles.
MIN_BATCH = 4


def _batch_size(active: int) -> int:
    return max(MIN_BATCH, 1 << max(active - 1, 0).bit_length())


def _take(tree: Any, index: np.ndarray) -> Any:
    return jax.tree.map(lambda x: x[index], tree)


def _put(tree: Any, index: np.ndarray, part: Any) -> Any:
    return jax.tree.map(lambda x, y: x.at[index].set(y), tree, part)


def _check_health(health: Health, seeds: Sequence[int], agent: AgentConfig) -> None:
    """Raise TrainingError naming the seed, the step and the cause of the first NaN/inf."""
    utility_steps = np.asarray(health.utility_step)
    parameter_steps = np.asarray(health.parameters_step)
    for slot in np.flatnonzero(utility_steps >= 0):
        obs = np.asarray(health.utility_obs)[slot]
        raise TrainingError(
            f"utility {agent.utility.name!r} returned a non-finite value on observation {obs} "
            f"(run of seed {seeds[slot]}, env step {utility_steps[slot]})"
        )
    for slot in np.flatnonzero(parameter_steps >= 0):
        raise TrainingError(
            f"non-finite network weights after the PPO update at env step "
            f"{parameter_steps[slot]} (run of seed {seeds[slot]}); training stopped"
        )


def train(
    env: Env,
    agent: AgentConfig,
    seeds: Sequence[int],
    env_params: Sequence[Any],
    episodes: int,
    progress: Callable[[int, int], None] | None = None,
    initial: LearnerState | None = None,
    expert: Any = (),
) -> TrainResult:
    """Train one run per seed until each has completed ``episodes`` episodes.

    ``env_params[i]`` configures run i (e.g. its maze); ``progress(done, total)`` is called
    between iterations with the episodes completed by the slowest run. ``initial`` (stacked
    over runs) starts each run from given weights and optimiser state instead of a fresh init.
    ``expert`` (stacked over runs) is the data of ``agent.behaviour``, the expert that acts.
    Finished runs are frozen, and dropped from the batch once half of it has finished.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if len(seeds) < 1 or len(seeds) != len(env_params):
        raise ValueError("need at least one seed and one env params per seed")
    if agent.uses_utility:
        obs, _ = env.reset(jax.random.key(0), env_params[0])
        check_utility(agent.utility, obs, env_params[0], env.num_actions)
    all_params = stack_runs(env_params)
    everything = init_runs(seeds, env, all_params, agent, episodes)
    if initial is not None:
        everything = everything._replace(learner=initial)  # the batch in flight is a copy
    everything = everything._replace(expert=expert)
    slots = np.arange(len(seeds))  # the run held by each slot of the batch in flight
    state, params = _take(everything, slots), all_params
    programs: dict[int, Any] = {}
    compile_seconds = 0.0
    start = time.perf_counter()
    wall_times = np.zeros((len(seeds), episodes))
    counts = np.zeros(len(seeds), dtype=np.int64)
    iterations = 0
    while counts.min() < episodes:
        if len(slots) not in programs:
            programs[len(slots)], seconds = compile_iteration(env, agent, state, params)
            compile_seconds += seconds
        state = programs[len(slots)](state, params)
        _check_health(state.health, [seeds[run] for run in slots], agent)
        counts[slots] = np.minimum(np.asarray(state.log.count), episodes)
        elapsed = time.perf_counter() - start - compile_seconds
        for run in slots:
            wall_times[run, (np.arange(episodes) < counts[run]) & (wall_times[run] == 0)] = elapsed
        iterations += 1
        if progress is not None:
            progress(int(counts.min()), episodes)
        active = np.flatnonzero(counts < episodes)
        if len(active) > 0 and _batch_size(len(active)) < len(slots):
            everything = _put(everything, slots, state)
            size = _batch_size(len(active))
            padding = np.flatnonzero(counts >= episodes)[: size - len(active)]
            slots = np.concatenate([active, padding])
            state, params = _take(everything, slots), _take(all_params, slots)
    everything = _put(everything, slots, state)
    log = jax.tree.map(np.asarray, everything.log)
    return TrainResult(
        returns=log.returns,
        lengths=log.lengths,
        weights=log.weights,
        end_steps=log.end_steps,
        wall_times=wall_times,
        env_steps=log.end_steps[:, -1],
        compile_seconds=compile_seconds,
        train_seconds=time.perf_counter() - start - compile_seconds,
        iterations=iterations,
        learners=everything.learner,
    )
