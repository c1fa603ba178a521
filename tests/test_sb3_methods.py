"""Every SB3 method with one heuristic, against hand-checked cases: the heuristic's checks, KL's
penalty against NumPy, JSRL's guide steps kept from the learner and its curriculum, PBRS's
shaped rewards telescoping over an episode, a mask removing exactly the impossible actions,
the clone of a DT agent; each trains on FrozenLake (Discrete observations, no user wrapper)
and round-trips save/load with its heuristic."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor

from dtguided.integrations.sb3 import (
    KLPPO,
    DTGuidedDQN,
    DTGuidedPPO,
    Heuristic,
    HeuristicMask,
    HuRLPPO,
    HuRLReward,
    JumpStart,
    MaskedDQN,
    PBRSReward,
    clone_heuristic,
)
from dtguided.integrations.sb3.guided import kl_divergence

torch.set_num_threads(1)

#: FrozenLake 4x4's moves (its action order: left, down, right, up) and a wall's utility.
MOVES = np.array([(0, -1), (1, 0), (0, 1), (-1, 0)])
WALL = -2.0


def _distance_utility(states: np.ndarray) -> np.ndarray:
    """FrozenLake 4x4: minus the Manhattan distance to the goal (3, 3) after each move, over 6;
    a move into the border (which stays put) is :data:`WALL`."""
    states = np.atleast_1d(np.asarray(states)).reshape(-1).astype(int)
    cell = np.stack(divmod(states, 4), axis=-1)[:, None, :] + MOVES[None]
    inside = np.all((cell >= 0) & (cell <= 3), axis=-1)
    distance = np.abs(3 - cell).sum(-1) / 6.0
    return np.where(inside, -distance, WALL).astype(np.float32)


def _heuristic(temperature: float = 0.1) -> Heuristic:
    return Heuristic(
        _distance_utility,
        temperature,
        range=(WALL, 0.0),
        impossible=lambda values: values == WALL,
        name="frozen-lake-distance",
    )


def _lake() -> gym.Env:
    return gym.make("FrozenLake-v1", is_slippery=False)


def test_a_heuristic_of_the_wrong_shape_or_with_nan_names_the_observation():
    wrong = Heuristic(lambda obs: np.zeros((len(obs), 3)), name="three")
    with pytest.raises(ValueError, match=r"'three' returned shape \(2, 3\) .* expected \(2, 4\)"):
        wrong.log_prior(np.array([0, 5]), 4)
    holes = Heuristic(lambda obs: np.where(obs[:, None] == 5, np.nan, np.zeros((len(obs), 4))))
    with pytest.raises(ValueError, match="non-finite values on observation 5"):
        holes.log_prior(np.array([0, 5]), 4)
    bare = Heuristic(_distance_utility, name="bare")
    with pytest.raises(ValueError, match="'bare' declares no range: shaping"):
        PBRSReward(_lake(), bare, (0.0, 1.0), 0.99)
    with pytest.raises(ValueError, match="'bare' declares no impossible: masking"):
        HeuristicMask(_lake(), bare)
    with pytest.raises(ValueError, match="declares no impossible: masking"):
        MaskedDQN("MlpPolicy", _lake(), bare)


def test_kls_penalty_is_the_kl_from_the_policy_to_the_prior():
    rng = np.random.default_rng(0)
    logits, prior = rng.normal(size=(5, 4)), rng.normal(size=(5, 4))
    log_pi = logits - np.log(np.exp(logits).sum(1, keepdims=True))
    log_p = prior - np.log(np.exp(prior).sum(1, keepdims=True))
    expected = np.mean(np.sum(np.exp(log_pi) * (log_pi - log_p), axis=1))
    got = kl_divergence(torch.as_tensor(log_pi), torch.as_tensor(log_p))
    assert float(got) == pytest.approx(expected, rel=1e-6)


def test_the_penalty_reaches_the_gradient_with_its_weight():
    """KL PPO's evaluate_actions: the log-probs SB3 back-propagates carry beta times the
    penalty's gradient, and nothing at beta = 0."""
    model = KLPPO("MlpPolicy", _lake(), _heuristic(), n_steps=64, batch_size=32, seed=0)
    obs = torch.as_tensor(np.arange(16))
    actions = torch.as_tensor(np.arange(16) % 4)

    def gradient(beta: float) -> torch.Tensor:
        model.policy.beta = beta
        model.policy.zero_grad()
        _, log_prob, _ = model.policy.evaluate_actions(obs, actions)
        log_prob.sum().backward()
        return model.policy.action_net.weight.grad.clone()

    plain, half, whole = gradient(0.0), gradient(0.5), gradient(1.0)
    assert not torch.allclose(plain, whole)
    torch.testing.assert_close(half - plain, (whole - plain) / 2, rtol=1e-4, atol=1e-6)


