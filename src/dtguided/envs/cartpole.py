"""The paper's cart pole: gymnasium's CartPole-v1 dynamics with gravity 9.81 and a 100-step cap."""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from dtguided.envs.base import TimeStep


class CartPoleParams(NamedTuple):
    """Physical constants and episode rules (gymnasium's names and values, except gravity/cap)."""

    gravity: float = 9.81
    masscart: float = 1.0
    masspole: float = 0.1
    length: float = 0.5  # half the pole's length
    force_mag: float = 10.0
    tau: float = 0.02
    theta_threshold: float = 12 * 2 * math.pi / 360
    x_threshold: float = 2.4
    reset_bound: float = 0.05
    max_steps: int = 100


class CartPoleState(NamedTuple):
    physics: jax.Array  # float32 [4]: x, x_dot, theta, theta_dot
    time: jax.Array  # int32: steps taken in this episode


class CartPole:
    """Observation ``[x, x_dot, theta, theta_dot]``; action 0 pushes left, 1 pushes right."""

    name = "cartpole"
    num_actions = 2
    obs_shape = (4,)

    def default_params(self) -> CartPoleParams:
        return CartPoleParams()

    def episode_cap(self, params: CartPoleParams) -> int:
        """The most steps an episode can take (host-side)."""
        return int(params.max_steps)

    def reset(self, key: jax.Array, params: CartPoleParams) -> tuple[jax.Array, CartPoleState]:
        physics = jax.random.uniform(
            key, (4,), minval=-params.reset_bound, maxval=params.reset_bound
        )
        return physics, CartPoleState(physics, jnp.int32(0))

    def step(
        self, key: jax.Array, state: CartPoleState, action: jax.Array, params: CartPoleParams
    ) -> TimeStep:
        del key  # the dynamics are deterministic
        x, x_dot, theta, theta_dot = state.physics
        force = jnp.where(action == 1, params.force_mag, -params.force_mag)
        cos, sin = jnp.cos(theta), jnp.sin(theta)
        total_mass = params.masspole + params.masscart
        polemass_length = params.masspole * params.length
        temp = (force + polemass_length * theta_dot**2 * sin) / total_mass
        theta_acc = (params.gravity * sin - cos * temp) / (
            params.length * (4.0 / 3.0 - params.masspole * cos**2 / total_mass)
        )
        x_acc = temp - polemass_length * theta_acc * cos / total_mass
        physics = jnp.stack(
            [
                x + params.tau * x_dot,
                x_dot + params.tau * x_acc,
                theta + params.tau * theta_dot,
                theta_dot + params.tau * theta_acc,
            ]
        )
        time = state.time + 1
        terminated = (jnp.abs(physics[0]) > params.x_threshold) | (
            jnp.abs(physics[2]) > params.theta_threshold
        )
        truncated = (time >= params.max_steps) & ~terminated
        return TimeStep(
            physics, CartPoleState(physics, time), jnp.float32(1.0), terminated, truncated
        )
