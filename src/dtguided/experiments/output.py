"""Writing one training command's results: ``episodes.csv`` and ``run.json``, atomically."""

from __future__ import annotations

import csv
import json
import os
import platform
import tempfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from dtguided.experiments.store import CellData
from dtguided.version import __version__

EPISODE_COLUMNS = (
    "seed",
    "episode",
    "return",
    "length",
    "guidance_weight",
    "end_step",
    "wall_time",
)


def check_output_dir(path: Path) -> None:
    """Raise ValueError (one line) unless ``path`` is, or can become, a writable folder.

    It probes by writing a temporary file, and leaves no new folder behind.
    """
    if path.exists() and not path.is_dir():
        raise ValueError(f"output folder {str(path)!r} is a file")
    created = not path.exists()
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError as error:
        raise ValueError(
            f"output folder {str(path)!r} is not writable ({error.strerror or error})"
        ) from None
    finally:
        if created and path.is_dir() and not any(path.iterdir()):
            path.rmdir()


def versions() -> dict[str, str]:
    return {
        "dtguided": __version__,
        "jax": jax.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def _atomic_write(path: Path, write) -> None:
    with tempfile.NamedTemporaryFile(
        "w", dir=path.parent, prefix=f".{path.name}.", delete=False, newline=""
    ) as handle:
        write(handle)
    os.replace(handle.name, path)


def write_run(path: Path, cell: CellData, meta: dict[str, Any], wall_seconds: float) -> None:
    """Episodes as CSV, config/costs/versions as JSON; each file appears whole or not at all.
    ``wall_seconds``: the whole command's; the cell's own costs are summed over its chunks."""
    path.mkdir(parents=True, exist_ok=True)

    def episodes(handle) -> None:
        writer = csv.writer(handle)
        writer.writerow(EPISODE_COLUMNS)
        for run, seed in enumerate(cell.key.seeds):
            for episode in range(cell.returns.shape[1]):
                writer.writerow(
                    (
                        seed,
                        episode,
                        f"{cell.returns[run, episode]:.6g}",
                        cell.lengths[run, episode],
                        f"{cell.guidance_weights[run, episode]:.6g}",
                        cell.end_steps[run, episode],
                        f"{cell.wall_times[run, episode]:.4f}",
                    )
                )

    info = {
        **meta,
        "seeds": list(cell.key.seeds),
        "env_steps": cell.env_steps.tolist(),
        "pretrain_steps": cell.pretrain_steps.tolist(),
        "pretrain_seconds": cell.pretrain_seconds,
        "notes": {
            name: [None if np.isnan(v) else float(v) for v in values]
            for name, values in cell.notes.items()
        },
        "compile_seconds": cell.compile_seconds,
        "train_seconds": cell.wall_seconds,
        "wall_seconds": wall_seconds,
        "versions": cell.versions,
    }
    _atomic_write(path / "episodes.csv", episodes)
    _atomic_write(path / "run.json", lambda handle: json.dump(info, handle, indent=2))
