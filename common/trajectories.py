"""The trajectories of a batch of episodes: what a worker returns and what critics consume.

Shapes use E = episodes, R = 4 rovers, T = 100 steps (method §1.4: a rover's trajectory is
(obs_t, move_t, target_t) for t = 0..99 with the shared rewards r_t).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bfc.common.constants import N_MOVES, N_OBS, N_ROVERS, N_TARGET_TYPES
from bfc.common.parameters import DomainParameters

#: the exclusive upper bound of each array's values (rewards: captures per step, at most 4)
LIMITS = {"obs": N_OBS, "moves": N_MOVES, "targets": N_TARGET_TYPES, "rewards": N_ROVERS + 1}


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

    def validate(
        self, steps: int | None = None, domain: DomainParameters | None = None
    ) -> Trajectories:
        """These trajectories as C-contiguous uint8 arrays, checked: the one validation of
        what a worker returns (protocol) and of what the critics' kernels index unchecked.

        Shapes uint8[E, 4, T] (rewards uint8[E, T]) with T == ``steps`` if given, else any
        T >= 1, and every value below :data:`LIMITS`. Raises ValueError naming the array.
        A dtype is never cast: a cast could wrap out-of-range values into range.
        With ``domain``, R = domain.rovers and the limits are its observations, target types
        and POIs + 1 (common/parameters.py).
        """
        rovers, limits = N_ROVERS, LIMITS
        if domain is not None:
            rovers = domain.rovers
            limits = {"obs": domain.observations, "moves": N_MOVES,
                      "targets": domain.target_types, "rewards": domain.pois + 1}
        arrays = {name: np.asarray(getattr(self, name)) for name in LIMITS}
        for name, array in arrays.items():
            if array.dtype != np.uint8:
                raise ValueError(f"{name} must be uint8, got {array.dtype}")
        obs = arrays["obs"]
        if obs.ndim != 3 or obs.shape[1] != rovers or obs.shape[2] < 1 or (
                steps is not None and obs.shape[2] != steps):
            length = "T >= 1" if steps is None else str(steps)
            raise ValueError(f"obs must be uint8[E, {rovers}, {length}], got {list(obs.shape)}")
        for name in ("moves", "targets"):
            if arrays[name].shape != obs.shape:
                raise ValueError(f"{name} {list(arrays[name].shape)} must match obs")
        if arrays["rewards"].shape != (obs.shape[0], obs.shape[2]):
            raise ValueError(f"rewards must be uint8{[obs.shape[0], obs.shape[2]]}, "
                             f"got {list(arrays['rewards'].shape)}")
        for name, limit in limits.items():
            array = arrays[name]
            if array.size and int(array.max()) >= limit:
                raise ValueError(f"{name} out of range (must be < {limit})")
        return Trajectories(**{name: np.ascontiguousarray(array)
                               for name, array in arrays.items()})

