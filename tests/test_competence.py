"""The competence-based guidance rule (``--schedule competence``, ``adaptive``'s default): the
probe cadence, Welch's t and the cap against hand-worked values along a trajectory, and in
training: a good utility keeps the time schedule's w, an inverted one loses its weight."""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dtguided.guidance import competence
from dtguided.guidance.competence import PROBE_EVERY, WINDOW, probing, start, welch_t
from dtguided.guidance.schedules import GuidanceSchedule

observe = jax.jit(competence.observe)


def _episode(state, episode_return, steps=1):
    """``steps`` steps of one episode, the last ending it with ``episode_return``."""
    for step in range(steps):
        done = step == steps - 1
        state = observe(state, jnp.bool_(done), jnp.float32(episode_return if done else -99.0))
    return state


def test_the_cap_is_cut_by_welchs_t_after_each_probe():
    knobs = (competence.FIRST_PROBE, PROBE_EVERY, competence.PROBE_EVERY_UNPROVEN)
    assert (*knobs, competence.BUDGET, competence.PROVEN) == (3, 50, 4, 3, 0.5)
    assert (WINDOW, competence.THRESHOLD, competence.RATE) == (8, 0.0, 1.0)
    state = start()
    for episode_return in (9.0, 10.0, 8.0):  # episodes 0..2: guided, before the first probe
        assert not probing(state)
        np.testing.assert_allclose(competence.weight(state, jnp.float32(0.7)), 0.7)
        assert float(competence.trust(state)) == 1.0
        state = _episode(state, episode_return)
    assert probing(state)  # episode 3: the first probe, acted at w = 0 and not distilled
    assert float(competence.weight(state, jnp.float32(0.7))) == 0.0
    assert float(competence.trust(state)) == 0.0
    state = _episode(state, 11.0, steps=3)
    # One probe: its t against the guided (9, 10, 8), the probe taken to have their variance 1:
    # (9 - 11) / sqrt(1/3 + 1/1) = -1.7321 (scipy.stats.ttest_ind(equal_var=True) agrees).
    assert float(state.t) == pytest.approx(-1.7320508, abs=1e-5)
    assert float(state.cap) == pytest.approx(0.1769212, abs=1e-6)
    np.testing.assert_allclose(competence.weight(state, jnp.float32(0.7)), 0.1769212, rtol=1e-5)
    np.testing.assert_allclose(competence.weight(state, jnp.float32(0.05)), 0.05)
    np.testing.assert_allclose(competence.trust(state), 0.1769212, rtol=1e-5)
    for episode_return in (9.0, 10.0, 8.0):  # cut, so one probe in 4: episodes 4..6 guided
        assert not probing(state)
        state = _episode(state, episode_return)
    assert probing(state)
    state = _episode(state, 35.0)  # episode 7: the second probe
    # Welch's t of the guided (9, 10, 8, 9, 10, 8) against the probes (11, 35), by hand:
    # means 9 and 23, variances 0.8 and 288, se = sqrt(0.8/6 + 288/2) = 12.0055,
    # t = -1.1661 (scipy.stats.ttest_ind(equal_var=False) agrees); cap = 0.17692 * exp(-1.1661).
    assert float(welch_t(state.guided, state.guided_count, state.probes, state.probe_count)) == (
        pytest.approx(-1.1661269, abs=1e-5)
    )
    assert float(state.cap) == pytest.approx(0.0551236, abs=1e-6)
    assert (int(state.guided_count), int(state.probe_count)) == (6, 2)
    kinds = []
    for _ in range(8):
        kinds.append(bool(probing(state)))
        state = _episode(state, 5.0 if kinds[-1] else 9.0)
    # Cut and not proven: still one in 4 (the budget is for a utility never found short).
    assert kinds == [False, False, False, True] * 2


