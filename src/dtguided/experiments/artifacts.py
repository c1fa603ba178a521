"""Saved agents: one cell's networks in one NumPy ``.npz`` file, and loading them to act.

The file (``agents/<cell hash>.npz`` beside the store) holds, as plain arrays:

- ``meta``: JSON (a 0-d string array): the format's name and version, the cell's key (problem,
  variant, method, preset, seeds, episodes, the method's configuration), what rebuilds the
  method and env (the grid's variants, the command's options, the plugins) and the versions;
- ``episodes`` ``[C]``: the checkpoints' episode counts (the last: the final network);
- ``env_steps``, ``minibatches`` ``[runs, C]``: the guidance schedule's clock at each;
- ``params/<net>/<layer>/<w|b>`` ``[runs, C, ...]``: the actor's and the critic's weights;
- ``belief/<i>`` ``[runs, C, ...]``: the leaves of the utility's belief (the maze's walls found
  so far), in the order of the belief's pytree (none for a method without a utility).

Why ``.npz``: the networks are a few small float32 arrays, NumPy reads them everywhere
(``numpy.load``) without pickle (the file is loaded with ``allow_pickle=False``: opening a
foreign file cannot run code), and it needs no dependency; a checkpointing framework would add
one for nothing a 64x64 MLP needs.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dtguided.algos.acting import Agent, Policy
from dtguided.algos.checkpoints import Checkpoints, restore
from dtguided.algos.method import configure, split_arm
from dtguided.experiments.store import STORE_NAME, CellData

FORMAT = "dtguided-agents"
FORMAT_VERSION = 1
AGENTS_FOLDER = "agents"


class AgentFileError(ValueError):
    """A file that is not a readable dtguided agents file, or does not fit this dtguided."""


def agents_file(folder: Path, cell_hash: str) -> Path:
    return Path(folder) / AGENTS_FOLDER / f"{cell_hash}.npz"


def _flatten(params: dict) -> dict[str, np.ndarray]:
    return {
        f"params/{net}/{i}/{name}": np.asarray(value)
        for net, layers in params.items()
        for i, layer in enumerate(layers)
        for name, value in layer.items()
    }


def _unflatten(arrays: dict[str, np.ndarray]) -> dict:
    params: dict[str, dict[int, dict[str, np.ndarray]]] = {}
    for key, value in arrays.items():
        _, net, layer, name = key.split("/")
        params.setdefault(net, {}).setdefault(int(layer), {})[name] = value
    return {net: [layers[i] for i in sorted(layers)] for net, layers in params.items()}


def write_agents(folder: Path, cell: CellData) -> Path:
    """Write ``cell``'s checkpoints to ``folder/agents/<hash>.npz`` (whole or not at all)."""
    key = cell.key
    meta = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "cell": {
            "hash": key.hash,
            "problem": key.problem,
            "variant": key.variant,
            "method": key.method,
            "preset": key.preset,
            "seeds": list(key.seeds),
            "episodes": key.episodes,
            "config": json.loads(key.config),
            "problem_version": key.problem_version,
        },
        **cell.origin,
        "versions": cell.versions,
    }
    path = agents_file(folder, key.hash)
    path.parent.mkdir(parents=True, exist_ok=True)
    points = cell.checkpoints
    with tempfile.NamedTemporaryFile(
        dir=path.parent, prefix=f".{path.name}.", suffix=".npz", delete=False
    ) as handle:
        np.savez(
            handle,
            meta=np.array(json.dumps(meta)),
            episodes=points.episodes,
            env_steps=points.env_steps,
            minibatches=points.minibatches,
            **_flatten(points.params),
            **{f"belief/{i}": leaf for i, leaf in enumerate(points.beliefs)},
        )
    os.replace(handle.name, path)
    return path


def copy_agents(source: Path, folder: Path, cell_hashes: Sequence[str]) -> int:
    """Copy the agents files of ``cell_hashes`` that ``source`` has and ``folder`` lacks (each
    whole or not at all: a merge interrupted between store and files is finished by rerunning
    it); returns how many were copied."""
    copied = 0
    for cell_hash in cell_hashes:
        theirs, ours = agents_file(source, cell_hash), agents_file(folder, cell_hash)
        if not theirs.is_file() or ours.exists():
            continue
        ours.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(
            dir=ours.parent, prefix=f".{ours.name}.", suffix=".npz", delete=False
        ) as handle:
            part = Path(handle.name)
        try:
            shutil.copyfile(theirs, part)
            os.replace(part, ours)
        finally:
            part.unlink(missing_ok=True)
        copied += 1
    return copied


