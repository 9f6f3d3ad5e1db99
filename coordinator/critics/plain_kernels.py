"""Numba kernels of the plain (non-ensemble) critic tables (method §4.2, 4.5; order of method §3).

Layout. Every key of a table is one record of 4 float64: (value, variance, last generation,
scratch count), fields VALUE, VARIANCE, LAST, COUNT. Value starts at 0, variance at +inf (method
§4.2 tables and Trajectory-Wise) or 1 (Trajectory-Wise Kalman), last at 0; COUNT holds a key's
occurrences in the trajectory being processed, is zero between teams and is not state. A key's
fields share one cache line: updates touch random keys, and separate arrays would cost a line per
field. (The last generation is an integer below 2**53, so a float64 holds it exactly.)

All the tables of a run are one array ``records`` float64[N, 4], N = 8 * 400 (+ 4 * 80):

- records[c * 400 + key] for c < 4: the moving critic of rover c, key obs * 5 + move;
- records[(4 + i) * 400 + key]: the targeting critic of rover i, key obs * 4 + target (keys
  320..399 unused);
- Bidirectional only, records[U_OFFSET + i * 80 + obs] (U_OFFSET = 3200): the U table of rover
  i, serving both critics of rover i: they train their U on the same obs, rewards, lambda and
  generation, so they would hold identical copies.

The last generation makes the per-generation process noise lazy: a key's variance grows by
q (g - g_last) only when the key is next visited, which is the same as growing every finite
variance by q every generation (tests/references/plain_critics.py does it eagerly).

The method §4.2 gain rule in closed form: for a key with m occurrences in a trajectory and decayed
prior variance p0, the m measurements of variance 1 leave p = p0 / (1 + m p0), which is also the
gain k* of the key's last occurrence; with p0 = inf both are 1/m. Every step computes its key's
k* from the untouched table, and the update pass writes variance = k* and last = g at every
occurrence (the same values each time). So no data-dependent "first occurrence" branch is
needed, which random keys mispredict (the per-occurrence transcription is in the reference).

Speed: the tables of a team's critics are independent, so every pass steps all of the team's
trajectories together, as the columns of [T, C] arrays of flat keys into ``records``: the 8 Q
trajectories, then (Bidirectional) the 4 U trajectories. Their recursions (lambda returns,
sequential TD updates, sums) then overlap in the CPU instead of waiting on each other.
``train_generation`` takes a generation's E episodes in one call and walks method §3 literally:
for team k in order, train every critic on team k, then score team k.

Shapes: obs, moves, targets uint8[E, 4, T]; rewards uint8[E, T]; fitness outputs float64[E, 4].
Kernels accept any T >= 1 (T = 100 in a run) and compute F = (1/T) sum_t C (eq. 2).

Sizes. The figures above are docs/method.md's domain; in general R rovers (the trajectories' second
axis), O observations and K target types (arguments), so 2R critics with rows of O * 5 keys,
U_OFFSET = 2R * O * 5 and U rows of O keys (common/parameters.py). The measurement variance
(1 in docs/method.md) and q are arguments too.
"""

from __future__ import annotations

import numba
import numpy as np

from bfc.common.constants import N_MOVES, N_OBS, N_ROVERS, N_TARGET_TYPES
from bfc.coordinator.critics.registry import (  # noqa: F401  (every code, as train_generation takes it)
    BIDIRECTIONAL,
    SARSA,
    STEPWISE,
    TRAJWISE,
    TRAJWISE_KALMAN,
)
from bfc.coordinator.critics.returns import (
    forward_lambda_returns_columns,
    reverse_lambda_returns_columns,
)
from bfc.coordinator.critics.table_layouts import COUNT, LAST, VALUE, VARIANCE

#: Critics per run and the row width of the Q-type tables, of the default domain.
N_CRITICS = 2 * N_ROVERS
Q_KEYS = N_OBS * N_MOVES
#: Where the U tables start in ``records``.
U_OFFSET = N_CRITICS * Q_KEYS
#: Fields of a key's record: the layout's (critics/table_layouts.py, kept there without these
#: kernels): VALUE, VARIANCE, LAST, COUNT; N_FIELDS of them.

# Variant codes of train_generation: the registry's (kept there, without these kernels).


# --- passes over the C trajectories of one team ----------------------------------------------
# keys uint64[T, C] index records float64[N, 4]; "counted" means team_keys set their COUNT.


