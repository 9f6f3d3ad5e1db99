"""The fitness-critic interface every variant implements (method §3 and §4).

A ``FitnessCritic`` holds the 8 critics of one run: for each of the 4 rovers, one critic of its
moving policy (Q-type keys obs * 5 + move, 400 of them) and one of its targeting policy
(keys obs * 4 + target, 320), plus any obs-keyed U/V tables (80 keys). The generation loop
calls it once per generation with the 50 training episodes; the critic updates team by team,
in order, and scores each team right after that team's own update (method §3).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from bfc.common.parameters import DEFAULT_PARAMETERS, Parameters
from bfc.common.trajectories import Trajectories
from bfc.coordinator.science.pieces import Split


class FitnessCritic(ABC):
    """The 8 fitness critics of one run. Variants are listed in critics/registry.py."""

    #: CLI name, fixed (method §4.4).
    name: ClassVar[str]

    def __init__(self, parameters: Parameters = DEFAULT_PARAMETERS) -> None:
        #: the run's parameters: the domain's sizes and the critics' q, measurement variance
        #: and lambda constant (common/parameters.py)
        self.parameters = parameters.validate()

    def lambda_for(self, generation: int) -> float:
        """Trace factor used in ``generation``; NaN for variants without traces (method §4.6)."""
        return math.nan

    @abstractmethod
    def train_and_score(
        self, trajectories: Trajectories, generation: int, split: Split | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Train on the teams in episode order and score each right after its own update.

        Returns (move_fitness, target_fitness), each float64[E, 4]: the fitness of rover i's
        moving (targeting) policy in episode k is that critic's F of its (obs, move)
        ((obs, target)) trajectory, computed after teams 0..k have been trained on.
        """

    @abstractmethod
    def evaluate(self, trajectories: Trajectories) -> tuple[np.ndarray, np.ndarray]:
        """F of each rover's trajectories under the current tables, training nothing.

        Same shapes as :meth:`train_and_score`.
        """

    @abstractmethod
    def state(self) -> dict[str, np.ndarray]:
        """Every table as named arrays: enough to resume exactly (a checkpoint)."""

    @abstractmethod
    def load_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`state` returned."""
