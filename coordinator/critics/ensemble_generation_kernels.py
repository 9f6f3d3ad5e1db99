"""One generation of training and scoring of the ensemble critics, as numba kernels
(method §3, §4.3).

Each kernel runs the whole generation in one call: for team k = 0..E-1 in order, every rover's
critics are updated with that team's trajectories, and the rover's moving and targeting
fitness F = (1/T) sum_t C(o_t, a_t) are read from the just-updated tables (method §3).

Inputs shared by both kernels:

- observations, moves, target_types: uint8[E, R, T]; rewards: uint8[E, T] (Trajectories)
- lam: the trace factor of this generation; generation: g, the clock of every decay
- move_fitness, target_fitness: float64[E, R], written (the columns of rovers
  first_rover..stop_rover-1 only)
- first_rover, stop_rover: the critics (rovers) to train. Rovers' critics never read each
  other's tables, so disjoint rover ranges may run on different threads at once and give the
  same numbers as one call over all rovers (coordinator/science/pieces.py).
- tables: the (aggregate, subs) arrays of an EnsembleTables; moving tables have K = 400 keys
  (obs * 5 + move), targeting tables K = 320 (obs * 4 + target), obs-keyed tables K = 80.
  Critic index = rover.

Targets are computed from the tables as they were before the trajectory's updates (method §4.1):
all of a trajectory's targets for a table are formed before that table is touched. Bootstraps
use the time-specific sub-values v_{t+1} = v_{t+1}(x_{t+1}) and u_{t-1} = u_{t-1}(o_{t-1}).

The obs-keyed U (or V) ensemble of rover i is stored once, not once per policy: the moving and
the targeting critic of a rover see the same observations and rewards, so their U ensembles
would receive identical updates and stay bit-for-bit equal (the slow reference keeps 8 separate
ones and checks this).
"""

from __future__ import annotations

import numba
import numpy as np

from bfc.common.constants import N_MOVES
from bfc.coordinator.critics.ensemble_storage import LOG_DECAY, SUB_LOG_DECAY, SUB_VALUE, SUB_WEIGHT
from bfc.coordinator.critics.ensemble_update_kernels import (
    SCRATCH_ROWS,
    caught_up_weight,
    mean_value,
    update_trajectory,
)
from bfc.coordinator.critics.returns import forward_lambda_returns_into, reverse_lambda_returns_into


@numba.njit(cache=True, nogil=True)
def _fill_keys(
    observations: np.ndarray,
    actions: np.ndarray,
    episode: int,
    rover: int,
    n_actions: int,
    out: np.ndarray,
) -> None:
    """out[t] = obs_t * n_actions + a_t, the (obs, action) key of step t; int64[T]."""
    for t in range(out.shape[0]):
        out[t] = np.int64(observations[episode, rover, t]) * n_actions + np.int64(
            actions[episode, rover, t]
        )


@numba.njit(cache=True, nogil=True)
def _lambda_targets(
    subs: np.ndarray,
    critic: int,
    keys: np.ndarray,
    rewards: np.ndarray,
    lam: float,
    reverse: bool,
    scratch: np.ndarray,
    out: np.ndarray,
) -> None:
    """Forward (or reverse) lambda-returns into ``out``, float64[T], from the current tables.

    Forward bootstraps on sub-critic t+1 of key x_{t+1}, reverse on sub-critic t-1 of x_{t-1}.
    """
    steps = keys.shape[0]
    entries = subs[critic]  # unsigned keys index without wraparound code (ensemble.py)
    if reverse:
        for t in range(1, steps):
            scratch[t] = entries[np.uint64(keys[t - 1]), t - 1, SUB_VALUE]
        reverse_lambda_returns_into(rewards, scratch, lam, out)
    else:
        for t in range(steps - 1):
            scratch[t] = entries[np.uint64(keys[t + 1]), t + 1, SUB_VALUE]
        forward_lambda_returns_into(rewards, scratch, lam, out)


