"""Competence-based guidance: w falls when the guided policy does worse than the network alone.

Some episodes of a run are *probes*, acted by the network alone (w = 0); the others are guided
at ``min(w(t), cap)``, ``w(t)`` the time schedule's weight. The first probe is episode
:data:`FIRST_PROBE` (after that many guided episodes, so that the first comparison can be made
at its end); the cadence after is re-decided at every probe: one in :data:`PROBE_EVERY` while
the utility has *proven* itself (the last comparison's t at least :data:`PROVEN`), or while at
least :data:`BUDGET` probes are in, the last comparison found it ahead (t above 0) and the cap
was never cut; one in :data:`PROBE_EVERY_UNPROVEN` otherwise. Probing is what the rule costs a
good utility (on a maze a probe early on is a random walk), so it probes often only while the
utility may be doing harm. A comparison that tells nothing (every return of both kinds equal,
t = 0: a maze whose guided episodes and probes all hit the step cap) keeps the frequent
cadence.

At the end of each probe the returns of the last :data:`WINDOW` guided episodes are compared
with those of the last :data:`WINDOW` probes by Welch's t statistic (with one probe so far, the
probe is taken to have the guided episodes' spread: the t of one new draw against their mean);
where the guided ones are worse by more than :data:`THRESHOLD` standard errors the cap is cut,

    cap <- cap * exp(-RATE * max(0, -t - THRESHOLD)),

and it never rises again: while the utility helps (the guided returns are not worse) w follows
the time schedule. A threshold of 0 cuts on any shortfall: a wrong cut costs little (the
network alone was doing as well), a late one costs the run (``docs/robustness.md``).

The cap also weighs DT-guided PPO's distillation, sample by sample (:func:`trust`): the pull
toward the policy that collected a sample is a pull toward the guided policy only where the
guidance acted; on a probe, or under a cap near 0, the collected policy is the network's own
old one, and the pull would only hold the network back where the rule has found the utility
wrong. The trust follows the rule's verdict only: once the time schedule's w is 0,
distillation goes on as the fixed schedule's does (the withdrawal study's choice,
``docs/method.md``).

The decision is taken at episode ends, not at updates, so a harmful utility is noticed within
the first rollout, before the network has changed: on cart pole with an inverted utility a
rollout of 2,048 steps is more than 100 episodes. A probe's transitions are on-policy data like
any other (each stores the guidance term it acted with).

Everything here is a pure function of one run's state (vmapped over runs by the training
loop); the knobs are module constants, which a stored run's configuration lists
(:func:`knobs`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

#: The first probe's episode (0-based): the guided episodes before it are what it is compared with.
FIRST_PROBE = 3
#: One episode in PROBE_EVERY is a probe while the utility is proven, or ahead past the budget...
PROBE_EVERY = 50
#: ... and one in PROBE_EVERY_UNPROVEN otherwise.
PROBE_EVERY_UNPROVEN = 4
#: Probes (the first included) before a utility ahead but not proven is probed sparsely.
BUDGET = 3
#: The t statistic (guided minus probes) at which the utility has proven itself.
PROVEN = 0.5
#: Episodes of each kind the comparison looks back over (the most recent ones).
WINDOW = 8
#: Standard errors by which the guided returns must fall short before the cap is cut.
THRESHOLD = 0.0
#: How hard a shortfall cuts: the cap's log falls by RATE per standard error beyond THRESHOLD.
RATE = 1.0


class Competence(NamedTuple):
    """One run's competence state: the cap on w and the recent returns of each kind."""

    cap: jax.Array  # float32: the most w may be on a guided episode
    since_probe: jax.Array  # int32: guided episodes finished since the last probe
    t: jax.Array  # float32: the last comparison's Welch t (guided minus probes; 0 before)
    guided: jax.Array  # float32 [WINDOW]: returns of the last guided episodes (a ring)
    guided_count: jax.Array  # int32: guided episodes finished
    probes: jax.Array  # float32 [WINDOW]: returns of the last probes (a ring)
    probe_count: jax.Array  # int32: probes finished


def start() -> Competence:
    """A run's state before its first episode: cap 1, nothing seen, the first probe due after
    :data:`FIRST_PROBE` guided episodes (the unproven cadence counts them)."""
    zero = jnp.int32(0)
    empty = jnp.zeros(WINDOW, jnp.float32)
    since = jnp.int32(PROBE_EVERY_UNPROVEN - 1 - FIRST_PROBE)
    return Competence(jnp.float32(1.0), since, jnp.float32(0.0), empty, zero, empty, zero)


