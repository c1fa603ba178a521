"""DQN (Mnih et al. 2015) as Stable-Baselines3 runs it, with rl-baselines3-zoo's tuned
CartPole-v1 settings on cart pole and a compact variant of them elsewhere (``algos/dqn.py``
has every detail): it acts epsilon-greedily on its Q-values and learns from a replay buffer
kept in the jitted state of each run."""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp

from dtguided.algos import dqn
from dtguided.algos.method import Decision, Method, Source, register_method
from dtguided.algos.networks import stack_runs
from dtguided.algos.presets import check_preset


def epsilon_greedy_logits(q: jax.Array, eps: jax.Array, explore: jax.Array) -> jax.Array:
    """Logits of ``(1 - eps) * onehot(argmax q) + eps * explore``: a sample from them is an
    epsilon-greedy action whose exploratory draws follow ``explore`` (a distribution)."""
    greedy = jax.nn.one_hot(jnp.argmax(q), q.shape[-1])
    return jnp.log((1.0 - eps) * greedy + eps * explore)


@register_method
@dataclass(frozen=True)
class DQN(Method):
    """``dqn``: the zoo's tuned CartPole-v1 hyperparameters on cart pole, the compact ones
    elsewhere (:func:`settings`, docs/dqn.md)."""

    name = "dqn"
    label = "DQN"
    colour = "black"
    hatch = "x"
    summary = "DQN with a replay buffer and target network (rl-zoo's CartPole-v1 settings)"
    has_actor = False
    baseline = "dqn"

    dqn: dqn.DQNConfig = field(default_factory=dqn.DQNConfig)

    def init_learners(self, seeds, env) -> dqn.DQNState:
        obs_dim, actions = env.obs_shape[0], env.num_actions
        params = stack_runs(
            [dqn.init_q_network(s, obs_dim, actions, self.dqn.hidden) for s in seeds]
        )
        obs, _ = env.reset(jax.random.key(0), env.default_params())
        replay = dqn.empty_replay(self.dqn.buffer_size, obs.shape, obs.dtype)
        replays = jax.tree.map(lambda x: jnp.broadcast_to(x, (len(seeds), *x.shape)), replay)
        opt_state = jax.vmap(dqn.make_optimizer(self.dqn).init)(params)
        return dqn.DQNState(params, params, opt_state, replays)

    @property
    def rollout_steps(self) -> int:
        return self.dqn.train_freq

    @property
    def minibatches_per_update(self) -> int:
        return self.dqn.gradient_steps

    @property
    def update_cost(self) -> float:
        return self.dqn.gradient_steps * self.dqn.batch_size / self.dqn.train_freq

    def decide(
        self, params, obs, utilities, env_steps, minibatches, episode_step, adaptation
    ) -> Decision:
        del episode_step, adaptation
        q = dqn.q_values(params, obs)
        logits, weight = self.acting_logits(q, utilities, env_steps, minibatches)
        return Decision(logits, jnp.zeros_like(q), weight)

    def acting_logits(self, q, utilities, env_steps, minibatches) -> tuple[jax.Array, jax.Array]:
        """The logits it acts from given its Q-values, and the guidance weight in force:
        epsilon-greedy with uniform exploration, no guidance (DT-guided DQN's fusions
        override this)."""
        del utilities, minibatches
        uniform = jnp.full_like(q, 1.0 / q.shape[-1])
        return epsilon_greedy_logits(q, dqn.epsilon(self.dqn, env_steps), uniform), jnp.float32(0.0)

    def update(self, learner, rollout, last_obs, key, env_steps, minibatches):
        del last_obs, minibatches
        terminal = rollout.done & ~rollout.truncated
        return dqn.update(
            learner,
            rollout.obs,
            rollout.action,
            rollout.reward,
            rollout.next_obs,
            terminal,
            key,
            env_steps,
            self.dqn,
        )

    @classmethod
    def configure(cls, problem: Source, preset: str) -> DQN:
        check_preset(preset)
        return cls(dqn=settings(problem))


def settings(problem: Source) -> dqn.DQNConfig:
    """The zoo's tuned settings where it has them (cart pole), else :data:`dqn.COMPACT`."""
    return dqn.DQNConfig() if problem.dqn_tuned else dqn.COMPACT
