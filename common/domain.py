"""The tightly coupled multi-rover domain, batched and compiled (method §1).

:func:`rollout` plays E episodes of 100 steps, each with its own team of policies (picked out of
per-rover populations by member indices) and its own random stream, and returns their
trajectories. The hot loop is one numba kernel over episodes; what a rover senses lives in
common/sensing.py. tests/references/domain.py is the slow step-by-step transcription of method §1
that this module must equal bit for bit.

Random-stream contract (shared with the reference; changing it changes every result), with
R rovers, P POI slots and D = 4 R + P draws per step (common/parameters.py; 4, 4 and 20 by
default): episode e uses stream ``seeds[e]`` of :func:`bfc.common.rng.uniform`, and

- draws 0..P-1: initial cell of POI slot j, ``int(u * cells)``, row = cell // cols,
  col = cell % cols;
- step t uses draws ``P + D t + k``: for rover i, k = 4i is the is_top coin, 4i + 1 the is_left
  coin (each read only on an equal coordinate, but its index is always reserved), 4i + 2 the
  move draw and 4i + 3 the target-type draw; k = 4R + j is the respawn draw of POI slot j, read
  only if slot j is captured at step t.

Sizes. :func:`rollout_kernel` compiles one kernel per DomainParameters, with its sizes as
constants (a closure), so the paper's domain runs exactly the code it always did; any other
valid domain (common/parameters.py) gets its own kernel, compiled once per numba cache folder.

Categorical sampling (:func:`sample_categorical`) renormalises over the allowed actions by
scaling the uniform by their float64 total instead of dividing every probability.

Caveat of ``cache=True``: numba keys a cached kernel on this file only, so after editing
common/sensing.py, common/portable_math.py, common/rng.py or common/constants.py (whose code and
values are compiled into the kernel) the stale kernel is still loaded until
common/__pycache__/domain.*.nbi is deleted.
"""

from __future__ import annotations

import functools

import numba
import numpy as np

from bfc.common.constants import (  # noqa: F401  (the sensing modes' old home)
    DRAWS_PER_ROVER_STEP,
    DRAWS_PER_STEP,
    GRID_COLS,
    GRID_ROWS,
    N_CELLS,
    N_MOVES,
    N_POIS,
    N_ROVERS,
    N_TARGET_TYPES,
    ROVERS_PER_CAPTURE,
    SENSING_CORRECTED,
    SENSING_MODES,
    SENSING_PUBLISHED,
    sensing_code,
)
from bfc.common.parameters import DEFAULT_DOMAIN, DomainParameters
from bfc.common.portable_math import select, trailing_zeros
from bfc.common.rng import uniform
from bfc.common.sensing import (
    corrected_ranking,
    corrected_ranking_any,
    distance_bin_table,
    initial_corrected_previous,
    initial_published_previous,
    manhattan,
    nearest_poi,
    nearest_poi_any,
    observation_index,
    published_ranking,
    published_ranking_any,
    quadrant,
)
from bfc.common.trajectories import Trajectories

# Sensing modes by name (method §1.3): SENSING_MODES, SENSING_PUBLISHED, SENSING_CORRECTED and
# sensing_code are common/constants.py's (kept there, without these kernels).

# Cell change of each move LEFT, RIGHT, UP, DOWN, STAY (method §1.1); numba freezes these globals.
MOVE_ROW_DELTA = np.array([0, 0, -1, 1, 0], dtype=np.int64)
MOVE_COL_DELTA = np.array([-1, 1, 0, 0, 0], dtype=np.int64)
# Allowed-action bitmask with every target type allowed.
ALL_TARGET_TYPES_MASK = (1 << N_TARGET_TYPES) - 1

# Offsets of a rover's draws inside its block of DRAWS_PER_ROVER_STEP, and of the respawn block.
_DRAW_COIN_TOP = 0
_DRAW_COIN_LEFT = 1
_DRAW_MOVE = 2
_DRAW_TARGET = 3
_DRAW_RESPAWN = N_ROVERS * DRAWS_PER_ROVER_STEP