def test_a_utility_found_ahead_spends_its_budget_then_one_episode_in_50():
    state = start()
    kinds = []
    for _ in range(61):  # guided 8, 14, 11.6 in turn; probes 10, 12, 12: t 0.34, 0.13, 0.24
        kinds.append(bool(probing(state)))
        probe_return = (10.0, 12.0, 12.0)[min(int(state.probe_count), 2)]
        guided_return = (8.0, 14.0, 11.6)[int(state.guided_count) % 3]
        state = _episode(state, probe_return if kinds[-1] else guided_return)
    assert float(state.cap) == 1.0 and 0.0 < float(state.t) < competence.PROVEN
    assert [episode for episode, probe in enumerate(kinds) if probe] == [3, 7, 11]
    assert probing(state)  # episode 61: 49 guided episodes after the third probe


def test_comparisons_that_tell_nothing_keep_the_frequent_cadence():
    state = start()
    kinds = []
    for _ in range(30):  # every episode of both kinds hits a maze's step cap: t = 0
        kinds.append(bool(probing(state)))
        state = _episode(state, -1.0)
    assert (float(state.cap), float(state.t)) == (1.0, 0.0)
    assert [episode for episode, probe in enumerate(kinds) if probe] == list(range(3, 30, 4))


def test_the_cadence_is_decided_again_at_every_probe():
    due = start()._replace(since_probe=jnp.int32(3), probe_count=jnp.int32(8), t=jnp.float32(0.3))
    assert not probing(due)  # ahead past the budget, never cut: one in 50
    assert probing(due._replace(t=jnp.float32(0.0)))  # the last comparison told nothing
    assert probing(due._replace(t=jnp.float32(-0.1)))  # behind again (a cut, too)
    assert probing(due._replace(cap=jnp.float32(0.5)))  # ahead, but cut once: one in 4 for good
    assert not probing(due._replace(cap=jnp.float32(0.5), t=jnp.float32(0.5)))  # proven
    assert probing(due._replace(probe_count=jnp.int32(2)))  # ahead within the budget


def test_a_proven_utility_is_probed_one_episode_in_50():
    state = start()
    kinds = []
    for _ in range(110):  # guided 50 (and a little spread), probes 20: t far above 0.5
        kinds.append(bool(probing(state)))
        state = _episode(state, 20.0 if kinds[-1] else 50.0 + len(kinds) % 3)
    probes = [episode for episode, probe in enumerate(kinds) if probe]
    assert probes == [3, 53, 103]  # proven at the first probe: 49 guided between
    assert float(state.t) >= competence.PROVEN and float(state.cap) == 1.0


def test_welchs_t_degenerate_cases_and_the_ring():
    ring = jnp.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0])
    one = jnp.zeros(WINDOW).at[0].set(5.0)
    assert float(welch_t(one, jnp.int32(1), ring, jnp.int32(8))) == 0.0  # fewer than two
    assert float(welch_t(ring, jnp.int32(8), one, jnp.int32(0))) == 0.0  # no probe
    alone = (4.5 - 5.0) / np.sqrt(np.var(np.arange(1, 9), ddof=1) * (1 / 8 + 1))
    assert float(welch_t(ring, jnp.int32(8), one, jnp.int32(1))) == pytest.approx(alone)
    # Guided returns all equal (a maze's capped episodes): one probe that differs decides.
    assert float(welch_t(jnp.full(WINDOW, 2.0), jnp.int32(3), one, jnp.int32(1))) == -np.inf
    flat, low = jnp.full(WINDOW, 2.0), jnp.full(WINDOW, 1.0)
    assert float(welch_t(flat, jnp.int32(3), flat, jnp.int32(3))) == 0.0  # no spread, no gap
    capped = jnp.full(WINDOW, -0.9999937)  # an 8x8 maze's capped episode, in float32
    assert float(welch_t(capped, jnp.int32(8), capped, jnp.int32(2))) == 0.0
    assert float(welch_t(low, jnp.int32(3), flat, jnp.int32(3))) == -np.inf
    assert float(competence.cut(jnp.float32(1.0), jnp.float32(-np.inf))) == 0.0
    # A count beyond the window uses the whole ring; below it, the first entries only.
    whole = welch_t(ring, jnp.int32(12), flat, jnp.int32(5))
    part = welch_t(ring, jnp.int32(3), jnp.array([1.0, 3.0, *[0.0] * 6]), jnp.int32(2))
    assert float(whole) == pytest.approx((4.5 - 2.0) / np.sqrt(np.var(np.arange(1, 9), ddof=1) / 8))
    assert float(part) == pytest.approx(0.0)


