"""The fitness-critic interface every variant implements (SPEC 3 and 4).

A ``FitnessCritic`` holds the 8 critics of one run: for each of the 4 rovers, one critic of its
moving policy (Q-type keys obs * 5 + move, 400 of them) and one of its targeting policy
(keys obs * 4 + target, 320), plus any obs-keyed U/V tables (80 keys). The generation loop
calls it once per generation with the 50 training episodes; the critic updates team by team,
in order, and scores each team right after that team's own update (SPEC 3).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from common.trajectories import Trajectories
from coordinator.parallel import Split


class FitnessCritic(ABC):
    """The 8 fitness critics of one run. Subclasses register with :func:`register`."""

    #: CLI name, fixed (SPEC 4.4).
    name: ClassVar[str]
    #: Row name in the paper's Table 1.
    paper_row: ClassVar[str]
    #: The paper's converged score and its +- half-width, for `bfc-results table`.
    paper_score: ClassVar[tuple[float, float]]

    def lambda_for(self, generation: int) -> float:
        """Trace factor used in ``generation``; NaN for variants without traces (SPEC 4.6)."""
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


_REGISTRY: dict[str, type[FitnessCritic]] = {}


def register(cls: type[FitnessCritic]) -> type[FitnessCritic]:
    """Class decorator: make a variant available under its CLI name."""
    if cls.name in _REGISTRY:
        raise ValueError(f"critic variant {cls.name!r} registered twice")
    _REGISTRY[cls.name] = cls
    return cls


#: The row order of the paper's Table 1 (SPEC 4.4); variants not in it follow, by name.
TABLE_ORDER = (
    "bidi_ens_td_lambda",
    "bidi_ens_td0",
    "bidi_ens_td1",
    "bidi_td_lambda",
    "sarsa_ens_td_lambda",
    "sarsa_td_lambda",
    "adv_ens_td_lambda",
    "stepwise_ens",
    "stepwise",
    "trajwise",
    "no_critic",
)


def variant_names() -> list[str]:
    """Every registered CLI name, in Table 1 order (others after, by name)."""
    rank = {name: index for index, name in enumerate(TABLE_ORDER)}
    return sorted(_REGISTRY, key=lambda name: (rank.get(name, len(rank)), name))


def create_critic(name: str) -> FitnessCritic:
    """A fresh critic set (all tables at 0) for variant ``name``.

    Raises UnknownVariantError naming the valid variants.
    """
    from common.errors import UnknownVariantError

    try:
        cls = _REGISTRY[name]
    except KeyError:
        valid = ", ".join(variant_names())
        raise UnknownVariantError(f"unknown variant {name!r}; valid variants: {valid}") from None
    return cls()


def critic_class(name: str) -> type[FitnessCritic]:
    """The registered class of ``name`` (raises UnknownVariantError like create_critic)."""
    create_critic(name)  # validates the name with the shared message
    return _REGISTRY[name]