@numba.njit(cache=True, inline="always")
def _draw(seed: np.uint64, index: int) -> float:
    # rng.uniform needs a uint64 index: int64 + uint64 would silently promote to float64.
    return uniform(seed, np.uint64(index))


@numba.njit(cache=True, inline="always")
def step_draw_index(step: int, offset: int) -> int:
    """Index in the episode's stream of draw ``offset`` (0..19) of step ``step``."""
    return N_POIS + step * DRAWS_PER_STEP + offset


def valid_move_masks(rows: int, cols: int) -> np.ndarray:
    """int64[rows, cols]: bit a of [row, col] set iff move a from (row, col) stays on the grid."""
    masks = np.zeros((rows, cols), dtype=np.int64)
    for row in range(rows):
        for col in range(cols):
            for move in range(N_MOVES):
                new_row = row + MOVE_ROW_DELTA[move]
                new_col = col + MOVE_COL_DELTA[move]
                if 0 <= new_row < rows and 0 <= new_col < cols:
                    masks[row, col] |= 1 << move
    return masks


# VALID_MOVE_MASKS[row, col] of the default grid.
VALID_MOVE_MASKS = valid_move_masks(GRID_ROWS, GRID_COLS)


@numba.njit(cache=True, inline="always")
def valid_move_mask(row: int, col: int) -> int:
    """Bitmask (bit a = move a) of the moves from (row, col) that stay on the grid."""
    return VALID_MOVE_MASKS[row, col]


@numba.njit(cache=True, inline="always")
def sample_categorical(
    probabilities: np.ndarray, n_actions: int, allowed_mask: int, u: float
) -> int:
    """Sample an action from float32[n_actions] probabilities restricted to the allowed bitmask.

    The allowed total is accumulated in float64 in index order and the first allowed action
    whose running sum exceeds ``u * total`` is taken; if rounding leaves none, the last allowed
    action with positive probability. If the total is not positive the choice is uniform over
    the allowed actions, ``int(u * n_allowed)`` into them in index order.

    n_actions is N_MOVES or N_TARGET_TYPES at the kernel's call sites, a constant there, so
    the loops unroll into straight-line code. The running sums are the same float64 additions
    in the same order as a plain loop; which of them passes the threshold is collected as a
    bitmask, and the chosen action is its lowest set bit (common/portable_math.py: coin-flip
    comparisons as data, not as branches).
    """
    total = 0.0
    for action in range(n_actions):
        allowed = ((allowed_mask >> action) & 1) == 1
        # Adding 0.0 for a disallowed action leaves the sum bit-identical to skipping it.
        total += select(allowed, np.float64(probabilities[action]), 0.0)
    if total <= 0.0:
        return _uniform_allowed(n_actions, allowed_mask, u)
    threshold = u * total
    cumulative = 0.0
    passed = 0
    for action in range(n_actions):
        allowed = ((allowed_mask >> action) & 1) == 1
        cumulative += select(allowed, np.float64(probabilities[action]), 0.0)
        passed |= np.int64(allowed & (cumulative > threshold)) << action
    if passed != 0:
        return trailing_zeros(passed)
    # Rounding left no running sum above the threshold: the last allowed action with positive
    # probability (validated inputs always have one; the guard only keeps the index sane).
    last_positive = -1
    last_allowed = -1
    for action in range(n_actions):
        allowed = ((allowed_mask >> action) & 1) == 1
        probability = select(allowed, np.float64(probabilities[action]), 0.0)
        last_positive = select(probability > 0.0, action, last_positive)
        last_allowed = select(allowed, action, last_allowed)
    return last_positive if last_positive >= 0 else last_allowed