def test_the_cap_never_rises_and_holds_while_guided_episodes_do_better():
    state = start()
    for episode in range(4 * PROBE_EVERY):
        state = _episode(state, 5.0 if probing(state) else 80.0 + episode % 3)
    assert float(state.cap) == 1.0 and int(state.probe_count) == 4  # episodes 3, 53, 103, 153
    cut_once = state._replace(cap=jnp.float32(0.3))
    for _ in range(PROBE_EVERY):
        cut_once = _episode(cut_once, 5.0 if probing(cut_once) else 80.0)
    assert float(cut_once.cap) == pytest.approx(0.3)


def test_adaptive_names_competence_and_is_refused_where_it_cannot_apply():
    from dtguided.algos import configure
    from dtguided.problems import get_problem

    assert GuidanceSchedule("adaptive").kind == "competence"
    assert GuidanceSchedule("adaptive") == GuidanceSchedule("competence")
    method = configure("dt-ppo", get_problem("cartpole"), "paper")
    with pytest.raises(ValueError, match="needs update_guidance 'stored'"):
        replace(method, schedule=GuidanceSchedule("adaptive"), update_guidance="current")


@pytest.mark.slow
def test_a_good_utility_keeps_its_weight_and_an_inverted_one_loses_it():
    """Cart pole, 8 seeds, 120 episodes. The true utility keeps the linear schedule's w on
    every guided episode of every seed, with few probes in the first 50 episodes (a utility that
    has proven itself is probed rarely); the inverted one (cart pole's utility times -1) has its
    w cut below half the schedule's by episode 100 in at least 7 of 8 seeds (one seed may be
    slow to gather the evidence)."""
    from dtguided.algos import configure, train
    from dtguided.problems import get_problem

    cartpole = get_problem("cartpole")
    base = configure("dt-ppo", cartpole, "paper")
    adaptive = replace(base, schedule=GuidanceSchedule("adaptive", steps=base.schedule.steps))
    seeds, episodes = tuple(range(8)), 120
    good = train(cartpole.runs(adaptive, seeds, episodes))
    inverted = replace(adaptive, utility=cartpole.utility_named(f"{base.utility.name}/inverted@1"))
    bad = train(cartpole.runs(inverted, seeds, episodes))
    scheduled = np.clip(1 - (good.end_steps - 1) / base.schedule.steps, 0, 1)
    probes = good.guidance_weights == 0.0  # the logged w of a probe is 0
    assert np.all(probes[:, 3]) and not np.any(probes[:, :3])
    early_probes = probes[:, :50].sum(axis=1)
    assert early_probes.max() <= 8 and early_probes.mean() <= 3
    np.testing.assert_allclose(good.guidance_weights[~probes], scheduled[~probes], 1e-5)
    scheduled = np.clip(1 - (bad.end_steps - 1) / base.schedule.steps, 0, 1)
    ratio = bad.guidance_weights[:, 99] / scheduled[:, 99]
    assert np.sum(ratio < 0.5) >= 7, ratio
    assert good.returns[~probes].mean() > bad.returns.mean() + 20


def test_the_adaptive_method_records_each_steps_trust_for_its_distillation():
    """DT-guided PPO (adaptive) keeps the rule's trust with each step (``Decision.extras``,
    the rollout's per-step distillation weight): 0 on a probe, the cap on a guided step."""
    from dtguided.algos import configure
    from dtguided.algos.networks import init_actor_critic
    from dtguided.problems import get_problem

    method = configure("dt-ppo-adaptive", get_problem("cartpole"), "paper")
    params = jax.tree.map(jnp.asarray, init_actor_critic(0, 4, 2, method.ppo.hidden))
    u = jnp.array([0.3, -0.3])

    def trust(state):
        decision = method.decide(params, jnp.zeros(4), u, 0, 0, 0, state)
        return float(decision.extras)

    cut = start()._replace(cap=jnp.float32(0.3))
    assert trust(cut) == pytest.approx(0.3)
    assert trust(cut._replace(since_probe=jnp.int32(3))) == 0.0  # a probe's step
    assert method.distillation > 0
