"""The paper grid's numbers, bitwise, against records stored before the registries existed.

``tests/data/reference-grid.csv`` holds the episode records of a small paper grid (every
method, cart pole and mazes 3 and 5, 3 seeds x 30 episodes, ``paper`` preset) as the code
before the problem and method seams produced them (commit 'Reference fixture before the seams
refactor'). Any change that moves a number of the paper's methods fails here.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from dtguided.experiments.grid import GridSpec, run_grid
from dtguided.experiments.store import Store

REFERENCE = Path(__file__).parent / "data" / "reference-grid.csv"
#: The reference's columns under their names of schema version 1.
OLD_NAMES = {
    "env": "problem",
    "maze_size": "variant",
    "agent": "method",
    "weight": "guidance_weight",
}


@pytest.mark.slow
def test_paper_grid_records_are_bitwise_the_reference(tmp_path, monkeypatch):
    monkeypatch.setenv("DTGUIDED_CACHE", str(tmp_path / "cache"))
    spec = GridSpec(seeds=(0, 1, 2), episodes=30, problems={"cartpole": (None,), "maze": (3, 5)})
    with Store(tmp_path) as store:
        run_grid(spec, store)
        ours = store.episodes().drop(columns="wall_time")
    reference = pd.read_csv(REFERENCE, float_precision="round_trip").rename(columns=OLD_NAMES)
    keys = ["problem", "variant", "method", "seed", "episode"]
    ours = ours.astype({"variant": "float64"}).sort_values(keys).reset_index(drop=True)
    reference = reference.sort_values(keys).reset_index(drop=True)
    assert len(ours) == len(reference) == 15 * 3 * 30
    for column in ("return", "length", "guidance_weight", "end_step"):
        pd.testing.assert_series_equal(
            ours[column], reference[column], check_dtype=False, check_exact=True
        )
    pd.testing.assert_frame_equal(
        ours[[*keys, "preset"]], reference[[*keys, "preset"]], check_dtype=False
    )