@numba.njit(cache=True, inline="always")
def _uniform_allowed(n_actions: int, allowed_mask: int, u: float) -> int:
    """Action ``int(u * n_allowed)`` among the allowed ones, in index order."""
    n_allowed = 0
    last_allowed = -1
    for action in range(n_actions):
        if (allowed_mask >> action) & 1:
            n_allowed += 1
            last_allowed = action
    remaining = int(u * n_allowed)
    for action in range(n_actions):
        if (allowed_mask >> action) & 1:
            if remaining == 0:
                return action
            remaining -= 1
    return last_allowed


@numba.njit(cache=True, inline="always")
def captures_of_step(
    rover_row: np.ndarray,
    rover_col: np.ndarray,
    poi_row: np.ndarray,
    poi_col: np.ndarray,
    seed: np.uint64,
    step: int,
    n_rovers: int,
    n_pois: int,
    coupling: int,
    grid_cols: int,
    cells: int,
    respawn_first_draw: int,
    draws_per_step: int,
) -> int:
    """Captures of step ``step`` after the moves (method §1.4 step 3); returns the step reward.

    rover_row, rover_col: int64[R]; poi_row, poi_col: int64[P], updated in place: a slot with
    at least ``coupling`` rovers on its cell respawns at once, at cell ``int(u * cells)`` of
    draw ``P + draws_per_step * step + respawn_first_draw + slot``, and is not checked again
    this step. The sizes are compile-time constants at the kernel's call site.
    """
    reward = 0
    for slot in range(n_pois):
        row = poi_row[slot]
        col = poi_col[slot]
        present = 0
        for rover in range(n_rovers):
            present += (rover_row[rover] == row) & (rover_col[rover] == col)
        if present >= coupling:
            reward += 1
            index = n_pois + step * draws_per_step + respawn_first_draw + slot
            cell = int(_draw(seed, index) * cells)
            poi_row[slot] = cell // grid_cols
            poi_col[slot] = cell % grid_cols
    return reward


@numba.njit(cache=True, inline="always")
def resolve_captures(
    rover_row: np.ndarray,
    rover_col: np.ndarray,
    poi_row: np.ndarray,
    poi_col: np.ndarray,
    seed: np.uint64,
    step: int,
) -> int:
    """:func:`captures_of_step` of the default domain (int64[4] rovers and POIs)."""
    return captures_of_step(
        rover_row, rover_col, poi_row, poi_col, seed, step, N_ROVERS, N_POIS,
        ROVERS_PER_CAPTURE, GRID_COLS, N_CELLS, _DRAW_RESPAWN, DRAWS_PER_STEP,
    )


def rollout_kernel(domain: DomainParameters) -> numba.core.registry.CPUDispatcher:
    """The rollout kernel of ``domain``, compiled with its sizes as constants (cached).

    The sizes are the closure's free variables, which numba freezes like globals: loops over
    rovers and POIs keep constant bounds and unroll as before, so the default domain's kernel
    is the code it always was. numba's on-disk cache keys a closure on its free variables'
    values, so every configuration compiles once per cache folder.
    """
    return _rollout_kernel_for(domain)


