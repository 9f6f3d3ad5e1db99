"""No fitness critic: every policy's fitness is its episode's team score G (method §4.4)."""

from __future__ import annotations

import numpy as np

from bfc.common.trajectories import Trajectories
from bfc.coordinator.critics.base import FitnessCritic
from bfc.coordinator.science.pieces import Split


class NoCritic(FitnessCritic):
    name = "no_critic"

    def train_and_score(
        self, trajectories: Trajectories, generation: int, split: Split | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        return self.evaluate(trajectories)

    def evaluate(self, trajectories: Trajectories) -> tuple[np.ndarray, np.ndarray]:
        returns = trajectories.returns()
        fitness = np.repeat(returns[:, None], self.parameters.domain.rovers, axis=1)
        return fitness, fitness.copy()

    def state(self) -> dict[str, np.ndarray]:
        return {}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        if state:
            raise ValueError("no_critic has no state to load")
