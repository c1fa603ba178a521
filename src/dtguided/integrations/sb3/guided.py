"""DT-guided PPO for any discrete-action Gymnasium environment, on Stable-Baselines3.

``DTGuidedPPO("MlpPolicy", env, utility=heuristic, guidance=linear(10_000))`` is SB3's own
PPO with two pieces swapped in:

- :class:`DTGuidedPolicy` adds ``w * log p_DT(s)`` to the actor's logits. When it acts (rollout
  collection, ``predict``) it evaluates the utility on the whole batch of observations at once,
  with the guidance weight of the current environment step.
- :class:`GuidedRolloutBuffer` stores ``w * log p_DT`` as acted with (``stored``, the default,
  as the JAX engine's ``paper`` preset: the PPO ratio measures only the network's change), or
  ``log p_DT``, weighed at training time by the w of each minibatch (``current``, the authors'
  code), and the guided policy's log-probs of every action as collected, in fields of its own
  beside SB3's; each training minibatch's samples carry them (:class:`GuidedSamples`), and the
  policy takes them for the minibatch SB3's ``train`` evaluates next.
- ``distillation=c`` (default 0.3, as the ``paper`` preset) adds ``c * KL(target || pi_net)``
  to SB3's loss; the target is the guided policy as collected (``distillation_target=
  "collected"``, the default) or the fused policy rebuilt at each minibatch (``"fused"``)
  (``docs/method.md``).

The utility is a :class:`~dtguided.integrations.sb3.heuristic.Heuristic` (or a bare batch
function ``[B, ...] -> [B, num_actions]`` with ``temperature`` and ``prior``).
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.policies import ActorCriticPolicy

from dtguided.algos.ppo import check_distillation
from dtguided.guidance.fusion import fuse, guidance_term
from dtguided.guidance.schedules import GuidanceSchedule, linear
from dtguided.integrations.sb3.heuristic import (
    BatchUtility,
    Heuristic,
    as_heuristic,
    batch_of,
    check_env,
)

#: The observation spaces whose batch is one array, as a utility takes it.
_OBSERVATIONS = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)


def check_schedule(schedule: GuidanceSchedule) -> None:
    """Refuse the schedules of the JAX engine only (per-state and adaptive weights)."""
    if schedule.per_state or schedule.adapts:
        raise ValueError(f"schedule {schedule.kind!r} is the JAX engine's only (dtguided train)")


@dataclass
class Guide:
    """Heuristic and schedule: the guidance term for a batch of observations.

    ``update_guidance`` as DT-guided PPO's in the JAX engine: ``stored`` keeps ``w * log p_DT``
    as collected; ``current`` (the authors' code) keeps ``log p_DT`` and weighs it at training
    time with the w of that minibatch. (``consistent`` is the JAX engine's only.)
    ``distillation`` weighs the pull of the network toward ``distillation_target``.
    """

    heuristic: Heuristic
    schedule: GuidanceSchedule
    update_guidance: str = "stored"
    distillation: float = 0.3
    distillation_target: str = "collected"

    def __post_init__(self) -> None:
        check_schedule(self.schedule)
        if self.update_guidance not in ("stored", "current"):
            raise ValueError(
                f"update_guidance {self.update_guidance!r} is not available with SB3; "
                "expected stored or current"
            )
        check_distillation(self.distillation, self.distillation_target)
        self.entropies: list[float] = []  # p_DT's mean entropy per acting call, for the logger

    def __setstate__(self, state: dict) -> None:
        """A guide saved before the heuristic object (its utility and prior apart) loads too."""
        if "heuristic" not in state:
            prior = state.pop("prior")
            state["heuristic"] = Heuristic(state.pop("utility"), prior.temperature, prior.kind)
            state["heuristic"]._checked = True
        state = {k: v for k, v in state.items() if k not in ("_log_prob", "_checked")}
        self.__dict__.update({"entropies": [], **state})

    def weight(self, env_steps: int, minibatches: int) -> float:
        return float(self.schedule.weight(env_steps, minibatches))

    def log_prior(self, obs: np.ndarray, num_actions: int) -> np.ndarray:
        """``log p_DT`` of ``obs [B, ...]``, float32 ``[B, num_actions]`` (the utility checked)."""
        return self.heuristic.log_prior(obs, num_actions)

    def terms(
        self,
        obs: np.ndarray,
        num_actions: int,
        env_steps: int,
        minibatches: int,
        weight: float | None = None,
        rollout: bool = False,
    ):
        """(the term to act with, ``w * log p_DT``; the term to store with the transition);
        ``weight`` in place of the schedule's w (``predict(..., guidance_weight=w)``);
        ``rollout``: a rollout's step, whose p_DT entropy the logger reports."""
        w = np.float32(self.weight(env_steps, minibatches) if weight is None else weight)
        log_prior = self.log_prior(obs, num_actions)
        if rollout:
            self.entropies.append(float(-(np.exp(log_prior) * log_prior).sum(-1).mean()))
        acting = guidance_term(w, log_prior).astype(np.float32)
        return acting, acting if self.update_guidance == "stored" else log_prior

    def at_update(self, stored: th.Tensor, env_steps: int, minibatches: int) -> th.Tensor:
        """The term a training minibatch is evaluated with."""
        if self.update_guidance == "stored":
            return stored
        return guidance_term(self.weight(env_steps, minibatches), stored)


def kl_divergence(log_p: th.Tensor, log_q: th.Tensor) -> th.Tensor:
    """``KL(p || q)`` of log-probs over the last axis, mean over the minibatch."""
    return (log_p.exp() * (log_p - log_q)).sum(-1).mean()


def distillation_loss(net_logits: th.Tensor, target: th.Tensor) -> th.Tensor:
    """``KL(target || pi_net)``, ``target`` (log-probs) held fixed."""
    return kl_divergence(target.detach(), th.log_softmax(net_logits, dim=-1))


class _WithLoss(th.autograd.Function):
    """The identity on ``carrier`` whose backward pass also gives ``extra`` a gradient of 1: the
    loss that SB3's PPO back-propagates from ``carrier`` is then its own plus ``extra``, without
    a copy of PPO's training loop (the gradient clipping sees the sum, as in the JAX engine)."""

    @staticmethod
    def forward(ctx, carrier: th.Tensor, extra: th.Tensor) -> th.Tensor:
        return carrier.clone()

    @staticmethod
    def backward(ctx, grad: th.Tensor):
        return grad, th.ones((), dtype=grad.dtype, device=grad.device)


def with_loss(carrier: th.Tensor, extra: th.Tensor) -> th.Tensor:
    """``carrier``, whose backward pass adds ``extra`` to the loss (:class:`_WithLoss`)."""
    return _WithLoss.apply(carrier, extra)


class DTGuidedPolicy(ActorCriticPolicy):
    """SB3's actor-critic MLP with logits ``actor(s) + w * log p_DT(s)``.

    Acting (rollouts, ``predict``), it computes the guidance term of the observations itself,
    with the weight of the current step; training, it takes the minibatch's stored term and
    collected log-probs from the rollout buffer (:attr:`minibatch`, set by
    :meth:`GuidedRolloutBuffer.get` for the minibatch SB3's ``train`` evaluates next).
    """

    guide: Guide | None = None
    env_steps: int = 0
    minibatches: int = 0
    #: The last rollout action's stored term and log-probs (set by ``forward`` only: a
    #: ``predict`` between acting and the buffer's ``add``, as an evaluation callback makes,
    #: does not overwrite them).
    last_guidance: np.ndarray | None = None
    last_log_probs: np.ndarray | None = None
    stored_term: np.ndarray | None = None
    #: The training minibatch's samples (stored terms and collected log-probs) being evaluated.
    minibatch: GuidedSamples | None = None

    #: The guidance weight ``predict(..., guidance_weight=w)`` acts with (None: the schedule's).
    fixed_weight: float | None = None

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, *args, **kw):
        check_env(action_space, "DT guidance")
        if not isinstance(observation_space, _OBSERVATIONS):
            raise ValueError(
                "DT guidance needs a Box, Discrete, MultiDiscrete or MultiBinary observation "
                f"space (one array per observation for the utility), not {observation_space}"
            )
        super().__init__(observation_space, action_space, *args, **kw)

    def _acting_term(self, obs: th.Tensor, rollout: bool = False) -> th.Tensor:
        """The guidance term to act with on observations as the environment gives them (a
        ``Discrete`` space's integers too: SB3's preprocessing one-hots them for the network
        alone); ``stored_term``: what the buffer stores with them."""
        actions = int(self.action_space.n)
        if self.guide is None or self.fixed_weight == 0:
            acting = stored = np.zeros((obs.shape[0], actions), dtype=np.float32)
        else:
            acting, stored = self.guide.terms(
                batch_of(obs.detach().cpu().numpy(), self.observation_space),
                actions,
                self.env_steps,
                self.minibatches,
                self.fixed_weight,
                rollout,
            )
        self.stored_term = stored
        return th.as_tensor(acting, device=obs.device)

    def _latents(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        features = self.extract_features(obs)
        if self.share_features_extractor:
            return self.mlp_extractor(features)
        pi_features, vf_features = features
        return (
            self.mlp_extractor.forward_actor(pi_features),
            self.mlp_extractor.forward_critic(vf_features),
        )

    def _distribution(self, latent_pi: th.Tensor, guidance: th.Tensor):
        logits = fuse(self.action_net(latent_pi), guidance)
        return self.action_dist.proba_distribution(action_logits=logits)

    def _distilled(self, log_prob, latent_pi, guidance, collected):
        """``log_prob`` carrying the distillation loss into SB3's backward pass."""
        if self.guide is None or not self.guide.distillation:
            return log_prob
        net = self.action_net(latent_pi)
        if self.guide.distillation_target == "collected" and collected is not None:
            target = collected
        else:  # rebuilt (raw observations have no collected policy but the one acting now)
            target = th.log_softmax(fuse(net, guidance), dim=-1)
        kl = distillation_loss(net, target)
        return with_loss(log_prob, self.guide.distillation * kl)

    def forward(self, obs: th.Tensor, deterministic: bool = False):
        guidance = self._acting_term(obs, rollout=True)
        latent_pi, latent_vf = self._latents(obs)
        distribution = self._distribution(latent_pi, guidance)
        self.last_guidance = self.stored_term  # what the buffer stores with the step
        self.last_log_probs = distribution.distribution.logits.detach().cpu().numpy()
        actions = distribution.get_actions(deterministic=deterministic)
        log_prob = distribution.log_prob(actions)
        return actions.reshape((-1, *self.action_space.shape)), self.value_net(latent_vf), log_prob

    def evaluate_actions(self, obs: th.Tensor, actions: th.Tensor):
        """One training minibatch (SB3's PPO calls this once per minibatch: counted here),
        with the buffer's stored terms and collected log-probs; outside training (no
        minibatch from the buffer) the terms of the observations as acting computes them."""
        batch = self.minibatch
        if batch is not None and batch.observations is obs:
            guidance, collected = batch.guidance.float(), batch.collected.float()
            if self.guide is not None:
                guidance = self.guide.at_update(guidance, self.env_steps, self.minibatches)
        else:
            guidance, collected = self._acting_term(obs), None
        self.minibatches += 1
        latent_pi, latent_vf = self._latents(obs)
        distribution = self._distribution(latent_pi, guidance)
        log_prob = self._distilled(distribution.log_prob(actions), latent_pi, guidance, collected)
        return self.value_net(latent_vf), log_prob, distribution.entropy()

    def get_distribution(self, obs: th.Tensor):
        guidance = self._acting_term(obs)
        features = super(ActorCriticPolicy, self).extract_features(obs, self.pi_features_extractor)
        return self._distribution(self.mlp_extractor.forward_actor(features), guidance)


class GuidedSamples(NamedTuple):
    """SB3's rollout minibatch (its fields first, as SB3's ``train`` reads them by name) and
    each sample's stored guidance term and collected log-probs (``[batch, num_actions]``)."""

    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    guidance: th.Tensor
    collected: th.Tensor


class GuidedRolloutBuffer(RolloutBuffer):
    """A rollout buffer that also keeps each step's guidance term and the guided policy's
    log-probs as collected (each ``[n_envs, num_actions]``)."""

    policy: DTGuidedPolicy | None = None

    def reset(self) -> None:
        super().reset()
        shape = (self.buffer_size, self.n_envs, self.action_space.n)
        self.guidance = np.zeros(shape, np.float32)
        self.collected = np.zeros(shape, np.float32)

    def add(self, obs, action, reward, episode_start, value, log_prob) -> None:
        if self.policy is not None and self.policy.last_guidance is not None:
            self.guidance[self.pos] = self.policy.last_guidance
            self.collected[self.pos] = self.policy.last_log_probs
        super().add(obs, action, reward, episode_start, value, log_prob)

    def get(self, batch_size: int | None = None) -> Generator[GuidedSamples, None, None]:
        """SB3's minibatches, each handed to the policy as the one it evaluates next."""
        if not self.generator_ready:
            self.guidance = self.swap_and_flatten(self.guidance)
            self.collected = self.swap_and_flatten(self.collected)
        for samples in super().get(batch_size):
            if self.policy is not None:  # it knows the minibatch by its observations tensor
                self.policy.minibatch = samples
            yield samples
        if self.policy is not None:
            self.policy.minibatch = None

    def _get_samples(self, batch_inds: np.ndarray, env=None) -> GuidedSamples:
        samples = super()._get_samples(batch_inds, env)
        extra = (self.guidance[batch_inds], self.collected[batch_inds])
        return GuidedSamples(*samples, *map(self.to_torch, extra))


class DTGuidedPPO(PPO):
    """SB3's PPO with DT guidance; every other argument is PPO's own. ``utility``: a
    :class:`Heuristic`, or a batch function with ``temperature`` and ``prior``."""

    policy_aliases = {"MlpPolicy": DTGuidedPolicy}  # noqa: RUF012 (SB3's class attribute)

    def __init__(
        self,
        policy: str | type[DTGuidedPolicy],
        env: Any,
        utility: Heuristic | BatchUtility | None = None,
        temperature: float | None = None,
        guidance: GuidanceSchedule | None = None,
        prior: str | None = None,
        update_guidance: str = "stored",
        distillation: float = 0.3,
        distillation_target: str = "collected",
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        self.guide = (
            None
            if utility is None
            else Guide(
                as_heuristic(utility, temperature, prior),
                guidance or linear(10_000),
                update_guidance,
                distillation,
                distillation_target,
            )
        )
        self.guide_minibatches = 0
        super().__init__(
            policy,
            env,
            rollout_buffer_class=GuidedRolloutBuffer,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )

    @property
    def num_timesteps(self) -> int:
        return self._num_timesteps

    @num_timesteps.setter
    def num_timesteps(self, value: int) -> None:
        self._num_timesteps = value
        if getattr(self, "policy", None) is not None:
            self.policy.env_steps = value

    def _setup_model(self) -> None:
        super()._setup_model()
        self.rollout_buffer.policy = self.policy
        self.policy.guide = self.guide
        self.policy.env_steps = self.num_timesteps
        self.policy.minibatches = self.guide_minibatches

    def train(self) -> None:
        """SB3's update; then the guidance weight and p_DT's mean entropy over the rollout in
        SB3's logger (``guidance/weight``, ``guidance/prior_entropy``: TensorBoard, CSV)."""
        self.logger.record("guidance/weight", self.guidance_weight)
        if self.guide is not None and self.guide.entropies:
            self.logger.record("guidance/prior_entropy", float(np.mean(self.guide.entropies)))
            self.guide.entropies.clear()
        super().train()
        self.guide_minibatches = self.policy.minibatches

    def predict(
        self,
        observation,
        state=None,
        episode_start=None,
        deterministic: bool = False,
        guidance_weight: float | None = None,
    ):
        """SB3's ``predict``; ``guidance_weight=w`` acts with ``w`` in place of the schedule's
        (``0.0``: the network alone, without the utility; ``1.0``: fully guided)."""
        self.policy.fixed_weight = guidance_weight
        try:
            return super().predict(observation, state, episode_start, deterministic)
        finally:
            self.policy.fixed_weight = None

    @property
    def guidance_weight(self) -> float:
        """w at the current step (0 without a utility)."""
        if self.guide is None:
            return 0.0
        return self.guide.weight(self.num_timesteps, self.guide_minibatches)