class _Corridor(gym.Env):
    """States 0..9 on a line, start 0; action 1 moves right, 0 stays; reward 1 a step; the
    episode ends at 9 (terminated) or after 20 steps (truncated)."""

    observation_space = gym.spaces.Discrete(10)
    action_space = gym.spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.state, self.t = 0, 0
        return self.state, {}

    def step(self, action):
        self.state, self.t = min(self.state + int(action), 9), self.t + 1
        return self.state, 1.0, self.state == 9, self.t >= 20, {}


def _rightward(states: np.ndarray) -> np.ndarray:
    return np.tile(np.array([0.0, 100.0], np.float32), (len(np.atleast_1d(states)), 1))


def test_jsrls_guide_acts_first_and_its_curriculum_shrinks_its_steps():
    """The guide always moves right: each of its episodes takes 9 steps. The calibration's 2
    episodes, played whole inside reset, measure H = 9 and, as evaluations (returns 9, 9),
    fill the window of 2, which moves the curriculum on (the first full window always does):
    at stage 1 of 2 the guide takes h = ceil(0.5 * 9) = 5 steps and the learner's first
    observation is state 5; every guide step is counted apart from the learner's."""
    env = JumpStart(_Corridor(), Heuristic(_rightward), calibration=2, stages=2, window=2)
    obs, _ = env.reset(seed=0)
    assert env.measured_episodes == 2 and env.measured_steps == 18
    assert env.stage == 1 and env.handover() == 5
    assert obs == 5 and env.guide_steps == 18 + 5
    obs, reward, terminated, truncated, _ = env.step(1)  # the learner's first step
    assert (obs, reward) == (6, 1.0) and not (terminated or truncated)
    for _ in range(3):
        obs, *_ = env.step(1)
    assert obs == 9 and env.episode_return == 9.0  # guide and learner's steps together
    assert env.stage == 1  # a window of this stage's own returns is not full yet
    env.reset()
    for _ in range(4):
        env.step(1)
    env.reset()  # returns 9, 9 at stage 1 hold the best (9): the last stage, the learner alone
    assert env.stage == 2 and env.handover() == 0 and env.guide_steps == 18 + 5 + 5


def test_pbrs_rewards_telescope_over_an_episode():
    """sum_t gamma^t (r_t + gamma Phi(s_t+1) - Phi(s_t)) = sum_t gamma^t r_t - Phi(s_0) for an
    episode that terminates (Phi = 0 there)."""
    gamma, heuristic = 0.9, _heuristic()
    env = PBRSReward(_lake(), heuristic, (0.0, 1.0), gamma)
    plain = _lake()
    obs, _ = env.reset(seed=0)
    plain.reset(seed=0)
    phi_0 = float(heuristic.state_value(np.array([obs]), 4, (0.0, 1.0))[0])
    shaped = raw = 0.0
    for t, action in enumerate([1, 1, 2, 2, 1, 2]):  # the safe path to the goal
        _, reward, terminated, _, _ = env.step(action)
        _, plain_reward, *_ = plain.step(action)
        shaped += gamma**t * reward
        raw += gamma**t * plain_reward
    assert terminated and raw > 0
    assert shaped == pytest.approx(raw - phi_0, abs=1e-6)


