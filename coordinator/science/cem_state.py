"""A run's CEM state as data: :class:`CemState`, its shapes and the bound on its alphas (method §2).

A run has 8 populations (4 rovers x {moving, targeting}) of 50 policies, each population
sampling its policies from an independent Dirichlet per observation. The state of all 8 is
their Dirichlet parameters and their members; how a generation updates them is
science/cem.py's, how the Dirichlets are fitted science/dirichlet_fit.py's. This module holds
only the data and the rules of its shapes, so that what stores and checks a state
(store/checkpoint_checks.py, store/final_state.py) loads no numba code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bfc.common.constants import N_MOVES
from bfc.common.parameters import (
    DEFAULT_CEM,
    DEFAULT_DOMAIN,
    CemParameters,
    DomainParameters,
)

#: Lower bound kept on every alpha (science/dirichlet_fit.py). In the CEM, t_k >= ln(tiny) ~
#: -744.4 keeps every alpha above about 1e-3, so this never binds there; it keeps arbitrary inputs
#: finite: 1/alpha and digamma(alpha) ~ -1/alpha below 1e300, ln(w) / alpha (|ln w| <= 36.8) in
#: the sampler.
ALPHA_FLOOR = 1e-300


def state_shapes(
    domain: DomainParameters = DEFAULT_DOMAIN, cem: CemParameters = DEFAULT_CEM
) -> dict[str, tuple[int, ...]]:
    """The CemState array shapes of a configuration (method §2's: [4, 80, 5], [4, 80, 4],
    [4, 50, 80, 5], [4, 50, 80, 4])."""
    rovers, obs, population = domain.rovers, domain.observations, cem.population
    return {
        "move_alpha": (rovers, obs, N_MOVES),
        "target_alpha": (rovers, obs, domain.target_types),
        "move_policies": (rovers, population, obs, N_MOVES),
        "target_policies": (rovers, population, obs, domain.target_types),
    }


@dataclass(frozen=True)
class CemState:
    """One run's 8 populations (all float64, read-only).

    move_alpha:      float64[4, 80, 5]      Dirichlet parameters of rover i's moving population
    target_alpha:    float64[4, 80, 4]      same for its targeting population
    move_policies:   float64[4, 50, 80, 5]  the 50 members of each moving population
    target_policies: float64[4, 50, 80, 4]  the 50 members of each targeting population
    """

    move_alpha: np.ndarray
    target_alpha: np.ndarray
    move_policies: np.ndarray
    target_policies: np.ndarray

    def __post_init__(self) -> None:
        # Read-only and C-contiguous, so that no caller can change a state in place and every
        # kernel sees one memory layout. Arrays that already qualify are kept, not copied.
        # The sizes (rovers, observations, target types, population) follow the arrays; they
        # must agree with one another.
        move = np.asarray(self.move_policies)
        target = np.asarray(self.target_alpha)
        rovers, population, obs = move.shape[:3] if move.ndim == 4 else (-1, -1, -1)
        kinds = target.shape[2] if target.ndim == 3 else -1
        shapes = {
            "move_alpha": (rovers, obs, N_MOVES),
            "target_alpha": (rovers, obs, kinds),
            "move_policies": (rovers, population, obs, N_MOVES),
            "target_policies": (rovers, population, obs, kinds),
        }
        for name, shape in shapes.items():
            array = np.asarray(getattr(self, name))
            if array.shape != shape or array.dtype != np.float64:
                raise ValueError(
                    f"CemState.{name} must be float64{list(shape)}, "
                    f"got {array.dtype}{list(array.shape)}"
                )
            if array.flags.writeable or not array.flags.c_contiguous:
                array = np.array(array, order="C")
                array.flags.writeable = False
            object.__setattr__(self, name, array)
