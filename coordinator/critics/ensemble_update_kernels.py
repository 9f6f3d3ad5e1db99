"""EEFCLT ensemble updates with lazy decay, as numba kernels (method §4.3, eq. 11).

An ensemble of one critic holds, per key x, an aggregate (V, W, M, g_last) and, per step
j = 0..99, a sub-entry (v_j, w_j, mu_j); everything starts at 0 (storage: ensemble_tables).
Updating sub-critic j of x with target z and weight omega at generation g (method §4.3 steps 1-4):

1. decay:    if W > 0: W' = 1 / (1/W + q (g - g_last)); M <- M + ln(W'/W); W <- W'
2. catch up: w_j <- w_j exp(M - mu_j); mu_j <- M
3. plain:    v_j' = (w_j v_j + omega z) / (w_j + omega), w_j' = w_j + omega (omega = 1)
   replace:  v_j' = z, w_j' = omega
4. V <- (V W - v_j w_j + v_j' w_j') / (W - w_j + w_j');  W <- W - w_j + w_j';  g_last <- g

Step 1 decays every sub-weight of x by the same factor W'/W; M accumulates the log of those
factors so that a sub-entry is decayed only when it is next touched (step 2), or when its
weight is read (:func:`caught_up_weight`: a stored w_j means nothing without the M it was
caught up to). V = sum_j w_j v_j / sum_j w_j is unchanged by a common factor, so decay never
moves V or any v_j.

Numerical choices (all exact rewritings, or within an ulp):

- step 1 as W' = W / (1 + q dt W) and ln(W'/W) = -log1p(q dt W): with dt = 0 they give W' = W
  and ln 1 = 0 exactly, where the literal 1 / (1/W) can move an ulp;
- exp(M - mu_j) by common.portable_math.exp_nonpositive: within 1 ulp of the correctly
  rounded value and exactly 1 at 0; results below 2**-1022 are flushed to 0 (weights that
  small are 1e-308 of their key's total, and subnormal arithmetic is slow). It vectorises,
  which libm's exp does not here (numba has no SVML), and a catch-up is due at about 90 % of
  the updates.

The 0/0 of step 4: W - w_j + w_j' is 0 only in replacement mode with omega = 0 while no other
sub-entry of x has weight. No sub-critic then has weight, and V is defined as 0 (as for an
untouched key), W as 0. The variants never get there: a just-updated plain sub-weight is >= 1,
so the combined omega is >= 1/2.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from bfc.common.portable_math import exp_nonpositive, exp_nonpositive_into
from bfc.coordinator.critics.ensemble_storage import (
    LAST_GENERATION,
    LOG_DECAY,
    SUB_LOG_DECAY,
    SUB_VALUE,
    SUB_WEIGHT,
    VALUE,
    WEIGHT,
)


@numba.njit(cache=True, inline="always")
def caught_up_weight(sub_weight: float, sub_log_decay: float, log_decay: float) -> float:
    """Step 2 as a read: w_j exp(M - mu_j), the weight as of the key's last update."""
    behind = log_decay - sub_log_decay
    if behind != 0.0:
        return sub_weight * exp_nonpositive(behind)
    return sub_weight


#: Rows of the float64[SCRATCH_ROWS, T] scratch that :func:`update_trajectory` takes.
SCRATCH_ROWS = 2


@numba.njit(cache=True, nogil=True)
def update_trajectory(
    aggregate: np.ndarray,
    subs: np.ndarray,
    critic: int,
    keys: np.ndarray,
    targets: np.ndarray,
    omegas: np.ndarray,
    replace: bool,
    generation: int,
    noise: float,
    scratch: np.ndarray,
) -> None:
    """Step t updates sub-critic t of key keys[t] with targets[t], omegas[t], for t in order.

    aggregate float64[C, K, 4], subs float64[C, K, T, 3]: one EnsembleTables' arrays;
    keys int64[n]; targets, omegas float64[>= n] (n <= T); scratch float64[SCRATCH_ROWS, >= n];
    ``replace``: replacement mode (the combined ensemble), else plain mode.

    Two passes give exactly the sequential steps 1-4 of every step. Step 1 acts only at a
    key's first occurrence (later ones have dt = 0 and change nothing), and each (key, j = t)
    is touched once, so the catch-up exponent M - mu_j of step t is final as soon as the
    first pass has decayed keys[t]; their exps then vectorise.
    """
    steps = keys.shape[0]
    g = float(generation)
    factors = scratch[0, :steps]
    # This critic's tables, and unsigned keys: an unsigned index skips numba's negative-index
    # wraparound code (keys are obs * n_actions + action, never negative).
    table = aggregate[critic]
    entries = subs[critic]
    for t in range(steps):
        key = np.uint64(keys[t])
        elapsed = g - table[key, LAST_GENERATION]
        if elapsed != 0.0:
            weight = table[key, WEIGHT]
            if weight > 0.0:
                growth = noise * elapsed * weight
                table[key, WEIGHT] = weight / (1.0 + growth)
                table[key, LOG_DECAY] -= math.log1p(growth)
            table[key, LAST_GENERATION] = g
        factors[t] = table[key, LOG_DECAY] - entries[key, t, SUB_LOG_DECAY]
    exp_nonpositive_into(factors, scratch[1, :steps].view(np.int64))
    for t in range(steps):
        key = np.uint64(keys[t])
        old_value = entries[key, t, SUB_VALUE]
        old_weight = entries[key, t, SUB_WEIGHT] * factors[t]
        if replace:
            new_value = targets[t]
            new_weight = omegas[t]
        else:
            new_weight = old_weight + omegas[t]
            new_value = (old_weight * old_value + omegas[t] * targets[t]) / new_weight
        total = table[key, WEIGHT]
        new_total = total - old_weight + new_weight
        if new_total > 0.0:
            table[key, VALUE] = (
                table[key, VALUE] * total
                - old_value * old_weight
                + new_value * new_weight
            ) / new_total
        else:
            # No sub-critic keeps any weight (module docstring): an empty ensemble's V is 0.
            table[key, VALUE] = 0.0
            new_total = 0.0
        table[key, WEIGHT] = new_total
        entries[key, t, SUB_VALUE] = new_value
        entries[key, t, SUB_WEIGHT] = new_weight
        entries[key, t, SUB_LOG_DECAY] = table[key, LOG_DECAY]


@numba.njit(cache=True, nogil=True)
def mean_value(aggregate: np.ndarray, critic: int, keys: np.ndarray) -> float:
    """F = (1/n) sum_t V(keys[t]) of one trajectory (eq. 2); keys: int64[n]."""
    total = 0.0
    table = aggregate[critic]
    for t in range(keys.shape[0]):
        total += table[np.uint64(keys[t]), VALUE]
    return total / keys.shape[0]


@numba.njit(cache=True, nogil=True)
def evaluate_kernel(
    observations: np.ndarray,
    actions: np.ndarray,
    n_actions: int,
    aggregate: np.ndarray,
    out: np.ndarray,
) -> None:
    """F of every rover's trajectory under one EnsembleTables' aggregate, training nothing.

    observations, actions: uint8[E, R, T]; out: float64[E, R] (rover i is scored by critic i).
    """
    episodes, rovers, steps = observations.shape
    for episode in range(episodes):
        for rover in range(rovers):
            total = 0.0
            for t in range(steps):
                key = np.int64(observations[episode, rover, t]) * n_actions + np.int64(
                    actions[episode, rover, t]
                )
                total += aggregate[rover, key, VALUE]
            out[episode, rover] = total / steps