@numba.njit(cache=True, inline="always")
def _fill_team_keys(
    obs: np.ndarray,
    moves: np.ndarray,
    targets: np.ndarray,
    keys: np.ndarray,
    records: np.ndarray,
    count: bool,
    rovers: int,
    n_obs: int,
    n_target_types: int,
) -> None:
    """:func:`team_keys` with the sizes as arguments (constants at its first call site)."""
    steps = obs.shape[1]
    critics = 2 * rovers
    q_keys = n_obs * N_MOVES
    u_offset = critics * q_keys
    with_u = keys.shape[1] > critics
    for t in range(steps):
        for i in range(rovers):
            o = np.uint64(obs[i, t])
            move_row = np.uint64(i * q_keys)
            target_row = np.uint64((rovers + i) * q_keys)
            move_key = move_row + o * np.uint64(N_MOVES) + np.uint64(moves[i, t])
            target_key = target_row + o * np.uint64(n_target_types) + np.uint64(targets[i, t])
            keys[t, i] = move_key
            keys[t, rovers + i] = target_key
            if count:
                records[move_key, COUNT] += 1.0
                records[target_key, COUNT] += 1.0
            if with_u:
                u_key = np.uint64(u_offset + i * n_obs) + o
                keys[t, critics + i] = u_key
                if count:
                    records[u_key, COUNT] += 1.0


@numba.njit(cache=True, nogil=True)
def team_keys(
    obs: np.ndarray,
    moves: np.ndarray,
    targets: np.ndarray,
    keys: np.ndarray,
    records: np.ndarray,
    count: bool,
    n_obs: int,
    n_target_types: int,
) -> None:
    """Flat keys of one team's trajectories into ``records``; with ``count``, their counts.

    obs, moves, targets uint8[4, T] (one episode). keys uint64[T, 8] or [T, 12]: column i < 4 is
    i * 400 + obs * 5 + move, column 4 + i is (4 + i) * 400 + obs * 4 + target, and if present
    column 8 + i is U_OFFSET + i * 80 + obs. Keys are unsigned because numba then skips the
    negative-index wraparound on every table access (measured: about 20 % of the run time).
    With ``count``, records[x, COUNT] += 1 per occurrence of x: COUNT is zero between teams
    (:func:`team_fitness` clears it), so it ends as the key's occurrences in its trajectory.
    """
    rovers = obs.shape[0]
    # the method's sizes (docs/method.md) as constants, so that the rover loop unrolls as it did
    # before sizes were parameters; any other sizes take the same code with variable bounds.
    if rovers == N_ROVERS and n_obs == N_OBS and n_target_types == N_TARGET_TYPES:
        _fill_team_keys(
            obs, moves, targets, keys, records, count, N_ROVERS, N_OBS, N_TARGET_TYPES
        )
    else:
        _fill_team_keys(obs, moves, targets, keys, records, count, rovers, n_obs, n_target_types)


@numba.njit(cache=True, inline="always")
def plain_gain(
    records: np.ndarray,
    key: np.uint64,
    generation: int,
    reciprocals: np.ndarray,
    process_noise: float,
    measurement_variance: float,
) -> float:
    """method §4.2 k* of a (counted) key: p0 / (r + m p0), or 1/m when p0 = inf.

    p0 = p + q (g - g_last) (inf stays inf); r = measurement variance; reciprocals[m] = 1/m.
    The key's variance after its m measurements is r k*.
    """
    prior = records[key, VARIANCE] + process_noise * (generation - records[key, LAST])
    m = records[key, COUNT]
    # On a first visit (p0 = inf) the closed form would read inf / inf.
    return (
        reciprocals[np.int64(m)]
        if prior == np.inf
        else prior / (measurement_variance + m * prior)
    )