def _position(states: np.ndarray) -> np.ndarray:
    """The corridor's position over 9, the same for both actions: ``h(s) = s / 9``."""
    s_ = np.asarray(states, np.float32).reshape(-1) / 9.0
    return np.stack([s_, s_], axis=1)


def test_shaping_zeroes_a_terminal_state_and_keeps_a_truncated_one():
    """The corridor (state s, h(s) = s / 9): PBRS's and HuRL's terms by hand at a step, at
    the terminal step into 9 (h = 0 there) and at the truncated step (h kept)."""
    heuristic = Heuristic(_position, range=(0.0, 1.0))
    pbrs = PBRSReward(_Corridor(), heuristic, (0.0, 1.0), gamma=0.9)
    hurl = HuRLReward(_Corridor(), heuristic, (0.0, 1.0), gamma=0.9)
    hurl.mixing = 0.5
    for env in (pbrs, hurl):
        env.reset(seed=0)
    rewards = [(pbrs.step(1)[1], hurl.step(1)[1]) for _ in range(9)]  # to 9: terminated
    assert rewards[0] == pytest.approx((1 + 0.9 / 9, 1 + 0.5 * 0.9 / 9))
    assert rewards[-1] == pytest.approx((1 - 8 / 9, 1.0))  # h(terminal) = 0
    for env in (pbrs, hurl):
        env.reset(seed=0)
        for _ in range(3):
            env.step(1)
    for _ in range(17):  # stay at 3 until the 20-step limit truncates the episode
        last = (pbrs.step(0), hurl.step(0))
    assert last[0][2] is False and last[0][3] is True  # truncated, not terminated
    assert (last[0][1], last[1][1]) == pytest.approx((1 + (0.9 - 1) * 3 / 9, 1 + 0.45 * 3 / 9))


def test_hurl_ppo_discounts_by_lambda_gamma():
    model = HuRLPPO(
        "MlpPolicy",
        _Corridor,
        Heuristic(_position, range=(0.0, 1.0)),
        (0.0, 1.0),
        n_steps=64,
        batch_size=32,
        seed=0,
    )
    model.learn(64)  # one rollout, from step 0: lambda = 0.95
    assert model.rollout_buffer.gamma == pytest.approx(0.95 * 0.99)
    assert model.get_env().get_attr("mixing") == [pytest.approx(0.95)]


def test_a_mask_removes_exactly_the_impossible_actions():
    env = HeuristicMask(_lake(), _heuristic())
    env.reset(seed=0)  # state 0, the top left corner: left and up run into the border
    np.testing.assert_array_equal(env.action_masks(), [False, True, True, False])
    env.step(2)  # state 1: only up is ruled out
    np.testing.assert_array_equal(env.action_masks(), [True, True, True, False])


def test_masked_dqn_never_takes_an_impossible_action():
    model = MaskedDQN("MlpPolicy", _lake(), _heuristic(), learning_starts=50, seed=0)
    model.learn(300)
    data = model.replay_buffer
    states = data.observations[: data.pos].reshape(-1).astype(int)
    actions = data.actions[: data.pos].reshape(-1)
    possible = _heuristic().possible(states, 4)
    assert possible[np.arange(len(states)), actions].all()
    q = model.q_net(torch.as_tensor(np.array([0])))
    assert float(q[0, 0]) < -1e7 and float(q[0, 3]) < -1e7  # masked Q-values


def test_maskable_ppo_takes_the_mask():
    sb3_contrib = pytest.importorskip("sb3_contrib", reason="dtguided[sb3-contrib] not installed")
    model = sb3_contrib.MaskablePPO(
        "MlpPolicy", HeuristicMask(_lake(), _heuristic()), n_steps=64, batch_size=32, seed=0
    )
    model.learn(128)
    states = model.rollout_buffer.observations.reshape(-1).astype(int)
    actions = model.rollout_buffer.actions.reshape(-1).astype(int)
    assert _heuristic().possible(states, 4)[np.arange(len(states)), actions].all()


