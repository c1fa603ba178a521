"""Callbacks for the SB3 methods."""

from __future__ import annotations

from stable_baselines3.common.callbacks import BaseCallback


class EpisodeReturns(BaseCallback):
    """Record each finished episode's return (undiscounted); stop after ``episodes`` if given.

    Counted from the ``episode`` entry that SB3's ``Monitor`` wrapper adds to ``info``.
    """

    def __init__(self, episodes: int | None = None):
        super().__init__()
        self.episodes, self.returns = episodes, []

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            if "episode" in info:
                self.returns.append(float(info["episode"]["r"]))
        return self.episodes is None or len(self.returns) < self.episodes
