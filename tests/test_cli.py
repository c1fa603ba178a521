"""The command line: bad input fails with one line and exit code 2; a small run writes results."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

from dtguided.cli import main


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--env", "mountaincar"], "invalid choice: 'mountaincar'"),
        (["--agent", "sarsa"], "invalid choice: 'sarsa'"),
        (["--env", "maze", "--maze-size", "1"], "must be in 2..64, got 1"),
        (["--temperature", "0"], "must be > 0, got 0.0"),
        (["--temperature", "-1"], "must be > 0, got -1.0"),
        (["--episodes", "0"], "must be >= 1, got 0"),
        (["--seeds", "0"], "must be >= 1, got 0"),
        (["--decay-steps", "-5"], "must be >= 1, got -5"),
    ],
)
def test_bad_input_exits_2_with_one_line(args, message, capsys, tmp_path):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_info:
        main(["train", *args, "--out", str(out)])
    assert exit_info.value.code == 2
    error_lines = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert len(error_lines) == 1 and message in error_lines[0], error_lines
    assert not out.exists()


def test_output_folder_that_is_a_file(capsys, tmp_path):
    target = tmp_path / "a-file"
    target.write_text("x")
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--out", str(target)])
    assert exit_info.value.code == 2
    assert "is a file" in capsys.readouterr().err
    assert target.read_text() == "x"


def test_help_explains_every_option():
    result = subprocess.run(
        [sys.executable, "-m", "dtguided.cli", "train", "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    for option in (
        "--env",
        "--maze-size",
        "--agent",
        "--seeds",
        "--episodes",
        "--out",
        "--temperature",
        "--prior",
        "--schedule",
        "--decay-steps",
        "--dt-action",
    ):
        assert option in result.stdout


def test_train_writes_episodes_and_run(tmp_path):
    out = tmp_path / "run"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "dtguided.cli",
            "train",
            "--env",
            "maze",
            "--maze-size",
            "3",
            "--agent",
            "dt-ppo",
            "--seeds",
            "2",
            "--episodes",
            "5",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "first 5 episodes" in result.stdout
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert len(rows) == 10 and {r["seed"] for r in rows} == {"0", "1"}
    assert all(-1.0 <= float(r["return"]) <= 1.0 for r in rows)
    info = json.loads((out / "run.json").read_text())
    assert info["agent"] == "dt-ppo" and info["maze_size"] == 3 and info["seeds"] == [0, 1]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scale", "huge"], "invalid choice: 'huge'"),
        (["--preset", "sb3"], "invalid choice: 'sb3'"),
        (["--sizes", "2,3"], "maze sizes must be in 3..16, got 2"),
        (["--agents", "ppo,a2c"], "unknown agent 'a2c'"),
        (["--seeds", "0"], "must be >= 1, got 0"),
    ],
)
def test_reproduce_bad_input_exits_2(args, message, capsys, tmp_path):
    out = tmp_path / "grid"
    with pytest.raises(SystemExit) as exit_info:
        main(["reproduce", *args, "--out", str(out)])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_tl_ppo_needs_a_maze(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--env", "cartpole", "--agent", "tl-ppo"])
    assert exit_info.value.code == 2
    assert "tl-ppo transfers from a 3x3 maze" in capsys.readouterr().err
