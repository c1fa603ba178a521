"""Any Gymnax environment as a problem, given a utility (needs ``dtguided[gymnax]``).

``register_problem(GymnaxProblem("pendulum", "Pendulum-v1", my_utility, (-1600, 0)))`` in a
module loaded with ``--plugin`` puts it in every command. The registered Gymnax problems
(``acrobot``, ``mountaincar``, ``catch``, ``fourrooms``) are one module each beside this one;
they are listed without Gymnax installed, and using one without it names the extra.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from dtguided.envs.gymnax import EXTRA, GymnaxEnv, import_gymnax
from dtguided.guidance.knowledge import Knowledge
from dtguided.guidance.utilities import Utility
from dtguided.problems.problem import Problem


class GymnaxProblem(Problem):
    """The Gymnax environment ``env_id`` with the designer's ``utility`` (of the adapter's
    flattened float32 observation). The grid runs the DT agent, PPO and DT-guided PPO on it."""

    grid_methods = ("dt", "ppo", "dt-ppo")

    def __init__(
        self,
        name: str,
        env_id: str,
        utility: Utility,
        return_range: tuple[float, float],
        label: str | None = None,
        **env_kwargs: Any,
    ):
        self.name, self.env_id, self.utility = name, env_id, utility
        self.return_range = return_range
        self.label = label or name
        self.env_kwargs = env_kwargs

    def check_available(self) -> None:
        try:
            import_gymnax()
        except ImportError as error:
            raise ValueError(
                f"problem {self.name!r} needs Gymnax: pip install 'dtguided[{EXTRA}]'"
            ) from error

    def env(self, variants: Sequence[int | None]) -> GymnaxEnv:
        del variants
        return GymnaxEnv(self.env_id, **self.env_kwargs)

    def params(self, env: GymnaxEnv, variant: int | None, seed: int) -> Any:
        del variant, seed
        return env.default_params()

    def knowledge(self, preset: str) -> Knowledge:
        del preset  # the authors had no such problem: both presets use the same utility
        return Knowledge(self.utility)
