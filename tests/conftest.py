"""Shared helpers: a breadth-first search over a maze's openings (the independent reference),
and the suite's own folders for what the code would otherwise write outside the test's
temporary folders (IL PPO's expert cache, compiled programs, Stable-Baselines3's logger
folders)."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from dtguided.cache import JAX_CACHE_VARIABLE, compilation_cache
from dtguided.envs.maze import MOVES


def bfs(openings: np.ndarray, start=(0, 0)) -> dict[tuple[int, int], list[int]]:
    """Shortest action sequence from ``start`` to every reachable cell of ``openings[y, x, a]``."""
    paths = {start: []}
    queue = deque([start])
    while queue:
        x, y = queue.popleft()
        for a, (dx, dy) in enumerate(MOVES):
            if openings[y, x, a] and (x + dx, y + dy) not in paths:
                paths[(x + dx, y + dy)] = [*paths[(x, y)], a]
                queue.append((x + dx, y + dy))
    return paths


@pytest.fixture(scope="session", autouse=True)
def _private_folders(tmp_path_factory):
    """``DTGUIDED_CACHE`` and ``SB3_LOGDIR`` (SB3 makes a folder in the system's temporary
    directory at every ``learn`` otherwise) in this session's temporary folder; subprocesses
    inherit them. The session keeps compiled programs there, as the command does, so that
    the tests' subprocesses (workers, the command) load what the suite compiled before."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DTGUIDED_CACHE", str(tmp_path_factory.mktemp("dtguided-cache")))
        patch.setenv("SB3_LOGDIR", str(tmp_path_factory.mktemp("sb3-logs")))
        patch.delenv(JAX_CACHE_VARIABLE, raising=False)
        with compilation_cache():
            yield


@pytest.fixture
def shortest_paths():
    return bfs


def paper_runs(
    problem: str, method: str, seeds, episodes: int, variant=None, preset="paper", **changes
):
    """Runs of a registered method on a registered problem, as ``preset`` configures it, with
    ``changes`` to the method's fields."""
    from dataclasses import replace

    from dtguided.algos import configure
    from dtguided.problems import get_problem

    registered = get_problem(problem)
    method = replace(configure(method, registered, preset), **changes)
    return registered.runs(method, tuple(seeds), episodes, (variant,))


@pytest.fixture
def make_runs():
    return paper_runs
