"""Plugins: the user's own modules that register problems or methods, loaded by name or path.

``dtguided --plugin my_problems train --env corridor`` imports ``my_problems`` (a module on the
path, or a ``.py`` file) before anything else. The grid's jobs carry the plugins loaded, so
that worker processes (and Ray workers) load them too.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Sequence
from pathlib import Path

_LOADED: list[str] = []


def load_plugin(plugin: str) -> None:
    """Import ``plugin`` (a module name, or the path of a ``.py`` file) once per process."""
    path = Path(plugin)
    if path.suffix == ".py":
        plugin = str(path.resolve())
    if plugin in _LOADED:
        return
    if path.suffix == ".py" and not path.is_file():
        raise ValueError(f"plugin file {plugin!r} does not exist")
    name = f"dtguided_plugin_{path.stem}" if path.suffix == ".py" else plugin
    try:
        if path.suffix == ".py":
            spec = importlib.util.spec_from_file_location(name, plugin)
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            spec.loader.exec_module(module)
        else:
            importlib.import_module(plugin)
    except Exception as error:  # the user's module failed: say which, in one line
        sys.modules.pop(name, None)
        raise ValueError(
            f"plugin {plugin!r} could not be loaded: {type(error).__name__}: {error}"
        ) from error
    _LOADED.append(plugin)


def load_plugins(plugins: Sequence[str]) -> None:
    for plugin in plugins:
        load_plugin(plugin)


def loaded_plugins() -> tuple[str, ...]:
    """The plugins loaded in this process, in order (absolute paths for files)."""
    return tuple(_LOADED)
