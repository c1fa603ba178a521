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