@dataclass
class SavedAgents:
    """The contents of one agents file: ``meta`` (see the module) and the checkpoints."""

    path: Path
    meta: dict
    checkpoints: Checkpoints

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(self.meta["cell"]["seeds"])

    @property
    def name(self) -> str:
        cell = self.meta["cell"]
        variant = "" if cell["variant"] is None else f" {cell['variant']}"
        return f"{cell['method']} on {cell['problem']}{variant} ({cell['preset']})"

    def checkpoint_index(self, episode: int | None) -> int:
        """The index of the checkpoint at ``episode`` (None: the final network)."""
        episodes = [int(e) for e in self.checkpoints.episodes]
        if episode is None:
            return len(episodes) - 1
        if episode not in episodes:
            raise ValueError(
                f"no checkpoint at episode {episode} in {self.name}; it has "
                f"{', '.join(map(str, episodes))}"
            )
        return episodes.index(episode)

    def agents(
        self,
        checkpoint: int | None = None,
        guidance_weight: float | None = None,
        seeds: Sequence[int] | None = None,
    ) -> list[Agent]:
        """The runs of ``seeds`` (None: all) at checkpoint episode ``checkpoint`` (None:
        final), each acting as its method did there, or fused with the utility at
        ``guidance_weight``."""
        seeds = self.seeds if seeds is None else tuple(seeds)
        for seed in seeds:
            if seed not in self.seeds:
                raise ValueError(
                    f"no run of seed {seed} in {self.name}; its seeds are {_seed_range(self.seeds)}"
                )
        index = self.checkpoint_index(checkpoint)
        problem, env, method = self.setting()
        cell = self.meta["cell"]
        policy = policy_of(problem, method, cell["preset"], guidance_weight)
        agents = []
        for seed in seeds:
            params, env_steps, minibatches, leaves = self.checkpoints.at(
                self.seeds.index(seed), index
            )
            env_params = problem.params(env, cell["variant"], seed)
            belief = () if policy.utility is None else policy.utility.run_belief(env_params, seed)
            if policy.utility is method.utility and leaves:  # the belief the run had learned
                belief = restore(belief, leaves)
            agents.append(
                Agent(policy, env, env_params, params, seed, env_steps, minibatches, belief)
            )
        return agents

    def agent(
        self, seed: int, checkpoint: int | None = None, guidance_weight: float | None = None
    ) -> Agent:
        """One run's agent (:meth:`agents`)."""
        return self.agents(checkpoint, guidance_weight, [seed])[0]

    def setting(self):
        """The problem, its env (the shape training used) and the method, as configured."""
        from dtguided.experiments.jobs import configured
        from dtguided.plugins import load_plugins
        from dtguided.problems.problem import get_problem

        cell = self.meta["cell"]
        try:
            load_plugins(self.meta["plugins"])
            problem = get_problem(cell["problem"])
            base = configure(split_arm(cell["method"])[0], problem, cell["preset"])
            options = [  # a dataclass option (a prior, a schedule) was saved as its fields
                (name, type(_field(base, name))(**value) if isinstance(value, dict) else value)
                for name, value in self.meta["options"]
            ]
            method = configured(problem, cell["method"], cell["preset"], options)
        except (ValueError, TypeError) as error:
            raise AgentFileError(f"{self.path}: cannot rebuild its agents: {error}") from None
        trained_on = cell.get("problem_version", 0)  # files before versions: version 0
        if trained_on != problem.version:
            raise AgentFileError(
                f"{self.path}: {self.name} was trained on version {trained_on} of problem "
                f"{problem.name!r}, and this dtguided's is version {problem.version} "
                "(its runs would act on other environments: docs/problems.md)"
            )
        if method.describe() != cell["config"]:
            raise AgentFileError(
                f"{self.path}: {self.name} was trained with a configuration that this dtguided "
                "no longer builds from its preset and options (the method's defaults changed?)"
            )
        return problem, problem.env(tuple(self.meta["variants"])), method