@functools.cache
def _rollout_kernel_for(domain: DomainParameters) -> numba.core.registry.CPUDispatcher:
    # Validated once per domain: an invalid one raises here and never enters the cache.
    domain.validate()
    n_rovers = domain.rovers
    n_pois = domain.pois
    n_steps = domain.steps
    n_others = domain.others
    n_target_types = domain.target_types
    grid_cols = domain.grid_cols
    cells = domain.cells
    start_row = domain.start_row
    start_col = domain.start_col
    coupling = domain.coupling
    draws_per_step = domain.draws_per_step
    respawn_first_draw = n_rovers * DRAWS_PER_ROVER_STEP
    max_distance = domain.max_distance
    all_target_types_mask = (1 << n_target_types) - 1
    move_masks = valid_move_masks(domain.grid_rows, domain.grid_cols)
    distance_bins = distance_bin_table(max_distance)
    # The ranking functions written for 3 others and a 4-slot tie-break key (sensing.py) are
    # the default domain's; any other size takes their general forms (the same rules).
    three_others = n_others == 3
    four_pois = n_pois == 4

    @numba.njit(cache=True, nogil=True)
    def _rollout_kernel(
        move_populations: np.ndarray,
        target_populations: np.ndarray,
        move_members: np.ndarray,
        target_members: np.ndarray,
        seeds: np.ndarray,
        sensing: int,
        obs_out: np.ndarray,
        moves_out: np.ndarray,
        targets_out: np.ndarray,
        rewards_out: np.ndarray,
    ) -> None:
        """Play every episode into the preallocated uint8 outputs; shapes as in rollout."""
        # Per-episode state, allocated once per call and reset per episode.
        rover_row = np.empty(n_rovers, dtype=np.int64)
        rover_col = np.empty(n_rovers, dtype=np.int64)
        target_type = np.empty(n_rovers, dtype=np.int64)
        ranking = np.empty((n_rovers, n_others), dtype=np.int64)  # also the next step's P
        previous_poi = np.empty(n_rovers, dtype=np.int64)
        poi_row = np.empty(n_pois, dtype=np.int64)
        poi_col = np.empty(n_pois, dtype=np.int64)
        distances = np.empty(n_rovers, dtype=np.int64)
        poi_distances = np.empty(n_pois, dtype=np.int64)
        step_obs = np.empty(n_rovers, dtype=np.int64)
        # Scratch of the general ranking functions.
        scratch_rovers = np.empty(n_others, dtype=np.int64)
        scratch_distances = np.empty(n_others, dtype=np.int64)

        for episode in range(seeds.shape[0]):
            seed = seeds[episode]
            for slot in range(n_pois):
                cell = int(_draw(seed, slot) * cells)
                poi_row[slot] = cell // grid_cols
                poi_col[slot] = cell % grid_cols
            for rover in range(n_rovers):
                rover_row[rover] = start_row
                rover_col[rover] = start_col
                target_type[rover] = 0
                previous_poi[rover] = -1
                if sensing == SENSING_PUBLISHED:
                    initial_published_previous(rover, ranking[rover])
                else:
                    initial_corrected_previous(rover, ranking[rover])

            for step in range(n_steps):
                first_draw = n_pois + step * draws_per_step
                # Sense first for every rover, from the positions at the start of the step.
                for rover in range(n_rovers):
                    my_row = rover_row[rover]
                    my_col = rover_col[rover]
                    for other in range(n_rovers):
                        distances[other] = manhattan(
                            my_row, my_col, rover_row[other], rover_col[other]
                        )
                    if sensing == SENSING_PUBLISHED:
                        if three_others:
                            published_ranking(rover, distances, ranking[rover], ranking[rover])
                        else:
                            published_ranking_any(
                                rover, distances, ranking[rover], ranking[rover],
                                scratch_rovers, scratch_distances,
                            )
                        poi_slot = n_pois - 1
                    else:
                        if three_others:
                            corrected_ranking(rover, distances, ranking[rover], ranking[rover])
                        else:
                            corrected_ranking_any(
                                distances, ranking[rover], ranking[rover],
                                scratch_rovers, scratch_distances,
                            )
                        for slot in range(n_pois):
                            poi_distances[slot] = manhattan(
                                my_row, my_col, poi_row[slot], poi_col[slot]
                            )
                        if four_pois:
                            poi_slot = nearest_poi(poi_distances, previous_poi[rover])
                        else:
                            poi_slot = nearest_poi_any(poi_distances, previous_poi[rover])
                        previous_poi[rover] = poi_slot
                    # Target type 0 looks at the POI, type k at the k-th ranked rover (a
                    # select: the type is a random draw, so a branch on it would mispredict).
                    kind = target_type[rover]
                    goal = np.uint64(ranking[rover, max(kind - 1, 0)])
                    is_poi = kind == 0
                    goal_row = select(is_poi, poi_row[poi_slot], rover_row[goal])
                    goal_col = select(is_poi, poi_col[poi_slot], rover_col[goal])
                    # Both coins are drawn even when unread: a draw is cheaper than the
                    # mispredicted branch that would skip it, and the stream is counter-based.
                    block = first_draw + rover * DRAWS_PER_ROVER_STEP
                    u_top = _draw(seed, block + _DRAW_COIN_TOP)
                    u_left = _draw(seed, block + _DRAW_COIN_LEFT)
                    seen_quadrant = quadrant(my_row, my_col, goal_row, goal_col, u_top, u_left)
                    goal_distance = manhattan(my_row, my_col, goal_row, goal_col)
                    bin_index = distance_bins[min(goal_distance, max_distance)]
                    step_obs[rover] = observation_index(kind, seen_quadrant, bin_index)

                # Then act: observations are fixed, so the order of the moves does not matter.
                for rover in range(n_rovers):
                    observation = np.uint64(step_obs[rover])
                    block = first_draw + rover * DRAWS_PER_ROVER_STEP
                    move = sample_categorical(
                        move_populations[
                            rover, np.uint64(move_members[episode, rover]), observation
                        ],
                        N_MOVES,
                        move_masks[rover_row[rover], rover_col[rover]],
                        _draw(seed, block + _DRAW_MOVE),
                    )
                    chosen_type = sample_categorical(
                        target_populations[
                            rover, np.uint64(target_members[episode, rover]), observation
                        ],
                        n_target_types,
                        all_target_types_mask,
                        _draw(seed, block + _DRAW_TARGET),
                    )
                    obs_out[episode, rover, step] = observation
                    moves_out[episode, rover, step] = move
                    targets_out[episode, rover, step] = chosen_type
                    target_type[rover] = chosen_type
                    rover_row[rover] += MOVE_ROW_DELTA[move]
                    rover_col[rover] += MOVE_COL_DELTA[move]

                rewards_out[episode, step] = captures_of_step(
                    rover_row, rover_col, poi_row, poi_col, seed, step, n_rovers, n_pois,
                    coupling, grid_cols, cells, respawn_first_draw, draws_per_step,
                )

    return _rollout_kernel


