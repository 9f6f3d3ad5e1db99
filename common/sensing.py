"""What a rover senses: its targets and its observation index (method §1.2 and §1.3).

Small pure numba functions over scalars and tiny int64 arrays, used by the rollout kernel in
common/domain.py and tested one by one against tests/references/domain.py. None allocates, so the
kernel may call them inside its step loop.

Distances are Manhattan distances on the grid. A rover's "distances" argument is int64[4]:
``distances[j]`` is the distance from the rover to rover j (the entry for the rover itself is
never read). A ranking is int64[3]: rover indices, best first; target types 1/2/3 observe
ranking[0]/[1]/[2].

The comparisons here are close to coin flips for the branch predictor, and a mispredicted branch
costs more than all the arithmetic of a step, so the functions are written branch-free: sorts
compare packed keys ``distance * 4 + tie_breaker`` with min/max, and updates use selects
(common/portable_math.py: numba would lower ``a if c else b`` to a jump).
"""

from __future__ import annotations

import numba
import numpy as np

from bfc.common.constants import (
    GRID_COLS,
    GRID_ROWS,
    N_DISTANCE_BINS,
    N_POIS,
    N_QUADRANTS,
)
from bfc.common.portable_math import select


def _distance_bin_rule(distance: int) -> int:
    """method §1.2 as written; only used to fill DISTANCE_BINS at import."""
    if distance <= 1:
        return distance
    if distance <= 3:
        return 2
    if distance <= 7:
        return 3
    return 4


def distance_bin_table(max_distance: int) -> np.ndarray:
    """int64[max_distance + 1]: the bin of every distance 0..max_distance."""
    return np.array(
        [_distance_bin_rule(distance) for distance in range(max_distance + 1)], dtype=np.int64
    )


# The largest Manhattan distance on the default grid, and the bin of every distance
# 0..MAX_DISTANCE (a lookup instead of a chain of data-dependent branches).
MAX_DISTANCE = (GRID_ROWS - 1) + (GRID_COLS - 1)
DISTANCE_BINS = distance_bin_table(MAX_DISTANCE)
# Packed sort keys are distance * KEY_SCALE + tie_breaker, with tie_breaker < KEY_SCALE.
KEY_SCALE = 4


@numba.njit(cache=True, inline="always")
def manhattan(row_a: int, col_a: int, row_b: int, col_b: int) -> int:
    """Manhattan distance between cells (row_a, col_a) and (row_b, col_b)."""
    return abs(row_a - row_b) + abs(col_a - col_b)


@numba.njit(cache=True, inline="always")
def distance_bin(distance: int) -> int:
    """method §1.2 bin of a Manhattan distance: 0 -> 0, 1 -> 1, 2..3 -> 2, 4..7 -> 3, >= 8 -> 4."""
    return DISTANCE_BINS[min(distance, MAX_DISTANCE)]


@numba.njit(cache=True, inline="always")
def observation_index(target_type: int, quadrant: int, bin_index: int) -> int:
    """obs = target_type * 20 + quadrant * 5 + distance_bin (method §1.2), in 0..79."""
    return (target_type * N_QUADRANTS + quadrant) * N_DISTANCE_BINS + bin_index


@numba.njit(cache=True, inline="always")
def quadrant(
    my_row: int, my_col: int, target_row: int, target_col: int, u_top: float, u_left: float
) -> int:
    """quadrant = is_top + 2 * is_left of a target seen from (my_row, my_col) (method §1.2).

    ``u_top`` / ``u_left`` are the rover's coin draws; each decides its flag (``u < 0.5``) only
    when its coordinate is equal, and is ignored otherwise.
    """
    is_top = (target_row < my_row) | ((target_row == my_row) & (u_top < 0.5))
    is_left = (target_col < my_col) | ((target_col == my_col) & (u_left < 0.5))
    return int(is_top) + 2 * int(is_left)


@numba.njit(cache=True, inline="always")
def initial_published_previous(rover: int, out: np.ndarray) -> None:
    """Write the first-step list P of ``published`` sensing into out (int64[K], K = R - 1).

    method §1.3: P = [0, 1, 2] with the rover's own index replaced by 3; with R rovers,
    P = [0, ..., R - 2] with the rover's own index replaced by R - 1.
    """
    others = out.shape[0]
    for slot in range(others):
        out[slot] = others if slot == rover else slot