def policy_of(problem, method, preset: str, guidance_weight: float | None) -> Policy:
    """The method's policy, or with ``guidance_weight`` its network fused with the utility
    (the method's utility and prior where it has them, else the problem's under ``preset``)."""
    knowledge = problem.knowledge(preset)
    if guidance_weight is not None and not (method.learns and method.has_actor):
        raise ValueError(f"{method.name} has no actor network to fuse at a guidance weight")
    utility = method.utility or (knowledge.utility if guidance_weight is not None else None)
    prior = getattr(method, "prior", None) or knowledge.fusion_prior
    return Policy(method, utility, prior, guidance_weight)


def _seed_range(seeds: Sequence[int]) -> str:
    if list(seeds) == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}..{seeds[-1]}"
    return ", ".join(map(str, seeds))


def read_agents(path: Path) -> SavedAgents:
    """Read one agents file (AgentFileError if it is not one this dtguided can use)."""
    path = Path(path)
    if not path.is_file():
        raise AgentFileError(f"no agents file at {str(path)!r}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
        meta = json.loads(str(arrays.pop("meta")))
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as error:
        raise AgentFileError(f"{str(path)!r} is not a dtguided agents file ({error})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise AgentFileError(f"{str(path)!r} is not a dtguided agents file")
    if meta.get("version") != FORMAT_VERSION:
        raise AgentFileError(
            f"{str(path)!r} is an agents file of format version {meta.get('version')}; this "
            f"dtguided reads version {FORMAT_VERSION}"
        )
    try:
        episodes = arrays.pop("episodes")
        env_steps, minibatches = arrays.pop("env_steps"), arrays.pop("minibatches")
        count = sum(name.startswith("belief/") for name in arrays)
        beliefs = [arrays.pop(f"belief/{i}") for i in range(count)]
        params = _unflatten(arrays)
        runs = len(meta["cell"]["seeds"])
        shapes = [a.shape[:2] for a in (*arrays.values(), *beliefs, env_steps, minibatches)]
    except (KeyError, ValueError) as error:
        raise AgentFileError(f"{str(path)!r} is an incomplete agents file ({error})") from None
    if any(shape != (runs, len(episodes)) for shape in shapes) or not params:
        raise AgentFileError(f"{str(path)!r} is an inconsistent agents file (its shapes)")
    return SavedAgents(path, meta, Checkpoints(episodes, params, env_steps, minibatches, beliefs))


def _field(value, name: str):
    """A field of ``value``, or of its fields for a dotted name (``ppo.bootstrap_truncation``)."""
    for part in name.split("."):
        value = getattr(value, part)
    return value


def find_agents(
    folder: Path,
    problem: str | None = None,
    variant: int | None = None,
    method: str | None = None,
    preset: str | None = None,
) -> list[SavedAgents]:
    """The agents files under ``folder`` (a ``train --out`` or ``reproduce --out`` folder, or
    one file), those of the given problem, variant, method and preset only."""
    folder = Path(folder)
    if folder.is_file():
        files = [folder]
    else:
        if not (folder / AGENTS_FOLDER).is_dir():
            where = "a results folder" if (folder / STORE_NAME).exists() else "a folder"
            raise AgentFileError(
                f"{where} without saved agents: {str(folder)!r} (train with --out, or run "
                "the grid with this dtguided, to keep them)"
            )
        files = sorted((folder / AGENTS_FOLDER).glob("*.npz"))
    found = [read_agents(f) for f in files]
    wanted = {"problem": problem, "variant": variant, "method": method, "preset": preset}
    return [
        saved
        for saved in found
        if all(v is None or saved.meta["cell"][k] == v for k, v in wanted.items())
    ]


def one_cell(found: Sequence[SavedAgents], folder: Path) -> SavedAgents:
    """The only cell among ``found``, or a ValueError listing them."""
    if len(found) == 1:
        return found[0]
    if not found:
        raise ValueError(f"no saved agents in {str(folder)!r} match")
    names = "; ".join(saved.name for saved in found)
    raise ValueError(
        f"{len(found)} cells in {str(folder)!r} ({names}): choose one with --method, "
        "--problem, --variant or --preset"
    )


def load_agent(
    path: Path,
    seed: int = 0,
    checkpoint: int | None = None,
    guidance_weight: float | None = None,
    **cell,
) -> Agent:
    """The saved run of ``seed`` in ``path`` (a folder or one agents file), at checkpoint
    episode ``checkpoint`` (None: final); ``cell``: ``problem``, ``variant``, ``method``,
    ``preset``, to choose among a folder's cells. ``agent.act(obs, key)`` then acts."""
    return one_cell(find_agents(path, **cell), Path(path)).agent(seed, checkpoint, guidance_weight)