#: The default domain's kernel (what every batch of the paper's experiment runs).
_rollout_kernel = _rollout_kernel_for(DEFAULT_DOMAIN)


def _check_populations(
    name: str, populations: object, n_actions: int, check_values: bool = True,
    domain: DomainParameters = DEFAULT_DOMAIN,
) -> np.ndarray:
    if not isinstance(populations, np.ndarray) or populations.dtype != np.float32:
        raise ValueError(f"{name} must be a float32 numpy array, got {_describe(populations)}")
    n_rovers, n_obs = domain.rovers, domain.observations
    expected = (n_rovers, "P", n_obs, n_actions)
    shape = populations.shape
    if populations.ndim != 4 or shape[0] != n_rovers or shape[2:] != (n_obs, n_actions):
        raise ValueError(f"{name} must have shape {expected}, got {shape}")
    if shape[1] < 1:
        raise ValueError(f"{name} must hold at least one policy per rover, got shape {shape}")
    # A NaN or negative entry would make the sampler's choice meaningless, so refuse it here.
    if check_values and not (np.isfinite(populations).all() and populations.min() >= 0.0):
        raise ValueError(f"{name} must hold finite, non-negative probabilities")
    return _read_only(populations)


def _check_members(name: str, members: object, n_episodes: int, n_policies: int,
                   n_rovers: int = N_ROVERS) -> np.ndarray:
    if not isinstance(members, np.ndarray) or members.dtype != np.int64:
        raise ValueError(f"{name} must be an int64 numpy array, got {_describe(members)}")
    if members.shape != (n_episodes, n_rovers):
        raise ValueError(
            f"{name} must have shape (E, {n_rovers}) = {(n_episodes, n_rovers)}, "
            f"got {members.shape}"
        )
    # The kernel indexes without bounds checks, so an out-of-range member must stop here.
    if members.size and (members.min() < 0 or members.max() >= n_policies):
        raise ValueError(f"{name} must lie in 0..{n_policies - 1} (the population size)")
    return _read_only(members)


