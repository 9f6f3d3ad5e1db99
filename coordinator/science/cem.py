"""The cross-entropy method over Dirichlet-distributed policies (method §2).

A run has 8 populations (4 rovers x {moving, targeting}) of 50 policies. A policy is one
categorical distribution per observation (80 of them) over 5 moves or 4 target types, and each
population samples its policies from an independent Dir(alpha_o) per observation. One
generation's :func:`update`, per population:

1. rank the 50 teams by the fitness this population's members earned, best first; ties keep the
   shuffled team order (a stable sort, ``np.argsort(-fitness, kind="stable")``);
2. elites = the members of the best 25 teams; per observation and action,
   m_k = mean over the elites of ln(p_ok + TINY), TINY = 5e-324, the smallest positive
   (subnormal) double, so that an exact 0 gives ln(TINY) = -744.44 instead of -inf;
3. alpha_new solves psi(alpha_k) - psi(sum alpha) = [m_k + s (psi(alpha_old_k) -
   psi(sum alpha_old))] / (1 + s), s = 10 (coordinator/science/dirichlet_fit.py);
4. the new population: positions 0..12 are the members of the best 13 teams (best first,
   tables copied unchanged), positions 13..49 are 37 fresh draws from Dir(alpha_new) (draw index
   0..36 in order) from the population's own sampling stream.

State is data: :class:`CemState` is a frozen dataclass of read-only arrays (science/cem_state.py,
with its shapes, :func:`state_shapes`), and every function returns new arrays (never writes its
inputs).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from bfc.common.parameters import (
    DEFAULT_CEM,
    DEFAULT_DOMAIN,
    CemParameters,
    DomainParameters,
)
from bfc.coordinator.science.cem_state import CemState, state_shapes
from bfc.coordinator.science.dirichlet_fit import sample_into, solve_rows
from bfc.coordinator.science.dirichlet_sampling import sample_into_kernel
from bfc.coordinator.science.pieces import Split, run_pieces

#: The smallest positive double (subnormal), added before taking logs of policy entries.
TINY = 5e-324
#: The CemState shapes of the default configuration.
_SHAPES = state_shapes()


def _frozen(*arrays: np.ndarray) -> list[np.ndarray]:
    """Mark freshly made arrays read-only (so CemState need not copy them)."""
    for array in arrays:
        array.flags.writeable = False
    return list(arrays)


def _seeds(seeds: np.ndarray, name: str, rovers: int) -> np.ndarray:
    seeds = np.asarray(seeds)
    if seeds.shape != (rovers,) or seeds.dtype != np.uint64:
        raise ValueError(f"{name} must be uint64[{rovers}], got {seeds.dtype}{list(seeds.shape)}")
    return seeds


def initial_state(
    stream_seed_move: np.ndarray,
    stream_seed_target: np.ndarray,
    domain: DomainParameters = DEFAULT_DOMAIN,
    cem: CemParameters = DEFAULT_CEM,
) -> CemState:
    """alpha = initial_alpha (1) everywhere; each population's members drawn from Dir(alpha).

    stream_seed_move, stream_seed_target: uint64[R], one sampling stream per population.
    """
    shapes = state_shapes(domain, cem)
    move_seeds = _seeds(stream_seed_move, "stream_seed_move", domain.rovers)
    target_seeds = _seeds(stream_seed_target, "stream_seed_target", domain.rovers)
    move_alpha = np.full(shapes["move_alpha"], float(cem.initial_alpha))
    target_alpha = np.full(shapes["target_alpha"], float(cem.initial_alpha))
    move_policies = np.empty(shapes["move_policies"])
    target_policies = np.empty(shapes["target_policies"])
    for rover in range(domain.rovers):
        sample_into(move_alpha[rover], move_seeds[rover], move_policies[rover])
        sample_into(target_alpha[rover], target_seeds[rover], target_policies[rover])
    return CemState(*_frozen(move_alpha, target_alpha, move_policies, target_policies))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def rank_teams(fitness: np.ndarray) -> np.ndarray:
    """Team indices (int64[n]) by fitness (float64[n], no NaN) descending, ties by team index.

    Equals ``np.argsort(-fitness, kind="stable")``; an insertion sort, since n = 50.
    """
    ranking = np.arange(fitness.shape[0])
    for position in range(1, fitness.shape[0]):
        team = ranking[position]
        value = fitness[team]
        slot = position
        while slot > 0 and fitness[ranking[slot - 1]] < value:
            ranking[slot] = ranking[slot - 1]
            slot -= 1
        ranking[slot] = team
    return ranking


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _elite_mean_log(policies: np.ndarray, members: np.ndarray, out: np.ndarray) -> None:
    """out[o, k] = mean over members (int64[E]) of ln(policies[member, o, k] + TINY).

    policies: float64[N, O, K] (C-contiguous); out: float64[O, K]. The sum of logs is taken as
    the log of running products, one log per product instead of one per entry (25 x 80 x K
    logs a population otherwise). Factors below 2e-16 are logged on their own, and a product
    is logged and restarted once below 1e-280, so products never leave the normal range and
    lose nothing to underflow (an exact 0 still counts as ln(TINY) = -744.44). Member by
    member, a vectorised pass multiplies all O K products; the rare factors and restarts are
    then handled in a second pass, only for members that have one (per entry, the same
    operations in the same order as a member-innermost loop).
    """
    n_obs, n_actions = out.shape
    size = n_obs * n_actions
    log_sum = np.zeros(size)
    product = np.ones(size)
    for member in members:
        row = policies[member].reshape(size)
        rare = 0
        for entry in range(size):
            value = row[entry] + TINY
            small = value < 2e-16
            factor = product[entry] * (1.0 if small else value)
            product[entry] = factor
            rare += small | (factor < 1e-280)
        if rare > 0:
            for entry in range(size):
                value = row[entry] + TINY
                if value < 2e-16:
                    log_sum[entry] += math.log(value)
                elif product[entry] < 1e-280:
                    log_sum[entry] += math.log(product[entry])
                    product[entry] = 1.0
    flat = out.reshape(size)
    for entry in range(size):
        flat[entry] = (log_sum[entry] + math.log(product[entry])) / members.shape[0]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _update_kind(
    alpha_old: np.ndarray,
    policies: np.ndarray,
    fitness: np.ndarray,
    order: np.ndarray,
    seeds: np.ndarray,
    n_elites: int,
    n_survivors: int,
    kl_weight: float,
    alpha_new: np.ndarray,
    policies_new: np.ndarray,
) -> float:
    """Update the R populations of one kind (moving or targeting) into the *_new arrays.

    alpha_old float64[R, O, K], policies float64[R, N, O, K], fitness float64[N, R] (team k,
    rover i), order int64[R, N], seeds uint64[R]; the best n_elites members are fitted with
    KL weight s = kl_weight, the best n_survivors kept. Returns the largest final residual.
    """
    n_rovers, _, n_obs, n_actions = policies.shape
    mean_log = np.empty((n_rovers, n_obs, n_actions))
    # The members of the best n_elites teams, and of the best n_survivors (either may be more).
    members = np.empty((n_rovers, n_elites), dtype=np.int64)
    kept = np.empty((n_rovers, n_survivors), dtype=np.int64)
    for rover in range(n_rovers):
        ranking = rank_teams(fitness[:, rover])
        for rank in range(n_elites):
            members[rover, rank] = order[rover, ranking[rank]]
        for rank in range(n_survivors):
            kept[rover, rank] = order[rover, ranking[rank]]
        _elite_mean_log(policies[rover], members[rover], mean_log[rover])
    # The 4 populations' rows in one solve (its psi evaluations vectorise across rows).
    rows = n_rovers * n_obs
    alpha, residual, _, _ = solve_rows(
        alpha_old.reshape(rows, n_actions), mean_log.reshape(rows, n_actions), kl_weight
    )
    largest = 0.0
    for row in range(rows):
        if not residual[row] <= largest:
            largest = residual[row]
    # Element loops, not slice assignments from arrays (the same stores): numba compiles a
    # shape-mismatch error path with string formatting for each of those (bench/README.md).
    flat_alpha = alpha_new.reshape(rows * n_actions)
    for entry, value in enumerate(alpha.reshape(rows * n_actions)):
        flat_alpha[entry] = value
    for rover in range(n_rovers):
        for rank in range(n_survivors):
            source = policies[rover, kept[rover, rank]]
            target = policies_new[rover, rank]
            for o in range(n_obs):
                for k in range(n_actions):
                    target[o, k] = source[o, k]
        sample_into_kernel(alpha_new[rover], seeds[rover], policies_new[rover, n_survivors:])
    return largest


def _fitness(fitness: np.ndarray, name: str, shape: tuple[int, int]) -> np.ndarray:
    fitness = np.asarray(fitness, dtype=np.float64)
    if fitness.shape != shape or not np.all(np.isfinite(fitness)):
        raise ValueError(f"{name} must be finite float64{list(shape)}")
    return fitness


@numba.njit(cache=True, nogil=True)
def _rows_are_permutations(order: np.ndarray) -> bool:
    """Whether every row of int64[R, N] holds each of 0..N-1 exactly once."""
    rows, size = order.shape
    seen = np.empty(size, dtype=np.bool_)
    for row in range(rows):
        seen[:] = False
        for value in order[row]:
            if value < 0 or value >= size or seen[value]:
                return False
            seen[value] = True
    return True


def _order(order: np.ndarray, name: str, shape: tuple[int, int]) -> np.ndarray:
    order = np.asarray(order)
    if order.shape != shape or order.dtype.kind not in "iu":
        raise ValueError(f"{name} must be int64{list(shape)}")
    order = np.ascontiguousarray(order, dtype=np.int64)
    # Checked in a kernel: the numpy sort-and-compare took 70 us per call, twice a generation.
    if not _rows_are_permutations(order):
        raise ValueError(f"every row of {name} must be a permutation of 0..{shape[1] - 1}")
    return order


def update(
    state: CemState,
    move_fitness: np.ndarray,
    target_fitness: np.ndarray,
    move_order: np.ndarray,
    target_order: np.ndarray,
    sample_seeds_move: np.ndarray,
    sample_seeds_target: np.ndarray,
    split: Split | None = None,
    cem: CemParameters = DEFAULT_CEM,
) -> CemState:
    """One generation's CEM update and reinsertion of all 8 populations (method §2, 3).

    move_fitness, target_fitness: float64[50, 4], fitness of team k's member of rover i.
    move_order, target_order: int64[4, 50], team k used member order[i, k] of rover i.
    sample_seeds_move, sample_seeds_target: uint64[4], this generation's sampling streams.
    split: run the moving and the targeting update on two threads (same numbers).
    cem: elites, KL weight and reinserted count; 50 is cem.population and 4 the state's rovers.
    Returns a new CemState; ``state`` is not modified.
    """
    rovers, population = state.move_policies.shape[:2]
    if population != cem.population:
        raise ValueError(f"the state has {population} members per population, "
                         f"cem.population is {cem.population}")
    cem.validate()
    teams, orders = (population, rovers), (rovers, population)
    sizes = (cem.elites, cem.survivors, float(cem.kl_weight))
    arguments = {
        "move": (
            state.move_alpha,
            state.move_policies,
            _fitness(move_fitness, "move_fitness", teams),
            _order(move_order, "move_order", orders),
            _seeds(sample_seeds_move, "sample_seeds_move", rovers),
            *sizes,
        ),
        "target": (
            state.target_alpha,
            state.target_policies,
            _fitness(target_fitness, "target_fitness", teams),
            _order(target_order, "target_order", orders),
            _seeds(sample_seeds_target, "sample_seeds_target", rovers),
            *sizes,
        ),
    }
    new = {kind: (np.empty_like(alpha), np.empty_like(policies))
           for kind, (alpha, policies, *_) in arguments.items()}
    # The two kinds are independent: with a split they run on two threads (coordinator/parallel).
    run_pieces(split, [
        lambda kind=kind: _update_kind(*arguments[kind], *new[kind]) for kind in arguments
    ])
    return CemState(*_frozen(new["move"][0], new["target"][0], new["move"][1], new["target"][1]))