@numba.njit(cache=True, nogil=True)
def td_update(
    keys: np.ndarray,
    n_forward: int,
    rewards: np.ndarray,
    lam: float,
    generation: int,
    reciprocals: np.ndarray,
    process_noise: float,
    measurement_variance: float,
    bootstrap: np.ndarray,
    returns: np.ndarray,
    gains: np.ndarray,
    records: np.ndarray,
) -> None:
    """method §4.1 + 4.2 TD(lambda) on the C trajectories in keys uint64[T, C] (counted).

    Targets from the values before the update: columns c < n_forward take forward
    lambda-returns bootstrapping on the next key actually taken (SARSA, Q), the others reverse
    ones bootstrapping on the previous key (U). Then, in step order, v <- v + k* (z_t - v) on
    the already-updated value, and each key present takes variance k* and last = g.
    rewards float64[T]; bootstrap, returns, gains float64[T, C] are scratch.
    """
    steps, columns = keys.shape
    for c in range(columns):
        bootstrap[steps - 1 if c < n_forward else 0, c] = 0.0  # never read
    # The bootstrap gather and the gains read the same untouched tables: one pass.
    for t in range(steps):
        if t + 1 < steps:
            for c in range(n_forward):
                bootstrap[t, c] = records[keys[t + 1, c], VALUE]
        if t > 0:
            for c in range(n_forward, columns):
                bootstrap[t, c] = records[keys[t - 1, c], VALUE]
        for c in range(columns):
            gains[t, c] = plain_gain(
                records, keys[t, c], generation, reciprocals, process_noise, measurement_variance
            )
    forward_lambda_returns_columns(rewards, bootstrap[:, :n_forward], lam, returns[:, :n_forward])
    reverse_lambda_returns_columns(rewards, bootstrap[:, n_forward:], lam, returns[:, n_forward:])
    for t in range(steps):
        for c in range(columns):
            key = keys[t, c]
            records[key, VALUE] += gains[t, c] * (returns[t, c] - records[key, VALUE])
            records[key, VARIANCE] = gains[t, c] * measurement_variance
            records[key, LAST] = generation


@numba.njit(cache=True, nogil=True)
def stepwise_update(
    keys: np.ndarray,
    score: float,
    generation: int,
    reciprocals: np.ndarray,
    process_noise: float,
    measurement_variance: float,
    old: np.ndarray,
    gains: np.ndarray,
    records: np.ndarray,
) -> None:
    """method §4.2 Step-Wise (keys counted): each key present, once, v <- v + m k* (G - v_old).

    Every occurrence writes the same value, computed from v_old. old, gains float64[T, C] are
    scratch.
    """
    steps, columns = keys.shape
    for t in range(steps):
        for c in range(columns):
            key = keys[t, c]
            old[t, c] = records[key, VALUE]
            gains[t, c] = plain_gain(
                records, key, generation, reciprocals, process_noise, measurement_variance
            )
    for t in range(steps):
        for c in range(columns):
            key = keys[t, c]
            records[key, VALUE] = old[t, c] + records[key, COUNT] * gains[t, c] * (
                score - old[t, c]
            )
            records[key, VARIANCE] = gains[t, c] * measurement_variance
            records[key, LAST] = generation


@numba.njit(cache=True, nogil=True)
def trajwise_kalman_update(
    keys: np.ndarray,
    score: float,
    generation: int,
    process_noise: float,
    measurement_variance: float,
    prior: np.ndarray,
    old: np.ndarray,
    sums: np.ndarray,
    records: np.ndarray,
) -> None:
    """method §4.5 Trajectory-Wise Kalman (``trajwise_kalman``, not a paper row): the correct
    per-key Kalman step for the measurement G of F = sum_x h_x v_x.

    Keys counted; h_x = m_x / T; process_noise per generation (q / 100 in method §4.5). Per
    trajectory (column): e = G - F (F before the update) and S = 1 + sum_x h_x^2 p_x over its
    distinct keys, summed as sum_t h_t^2 p_t / m_t = sum_t m_t p_t / T^2 (each of a key's m
    occurrences adds 1/m of its term); then v_x <- v_x + e h_x p_x / S and
    p_x <- p_x (1 - h_x^2 p_x / S). prior, old float64[T, C] and sums float64[2, C] are scratch.
    """
    steps, columns = keys.shape
    per_step = 1.0 / steps
    for c in range(columns):
        sums[0, c] = 0.0  # sum_t v(x_t)
        sums[1, c] = 0.0  # sum_t m_t p_t
    for t in range(steps):
        for c in range(columns):
            key = keys[t, c]
            old[t, c] = records[key, VALUE]
            prior[t, c] = records[key, VARIANCE] + process_noise * (generation - records[key, LAST])
            sums[0, c] += old[t, c]
            sums[1, c] += records[key, COUNT] * prior[t, c]
    for c in range(columns):
        innovation = measurement_variance + sums[1, c] * per_step * per_step  # S
        sums[0, c] = (score - sums[0, c] * per_step) / innovation  # e / S
        sums[1, c] = 1.0 / innovation  # 1 / S
    for t in range(steps):
        for c in range(columns):
            key = keys[t, c]
            h = records[key, COUNT] * per_step
            records[key, VALUE] = old[t, c] + sums[0, c] * h * prior[t, c]
            records[key, VARIANCE] = prior[t, c] * (1.0 - h * h * prior[t, c] * sums[1, c])
            records[key, LAST] = generation


