"""KL to the prior on Stable-Baselines3: PPO whose loss adds ``beta * KL(pi || p_DT)``, the
behaviour-prior penalty (Tirumala et al.), ``beta = strength * w`` with ``w`` on a guidance
schedule (linear to 0 over 10,000 steps by default), as the JAX engine's ``kl-ppo``. The
network alone acts; the prior only pulls its updates. ``beta`` is set at each update from the
steps so far, as the engine's; ``p_DT`` of a minibatch is computed from its observations.
"""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy

from dtguided.guidance.schedules import GuidanceSchedule, linear
from dtguided.integrations.sb3.guided import check_schedule, kl_divergence, with_loss
from dtguided.integrations.sb3.heuristic import (
    BatchUtility,
    Heuristic,
    as_heuristic,
    batch_of,
    check_env,
    require_heuristic,
)


class KLPolicy(ActorCriticPolicy):
    """SB3's actor-critic whose training loss carries ``beta * KL(pi || p_DT)``."""

    heuristic: Heuristic | None = None
    beta: float = 0.0

    def __init__(self, observation_space, action_space, *args, **kwargs):
        check_env(action_space, "KL to the prior")
        super().__init__(observation_space, action_space, *args, **kwargs)

    def evaluate_actions(self, obs: th.Tensor, actions: th.Tensor):
        values, log_prob, entropy = super().evaluate_actions(obs, actions)
        if self.heuristic is None or self.beta == 0.0:
            return values, log_prob, entropy
        num_actions = int(self.action_space.n)
        batch = batch_of(obs.detach().cpu().numpy(), self.observation_space)
        log_prior = th.as_tensor(self.heuristic.log_prior(batch, num_actions), device=obs.device)
        log_probs = th.log_softmax(self.get_distribution(obs).distribution.logits, dim=-1)
        penalty = self.beta * kl_divergence(log_probs, log_prior)
        return values, with_loss(log_prob, penalty), entropy


class KLPPO(PPO):
    """SB3's PPO with the KL penalty toward ``p_DT`` (module docstring); every other argument
    is PPO's own. ``utility``: a :class:`Heuristic`, or a batch function with ``temperature``
    and ``prior``."""

    policy_aliases = {"MlpPolicy": KLPolicy}  # noqa: RUF012 (SB3's class attribute)

    def __init__(
        self,
        policy: Any,
        env: Any,
        utility: Heuristic | BatchUtility | None = None,
        temperature: float | None = None,
        guidance: GuidanceSchedule | None = None,
        prior: str | None = None,
        strength: float = 1.0,
        **kwargs: Any,
    ):
        if strength < 0:
            raise ValueError(f"strength must be >= 0, got {strength}")
        require_heuristic(utility, kwargs, "KLPPO")
        # None: SB3's load, which restores the saved heuristic after this
        self.heuristic = None if utility is None else as_heuristic(utility, temperature, prior)
        self.schedule = guidance or linear(10_000)
        check_schedule(self.schedule)
        if self.schedule.kind == "per-call":
            raise ValueError(
                "KLPPO's beta follows environment steps: schedule 'per-call' counts "
                "minibatches, the JAX engine's kl-ppo only"
            )
        self.strength = strength
        super().__init__(policy, env, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        if not isinstance(self.policy, KLPolicy):
            raise ValueError(
                f"KLPPO needs a KLPolicy ('MlpPolicy'), not {type(self.policy).__name__}"
            )
        self.policy.heuristic = self.heuristic

    @property
    def beta(self) -> float:
        """``strength * w`` at the current step (0 without a heuristic)."""
        if self.heuristic is None:
            return 0.0
        return self.strength * float(self.schedule.weight(self.num_timesteps, 0))

    def train(self) -> None:
        self.policy.beta = self.beta
        self.logger.record("guidance/beta", self.policy.beta)
        super().train()
