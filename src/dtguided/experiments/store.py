"""The embedded results store: one DuckDB file with ``cells``, ``runs`` and ``episodes``.

A cell (one agent on one problem, all its seeds) is written in a single transaction when it
completes, so a reader never sees part of a cell and an interrupted grid loses at most the cells
in flight. DuckDB locks the file for one writing process; a second one gets a clear refusal.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import duckdb
import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from dtguided.experiments.grid import CellOutcome

SCHEMA_VERSION = 1
STORE_NAME = "results.duckdb"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key VARCHAR PRIMARY KEY, value VARCHAR);
CREATE TABLE IF NOT EXISTS cells (
    cell_hash VARCHAR PRIMARY KEY, env VARCHAR, maze_size INTEGER, agent VARCHAR,
    preset VARCHAR, seeds INTEGER, episodes INTEGER, config VARCHAR, versions VARCHAR,
    wall_seconds DOUBLE, compile_seconds DOUBLE, pretrain_seconds DOUBLE, env_steps BIGINT,
    created_at TIMESTAMP DEFAULT current_timestamp
);
CREATE TABLE IF NOT EXISTS runs (
    run_id VARCHAR PRIMARY KEY, cell_hash VARCHAR, env VARCHAR, maze_size INTEGER,
    agent VARCHAR, preset VARCHAR, seed INTEGER, env_steps BIGINT, pretrain_steps BIGINT,
    wall_seconds DOUBLE
);
CREATE TABLE IF NOT EXISTS episodes (
    run_id VARCHAR, episode INTEGER, "return" DOUBLE, length INTEGER, weight DOUBLE,
    end_step BIGINT, wall_time DOUBLE
);
"""


class StoreError(Exception):
    """The store cannot be used: corrupt, from a newer version, or locked."""


@dataclass(frozen=True)
class CellKey:
    env: str
    maze_size: int | None
    agent: str
    preset: str
    seeds: tuple[int, ...]
    episodes: int
    config: str  # the agent's full configuration as canonical JSON

    @property
    def hash(self) -> str:
        text = json.dumps(
            [
                self.env,
                self.maze_size,
                self.agent,
                self.preset,
                self.seeds,
                self.episodes,
                self.config,
            ],
            sort_keys=True,
        )
        return hashlib.sha256(text.encode()).hexdigest()[:20]