@numba.njit(cache=True, nogil=True)
def _combined_targets(
    q_aggregate: np.ndarray,
    q_subs: np.ndarray,
    obs_aggregate: np.ndarray,
    obs_subs: np.ndarray,
    critic: int,
    keys: np.ndarray,
    obs_keys: np.ndarray,
    advantage: bool,
    targets: np.ndarray,
    omegas: np.ndarray,
) -> None:
    """The combined ensemble's z_t and omega_t from the just-updated sub-entries t (method §4.3).

    z = q_t(x_t) + u_t(o_t) (advantage: q_t - v_t); omega = 1 / (1/w_q + 1/w_u), 0 if either
    weight is 0, with both weights caught up to their key's M.
    """
    # This critic's tables, indexed by unsigned keys (no wraparound code; ensemble.py).
    q_table, q_entries = q_aggregate[critic], q_subs[critic]
    obs_table, obs_entries = obs_aggregate[critic], obs_subs[critic]
    for t in range(keys.shape[0]):
        key = np.uint64(keys[t])
        obs = np.uint64(obs_keys[t])
        q_weight = caught_up_weight(
            q_entries[key, t, SUB_WEIGHT],
            q_entries[key, t, SUB_LOG_DECAY],
            q_table[key, LOG_DECAY],
        )
        obs_weight = caught_up_weight(
            obs_entries[obs, t, SUB_WEIGHT],
            obs_entries[obs, t, SUB_LOG_DECAY],
            obs_table[obs, LOG_DECAY],
        )
        if advantage:
            targets[t] = q_entries[key, t, SUB_VALUE] - obs_entries[obs, t, SUB_VALUE]
        else:
            targets[t] = q_entries[key, t, SUB_VALUE] + obs_entries[obs, t, SUB_VALUE]
        if q_weight == 0.0 or obs_weight == 0.0:
            omegas[t] = 0.0
        else:
            omegas[t] = 1.0 / (1.0 / q_weight + 1.0 / obs_weight)


@numba.njit(cache=True, nogil=True)
def train_single_generation(
    observations: np.ndarray,
    moves: np.ndarray,
    target_types: np.ndarray,
    rewards: np.ndarray,
    lam: float,
    generation: int,
    stepwise: bool,
    move_aggregate: np.ndarray,
    move_subs: np.ndarray,
    target_aggregate: np.ndarray,
    target_subs: np.ndarray,
    noise: float,
    omega: float,
    n_target_types: int,
    move_fitness: np.ndarray,
    target_fitness: np.ndarray,
    first_rover: int,
    stop_rover: int,
) -> None:
    """One generation of one plain ensemble per critic, C = V.

    ``stepwise`` False: SARSA (forward lambda-returns on the ensemble's own sub-values);
    True: Step-Wise, z_t = G at every step (lam unused). noise: q; omega: every update's
    weight, 1 / measurement variance (1 in method §4.3); n_target_types: 4 in docs/method.md.
    """
    # A runtime flag and size, not literals: numba compiles a callee once per argument
    # types, and a literal False or 5 is a type of its own (train_combined_generation).
    no, n_moves = bool(False), int(N_MOVES)  # noqa: UP018 (runtime values)
    episodes, _, steps = observations.shape
    keys = np.empty(steps, dtype=np.int64)
    step_rewards = np.empty(steps)
    scratch = np.empty((SCRATCH_ROWS, steps))
    bootstrap = scratch[0]  # free again once the targets are formed
    targets = np.empty(steps)
    weights = np.full(steps, omega)
    for episode in range(episodes):
        score = 0.0
        for t in range(steps):
            step_rewards[t] = rewards[episode, t]
            score += step_rewards[t]
        for rover in range(first_rover, stop_rover):
            for policy in range(2):
                if policy == 0:
                    aggregate, subs = move_aggregate, move_subs
                    _fill_keys(observations, moves, episode, rover, n_moves, keys)
                else:
                    aggregate, subs = target_aggregate, target_subs
                    _fill_keys(observations, target_types, episode, rover, n_target_types, keys)
                if stepwise:
                    targets[:] = score
                else:
                    _lambda_targets(subs, rover, keys, step_rewards, lam, no, bootstrap, targets)
                update_trajectory(
                    aggregate, subs, rover, keys, targets, weights, no, generation, noise,
                    scratch,
                )
                fitness = mean_value(aggregate, rover, keys)
                if policy == 0:
                    move_fitness[episode, rover] = fitness
                else:
                    target_fitness[episode, rover] = fitness