def knobs() -> dict:
    """The rule's constants, for a stored run's configuration."""
    names = (
        *("FIRST_PROBE", "PROBE_EVERY", "PROBE_EVERY_UNPROVEN", "BUDGET", "PROVEN"),
        *("WINDOW", "THRESHOLD", "RATE"),
    )
    return {name.lower(): globals()[name] for name in names}


def probing(competence: Competence) -> jax.Array:
    """Whether the episode under way is a probe (acted with w = 0)."""
    ahead = (competence.t > 0.0) & (competence.cap >= 1.0)
    spent = ahead & (competence.probe_count >= BUDGET)
    sparse = (competence.t >= PROVEN) | spent
    every = jnp.where(sparse, PROBE_EVERY, PROBE_EVERY_UNPROVEN)
    return competence.since_probe >= every - 1


def weight(competence: Competence, scheduled: jax.Array) -> jax.Array:
    """The w a step acts with: 0 on a probe, else the schedule's w capped."""
    return jnp.where(probing(competence), 0.0, jnp.minimum(scheduled, competence.cap))


def trust(competence: Competence) -> jax.Array:
    """The weight of a step's distillation (module docstring): 0 on a probe, else the cap."""
    return jnp.where(probing(competence), 0.0, competence.cap)


def welch_t(a: jax.Array, a_count: jax.Array, b: jax.Array, b_count: jax.Array) -> jax.Array:
    """Welch's t of ``mean(a) - mean(b)`` over the first ``min(count, WINDOW)`` entries of each
    ring; with one ``b``, that draw's t against ``a`` (``b`` taken to have ``a``'s variance:
    where the ``a`` are all equal, one ``b`` that differs gives an infinite t, so one probe
    decides); 0 with fewer than two ``a`` or no ``b``, or where the spreads are 0 and the
    means equal."""
    n_a, n_b = jnp.minimum(a_count, WINDOW), jnp.minimum(b_count, WINDOW)
    offset = a[0]  # equal returns then differ by exactly 0 (float32 means need not agree)
    mean_a, var_a = _moments(a - offset, n_a)
    mean_b, var_b = _moments(b - offset, n_b)
    var_b = jnp.where(n_b == 1, var_a, var_b)
    se = jnp.sqrt(var_a / jnp.maximum(n_a, 1) + var_b / jnp.maximum(n_b, 1))
    gap = mean_a - mean_b
    t = jnp.where(se > 0, gap / jnp.where(se > 0, se, 1.0), jnp.sign(gap) * jnp.inf)
    t = jnp.where(gap == 0, 0.0, t)
    return jnp.where((n_a >= 2) & (n_b >= 1), t, 0.0)


def _moments(ring: jax.Array, n: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Mean and unbiased variance of the first ``n`` entries of ``ring``."""
    used = jnp.arange(WINDOW) < n
    count = jnp.maximum(n, 1).astype(jnp.float32)
    mean = jnp.sum(jnp.where(used, ring, 0.0)) / count
    square = jnp.sum(jnp.where(used, (ring - mean) ** 2, 0.0))
    return mean, square / jnp.maximum(count - 1.0, 1.0)


def cut(cap: jax.Array, t: jax.Array) -> jax.Array:
    """The cap after a comparison of statistic ``t`` (guided minus probes)."""
    return cap * jnp.exp(-RATE * jnp.maximum(0.0, -t - THRESHOLD))


def observe(competence: Competence, done: jax.Array, episode_return: jax.Array) -> Competence:
    """The state after a step: where it ended an episode, its return is filed with its kind,
    and after a probe the cap is cut if the guided returns fell short."""
    probe = probing(competence)
    ring = competence.guided_count % WINDOW
    guided = jnp.where(
        done & ~probe, competence.guided.at[ring].set(episode_return), competence.guided
    )
    slot = competence.probe_count % WINDOW
    probes = jnp.where(
        done & probe, competence.probes.at[slot].set(episode_return), competence.probes
    )
    guided_count = competence.guided_count + (done & ~probe).astype(jnp.int32)
    probe_count = competence.probe_count + (done & probe).astype(jnp.int32)
    t = welch_t(guided, guided_count, probes, probe_count)
    compared = done & probe
    cap = jnp.where(compared, cut(competence.cap, t), competence.cap)
    t = jnp.where(compared, t, competence.t)
    since = jnp.where(compared, 0, competence.since_probe + (done & ~probe).astype(jnp.int32))
    return Competence(cap, since, t, guided, guided_count, probes, probe_count)
