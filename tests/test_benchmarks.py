"""The benchmark still runs (at a tiny size; speed is checked by running it, never in tests)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_benchmark_runs_at_a_tiny_size(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "benchmarks", "--tiny", "--out", str(tmp_path / "RESULTS.md")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    for line in (
        "engine PPO, cart pole, 1 seed",
        "DT-guided PPO time / PPO time",
        "reduced paper grid",
        "peak memory",
    ):
        assert line in result.stdout
    assert not (tmp_path / "RESULTS.md").exists()  # a tiny run does not overwrite the table
