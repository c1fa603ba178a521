"""Look inside trained DQN runs: their Q-values and replay buffers (``TrainResult.learners``).

The questions ``docs/dqn.md`` asks of the epsilon fusion's fall on the 3x3 maze: do Q-values
exceed the largest possible return (1 on the mazes), is each cell's highest-Q action a rarely
sampled one, and how decisive is ``softmax(Q / tau)`` (the Boltzmann fusion's policy once
w = 0)? ``w`` is the guidance weight's schedule: ``default``, or held at ``0`` or ``1``, or
linear over N steps. Run it as::

    python examples/dqn_q_values.py --size 3 --episodes 200 --seeds 8 \\
        dqn dt-dqn dt-dqn:w=1 dt-dqn:w=0 dt-dqn:decay=1000 dt-dqn-boltzmann
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from dtguided.algos import configure, train
from dtguided.algos.dqn import q_values
from dtguided.algos.methods.dqn import DQN
from dtguided.guidance.schedules import constant, linear
from dtguided.problems import get_problem


def method_of(spec: str, problem):
    """``name`` or ``name:w=V`` (w held at V) or ``name:decay=N`` (linear over N steps), of a
    method that learns with DQN's learner (its Q-network and replay buffer)."""
    name, _, change = spec.partition(":")
    method = configure(name, problem, "paper")
    if not isinstance(method, DQN):
        raise SystemExit(f"{name}: not a DQN method (its learner has no Q-network to inspect)")
    if change.startswith("w="):
        return replace(method, schedule=constant(float(change[2:])))
    if change.startswith("decay="):
        return replace(method, schedule=linear(int(change[6:])))
    if change:
        raise SystemExit(f"{spec}: expected NAME, NAME:w=V or NAME:decay=N")
    return method


def inspect_run(learners, run: int, tau: float) -> dict[str, float]:
    """One run's Q over the cells its buffer holds, and how its samples spread over actions."""
    filled = int(learners.replay.size[run])
    obs = np.asarray(learners.replay.obs[run, :filled])
    actions = np.asarray(learners.replay.action[run, :filled])
    cells = np.unique(obs, axis=0)
    params = jax.tree.map(lambda x: x[run], learners.params)
    q = np.asarray(q_values(params, jnp.asarray(cells)))
    counts = np.array(
        [[np.sum((obs == c).all(1) & (actions == a)) for a in range(q.shape[1])] for c in cells]
    )
    shares = counts / counts.sum(1, keepdims=True)
    ordered = np.sort(q, axis=1)
    return {
        "max Q": q.max(),
        "min Q": q.min(),
        "top-Q action's share": np.take_along_axis(shares, q.argmax(1)[:, None], 1).mean(),
        "least-sampled share": shares.min(1).mean(),
        "best - second Q": (ordered[:, -1] - ordered[:, -2]).mean(),
        f"max softmax(Q/{tau})": np.asarray(jax.nn.softmax(q / tau, axis=1)).max(1).mean(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("methods", nargs="+")
    parser.add_argument("--size", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--tau", type=float, default=0.1)
    args = parser.parse_args()
    problem = get_problem("maze")
    for spec in args.methods:
        out = train(
            problem.runs(method_of(spec, problem), range(args.seeds), args.episodes, (args.size,))
        )
        runs = [inspect_run(out.learners, i, args.tau) for i in range(args.seeds)]
        print(f"{spec}: last 50 episodes {out.returns[:, -50:].mean():.3f}")
        for key in runs[0]:
            values = np.array([r[key] for r in runs])
            print(
                f"  {key}: mean {values.mean():.3f}, per run {[round(float(v), 2) for v in values]}"
            )


if __name__ == "__main__":
    main()
