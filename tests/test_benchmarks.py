"""The benchmark at a tiny size: its table has every row, and its numbers agree with each other
and with the engine (speed itself is checked by running it, never in tests)."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import paper_runs

from dtguided.algos import train

ROOT = Path(__file__).resolve().parents[1]
NUMBER = r"([\d,]+(?:\.\d+)?)"


def _number(text: str) -> float:
    return float(text.replace(",", ""))


@pytest.fixture(scope="module")
def tiny_rows(tmp_path_factory) -> dict[str, str]:
    out = tmp_path_factory.mktemp("benchmark") / "RESULTS.md"
    result = subprocess.run(
        [sys.executable, "-m", "benchmarks", "--tiny", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    assert not out.exists()  # a tiny run does not overwrite the table
    return dict(line.split(": ", 1) for line in result.stdout.splitlines() if ": " in line)


@pytest.mark.slow
def test_tiny_benchmark_lists_every_row(tiny_rows):
    expected = [
        "engine PPO, cart pole, 1 seed",
        "engine PPO, cart pole, 4 seeds",
        "engine PPO, cart pole, 4 seeds over one single-threaded process per core",
        "DT-guided PPO time / PPO time, cart pole, 4 seeds (interleaved)",
        "engine DQN, cart pole, 1 seed",
        "engine DQN, cart pole, 4 seeds",
        "DT-guided DQN time / DQN time, cart pole, 4 seeds (interleaved)",
        "scaling, DT-guided PPO, 4 seeds",
        "compile, dt iteration, cart pole, 4 seeds",
        "compile, ppo iteration, cart pole, 4 seeds",
        "compile, dt iteration, mazes m = 3..4 x 4 seeds",
        "reduced paper grid (1 seeds x 3 episodes, m = 3..3, the paper's methods)",
        "peak memory (RSS)",
    ]
    missing = [row for row in expected if row not in tiny_rows]
    assert not missing, (missing, list(tiny_rows))
    ratio = float(tiny_rows["DT-guided PPO time / PPO time, cart pole, 4 seeds (interleaved)"])
    assert math.isfinite(ratio) and ratio > 0


@pytest.mark.slow
def test_tiny_benchmark_rates_are_steps_over_seconds(tiny_rows):
    # One timed iteration is one 2048-step rollout (and its update) per seed.
    rate, with_compile, compile_s = (
        _number(x)
        for x in re.fullmatch(
            rf"{NUMBER} steps/s \({NUMBER} with compile, compile {NUMBER} s\)",
            tiny_rows["engine PPO, cart pole, 1 seed"],
        ).groups()
    )
    # steps / seconds and steps / (seconds + compile): their gap is the compile time, up to the
    # rounding of the printed numbers (rates to whole steps/s, the compile to 0.1 s).
    rounding = 0.05 + 2048 * 0.5 / with_compile**2 + 2048 * 0.5 / rate**2
    assert 2048 / with_compile - 2048 / rate == pytest.approx(compile_s, abs=rounding)
    rate, ms_per_seed_iteration = (
        _number(x)
        for x in re.match(
            rf"{NUMBER} steps/s, {NUMBER} ms per seed-iteration",
            tiny_rows["scaling, DT-guided PPO, 4 seeds"],
        ).groups()
    )
    assert 2048 / rate * 1e3 == pytest.approx(ms_per_seed_iteration, abs=0.06, rel=1e-3)


@pytest.mark.slow
def test_tiny_benchmark_grid_steps_are_the_engines(tiny_rows):
    row = tiny_rows["reduced paper grid (1 seeds x 3 episodes, m = 3..3, the paper's methods)"]
    seconds, steps = re.fullmatch(rf"{NUMBER} s for {NUMBER} env steps", row).groups()
    engine = train(paper_runs("maze", "dt", [0], 3, variant=3))
    assert _number(seconds) > 0
    assert int(_number(steps)) == int(engine.env_steps.sum())
