"""Failing loudly: non-finite utilities and weights, unwritable folders, reproducible output."""

from __future__ import annotations

import csv
import subprocess
import sys

import jax.numpy as jnp
import pytest

from dtguided.algos import PPO, DTGuidedPPO, PPOConfig, TrainingError, train
from dtguided.cli import main
from dtguided.guidance import stateless
from dtguided.problems import get_problem


@pytest.mark.slow
def test_nan_utility_is_reported_with_its_observation():
    def drifting(obs, params):  # finite at the start, NaN once the cart has moved right
        angle = obs[2] / 0.209
        return jnp.where(obs[0] > 0.06, jnp.nan, jnp.stack([-angle, angle]))

    runs = get_problem("cartpole").runs(DTGuidedPPO(stateless(drifting, "drifting")), [0, 1], 200)
    with pytest.raises(
        TrainingError,
        match=r"utility 'drifting' returned a non-finite value on "
        r"observation \[ ?0\.0[6-9].*env step \d+",
    ):
        train(runs)


@pytest.mark.slow
def test_diverging_weights_stop_training_with_the_step():
    method = PPO(PPOConfig(learning_rate=1e38, max_grad_norm=1e38))
    with pytest.raises(
        TrainingError,
        match=r"non-finite network weights after the ppo update "
        r"at env step 2048",
    ):
        train(get_problem("cartpole").runs(method, [0], 500))


def test_unwritable_output_folder_exits_2_and_writes_nothing(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--episodes", "1", "--seeds", "1", "--out", "/proc/dtguided-out"])
    assert exit_info.value.code == 2
    assert "is not writable" in capsys.readouterr().err


def _episodes(folder):
    with (folder / "episodes.csv").open() as handle:
        return [
            {k: v for k, v in row.items() if k != "wall_time"} for row in csv.DictReader(handle)
        ]


@pytest.mark.slow
def test_same_command_same_numbers(tmp_path):
    for name in ("a", "b"):
        subprocess.run(
            [
                sys.executable,
                "-m",
                "dtguided.cli",
                "train",
                "--env",
                "maze",
                "--maze-size",
                "4",
                "--agent",
                "dt-ppo",
                "--preset",
                "original-code",
                "--seeds",
                "3",
                "--episodes",
                "15",
                "--out",
                str(tmp_path / name),
            ],
            check=True,
            capture_output=True,
        )
    assert _episodes(tmp_path / "a") == _episodes(tmp_path / "b")


_ORPHAN_DRIVER = """
import multiprocessing, os, sys, time
from concurrent.futures import ProcessPoolExecutor
from dtguided.experiments.executors import pin_worker


def report_pid(path):
    with open(path, "w") as file:
        file.write(str(os.getpid()))
    time.sleep(120)


if __name__ == "__main__":
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(
        1, mp_context=context, initializer=pin_worker,
        initargs=([], context.Value("i", 0), context.Queue()),
    )
    pool.submit(report_pid, sys.argv[1])
    time.sleep(120)
"""


@pytest.mark.slow
def test_a_pool_worker_stops_when_its_driver_is_killed(tmp_path):
    """A killed grid driver leaves no worker training on (an orphan held a core for the rest
    of its job once)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script, pid_file = tmp_path / "driver.py", tmp_path / "worker.pid"
    script.write_text(_ORPHAN_DRIVER)
    driver = subprocess.Popen([sys.executable, str(script), str(pid_file)])
    try:
        deadline = time.monotonic() + 60
        while not (pid_file.exists() and pid_file.read_text()) and time.monotonic() < deadline:
            time.sleep(0.2)
        worker = int(pid_file.read_text())
        os.kill(driver.pid, signal.SIGKILL)
        driver.wait()
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            try:
                os.kill(worker, 0)
            except ProcessLookupError:
                return
            time.sleep(0.2)
        os.kill(worker, signal.SIGKILL)
        raise AssertionError("the worker outlived its driver by 15 s")
    finally:
        driver.kill()