def test_cloning_the_heuristic_agrees_with_the_dt_agent_and_counts_its_steps():
    model = PPO("MlpPolicy", _lake(), seed=0)
    steps = clone_heuristic(model, _heuristic(temperature=0.05), demo_steps=500, bc_steps=300)
    assert steps == 500
    states = np.arange(16)
    wanted = np.argmax(_distance_utility(states), axis=1)
    seen = [0, 1, 2, 4, 6, 8, 9, 10, 13, 14]  # reachable cells that are not holes or the goal
    actions, _ = model.predict(states[seen], deterministic=True)
    best = _distance_utility(states[seen])
    assert np.mean(best[np.arange(len(seen)), actions] == best.max(1)) >= 0.8, (actions, wanted)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["dt-ppo", "dt-dqn", "kl", "jsrl", "pbrs", "hurl", "masked-dqn"])
def test_every_method_trains_on_frozen_lake_and_round_trips_with_its_heuristic(tmp_path, method):
    heuristic, small = _heuristic(), {"n_steps": 128, "batch_size": 64, "seed": 0}
    if method == "dt-ppo":
        model = DTGuidedPPO("MlpPolicy", Monitor(_lake()), utility=heuristic, **small)
    elif method == "dt-dqn":
        model = DTGuidedDQN("MlpPolicy", Monitor(_lake()), heuristic, learning_starts=64, seed=0)
    elif method == "kl":
        model = KLPPO("MlpPolicy", Monitor(_lake()), heuristic, **small)
    elif method == "jsrl":
        model = PPO("MlpPolicy", JumpStart(Monitor(_lake()), heuristic), **small)
    elif method == "pbrs":
        model = PPO("MlpPolicy", PBRSReward(Monitor(_lake()), heuristic, (0.0, 1.0), 0.99), **small)
    elif method == "hurl":
        model = HuRLPPO("MlpPolicy", _lake, heuristic, (0.0, 1.0), **small)
    else:
        model = MaskedDQN("MlpPolicy", Monitor(_lake()), heuristic, learning_starts=64, seed=0)
    model.learn(256)
    states = np.arange(16)
    before, _ = model.predict(states, deterministic=True)
    model.save(tmp_path / "model")
    loaded = type(model).load(tmp_path / "model", env=model.get_env())
    after, _ = loaded.predict(states, deterministic=True)
    np.testing.assert_array_equal(before, after)
    if method in ("dt-dqn", "kl", "masked-dqn"):  # the heuristic travels with the model
        kept = loaded.guide.heuristic if method == "dt-dqn" else loaded.heuristic
        np.testing.assert_array_equal(kept.possible(states, 4), heuristic.possible(states, 4))


@pytest.mark.slow
def test_every_method_but_masking_trains_on_cart_pole():
    """Cart pole's utility marks nothing impossible: every other method trains on it, from
    dtguided's own utility and the problem's declared reward range."""
    import dtguided  # noqa: F401 (registers dtguided/CartPole-v0)
    from dtguided.problems import cartpole_utility, get_problem

    heuristic = Heuristic.from_utility(cartpole_utility)
    rewards = get_problem("cartpole").reward_range

    def cart() -> gym.Env:
        return Monitor(gym.make("dtguided/CartPole-v0"))

    small = {"n_steps": 128, "batch_size": 64, "seed": 0}
    models = [
        DTGuidedPPO("MlpPolicy", cart(), utility=heuristic, **small),
        KLPPO("MlpPolicy", cart(), heuristic, **small),
        PPO("MlpPolicy", JumpStart(cart(), heuristic), **small),
        PPO("MlpPolicy", PBRSReward(cart(), heuristic, rewards, 0.99), **small),
        HuRLPPO("MlpPolicy", cart, heuristic, rewards, **small),
    ]
    cloned = PPO("MlpPolicy", cart(), **small)
    assert clone_heuristic(cloned, heuristic, demo_steps=256, bc_steps=50) == 256
    with pytest.raises(ValueError, match="declares no impossible: masking"):
        MaskedDQN("MlpPolicy", cart(), heuristic)
    for model in [*models, cloned]:
        model.learn(256)
        assert model.num_timesteps >= 256