@numba.njit(cache=True, nogil=True)
def train_combined_generation(
    observations: np.ndarray,
    moves: np.ndarray,
    target_types: np.ndarray,
    rewards: np.ndarray,
    lam: float,
    generation: int,
    advantage: bool,
    move_q_aggregate: np.ndarray,
    move_q_subs: np.ndarray,
    target_q_aggregate: np.ndarray,
    target_q_subs: np.ndarray,
    obs_aggregate: np.ndarray,
    obs_subs: np.ndarray,
    move_combined_aggregate: np.ndarray,
    move_combined_subs: np.ndarray,
    target_combined_aggregate: np.ndarray,
    target_combined_subs: np.ndarray,
    noise: float,
    combined_noise: float,
    omega: float,
    n_target_types: int,
    move_fitness: np.ndarray,
    target_fitness: np.ndarray,
    first_rover: int,
    stop_rover: int,
) -> None:
    """One generation of Q ensemble + obs ensemble + combined ensemble per critic, C = combined V.

    ``advantage`` False: Bidirectional (Q forward, U reverse, z = q + u);
    True: Advantage (Q and V forward, z = q - v). noise: q of the Q and U (V) ensembles,
    combined_noise: the combined ensemble's own q; omega: the weight of a Q or U (V) update,
    1 / measurement variance (1 in method §4.3); n_target_types: 4 in docs/method.md.
    """
    # Runtime flags and sizes, not literals: numba compiles a callee once per argument types,
    # and a literal False, True or 5 is a type of its own (bench/README.md, "Compile times").
    # Same operations. (The obs tables stay C-contiguous, the Q tables are strided: viewing
    # the obs tables as strided too would save one more compile of update_trajectory, but
    # its strided indexing may cost run time.)
    no, yes, n_moves = bool(False), bool(True), int(N_MOVES)  # noqa: UP018 (runtime values)
    episodes, _, steps = observations.shape
    keys = np.empty(steps, dtype=np.int64)
    obs_keys = np.empty(steps, dtype=np.int64)
    step_rewards = np.empty(steps)
    scratch = np.empty((SCRATCH_ROWS, steps))
    bootstrap = scratch[0]  # free again once the targets are formed
    targets = np.empty(steps)
    omegas = np.empty(steps)
    weights = np.full(steps, omega)
    for episode in range(episodes):
        for t in range(steps):
            step_rewards[t] = rewards[episode, t]
        for rover in range(first_rover, stop_rover):
            # U (or V), shared by the rover's two critics (module docstring).
            for t in range(steps):
                obs_keys[t] = observations[episode, rover, t]
            _lambda_targets(
                obs_subs, rover, obs_keys, step_rewards, lam, not advantage, bootstrap, targets
            )
            update_trajectory(
                obs_aggregate,
                obs_subs,
                rover,
                obs_keys,
                targets,
                weights,
                no,
                generation,
                noise,
                scratch,
            )
            for policy in range(2):
                if policy == 0:
                    q_aggregate, q_subs = move_q_aggregate, move_q_subs
                    combined_aggregate = move_combined_aggregate
                    combined_subs = move_combined_subs
                    _fill_keys(observations, moves, episode, rover, n_moves, keys)
                else:
                    q_aggregate, q_subs = target_q_aggregate, target_q_subs
                    combined_aggregate = target_combined_aggregate
                    combined_subs = target_combined_subs
                    _fill_keys(observations, target_types, episode, rover, n_target_types, keys)
                _lambda_targets(q_subs, rover, keys, step_rewards, lam, no, bootstrap, targets)
                update_trajectory(
                    q_aggregate,
                    q_subs,
                    rover,
                    keys,
                    targets,
                    weights,
                    no,
                    generation,
                    noise,
                    scratch,
                )
                # The combined ensemble reads only Q and U, so all its (z, omega) can be formed
                # before its own updates without changing anything.
                _combined_targets(
                    q_aggregate,
                    q_subs,
                    obs_aggregate,
                    obs_subs,
                    rover,
                    keys,
                    obs_keys,
                    advantage,
                    targets,
                    omegas,
                )
                update_trajectory(
                    combined_aggregate,
                    combined_subs,
                    rover,
                    keys,
                    targets,
                    omegas,
                    yes,
                    generation,
                    combined_noise,
                    scratch,
                )
                fitness = mean_value(combined_aggregate, rover, keys)
                if policy == 0:
                    move_fitness[episode, rover] = fitness
                else:
                    target_fitness[episode, rover] = fitness
