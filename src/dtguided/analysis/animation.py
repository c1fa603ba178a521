"""Episodes as pictures: a saved agent's episode, or a method's first training episode, drawn
with the problem's own pictures, captioned with the step and the return so far, as a GIF or a
side-by-side still."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np
from PIL import Image, ImageDraw

from dtguided.algos.acting import Agent
from dtguided.algos.method import Method
from dtguided.algos.train import env_step, init_runs, stack_runs, step_keys
from dtguided.problems.problem import Problem

LINE_HEIGHT = 14
CAPTION_WIDTH = 150  # the narrowest captioned picture: room for "step 123   return -0.99"


def caption(frame: np.ndarray, lines: Sequence[str]) -> np.ndarray:
    """``frame`` (centred, on white at least :data:`CAPTION_WIDTH` wide) with a white band
    below it holding ``lines`` (PIL's default font)."""
    height, width, _ = frame.shape
    wide = max(width, CAPTION_WIDTH)
    image = Image.new("RGB", (wide, height + LINE_HEIGHT * len(lines) + 4), "white")
    image.paste(Image.fromarray(frame), ((wide - width) // 2, 0))
    draw = ImageDraw.Draw(image)
    for i, line in enumerate(lines):
        draw.text((4, height + 2 + i * LINE_HEIGHT), line, fill=(0, 0, 0))
    return np.asarray(image)


def captioned(frames: Sequence[np.ndarray], rewards: np.ndarray, title: str) -> list:
    """Frame t captioned with ``title``, then ``step t`` and the return of the steps before."""
    returns = np.concatenate([[0.0], np.cumsum(rewards)])
    return [
        caption(frame, [title, f"step {t}   return {returns[t]:.2f}"])
        for t, frame in enumerate(frames)
    ]


def agent_episode(
    problem: Problem, agent: Agent, key: jax.Array, greedy: bool = False
) -> tuple[list[np.ndarray], np.ndarray]:
    """One fresh episode of ``agent``: its pictures (the start, then after each step) and its
    rewards."""
    played = jax.tree.map(lambda x: x[0], agent.episodes(key[None], greedy))
    steps = int(played.length)
    states = jax.tree.map(lambda x: np.asarray(x[: steps + 1]), played.states)
    return problem.draw(agent.env, agent.env_params, states), np.asarray(played.rewards[:steps])


def first_training_episodes(
    problem: Problem, method: Method, variant: int | None, seeds: Sequence[int]
) -> list[tuple[list[np.ndarray], np.ndarray]]:
    """The first episode of each seed's training run (a method without a warm start) as
    training's own step acts it, from the same keys, the starting network and the guidance
    weight of step 0 (it ends within the first rollout, before any update): its pictures and
    rewards. Replayed in a batch of these seeds only: XLA:CPU is not bitwise batch-size
    invariant, so a rare action may differ from the stored run's."""
    runs = problem.runs(method, seeds, 1, [variant])
    env, stacked = runs.env, stack_runs(runs.env_params)
    start = init_runs(runs, stacked)

    def step(state, env_params):
        new, transition = env_step(state, env, env_params, method)
        # where the step led, before the reset that ends an episode replaces it
        after = env.step(step_keys(state.key)[2], state.env_state, transition.action, env_params)
        return new, (state.env_state, after.state, transition.reward, transition.done)

    def replay(state, env_params):
        return jax.lax.scan(lambda s, _: step(s, env_params), state, length=cap)[1]

    cap = max(env.episode_cap(params) for params in runs.env_params)
    before, after, rewards, dones = jax.jit(jax.vmap(replay))(start, stacked)
    before, after = jax.tree.map(np.asarray, (before, after))
    episodes = []
    for run, env_params in enumerate(runs.env_params):
        steps = int(np.argmax(np.asarray(dones[run]))) + 1
        states = _path(before, after, run, steps)
        episodes.append((problem.draw(env, env_params, states), np.asarray(rewards[run, :steps])))
    return episodes


def _path(before, after, run: int, steps: int):
    """Run ``run``'s states before each of its ``steps`` steps, then after the last."""
    return jax.tree.map(
        lambda b, a: np.concatenate([b[run, :steps], a[run, steps - 1 : steps]]), before, after
    )


def tiled(rows: Sequence[Sequence[np.ndarray]], gap: int = 8) -> np.ndarray:
    """Pictures in rows and columns, white between them (each padded to the largest)."""
    height = max(f.shape[0] for row in rows for f in row)
    width = max(f.shape[1] for row in rows for f in row)

    def pad(f: np.ndarray) -> np.ndarray:
        extra = ((0, height - f.shape[0] + gap), (0, width - f.shape[1] + gap), (0, 0))
        return np.pad(f, extra, constant_values=255)

    grid = np.concatenate([np.concatenate([pad(f) for f in row], axis=1) for row in rows])
    return grid[:-gap, :-gap]


def write_gif(frames: Sequence[np.ndarray], path: Path, fps: float = 6.0) -> None:
    """An animated GIF, looping, the last frame held for a second; written atomically."""
    path = Path(path)
    images = [Image.fromarray(frame) for frame in frames]
    durations = [round(1000 / fps)] * (len(images) - 1) + [1000]
    with tempfile.NamedTemporaryFile(
        dir=path.parent or ".", prefix=f".{path.name}.", suffix=".gif", delete=False
    ) as handle:
        images[0].save(
            handle,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=durations,
            loop=0,
        )
    os.replace(handle.name, path)


def write_png(frame: np.ndarray, path: Path) -> Path:
    Image.fromarray(frame).save(path, format="PNG")
    return path
