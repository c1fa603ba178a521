"""The guidance term in DT-guided PPO's update (stored, current, consistent; distillation) and
the withdrawal dip, against hand computations."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import paper_runs

from dtguided.algos.networks import actor_logits, init_actor_critic
from dtguided.algos.ppo import Batch, distillation_loss, guided_minibatch
from dtguided.algos.train import train
from dtguided.analysis.statistics import bootstrap_dip, withdrawal_dip
from dtguided.guidance import constant


def test_withdrawal_dip_by_hand():
    returns = np.array([[0.0, 10.0, 20.0, 5.0, 30.0], [0.0, 10.0, 20.0, 5.0, 30.0]])
    weights = np.array([[1.0, 1.0, 0.5, 0.0, 0.0]] * 2)
    # From episode 2 (w < 1): running maxima 20, 20, 30 against 20, 5, 30.
    assert withdrawal_dip(returns, weights, window=1) == 15.0
    # Window 2: moving means 0, 5, 15, 12.5, 17.5; from episode 2 the drop is 2.5.
    assert withdrawal_dip(returns, weights, window=2) == 2.5
    assert withdrawal_dip(returns, np.ones_like(weights), window=1) == 0.0  # never fades
    rising = np.arange(10.0)[None].repeat(3, 0)
    assert withdrawal_dip(rising, np.zeros_like(rising)) == 0.0
    estimate = bootstrap_dip(returns, weights, window=1, resamples=50)
    assert estimate.mean == estimate.low == estimate.high == 15.0  # identical runs
    noisy = np.random.default_rng(0).normal(0.0, 5.0, (40, 60)) + np.arange(60.0)
    estimate = bootstrap_dip(noisy, np.zeros_like(noisy), window=10)
    assert estimate.low <= estimate.mean <= estimate.high  # the resampling bias taken out


def _minibatch(seed: int = 0) -> tuple[dict, Batch]:
    rng = np.random.default_rng(seed)
    params = init_actor_critic(seed, 4, 3)
    obs = jnp.asarray(rng.normal(size=(5, 4)), jnp.float32)
    log_prior = jax.nn.log_softmax(jnp.asarray(rng.normal(size=(5, 3)), jnp.float32))
    action = jnp.asarray(rng.integers(0, 3, 5))
    batch = Batch(obs, action, jnp.full(5, -1.0), jnp.ones(5), jnp.ones(5), log_prior, jnp.ones(5))
    return params, batch


def test_current_guidance_scales_the_stored_log_prior_by_the_weight_now():
    params, batch = _minibatch()
    current = guided_minibatch(batch, jnp.float32(0.3), None)
    np.testing.assert_allclose(current.guidance, 0.3 * batch.guidance, rtol=1e-6)
    np.testing.assert_array_equal(current.old_log_prob, batch.old_log_prob)  # as collected
    consistent = guided_minibatch(batch, jnp.float32(0.3), params)
    fused = np.asarray(actor_logits(params, batch.obs)) + 0.3 * np.asarray(batch.guidance)
    fused = fused - np.log(np.exp(fused).sum(axis=1, keepdims=True))
    expected = fused[np.arange(5), np.asarray(batch.action)]
    np.testing.assert_allclose(consistent.old_log_prob, expected, rtol=1e-5)


def test_distillation_is_the_kl_from_the_fused_to_the_network_policy():
    params, batch = _minibatch(1)
    net = np.asarray(actor_logits(params, batch.obs), np.float64)
    fused = net + np.asarray(batch.guidance, np.float64)

    def probs(logits):
        e = np.exp(logits - logits.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    p, q = probs(fused), probs(net)
    kl = np.sum(p * np.log(p / q), axis=1)
    assert float(distillation_loss(params, batch)) == pytest.approx(kl.mean(), rel=1e-4)
    no_guidance = batch._replace(guidance=jnp.zeros_like(batch.guidance))
    assert float(distillation_loss(params, no_guidance)) == pytest.approx(0.0, abs=1e-7)
    # Per-sample weights (the competence rule's trust: 0 on a probe, the cap elsewhere).
    trust = np.array([1.0, 0.0, 0.25, 0.5, 0.0])
    weighted = batch._replace(distillation_weight=jnp.asarray(trust, jnp.float32))
    assert float(distillation_loss(params, weighted)) == pytest.approx(
        np.mean(trust * kl), rel=1e-4
    )


@pytest.mark.parametrize("update_guidance", ["stored", "current"])
def test_the_collected_target_is_the_guided_policy_that_acted(update_guidance):
    """``collected``: softmax(actor(update's starting weights) + w_collect * log p_DT) per step,
    w_collect the schedule's weight at that step (current stores log p_DT alone); distillation
    toward it is KL(collected || network) by hand."""
    from dataclasses import replace

    from dtguided.algos import configure
    from dtguided.algos.ppo import LearnerState, PPOConfig
    from dtguided.guidance.schedules import linear
    from dtguided.problems import get_problem

    method = replace(
        configure("dt-ppo", get_problem("cartpole"), "paper"),
        ppo=PPOConfig(n_steps=5, batch_size=5),
        schedule=linear(10),
        update_guidance=update_guidance,
    )
    params, batch = _minibatch(2)
    env_steps = 8  # the rollout's steps were taken at env steps 3..7: w = 0.7 .. 0.3
    w = 1 - np.arange(3, 8)[:, None] / 10
    if update_guidance == "stored":
        batch = batch._replace(guidance=jnp.asarray(w, jnp.float32) * batch.guidance)
        term = np.asarray(batch.guidance, np.float64)
    else:
        term = w * np.asarray(batch.guidance, np.float64)
    collected = method.collected(LearnerState(params, None), batch, jnp.int32(env_steps), 0)
    acted = np.asarray(actor_logits(params, batch.obs), np.float64) + term
    acted = acted - np.log(np.exp(acted).sum(axis=1, keepdims=True))
    np.testing.assert_allclose(collected, acted, atol=1e-5)
    later = jax.tree.map(lambda x: 1.1 * x, params)  # the network after some steps
    net = np.asarray(actor_logits(later, batch.obs), np.float64)
    net = net - np.log(np.exp(net).sum(axis=1, keepdims=True))
    expected = np.mean(np.sum(np.exp(acted) * (acted - net), axis=1))
    loss = distillation_loss(later, batch._replace(collected=collected))
    assert float(loss) == pytest.approx(expected, rel=1e-4)


@pytest.mark.slow
def test_with_a_constant_weight_the_three_updates_agree():
    """w never changes: the term recomputed at update time is the one stored, and the old
    log-probs recomputed at it are the collected ones."""
    results = {
        mode: train(
            paper_runs(
                "cartpole", "dt-ppo", [0, 1], 100, schedule=constant(0.6), update_guidance=mode
            )
        )
        for mode in ("stored", "current", "consistent")
    }
    for mode in ("current", "consistent"):
        np.testing.assert_allclose(results[mode].returns, results["stored"].returns)
    assert results["stored"].env_steps.min() > 2 * 2048  # the updates really happened


@pytest.mark.slow
def test_the_authors_update_differs_from_the_stored_term():
    runs = {
        mode: train(
            paper_runs(
                "cartpole", "dt-ppo", [0, 1], 80, preset="original-code", update_guidance=mode
            )
        )
        for mode in ("stored", "current")
    }
    assert not np.array_equal(runs["stored"].returns, runs["current"].returns)


def _cell(method: str, returns: np.ndarray, weights: np.ndarray | None = None):
    from dtguided.analysis.results import Cell

    weights = np.zeros_like(returns) if weights is None else weights
    seeds = np.arange(returns.shape[0])
    return Cell("cartpole", None, method, "paper", seeds, returns, weights)


@pytest.mark.slow
def test_the_withdrawal_section_on_known_cells(tmp_path):
    """PPO returns 10 throughout; the stored arm 40 for its first 50 episodes and 60 after, its
    guidance weight 1 to episode 20 then 0; its network alone returns 30 + seed at episode 40
    and 50 at 80 (a 10-episode evaluation each)."""
    import pandas as pd

    from dtguided.studies import get_study

    runs, episodes = 4, 160
    ppo = _cell("ppo", np.full((runs, episodes), 10.0))
    returns = np.concatenate([np.full((runs, 50), 40.0), np.full((runs, 110), 60.0)], axis=1)
    weights = np.concatenate([np.ones((runs, 20)), np.zeros((runs, 140))], axis=1)
    stored = _cell("dt-ppo+stored", returns, weights)
    rows = []
    for seed in range(runs):
        for checkpoint, value in ((40, 30.0 + seed), (80, 50.0)):
            for episode in range(10):
                rows.append(
                    (
                        "cartpole",
                        None,
                        "dt-ppo+stored",
                        "paper",
                        seed,
                        checkpoint,
                        0.0,
                        False,
                        episode,
                        value,
                        100,
                    )
                )
    columns = [
        "problem",
        "variant",
        "method",
        "preset",
        "seed",
        "checkpoint",
        "guidance_weight",
        "greedy",
        "episode",
        "return",
        "length",
    ]
    evaluations = pd.DataFrame(rows, columns=columns)
    study = get_study("withdrawal")
    assert study.sections([ppo, stored], evaluations, "original-code", tmp_path) == []
    (section,) = study.sections([ppo, stored], evaluations, "paper", tmp_path)
    table = section.tables[0]
    assert table.header[:9] == ["arm", *(f"ep. {e}" for e in range(0, 160, 20))]
    ppo_row, stored_row = table.rows
    assert ppo_row[1:9] == ["10"] * 8 and ppo_row[-2:] == ["-", "-"]
    # ep. 40: the mean of episodes 40..59, 10 at 40 and 10 at 60.
    assert stored_row[1:9] == ["40", "40", "50", "60", "60", "60", "60", "60"]
    assert stored_row[0] == "DT-guided PPO [stored]"
    mean = (50 * 40 + 110 * 60) / 160
    assert stored_row[9] == f"{mean:.1f} [{mean:.1f}, {mean:.1f}]"
    assert stored_row[10] == "0.0 [0.0, 0.0]"  # the curve never drops
    assert stored_row[11] == "32, 50"  # 30 + the mean seed 1.5, rounded
    firsts = [(40 * min(w, 50) + 60 * max(w - 50, 0)) / w for w in (50, 100, 150)]
    gains = [(first - 10) / 10 for first in firsts]  # over PPO's 10, above the worst 0
    assert stored_row[12] == " / ".join(f"{g:+.0%} [{g:+.0%}, {g:+.0%}]" for g in gains)
    assert section.figures[0].name == "withdrawal-cartpole-paper.png"


@pytest.mark.slow
def test_an_arm_is_its_base_method_with_its_changes_and_its_probes_resume(tmp_path):
    """An arm's cell is the method trained with the arm's changes (bitwise), stored under the
    arm's name; a probe evaluates its saved agents once, as ``evaluate`` does."""
    from dtguided.experiments.artifacts import find_agents
    from dtguided.experiments.evaluation import Probe, evaluate, run_probes
    from dtguided.experiments.grid import GridSpec, run_grid
    from dtguided.experiments.store import Store
    from dtguided.studies.withdrawal import ARMS

    arm = "dt-ppo+stored"
    spec = GridSpec(
        seeds=(0, 1), episodes=12, problems={"cartpole": (None,)}, methods=(arm,), arms=ARMS
    )
    probe = Probe((6,), guidance_weight=0.0, episodes=2)
    with Store(tmp_path) as store:
        run_grid(spec, store, checkpoints=6)
        (cell,) = store.cells().itertuples()
        assert cell.method == arm
        assert run_probes(tmp_path, store, (probe,), on_cell=lambda _: None) == 1
        assert run_probes(tmp_path, store, (probe,), on_cell=lambda _: None) == 0
        stored = store.cell_episodes("cartpole", None, arm, "paper")["return"]
        probed = store.evaluations()
    expected = train(paper_runs("cartpole", "dt-ppo", [0, 1], 12, **ARMS[arm]))
    np.testing.assert_array_equal(stored.reshape(2, 12), expected.returns)
    (saved,) = find_agents(tmp_path)
    alone = evaluate(saved, 2, guidance_weight=0.0, checkpoint=6)
    np.testing.assert_array_equal(probed["return"].to_numpy().reshape(2, 2), alone.returns)
