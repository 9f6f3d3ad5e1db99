"""The trajectories of a batch of episodes: what a worker returns and what critics consume.

Shapes use E = episodes, R = 4 rovers, T = 100 steps (SPEC 1.4: a rover's trajectory is
(obs_t, move_t, target_t) for t = 0..99 with the shared rewards r_t).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Trajectories:
    """Rollout output of E episodes.

    obs:     uint8[E, R, T], observation index 0..79 of each rover at each step
    moves:   uint8[E, R, T], move taken 0..4
    targets: uint8[E, R, T], target type chosen 0..3 (the type used at step t + 1)
    rewards: uint8[E, T], captures at each step (shared by all rovers)
    """

    obs: np.ndarray
    moves: np.ndarray
    targets: np.ndarray
    rewards: np.ndarray

    @property
    def episodes(self) -> int:
        return int(self.rewards.shape[0])

    def returns(self) -> np.ndarray:
        """Team score G of each episode: float64[E]."""
        return self.rewards.sum(axis=1, dtype=np.float64)

    def select(self, episodes: slice | np.ndarray) -> Trajectories:
        """The sub-batch of the given episodes."""
        return Trajectories(
            obs=self.obs[episodes],
            moves=self.moves[episodes],
            targets=self.targets[episodes],
            rewards=self.rewards[episodes],
        )
