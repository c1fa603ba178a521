"""A problem and a method defined outside the package, registered from the user's own code.

The *corridor*: cells 0..n-1 in a row, start at 0, exit at n-1; actions 0 (left) and 1 (right).
Reaching the exit gives +1 and ends the episode; every other step costs 1/cap, and the
episode is cut after cap = 4n steps, so returns lie in [-1, 1]. Its length n is the variant.
Its utility says "go right", a perfect heuristic here.

The method *uniform* acts uniformly at random and never learns: the floor a method must beat.

Run it through the command line (the module is loaded with ``--plugin``)::

    dtguided --plugin examples/corridor.py list
    dtguided --plugin examples/corridor.py train --env corridor --corridor-length 12 \\
        --agent dt-ppo --seeds 4 --episodes 50
    dtguided --plugin examples/corridor.py reproduce --problems corridor \\
        --agents uniform,ppo,dt-ppo --seeds 4 --episodes 50 --out corridor-results
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp

from dtguided.algos import Decision, Method, PPOConfig, register_method
from dtguided.envs import TimeStep
from dtguided.guidance import Knowledge, stateless
from dtguided.problems import Problem, Variants, register_problem

STEPS_PER_CELL = 4


class CorridorParams(NamedTuple):
    length: jax.Array  # int32 n


class CorridorState(NamedTuple):
    pos: jax.Array  # int32
    time: jax.Array  # int32


class Corridor:
    """Observation: the position as a fraction of the corridor, one float."""

    name = "corridor"
    num_actions = 2
    obs_shape = (1,)

    def default_params(self) -> CorridorParams:
        return CorridorParams(jnp.int32(10))

    def episode_cap(self, params: CorridorParams) -> int:
        return STEPS_PER_CELL * int(params.length)

    def _obs(self, pos: jax.Array, params: CorridorParams) -> jax.Array:
        return (pos / (params.length - 1)).astype(jnp.float32)[None]

    def reset(self, key: jax.Array, params: CorridorParams):
        del key
        pos = jnp.int32(0)
        return self._obs(pos, params), CorridorState(pos, jnp.int32(0))

    def step(self, key, state: CorridorState, action, params: CorridorParams) -> TimeStep:
        del key
        pos = jnp.clip(state.pos + 2 * action - 1, 0, params.length - 1)
        time = state.time + 1
        cap = STEPS_PER_CELL * params.length
        at_exit = pos == params.length - 1
        reward = jnp.where(at_exit, 1.0, -1.0 / cap.astype(jnp.float32))
        truncated = (time >= cap) & ~at_exit
        return TimeStep(
            self._obs(pos, params), CorridorState(pos, time), reward, at_exit, truncated
        )


def _go_right(obs: jax.Array, env_params: CorridorParams) -> jax.Array:
    del obs, env_params
    return jnp.array([0.0, 1.0])


class CorridorProblem(Problem):
    name = "corridor"
    label = "Corridor"
    return_range = (-1.0, 1.0)
    variants = Variants("length", "--corridor-length", 3, 200, 10, grid=(10, 20), quick=(10,))

    def env(self, variants: Sequence[int | None]) -> Corridor:
        del variants  # every length shares one env; the length travels in the params
        return Corridor()

    def params(self, env: Corridor, variant: int | None, seed: int) -> CorridorParams:
        del env, seed
        return CorridorParams(jnp.int32(self.check_variant(variant)))

    def knowledge(self, preset: str) -> Knowledge:
        del preset
        return Knowledge(stateless(_go_right, "go-right"))


@dataclass(frozen=True)
class Uniform(Method):
    name = "uniform"
    label = "Uniform random"
    colour = "tab:gray"
    summary = "acts uniformly at random, never learns"
    learns = False

    ppo: PPOConfig = field(default_factory=PPOConfig)

    def decide(
        self, params, obs, utilities, env_steps, minibatches, episode_step, adaptation
    ) -> Decision:
        del utilities, env_steps, minibatches, episode_step, adaptation
        zeros = jnp.zeros(params["actor"][-1]["b"].shape, jnp.float32)
        return Decision(zeros, zeros, jnp.float32(0.0))

    @classmethod
    def configure(cls, problem, preset: str) -> Uniform:
        del problem, preset
        return cls()


register_problem(CorridorProblem())
register_method(Uniform)