@numba.njit(cache=True, nogil=True)
def trajwise_update(
    keys: np.ndarray,
    score: float,
    generation: int,
    process_noise: float,
    measurement_variance: float,
    old: np.ndarray,
    prior: np.ndarray,
    records: np.ndarray,
) -> None:
    """method §4.5 ``trajwise``: the Trajectory-Wise critic as the authors' published run did it.

    Keys counted; h_x = m_x / T; variances start at +inf; process_noise per generation (q / 100),
    applied to a finite variance when its key is next in a trajectory (lazy, so once per key per
    generation). Per trajectory (column), e = G - F with F read before the update:

    - n >= 1 distinct keys with p = inf: each of them gets v += e / (h n) and
      p = N / (h^2 n), N = 1 + sum over the finite keys of h^2 p; the finite keys keep v and p.
    - otherwise: S = 1 + sum_x h_x^2 p_x; v_x += e h_x p_x / S (Kalman), then the original's
      chained variance rule: r = p of the key whose first occurrence is the latest, and for
      t in step order r <- r (1 - h^2 p_x / S), p_x <- r, with p_x the noise-stepped prior,
      the p of S (so every factor is in (0, 1); a key's final p is the r of its last
      occurrence).

    A key's first occurrence in a column is found by negating its COUNT while the column is
    scanned (restored before the update). old, prior float64[T, C] are scratch.
    """
    steps, columns = keys.shape
    per_step = 1.0 / steps
    for c in range(columns):
        total = 0.0  # sum_t v(x_t)
        finite = 0.0  # sum over the distinct finite keys of m^2 p (p after the noise step)
        n_new = 0  # distinct keys with p = inf
        latest_first = keys[0, c]
        for t in range(steps):
            key = keys[t, c]
            old[t, c] = records[key, VALUE]
            total += old[t, c]
            m = records[key, COUNT]
            if m > 0.0:  # the key's first occurrence in this trajectory
                records[key, COUNT] = -m
                latest_first = key
                p = records[key, VARIANCE]
                if p == np.inf:
                    n_new += 1
                else:
                    p += process_noise * (generation - records[key, LAST])
                    records[key, VARIANCE] = p  # the noise step, done once
                    records[key, LAST] = generation
                    finite += m * m * p
            prior[t, c] = records[key, VARIANCE]  # noise-stepped at the first occurrence
        for t in range(steps):
            key = keys[t, c]
            if records[key, COUNT] < 0.0:
                records[key, COUNT] = -records[key, COUNT]
        error = score - total * per_step
        if n_new > 0:
            noise_sum = measurement_variance + finite * per_step * per_step  # N
            for t in range(steps):
                key = keys[t, c]
                if records[key, VARIANCE] == np.inf:  # once: the write below makes p finite
                    h = records[key, COUNT] * per_step
                    records[key, VALUE] = old[t, c] + error / (h * n_new)
                    records[key, VARIANCE] = noise_sum / (h * h * n_new)
                    records[key, LAST] = generation
        else:
            innovation = measurement_variance + finite * per_step * per_step  # S
            for t in range(steps):
                key = keys[t, c]
                h = records[key, COUNT] * per_step
                records[key, VALUE] = old[t, c] + error * h * prior[t, c] / innovation
            chained = records[latest_first, VARIANCE]  # still the prior
            for t in range(steps):
                key = keys[t, c]
                h = records[key, COUNT] * per_step
                chained *= 1.0 - h * h * prior[t, c] / innovation
                records[key, VARIANCE] = chained


@numba.njit(cache=True, inline="always")
def _sum_team_fitness(keys: np.ndarray, records: np.ndarray, critics: int, out: np.ndarray) -> None:
    """out[c] = (1/T) sum_t C(x_t) for the first ``critics`` columns (see team_fitness)."""
    steps, columns = keys.shape
    rovers = critics // 2
    for c in range(critics):
        out[c] = 0.0
    if columns > critics:
        for t in range(steps):
            for c in range(critics):
                out[c] += records[keys[t, c], VALUE] + records[keys[t, critics + c % rovers], VALUE]
    else:
        for t in range(steps):
            for c in range(critics):
                out[c] += records[keys[t, c], VALUE]
    for c in range(critics):
        out[c] /= steps


