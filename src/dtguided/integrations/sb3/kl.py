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
from dtguided.integrations.sb3.guided import check_schedule, with_loss
from dtguided.integrations.sb3.heuristic import BatchUtility, Heuristic, as_heuristic


def prior_kl(log_probs: th.Tensor, log_prior: th.Tensor) -> th.Tensor:
    """``KL(pi || p_DT)`` averaged over a minibatch (``log_probs`` of every action)."""
    return (log_probs.exp() * (log_probs - log_prior)).sum(-1).mean()


class KLPolicy(ActorCriticPolicy):
    """SB3's actor-critic whose training loss carries ``beta * KL(pi || p_DT)``."""

    heuristic: Heuristic | None = None
    beta: float = 0.0

    def evaluate_actions(self, obs: th.Tensor, actions: th.Tensor):
        values, log_prob, entropy = super().evaluate_actions(obs, actions)
        if self.heuristic is None or self.beta == 0.0:
            return values, log_prob, entropy
        num_actions = int(self.action_space.n)
        log_prior = self.heuristic.log_prior(obs.detach().cpu().numpy(), num_actions)
        log_probs = th.log_softmax(self.get_distribution(obs).distribution.logits, dim=-1)
        penalty = self.beta * prior_kl(log_probs, th.as_tensor(log_prior, device=obs.device))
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
        temperature: float = 0.5,
        guidance: GuidanceSchedule | None = None,
        prior: str = "softmax",
        strength: float = 1.0,
        **kwargs: Any,
    ):
        if strength < 0:
            raise ValueError(f"strength must be >= 0, got {strength}")
        # None: SB3's load, which restores the saved heuristic after this
        self.heuristic = None if utility is None else as_heuristic(utility, temperature, prior)
        self.schedule = guidance or linear(10_000)
        check_schedule(self.schedule)
        self.strength = strength
        super().__init__(policy, env, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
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
