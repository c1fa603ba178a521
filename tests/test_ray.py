"""The Ray executor: a local Ray instance stores the local executor's numbers; failures are
retried, then reported, and the other cells are kept."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

ray = pytest.importorskip("ray")
from dtguided.experiments.executors import GridTaskError, RayExecutor  # noqa: E402
from dtguided.experiments.grid import GridSpec, execute, run_grid  # noqa: E402
from dtguided.experiments.store import Store  # noqa: E402

SPEC = GridSpec(seeds=(0, 1), episodes=10, sizes=(3, 4), agents=("dt", "ppo"))


def test_grid_on_a_cluster_address_gives_the_local_numbers(tmp_path):
    """A Ray 'cluster' started with ``ray start --head``, joined by address from the CLI.

    First in this file: ``ray stop`` must not meet the local instance of the tests below.
    """
    import subprocess
    import sys

    tiny = ["--seeds", "2", "--episodes", "10", "--sizes", "3", "--agents", "dt,ppo"]
    cli = [sys.executable, "-m", "dtguided.cli", "reproduce", *tiny]
    subprocess.run(
        [
            "ray",
            "start",
            "--head",
            "--port",
            "6390",
            "--num-cpus",
            "2",
            "--disable-usage-stats",
            "--include-dashboard=false",
        ],
        check=True,
        capture_output=True,
    )
    try:
        subprocess.run(
            [
                *cli,
                "--executor",
                "ray",
                "--address",
                "127.0.0.1:6390",
                "--out",
                str(tmp_path / "cluster"),
            ],
            check=True,
            capture_output=True,
        )
    finally:
        subprocess.run(["ray", "stop"], capture_output=True)
    subprocess.run([*cli, "--out", str(tmp_path / "local")], check=True, capture_output=True)
    pd.testing.assert_frame_equal(_stored(tmp_path / "cluster"), _stored(tmp_path / "local"))


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _stored(folder: Path) -> pd.DataFrame:
    with Store(folder, read_only=True) as store:
        return store.episodes().drop(columns="wall_time")


def test_ray_gives_the_local_numbers(local_ray, tmp_path):
    with Store(tmp_path / "local") as store:
        run_grid(SPEC, store)
    with Store(tmp_path / "ray") as store:
        run_grid(SPEC, store, RayExecutor())
    pd.testing.assert_frame_equal(_stored(tmp_path / "ray"), _stored(tmp_path / "local"))


def flaky(task, attempts_file: str):
    """Fails every time for PPO, logging each attempt; runs DT normally."""
    if task.job.agent == "ppo":
        with open(attempts_file, "a") as handle:
            handle.write(f"{task.name}\n")
        raise RuntimeError("injected failure")
    return execute(task)


def test_a_failing_task_is_retried_then_reported(local_ray, tmp_path):
    import sys

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests
    attempts = tmp_path / "attempts.txt"
    executor = RayExecutor(retries=2, function=lambda task: flaky(task, str(attempts)))
    with Store(tmp_path) as store:
        with pytest.raises(GridTaskError, match=r"ppo on .*injected failure"):
            run_grid(SPEC, store, executor)
        stored = store.cells()
    assert set(stored["agent"]) == {"dt"} and len(stored) == 3  # cart pole and m = 3, 4
    lines = attempts.read_text().splitlines()
    assert len(lines) == 2 * 3  # two PPO tasks (cart pole, maze), each tried 1 + 2 times