@numba.njit(cache=True, nogil=True)
def team_fitness(
    keys: np.ndarray, records: np.ndarray, clear_counts: bool, out: np.ndarray
) -> None:
    """out[c] = F of critic c = (1/T) sum_t C(x_t): C = Q, or Q + U with its rover's U.

    keys uint64[T, 8] (C = Q) or [T, 12] (C = Q + U, from team_keys); out float64[8] (2R in
    general). With ``clear_counts``, zero records[x, COUNT] of every key, ready for the next
    team.
    """
    # the method's 8 critics as a constant (the loops unroll), else the same code with variable
    # bounds.
    if out.shape[0] == N_CRITICS:
        _sum_team_fitness(keys, records, N_CRITICS, out)
    else:
        _sum_team_fitness(keys, records, out.shape[0], out)
    if clear_counts:
        steps, columns = keys.shape
        for t in range(steps):
            for c in range(columns):
                records[keys[t, c], COUNT] = 0.0


# --- one generation --------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def train_generation(
    variant: int,
    obs: np.ndarray,
    moves: np.ndarray,
    targets: np.ndarray,
    rewards: np.ndarray,
    lam: float,
    generation: int,
    process_noise: float,
    measurement_variance: float,
    n_obs: int,
    n_target_types: int,
    records: np.ndarray,
    move_fitness: np.ndarray,
    target_fitness: np.ndarray,
) -> None:
    """Train and score every critic of a run on one generation's episodes (records in place).

    variant: STEPWISE, SARSA, BIDIRECTIONAL, TRAJWISE_KALMAN or TRAJWISE. records float64[N, 4]
    (module docstring), N = 3200 + 320 for BIDIRECTIONAL, else 3200. lam is read by the TD
    variants; process_noise is q per generation (q / T for the Trajectory-Wise ones, method §4.5);
    n_obs and n_target_types size the keys (80 and 4 in docs/method.md).
    move_fitness, target_fitness: float64[E, 4] out.
    """
    episodes, rovers, steps = obs.shape
    critics = 2 * rovers
    columns = critics + rovers if variant == BIDIRECTIONAL else critics
    reciprocals = np.empty(steps + 1, np.float64)
    reciprocals[0] = 0.0  # never read: a key present occurs at least once
    for m in range(1, steps + 1):
        reciprocals[m] = 1.0 / m
    reward = np.empty(steps, np.float64)
    keys = np.empty((steps, columns), np.uint64)
    work = np.empty((3, steps, columns), np.float64)
    sums = np.empty((2, columns), np.float64)
    totals = np.empty(critics, np.float64)
    for e in range(episodes):
        score = 0.0
        for t in range(steps):
            reward[t] = np.float64(rewards[e, t])
            score += reward[t]
        team_keys(obs[e], moves[e], targets[e], keys, records, True, n_obs, n_target_types)
        if variant == TRAJWISE_KALMAN:
            trajwise_kalman_update(
                keys, score, generation, process_noise, measurement_variance, work[0], work[1],
                sums, records,
            )
        elif variant == TRAJWISE:
            trajwise_update(
                keys, score, generation, process_noise, measurement_variance, work[0], work[1],
                records,
            )
        elif variant == STEPWISE:
            stepwise_update(
                keys, score, generation, reciprocals, process_noise, measurement_variance,
                work[0], work[1], records,
            )
        else:
            # Q columns forward (SARSA), U columns (Bidirectional only) reverse.
            td_update(
                keys,
                critics,
                reward,
                lam,
                generation,
                reciprocals,
                process_noise,
                measurement_variance,
                work[0],
                work[1],
                work[2],
                records,
            )
        team_fitness(keys, records, True, totals)
        for i in range(rovers):
            move_fitness[e, i] = totals[i]
            target_fitness[e, i] = totals[rovers + i]


@numba.njit(cache=True, nogil=True)
def evaluate_generation(
    obs: np.ndarray,
    moves: np.ndarray,
    targets: np.ndarray,
    records: np.ndarray,
    with_u: bool,
    n_obs: int,
    n_target_types: int,
    move_fitness: np.ndarray,
    target_fitness: np.ndarray,
) -> None:
    """F of every trajectory under the current values (C = Q, or Q + U when with_u); reads only.

    records float64[N, 4] as for train_generation; fitness outputs float64[E, 4].
    """
    episodes, rovers, steps = obs.shape
    critics = 2 * rovers
    keys = np.empty((steps, critics + rovers if with_u else critics), np.uint64)
    totals = np.empty(critics, np.float64)
    for e in range(episodes):
        team_keys(obs[e], moves[e], targets[e], keys, records, False, n_obs, n_target_types)
        team_fitness(keys, records, False, totals)
        for i in range(rovers):
            move_fitness[e, i] = totals[i]
            target_fitness[e, i] = totals[rovers + i]