class Store:
    """Open (creating if needed) the store in folder ``path``."""

    def __init__(self, path: Path, read_only: bool = False):
        self.file = Path(path) / STORE_NAME
        if read_only and not self.file.exists():
            raise StoreError(f"no results store at {str(self.file)!r}")
        if not read_only:
            self.file.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.con = duckdb.connect(str(self.file), read_only=read_only)
        except duckdb.IOException as error:
            if "lock" in str(error).lower():
                raise StoreError(
                    f"results store {str(self.file)!r} is in use by another process; "
                    "wait for it to finish or use another --out folder"
                ) from error
            raise StoreError(f"results store {str(self.file)!r} is unreadable: {error}") from error
        except duckdb.Error as error:
            raise StoreError(f"results store {str(self.file)!r} is corrupt: {error}") from error
        if not read_only:
            self.con.execute(_SCHEMA)
            self.con.execute(
                "INSERT INTO meta VALUES ('schema_version', ?) ON CONFLICT DO NOTHING",
                [str(SCHEMA_VERSION)],
            )
        self._check_version()

    def _check_version(self) -> None:
        try:
            row = self.con.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        except duckdb.Error as error:
            raise StoreError(f"results store {str(self.file)!r} is corrupt: {error}") from error
        version = int(row[0]) if row else None
        if version != SCHEMA_VERSION:
            raise StoreError(
                f"results store {str(self.file)!r} has schema version {version}; this dtguided "
                f"reads version {SCHEMA_VERSION} (a newer dtguided wrote it?)"
            )

    def close(self) -> None:
        self.con.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def has_cell(self, key: CellKey) -> bool:
        row = self.con.execute("SELECT 1 FROM cells WHERE cell_hash = ?", [key.hash]).fetchone()
        return row is not None

    def write_cell(self, outcome: CellOutcome) -> None:
        """The cell's row, its runs and their episodes, in one transaction."""
        key = outcome.key
        cell = key.hash
        runs = pd.DataFrame(
            {
                "run_id": [f"{cell}-{seed}" for seed in key.seeds],
                "cell_hash": cell,
                "env": key.env,
                "maze_size": key.maze_size,
                "agent": key.agent,
                "preset": key.preset,
                "seed": list(key.seeds),
                "env_steps": outcome.env_steps.astype(np.int64),
                "pretrain_steps": np.asarray(outcome.pretrain_steps, dtype=np.int64),
                "wall_seconds": outcome.wall_seconds,
            }
        )
        n_runs, n_episodes = outcome.returns.shape
        episodes = pd.DataFrame(
            {
                "run_id": np.repeat(runs["run_id"].to_numpy(), n_episodes),
                "episode": np.tile(np.arange(n_episodes), n_runs),
                "return": outcome.returns.ravel().astype(np.float64),
                "length": outcome.lengths.ravel(),
                "weight": outcome.weights.ravel().astype(np.float64),
                "end_step": outcome.end_steps.ravel().astype(np.int64),
                "wall_time": outcome.wall_times.ravel(),
            }
        )
        self.con.begin()
        try:
            self.con.register("runs_frame", runs)
            self.con.register("episodes_frame", episodes)
            self.con.execute("INSERT INTO runs SELECT * FROM runs_frame")
            self.con.execute("INSERT INTO episodes SELECT * FROM episodes_frame")
            self.con.execute(
                "INSERT INTO cells (cell_hash, env, maze_size, agent, preset, seeds, episodes, "
                "config, versions, wall_seconds, compile_seconds, pretrain_seconds, env_steps) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [
                    cell,
                    key.env,
                    key.maze_size,
                    key.agent,
                    key.preset,
                    len(key.seeds),
                    key.episodes,
                    key.config,
                    json.dumps(outcome.versions),
                    outcome.wall_seconds,
                    outcome.compile_seconds,
                    outcome.pretrain_seconds,
                    int(outcome.env_steps.sum()),
                ],
            )
            self.con.commit()
        except BaseException:
            self.con.rollback()
            raise
        finally:
            self.con.unregister("runs_frame")
            self.con.unregister("episodes_frame")

    def episodes(self) -> pd.DataFrame:
        """Every episode joined with its run's env, maze size, agent, preset and seed."""
        return self.con.execute(
            'SELECT r.env, r.maze_size, r.agent, r.preset, r.seed, e.episode, e."return", '
            "e.length, e.weight, e.end_step, e.wall_time FROM episodes e JOIN runs r USING "
            "(run_id) ORDER BY r.env, r.maze_size, r.agent, r.preset, r.seed, e.episode"
        ).df()

    def cells(self) -> pd.DataFrame:
        return self.con.execute("SELECT * FROM cells ORDER BY env, maze_size, agent, preset").df()

    def export(self, folder: Path, fmt: str) -> Path:
        """Write the joined episodes as ``episodes.csv`` or ``episodes.parquet`` in ``folder``."""
        if fmt not in ("csv", "parquet"):
            raise ValueError(f"unknown export format {fmt!r}; expected csv or parquet")
        folder.mkdir(parents=True, exist_ok=True)
        target = folder / f"episodes.{fmt}"
        self.con.register("export_frame", self.episodes())
        option = "FORMAT PARQUET" if fmt == "parquet" else "FORMAT CSV, HEADER"
        try:
            self.con.execute(f"COPY (SELECT * FROM export_frame) TO '{target}' ({option})")
        finally:
            self.con.unregister("export_frame")
        return target