@numba.njit(cache=True, inline="always")
def initial_corrected_previous(rover: int, out: np.ndarray) -> None:
    """Write the t = 0 tie-break order of ``corrected`` sensing into out (int64[K], K = R - 1).

    It is the other rovers in index order.
    """
    slot = 0
    for other in range(out.shape[0] + 1):
        if other != rover:
            out[slot] = other
            slot += 1


@numba.njit(cache=True, inline="always")
def _sort3(key_a: int, key_b: int, key_c: int) -> tuple[int, int, int]:
    """Three distinct keys in increasing order, without branches."""
    low = min(key_a, min(key_b, key_c))
    high = max(key_a, max(key_b, key_c))
    return low, key_a + key_b + key_c - low - high, high


@numba.njit(cache=True, inline="always")
def published_ranking(
    rover: int, distances: np.ndarray, previous: np.ndarray, out: np.ndarray
) -> None:
    """One update of the ``published`` rover ranking (method §1.3 steps 2 to 4), into out.

    distances: int64[4] from this rover to every rover. previous: int64[3], the list P (may
    repeat). out: int64[3], receives L; it may be the same array as previous.
    """
    # Step 2: the other three in index order, stable-sorted by distance, i.e. sorted by the
    # key (distance, index); the index fits below KEY_SCALE.
    first = 1 if rover == 0 else 0
    second = first + 1 + (rover == first + 1)
    third = second + 1 + (rover == second + 1)
    key_0, key_1, key_2 = _sort3(
        distances[first] * KEY_SCALE + first,
        distances[second] * KEY_SCALE + second,
        distances[third] * KEY_SCALE + third,
    )
    rank_0, rank_1, rank_2 = key_0 % KEY_SCALE, key_1 % KEY_SCALE, key_2 % KEY_SCALE
    distance_0, distance_1 = key_0 // KEY_SCALE, key_1 // KEY_SCALE
    # Step 3, for x in reversed(P). distance_2 is never compared (slot 2 only receives slot 1's
    # entry and is dropped). P is read while L is built in locals, so out may alias previous.
    for position in range(2, -1, -1):
        candidate = previous[position]
        distance = distances[candidate]
        into_1 = distance <= distance_1
        # Compared with slot 0 as it stands now, per the docs/method.md text.
        into_0 = into_1 & (distance <= distance_0)
        # into_1 only: (x, d) -> slot 1, old slot 1 -> slot 2.
        # into_0 too:  then old slot 0 -> slot 1 and (x, d) -> slot 0.
        rank_2 = select(into_1, rank_1, rank_2)
        rank_1 = select(into_0, rank_0, select(into_1, candidate, rank_1))
        distance_1 = select(into_0, distance_0, select(into_1, distance, distance_1))
        rank_0 = select(into_0, candidate, rank_0)
        distance_0 = select(into_0, distance, distance_0)
    out[0] = rank_0
    out[1] = rank_1
    out[2] = rank_2


@numba.njit(cache=True, inline="always")
def corrected_ranking(
    rover: int, distances: np.ndarray, previous: np.ndarray, out: np.ndarray
) -> None:
    """The ``corrected`` ranking: a stable sort of the other three by distance, into out.

    Ties keep the order of previous (int64[3], a permutation of the other three), which already
    breaks its own ties by index from t = 0 on. out may be the same array as previous. rover is
    unused (previous already excludes it); it keeps the signature of published_ranking.
    """
    entry_0 = previous[0]
    entry_1 = previous[1]
    entry_2 = previous[2]
    # Tie-breaker = position in previous, so equal distances keep the previous order.
    key_0, key_1, key_2 = _sort3(
        distances[entry_0] * KEY_SCALE,
        distances[entry_1] * KEY_SCALE + 1,
        distances[entry_2] * KEY_SCALE + 2,
    )
    ranked_0 = previous[key_0 % KEY_SCALE]
    ranked_1 = previous[key_1 % KEY_SCALE]
    ranked_2 = previous[key_2 % KEY_SCALE]
    out[0] = ranked_0
    out[1] = ranked_1
    out[2] = ranked_2


