"""The studies: the paper's grid and every study beyond it, one module each, in a registry.

``get_study("injection").spec("full")`` is the grid ``dtguided reproduce --study injection
--scale full`` runs. A study of your own: subclass :class:`Study` in a module loaded with
``--plugin`` and :func:`register_study` it (``examples/tiny_study.py``).
"""

from dtguided.studies import paper  # noqa: F401, I001 (registers it first: --study's default)
from dtguided.studies import beyond, dqn, injection, robustness  # noqa: F401 (register them)
from dtguided.studies import ablation, maze_gap, withdrawal  # noqa: F401 (after them)
from dtguided.studies.study import (
    Study,
    get_study,
    register_study,
    report_sections,
    study_names,
)

__all__ = ["Study", "get_study", "register_study", "report_sections", "study_names"]
