"""Slow reference of the rover domain: method §1 transcribed step by step in plain Python.

No numba and no numpy arithmetic: cells are (row, col) tuples of ints, lists hold everything,
and each rule is written the way method §1 (and the random-stream contract in common/domain.py's
docstring) states it. common/domain.py must equal this bit for bit.

Every function whose rule depends on a size takes ``domain`` (common/parameters.py), method §1's
by default: R rovers, P POI slots, D = 4 R + P draws per step, a rows x cols grid.
"""

from __future__ import annotations

import numpy as np

from bfc.common.parameters import DEFAULT_DOMAIN, DomainParameters
from bfc.common.rng import uniform_reference
from bfc.common.trajectories import Trajectories

ROWS = 10
COLS = 10
N_ROVERS = 4
N_POIS = 4
N_STEPS = 100
START = (5, 5)
LEFT, RIGHT, UP, DOWN, STAY = 0, 1, 2, 3, 4
MOVE_DELTAS = {LEFT: (0, -1), RIGHT: (0, 1), UP: (-1, 0), DOWN: (1, 0), STAY: (0, 0)}

Cell = tuple[int, int]


# --- the random stream ------------------------------------------------------------------------


def initial_poi_draw(slot: int) -> int:
    """Stream index of the initial cell of POI slot ``slot``."""
    return slot


def step_draw(step: int, k: int, domain: DomainParameters = DEFAULT_DOMAIN) -> int:
    """Stream index of draw k (0..D-1; 0..19 in docs/method.md) of step ``step``."""
    draws_per_step = 4 * domain.rovers + domain.pois
    return domain.pois + step * draws_per_step + k


def coin_top_draw(step: int, rover: int, domain: DomainParameters = DEFAULT_DOMAIN) -> int:
    return step_draw(step, 4 * rover + 0, domain)


def coin_left_draw(step: int, rover: int, domain: DomainParameters = DEFAULT_DOMAIN) -> int:
    return step_draw(step, 4 * rover + 1, domain)


def move_draw(step: int, rover: int, domain: DomainParameters = DEFAULT_DOMAIN) -> int:
    return step_draw(step, 4 * rover + 2, domain)


def target_draw(step: int, rover: int, domain: DomainParameters = DEFAULT_DOMAIN) -> int:
    return step_draw(step, 4 * rover + 3, domain)


def respawn_draw(step: int, slot: int, domain: DomainParameters = DEFAULT_DOMAIN) -> int:
    return step_draw(step, 4 * domain.rovers + slot, domain)