@numba.njit(cache=True, inline="always")
def nearest_poi(poi_distances: np.ndarray, previous_slot: int) -> int:
    """The ``corrected`` POI target: the slot of the nearest POI.

    poi_distances: int64[4] from the rover to each POI slot. Ties keep previous_slot if it is
    still tied for nearest, else take the lowest slot; previous_slot = -1 means none (t = 0).
    """
    best_key = poi_distances[0] * KEY_SCALE
    for slot in range(1, N_POIS):
        best_key = min(best_key, poi_distances[slot] * KEY_SCALE + slot)
    best_slot = best_key % KEY_SCALE
    keep = (previous_slot >= 0) & (poi_distances[max(previous_slot, 0)] == best_key // KEY_SCALE)
    return select(keep, previous_slot, best_slot)


# --- the same rules for any number of rovers and POIs (domains other than method §1's) ----------
# Plain loops: these serve the non-default domains, where no size is known in advance. The
# default domain's kernel uses the branch-free forms above; tests check both against the
# reference.


@numba.njit(cache=True, inline="always")
def published_ranking_any(
    rover: int,
    distances: np.ndarray,
    previous: np.ndarray,
    out: np.ndarray,
    ranked: np.ndarray,
    ranked_distances: np.ndarray,
) -> None:
    """:func:`published_ranking` for K = R - 1 others (any R >= 2), into out (int64[K]).

    distances int64[R]; previous int64[K], the list P; ranked, ranked_distances int64[K] are
    scratch. method §1.3 with K slots: L = the others stable-sorted by distance; then for x in
    reversed(P), x bubbles up from slot K - 2: while d(x) <= D of the slot above the one it
    would take, it moves up one; slots it passes shift down by one and the old slot K - 1 is
    dropped (with K = 3: compare D[1], then D[0], exactly docs/method.md's two steps). Slot K - 1's
    distance is never compared; with K = 1 nothing is ever inserted.
    """
    others = out.shape[0]
    count = 0
    for other in range(others + 1):
        if other == rover:
            continue
        distance = distances[other]
        slot = count
        while slot > 0 and ranked_distances[slot - 1] > distance:  # stable: ties stay
            ranked[slot] = ranked[slot - 1]
            ranked_distances[slot] = ranked_distances[slot - 1]
            slot -= 1
        ranked[slot] = other
        ranked_distances[slot] = distance
        count += 1
    # P is read in full here, before out (which may alias it) is written.
    for position in range(others - 1, -1, -1):
        candidate = previous[position]
        distance = distances[candidate]
        slot = others - 1  # not inserted
        while slot > 0 and distance <= ranked_distances[slot - 1]:
            slot -= 1
        if slot < others - 1:
            for shifted in range(others - 1, slot, -1):
                ranked[shifted] = ranked[shifted - 1]
                ranked_distances[shifted] = ranked_distances[shifted - 1]
            ranked[slot] = candidate
            ranked_distances[slot] = distance
    for slot in range(others):
        out[slot] = ranked[slot]


@numba.njit(cache=True, inline="always")
def corrected_ranking_any(
    distances: np.ndarray,
    previous: np.ndarray,
    out: np.ndarray,
    ranked: np.ndarray,
    ranked_distances: np.ndarray,
) -> None:
    """:func:`corrected_ranking` for any K = R - 1: previous (int64[K], a permutation of the
    others) stable-sorted by distance, into out (may alias previous); ranked,
    ranked_distances int64[K] are scratch."""
    others = out.shape[0]
    for position in range(others):
        candidate = previous[position]
        distance = distances[candidate]
        slot = position
        while slot > 0 and ranked_distances[slot - 1] > distance:
            ranked[slot] = ranked[slot - 1]
            ranked_distances[slot] = ranked_distances[slot - 1]
            slot -= 1
        ranked[slot] = candidate
        ranked_distances[slot] = distance
    for slot in range(others):
        out[slot] = ranked[slot]


@numba.njit(cache=True, inline="always")
def nearest_poi_any(poi_distances: np.ndarray, previous_slot: int) -> int:
    """:func:`nearest_poi` for any number of POI slots (int64[P] distances)."""
    best_slot = 0
    for slot in range(1, poi_distances.shape[0]):
        if poi_distances[slot] < poi_distances[best_slot]:
            best_slot = slot
    if previous_slot >= 0 and poi_distances[previous_slot] == poi_distances[best_slot]:
        return previous_slot
    return best_slot
