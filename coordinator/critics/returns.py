"""Forward and reverse lambda-returns of one trajectory (method §4.1), gamma = 1.

Both are numba kernels on float64 arrays of one trajectory of T steps (T = 100 in a run, any
T >= 1 here). The caller gathers the bootstrap values from its tables *before* the trajectory's
updates (method §4.1) and passes them aligned with the step they are used at:

- forward:  z_{T-1} = r_{T-1};  z_t = r_t + (1 - lam) v_{t+1} + lam z_{t+1}
  with ``next_values[t] = v_{t+1}`` (``next_values[T-1]`` is not read);
- reverse:  z_0 = 0;            z_t = r_{t-1} + (1 - lam) u_{t-1} + lam z_{t-1}
  with ``previous_values[t] = u_{t-1}`` (``previous_values[0]`` is not read).

With lam = 1 the forward return is the return-to-go sum_{s >= t} r_s, the reverse return is the
sum of past rewards sum_{s < t} r_s, and the two add up to G at every step.

The ``*_into`` forms write into a caller's buffer so that kernels looping over many
trajectories allocate nothing per trajectory. The ``*_columns`` forms step C trajectories that
share their rewards (the critics of one team) through the recursion together.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def forward_lambda_returns_into(
    rewards: np.ndarray, next_values: np.ndarray, lam: float, out: np.ndarray
) -> None:
    """Forward lambda-returns into ``out``.

    rewards, next_values, out: float64[T]; next_values[t] = v_{t+1}. ``out`` may not alias the
    inputs.
    """
    steps = rewards.shape[0]
    out[steps - 1] = rewards[steps - 1]
    for t in range(steps - 2, -1, -1):
        out[t] = rewards[t] + (1.0 - lam) * next_values[t] + lam * out[t + 1]


@numba.njit(cache=True, nogil=True)
def reverse_lambda_returns_into(
    rewards: np.ndarray, previous_values: np.ndarray, lam: float, out: np.ndarray
) -> None:
    """Reverse lambda-returns into ``out``.

    rewards, previous_values, out: float64[T]; previous_values[t] = u_{t-1}. ``out`` may not
    alias the inputs.
    """
    steps = rewards.shape[0]
    out[0] = 0.0
    for t in range(1, steps):
        out[t] = rewards[t - 1] + (1.0 - lam) * previous_values[t] + lam * out[t - 1]


@numba.njit(cache=True, nogil=True)
def forward_lambda_returns(rewards: np.ndarray, next_values: np.ndarray, lam: float) -> np.ndarray:
    """Forward lambda-returns: float64[T] from rewards, next_values float64[T] (see module)."""
    out = np.empty(rewards.shape[0], dtype=np.float64)
    forward_lambda_returns_into(rewards, next_values, lam, out)
    return out


@numba.njit(cache=True, nogil=True)
def reverse_lambda_returns(
    rewards: np.ndarray, previous_values: np.ndarray, lam: float
) -> np.ndarray:
    """Reverse lambda-returns: float64[T] from rewards, previous_values float64[T] (see module)."""
    out = np.empty(rewards.shape[0], dtype=np.float64)
    reverse_lambda_returns_into(rewards, previous_values, lam, out)
    return out


@numba.njit(cache=True, nogil=True)
def forward_lambda_returns_columns(
    rewards: np.ndarray, next_values: np.ndarray, lam: float, out: np.ndarray
) -> None:
    """Forward lambda-returns of C trajectories sharing their rewards, in lockstep.

    rewards float64[T]; next_values, out float64[T, C], column c being one trajectory
    (next_values[t, c] = v_{t+1} of trajectory c). Each column equals
    :func:`forward_lambda_returns` of it, bit for bit; stepping the C independent recursions
    together lets the CPU overlap their latency.
    """
    steps, columns = out.shape
    for c in range(columns):
        out[steps - 1, c] = rewards[steps - 1]
    for t in range(steps - 2, -1, -1):
        for c in range(columns):
            out[t, c] = rewards[t] + (1.0 - lam) * next_values[t, c] + lam * out[t + 1, c]


@numba.njit(cache=True, nogil=True)
def reverse_lambda_returns_columns(
    rewards: np.ndarray, previous_values: np.ndarray, lam: float, out: np.ndarray
) -> None:
    """Reverse lambda-returns of C trajectories sharing their rewards, in lockstep.

    rewards float64[T]; previous_values, out float64[T, C] (previous_values[t, c] = u_{t-1} of
    trajectory c). Each column equals :func:`reverse_lambda_returns` of it, bit for bit.
    """
    steps, columns = out.shape
    for c in range(columns):
        out[0, c] = 0.0
    for t in range(1, steps):
        for c in range(columns):
            out[t, c] = rewards[t - 1] + (1.0 - lam) * previous_values[t, c] + lam * out[t - 1, c]