def cell_from_uniform(u: float, domain: DomainParameters = DEFAULT_DOMAIN) -> Cell:
    cell = int(u * (domain.grid_rows * domain.grid_cols))
    return (cell // domain.grid_cols, cell % domain.grid_cols)


# --- small rules ------------------------------------------------------------------------------


def manhattan(a: Cell, b: Cell) -> int:
    return abs(a[0] - b[0]) + abs(a[1] - b[1])


def distance_bin(d: int) -> int:
    if d == 0:
        return 0
    if d == 1:
        return 1
    if 2 <= d <= 3:
        return 2
    if 4 <= d <= 7:
        return 3
    return 4


def observation_index(target_type: int, quadrant_value: int, bin_value: int) -> int:
    return target_type * 20 + quadrant_value * 5 + bin_value


def quadrant(my: Cell, target: Cell, u_top: float, u_left: float) -> int:
    if target[0] == my[0]:
        is_top = u_top < 0.5
    else:
        is_top = target[0] < my[0]
    if target[1] == my[1]:
        is_left = u_left < 0.5
    else:
        is_left = target[1] < my[1]
    return int(is_top) + 2 * int(is_left)


def valid_moves(cell: Cell, domain: DomainParameters = DEFAULT_DOMAIN) -> list[int]:
    moves = []
    for move in [LEFT, RIGHT, UP, DOWN, STAY]:
        row = cell[0] + MOVE_DELTAS[move][0]
        col = cell[1] + MOVE_DELTAS[move][1]
        if 0 <= row < domain.grid_rows and 0 <= col < domain.grid_cols:
            moves.append(move)
    return moves


def apply_move(cell: Cell, move: int) -> Cell:
    return (cell[0] + MOVE_DELTAS[move][0], cell[1] + MOVE_DELTAS[move][1])


def sample_categorical(probabilities: list[float], allowed: list[int], u: float) -> int:
    """The sampling rule of the brief: allowed is a list of action indices in increasing order."""
    total = 0.0
    for a in allowed:
        total += probabilities[a]
    if total <= 0:
        return allowed[int(u * len(allowed))]
    threshold = u * total
    cumulative = 0.0
    for a in allowed:
        cumulative += probabilities[a]
        if cumulative > threshold:
            return a
    positive = [a for a in allowed if probabilities[a] > 0]
    return positive[-1]


# --- sensing ----------------------------------------------------------------------------------


def initial_published_previous(i: int, rovers: int = N_ROVERS) -> list[int]:
    """P = [0, 1, .., R - 2] with i replaced by R - 1 ([0, 1, 2] and 3 in docs/method.md)."""
    previous = list(range(rovers - 1))
    for slot in range(rovers - 1):
        if previous[slot] == i:
            previous[slot] = rovers - 1
    return previous


def published_ranking(i: int, positions: list[Cell], previous: list[int]) -> list[int]:
    """method §1.3 ``published`` steps 2 to 4; returns the new L (which is also the next P).

    With K = R - 1 others (K = 3 in method §1.2): x is compared with D[K - 2] first; if
    d <= D[K - 2]
    it takes slot K - 2 (the old entry moves to slot K - 1, the old slot K - 1 is dropped),
    then the same with the slot above, while d <= D of it. With K = 3 that is docs/method.md's "if
    d <= D[1] ... then if also d <= D[0]". The rovers are the positions' count.
    """
    rovers = len(positions)
    others = [j for j in range(rovers) if j != i]
    ranked = sorted(others, key=lambda j: manhattan(positions[i], positions[j]))  # stable
    L = list(ranked)
    D = [manhattan(positions[i], positions[j]) for j in L]
    K = len(L)
    for x in reversed(previous):
        d = manhattan(positions[i], positions[x])
        slot = K - 1  # where x stands: outside the compared slots until it moves up
        while slot >= 1 and d <= D[slot - 1]:
            # x moves up from slot to slot - 1, and the entry there down into slot (at the
            # first move, into slot K - 1, whose old entry is dropped).
            L[slot], D[slot] = L[slot - 1], D[slot - 1]
            L[slot - 1], D[slot - 1] = x, d
            slot -= 1
    return L


def initial_corrected_previous(i: int, rovers: int = N_ROVERS) -> list[int]:
    return [j for j in range(rovers) if j != i]


def corrected_ranking(i: int, positions: list[Cell], previous: list[int]) -> list[int]:
    others = [j for j in range(len(positions)) if j != i]

    def key(j: int) -> tuple[int, int, int]:
        return (manhattan(positions[i], positions[j]), previous.index(j), j)

    return sorted(others, key=key)


def nearest_poi(my: Cell, pois: list[Cell], previous_slot: int | None) -> int:
    distances = [manhattan(my, poi) for poi in pois]
    nearest = min(distances)
    if previous_slot is not None and distances[previous_slot] == nearest:
        return previous_slot
    return distances.index(nearest)


def resolve_captures(
    rovers: list[Cell], pois: list[Cell], seed: int, step: int,
    domain: DomainParameters = DEFAULT_DOMAIN,
) -> tuple[int, list[Cell]]:
    """method §1.4 step 3 (2 = domain.coupling rovers capture). Returns (r_t, the POIs after
    respawns)."""
    pois = list(pois)
    reward = 0
    for slot in range(len(pois)):
        on_cell = sum(1 for rover in rovers if rover == pois[slot])
        if on_cell >= domain.coupling:
            reward += 1
            draw = respawn_draw(step, slot, domain)
            pois[slot] = cell_from_uniform(uniform_reference(seed, draw), domain)
    return reward, pois


# --- one episode ------------------------------------------------------------------------------


def rollout_episode(
    move_tables: list[list[list[float]]],
    target_tables: list[list[list[float]]],
    seed: int,
    sensing: str,
    domain: DomainParameters = DEFAULT_DOMAIN,
) -> tuple[list[list[int]], list[list[int]], list[list[int]], list[int]]:
    """One episode. move_tables[i][o] is rover i's 5 move probabilities for observation o;
    target_tables[i][o] its 4 (R) target-type probabilities. Returns obs[i][t], moves[i][t],
    targets[i][t] and rewards[t]."""
    assert sensing in ("published", "corrected")
    rovers = domain.rovers

    def u(index: int) -> float:
        return uniform_reference(seed, index)

    pois = [cell_from_uniform(u(initial_poi_draw(j)), domain) for j in range(domain.pois)]
    start = (domain.grid_rows // 2, domain.grid_cols // 2)
    positions = [start for _ in range(rovers)]
    target_types = [0 for _ in range(rovers)]
    if sensing == "published":
        previous_rankings = [initial_published_previous(i, rovers) for i in range(rovers)]
    else:
        previous_rankings = [initial_corrected_previous(i, rovers) for i in range(rovers)]
    previous_poi: list[int | None] = [None for _ in range(rovers)]

    obs = [[] for _ in range(rovers)]
    moves = [[] for _ in range(rovers)]
    targets = [[] for _ in range(rovers)]
    rewards = []

    for t in range(domain.steps):
        # 1. Sense, all rovers from the positions at the start of the step.
        step_obs = []
        for i in range(rovers):
            if sensing == "published":
                ranking = published_ranking(i, positions, previous_rankings[i])
                poi_slot = domain.pois - 1
            else:
                ranking = corrected_ranking(i, positions, previous_rankings[i])
                poi_slot = nearest_poi(positions[i], pois, previous_poi[i])
                previous_poi[i] = poi_slot
            previous_rankings[i] = ranking
            if target_types[i] == 0:
                target = pois[poi_slot]
            else:
                target = positions[ranking[target_types[i] - 1]]
            u_top = u(coin_top_draw(t, i, domain))
            u_left = u(coin_left_draw(t, i, domain))
            q = quadrant(positions[i], target, u_top, u_left)
            b = distance_bin(manhattan(positions[i], target))
            step_obs.append(observation_index(target_types[i], q, b))

        # 2. Act.
        new_positions = list(positions)
        for i in range(rovers):
            o = step_obs[i]
            move = sample_categorical(
                move_tables[i][o], valid_moves(positions[i], domain), u(move_draw(t, i, domain))
            )
            target_type = sample_categorical(
                target_tables[i][o], list(range(rovers)), u(target_draw(t, i, domain))
            )
            obs[i].append(o)
            moves[i].append(move)
            targets[i].append(target_type)
            target_types[i] = target_type
            new_positions[i] = apply_move(positions[i], move)
        positions = new_positions

        # 3. Capture.
        reward, pois = resolve_captures(positions, pois, seed, t, domain)
        rewards.append(reward)

    return obs, moves, targets, rewards


def rollout_reference(
    move_populations: np.ndarray,
    target_populations: np.ndarray,
    move_members: np.ndarray,
    target_members: np.ndarray,
    seeds: np.ndarray,
    sensing: str,
    domain: DomainParameters = DEFAULT_DOMAIN,
) -> Trajectories:
    """Same arguments as bfc.common.domain.rollout, but sensing by name; numpy only at the edges."""
    n_episodes = len(seeds)
    rovers, steps = domain.rovers, domain.steps
    obs = np.zeros((n_episodes, rovers, steps), dtype=np.uint8)
    moves = np.zeros((n_episodes, rovers, steps), dtype=np.uint8)
    targets = np.zeros((n_episodes, rovers, steps), dtype=np.uint8)
    rewards = np.zeros((n_episodes, steps), dtype=np.uint8)
    for e in range(n_episodes):
        # tolist() turns float32 entries into the Python floats (doubles) of the same value.
        move_tables = [
            move_populations[i, int(move_members[e, i])].tolist() for i in range(rovers)
        ]
        target_tables = [
            target_populations[i, int(target_members[e, i])].tolist() for i in range(rovers)
        ]
        episode = rollout_episode(move_tables, target_tables, int(seeds[e]), sensing, domain)
        obs[e], moves[e], targets[e], rewards[e] = (np.array(part) for part in episode)
    return Trajectories(obs=obs, moves=moves, targets=targets, rewards=rewards)
