"""Cloning the heuristic: a warm start of an SB3 model by behaviour cloning from the DT agent.

``steps = clone_heuristic(model, heuristic)`` lets the DT agent (actions drawn from ``p_DT``)
act in the model's environment for ``demo_steps`` steps, then fits the model's policy to its
actions, as the JAX engine's ``bc-dt-ppo`` does: ``bc_steps`` Adam steps on minibatches drawn
uniformly from the steps of the episodes that ended within the data, cross-entropy on the
actions plus, for an actor-critic, ``vf_coef`` times the squared error of the value against
the discounted returns; a DQN's Q-network is fitted by the cross-entropy of its softmax. Where
it differs from the engine's: it steps the model's own optimiser (SB3's Adam, without PPO's
gradient clipping). It returns the environment steps
the demonstrations used, which a fair comparison counts as the method's interaction (the
injection study's rule: ``results/injection/README.md``). Train with ``model.learn`` after;
SB3 counts the learner's own steps from 0 (``reset_num_timesteps``), so keep the returned
number beside them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.dqn.policies import DQNPolicy

from dtguided.algos.imitation import BC_STEPS
from dtguided.integrations.sb3.guided import DTGuidedPolicy
from dtguided.integrations.sb3.heuristic import Heuristic

#: The DT agent's steps watched by default: DT-guided PPO's guidance horizon (``bc-dt-ppo``'s).
DEMO_STEPS = 10_000


def demonstrate(
    model: BaseAlgorithm, heuristic: Heuristic, steps: int, seed: int = 0
) -> dict[str, np.ndarray]:
    """``steps`` steps of the DT agent in ``model``'s (vectorised) environment: the
    observations, actions, rewards and episode ends, each ``[steps, n_envs, ...]``."""
    env = model.get_env()
    rng = np.random.default_rng(seed)
    num_actions = int(env.action_space.n)
    obs = env.reset()
    record: dict[str, list] = {"obs": [], "action": [], "reward": [], "done": []}
    for _ in range(-(-steps // env.num_envs)):
        action = heuristic.act(np.asarray(obs), num_actions, rng)
        record["obs"].append(np.asarray(obs))
        record["action"].append(action)
        obs, reward, done, _ = env.step(action)
        record["reward"].append(reward)
        record["done"].append(done)
    model._last_obs = None  # the learner resets the environment before its own first step
    return {key: np.stack(values) for key, values in record.items()}


def _returns(reward: np.ndarray, done: np.ndarray, gamma: float) -> np.ndarray:
    """Discounted returns to the end of each episode ``[steps, n_envs]``."""
    out = np.zeros_like(reward, dtype=np.float64)
    running = np.zeros(reward.shape[1])
    for t in range(reward.shape[0] - 1, -1, -1):
        running = reward[t] + gamma * running * (1.0 - done[t])
        out[t] = running
    return out


def _whole(done: np.ndarray) -> np.ndarray:
    """``bool [steps, n_envs]``: the steps of episodes that ended within the data (an
    unfinished last episode has no return to fit the critic to), as the engine's cloning."""
    steps = np.arange(done.shape[0])[:, None]
    last_end = np.where(done.any(0), done.shape[0] - 1 - np.argmax(done[::-1], axis=0), -1)
    return steps <= last_end


def clone_heuristic(
    model: BaseAlgorithm,
    heuristic: Heuristic,
    demo_steps: int = DEMO_STEPS,
    bc_steps: int = BC_STEPS,
    batch_size: int = 64,
    seed: int = 0,
) -> int:
    """Fit ``model``'s policy to the DT agent's actions (module docstring); the environment
    steps used."""
    policy = model.policy
    if isinstance(policy, DTGuidedPolicy):
        raise ValueError("clone into a plain SB3 policy: DT-guided PPO's acts on the heuristic")
    if not (isinstance(policy, DQNPolicy) or hasattr(policy, "evaluate_actions")):
        raise ValueError(
            f"cloning needs an actor-critic (PPO, A2C, MaskablePPO) or a DQN policy, not "
            f"{type(policy).__name__}"
        )
    demos = demonstrate(model, heuristic, demo_steps, seed)
    gamma = float(getattr(model, "gamma", 0.99))
    kept = _whole(demos["done"])
    if not kept.any():
        raise ValueError(
            f"no episode ended within demo_steps={demo_steps}: watch the DT agent longer"
        )
    obs = demos["obs"][kept]
    n = len(obs)
    actions = th.as_tensor(demos["action"][kept], device=policy.device)
    returns = _returns(demos["reward"], demos["done"], gamma)[kept]
    obs_tensor, _ = policy.obs_to_tensor(obs)
    returns_tensor = th.as_tensor(returns, dtype=th.float32, device=policy.device)
    vf_coef = float(getattr(model, "vf_coef", 0.5))
    rng = np.random.default_rng(seed)
    policy.set_training_mode(True)
    for _ in range(bc_steps):
        index = th.as_tensor(rng.integers(0, n, batch_size), device=policy.device)
        batch = (obs_tensor[index], actions[index], returns_tensor[index])
        loss = _clone_loss(policy, *batch, vf_coef)
        policy.optimizer.zero_grad()
        loss.backward()
        policy.optimizer.step()
    policy.set_training_mode(False)
    if isinstance(policy, DQNPolicy):  # the target network starts from the clone too
        policy.q_net_target.load_state_dict(policy.q_net.state_dict())
    return int(demos["action"].size)


def _clone_loss(policy: Any, obs: th.Tensor, actions: th.Tensor, returns, vf_coef: float):
    if isinstance(policy, DQNPolicy):
        logits = policy.q_net(obs)
        return th.nn.functional.cross_entropy(logits, actions)
    values, log_prob, _ = policy.evaluate_actions(obs, actions)
    return -log_prob.mean() + vf_coef * ((values.flatten() - returns) ** 2).mean()