def _read_only(array: np.ndarray) -> np.ndarray:
    """A C-contiguous, read-only view (a copy only if not contiguous).

    Numba compiles one kernel per input flavour, and decoded batches arrive as read-only
    buffers while local callers pass writable arrays: presenting every input as read-only
    keeps it to one compiled (and cached) kernel, so no batch pays a surprise compile.
    """
    view = np.ascontiguousarray(array).view()
    view.flags.writeable = False
    return view


def _describe(value: object) -> str:
    if isinstance(value, np.ndarray):
        return f"{value.dtype} array of shape {value.shape}"
    return type(value).__name__


def rollout(
    move_populations: np.ndarray,
    target_populations: np.ndarray,
    move_members: np.ndarray,
    target_members: np.ndarray,
    seeds: np.ndarray,
    sensing: int,
    check_values: bool = True,
    *,
    domain: DomainParameters = DEFAULT_DOMAIN,
) -> Trajectories:
    """Play E episodes of the rover domain (method §1.4) and return their trajectories.

    move_populations:   float32[4, P, 80, 5], per rover P moving policies, a probability row
                        per observation (rows need not sum to 1; they are renormalised).
    target_populations: float32[4, P', 80, 4], the targeting policies likewise.
    move_members:       int64[E, 4], episode e's rover i moves with
                        ``move_populations[i, move_members[e, i]]``.
    target_members:     int64[E, 4], likewise for ``target_populations``.
    seeds:              uint64[E], the random stream of each episode.
    sensing:            a code from SENSING_MODES (see :func:`sensing_code`).

    check_values: False skips the scan of every probability for NaN or a negative (0.2 ms of
                        a 2.5 ms rollout), for populations this process made itself (the
                        coordinator's local rollouts); shapes, dtypes and members are checked.
    domain:             the domain's sizes (common/parameters.py); the shapes above are the
                        default's: in general 4 -> rovers, 80 -> observations, the target
                        policies' 4 -> target types (= rovers) and 100 -> steps.

    Returns Trajectories with obs, moves, targets uint8[E, 4, 100] and rewards uint8[E, 100].
    Raises ValueError on a bad shape, dtype, member index, probability or sensing code.
    """
    if isinstance(sensing, bool) or not isinstance(sensing, int | np.integer):
        raise ValueError(f"sensing must be an int code, got {type(sensing).__name__}")
    if int(sensing) not in SENSING_MODES.values():
        raise ValueError(f"sensing must be one of {SENSING_MODES}, got {sensing}")
    if not isinstance(seeds, np.ndarray) or seeds.dtype != np.uint64 or seeds.ndim != 1:
        raise ValueError(f"seeds must be a 1-D uint64 numpy array, got {_describe(seeds)}")
    n_episodes = seeds.shape[0]
    kernel = rollout_kernel(domain)
    move_populations = _check_populations(
        "move_populations", move_populations, N_MOVES, check_values, domain
    )
    target_populations = _check_populations(
        "target_populations", target_populations, domain.target_types, check_values, domain
    )
    move_members = _check_members(
        "move_members", move_members, n_episodes, move_populations.shape[1], domain.rovers
    )
    target_members = _check_members(
        "target_members", target_members, n_episodes, target_populations.shape[1], domain.rovers
    )

    shape = (n_episodes, domain.rovers, domain.steps)
    obs = np.empty(shape, dtype=np.uint8)
    moves = np.empty(shape, dtype=np.uint8)
    targets = np.empty(shape, dtype=np.uint8)
    rewards = np.empty((n_episodes, domain.steps), dtype=np.uint8)
    kernel(
        move_populations,
        target_populations,
        move_members,
        target_members,
        _read_only(seeds),
        int(sensing),
        obs,
        moves,
        targets,
        rewards,
    )
    return Trajectories(obs=obs, moves=moves, targets=targets, rewards=rewards)
