"""What produced a stored cell, and whether the code in hand would produce the same.

Every cell records its :class:`Provenance`: the package's version (for the reader), and what
its numbers depend on: the engine's, the method's and the problem's versions
(``algos.train.ENGINE_VERSION``, ``Method.version``, ``Problem.version``) and the source digest
of each plugin that registered its problem or method. The package's own code is versioned by
hand, raised when a change moves the bitwise records of ``tests/test_reference.py``, so a
refactor that leaves every number bitwise equal keeps the stored cells current; a user's
plugin is hashed, since users keep no versions, so an edited plugin's cells are stale. A cell
stored before provenance existed counts as made by version 0 of the engine and the method,
with no plugin (its key holds its problem's version).
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
from collections.abc import Iterable
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from dtguided.algos.method import get_method, split_arm
from dtguided.algos.train import ENGINE_VERSION
from dtguided.experiments.store import Store
from dtguided.plugins import load_plugins, source_of
from dtguided.problems.problem import SEPARATOR, get_problem
from dtguided.version import __version__


@dataclass(frozen=True)
class Provenance:
    """The code that made a cell (``package`` is informative; the rest is compared)."""

    engine: int = 0
    method: int = 0
    #: None: as in the cell's key, which holds the problem's version (a cell stored before
    #: provenance existed).
    problem: int | None = None
    #: ``{plugin: digest}`` of the plugins that registered the cell's problem and method.
    plugins: tuple[tuple[str, str], ...] = ()
    package: str | None = None

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str | None) -> Provenance:
        """A stored cell's provenance (None: a cell stored before provenance existed)."""
        if not text:
            return cls()
        data = json.loads(text)
        data["plugins"] = tuple(tuple(pair) for pair in data.get("plugins", ()))
        known = {f.name for f in fields(cls)}  # a newer dtguided's parts are not compared here
        return cls(**{k: v for k, v in data.items() if k in known})

    def changes(self, current: Provenance) -> list[str]:
        """What differs between the code that made the cell and ``current`` (none: the cell
        is current), one phrase each."""
        found = [
            f"{part} version {getattr(self, part)} -> {getattr(current, part)}"
            for part in ("engine", "method", "problem")
            if getattr(self, part) not in (None, getattr(current, part))
        ]
        ours, theirs = dict(self.plugins), dict(current.plugins)
        if sorted(ours.values()) != sorted(theirs.values()):
            named = sorted(set(ours) | set(theirs))
            found.append(f"plugin source changed ({', '.join(named)})")
        return found


def current(problem: str, method: str) -> Provenance:
    """The provenance a cell of ``method`` on ``problem`` (a corrupted one's base counts) gets
    from the code loaded now; the problem's and method's plugins must be loaded."""
    base = problem.partition(SEPARATOR)[0]
    sources = [source_of("problem", base), source_of("method", split_arm(method)[0])]
    return Provenance(
        engine=ENGINE_VERSION,
        method=get_method(method).version,
        problem=get_problem(problem).version,
        plugins=tuple(sorted(dict(s for s in sources if s is not None).items())),
        package=__version__,
    )


def stale_cells(cells: Iterable[tuple[str, str, str, str | None]]) -> dict[str, list[str]]:
    """Of ``(cell_hash, problem, method, provenance)`` rows (a store's), the cells that the
    code at hand would not make, each with what changed. A cell's plugins are loaded from
    the paths it recorded; one whose plugin is gone, or whose problem or method is not
    registered, is stale too (its code cannot be checked)."""
    found: dict[str, list[str]] = {}
    for cell_hash, problem, method, text in cells:
        made = Provenance.from_json(text)
        missing = [p for p, _ in made.plugins if not _loadable(p)]
        if missing:
            found[cell_hash] = [f"plugin {', '.join(missing)} not found"]
            continue
        try:
            load_plugins([p for p, _ in made.plugins])
            now = current(problem, method)
        except ValueError as error:
            found[cell_hash] = [str(error).split(";")[0]]
            continue
        changes = made.changes(now)
        if changes:
            found[cell_hash] = changes
    return found


def stale_in(store: Store) -> dict[str, list[str]]:
    """:func:`stale_cells` of every cell of ``store``."""
    made_by = store.provenances()
    return stale_cells(
        (row.cell_hash, row.problem, row.method, made_by[row.cell_hash])
        for row in store.cells().itertuples()
    )


def load_recorded_plugins(store: Store) -> None:
    """Load every plugin that the store's cells record and that is still there, so that the
    report knows their problems and methods as ``evaluate`` and ``render`` do (one that is
    gone, or fails to load, leaves its cells stale: :func:`stale_in` names it)."""
    recorded = {
        plugin
        for text in store.provenances().values()
        for plugin, _ in Provenance.from_json(text).plugins
    }
    for plugin in sorted(p for p in recorded if _loadable(p)):
        with contextlib.suppress(ValueError):
            load_plugins([plugin])


def _loadable(plugin: str) -> bool:
    """Whether a recorded plugin is still there: its file, or its module importable."""
    if plugin.endswith(".py"):
        return Path(plugin).is_file()
    try:
        return importlib.util.find_spec(plugin) is not None
    except (ImportError, ValueError):
        return False
