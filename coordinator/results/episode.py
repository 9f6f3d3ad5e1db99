"""One episode stepped in plain Python, keeping what a picture needs (for replays).

The rollout kernel (bfc.common.domain) returns only obs, moves, targets and rewards; a replay also
needs where the rovers and the POIs were, what each rover was heading for and which POI was
captured when. This module steps method §1 one step at a time, as tests/references/domain.py does,
and records all of that. tests/results/test_replays.py checks that its obs, moves, targets
and rewards equal the kernel's bit for bit on random policies, so a drawn episode is the
episode that ran.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from bfc.common.rng import uniform_reference

ROWS = COLS = 10
N_ROVERS = 4
N_POIS = 4
N_STEPS = 100
START = (5, 5)
_DELTAS = ((0, -1), (0, 1), (-1, 0), (1, 0), (0, 0))  # left, right, up, down, stay

Cell = tuple[int, int]


@dataclass
class Episode:
    """Everything of one episode, step by step (t = 0 .. 99 after the initial state).

    ``rovers[t]`` / ``pois[t]``: cells at the start of step t (``rovers[100]`` the end);
    ``targets[t][i]``: rover i's target type during step t's sensing (0 POI, 1-3 k-th rover);
    ``aims[t][i]``: the cell it was sensing; ``captures[t]``: (slot, cell) of POIs captured at
    the end of step t; ``rewards[t]``: their number."""

    sensing: str
    seed: int
    rovers: list[list[Cell]] = field(default_factory=list)
    pois: list[list[Cell]] = field(default_factory=list)
    targets: list[list[int]] = field(default_factory=list)
    aims: list[list[Cell]] = field(default_factory=list)
    obs: list[list[int]] = field(default_factory=list)
    moves: list[list[int]] = field(default_factory=list)
    chosen: list[list[int]] = field(default_factory=list)  #: target types chosen at step t
    captures: list[list[tuple[int, Cell]]] = field(default_factory=list)
    rewards: list[int] = field(default_factory=list)

    @property
    def score(self) -> int:
        """G, the team score: POIs captured in the episode."""
        return sum(self.rewards)

    def as_json(self) -> dict:
        """Plain lists for the HTML page's animation."""
        return {
            "sensing": self.sensing, "seed": str(self.seed), "score": self.score,
            "rovers": self.rovers, "pois": self.pois, "targets": self.targets,
            "aims": self.aims, "captures": self.captures, "rewards": self.rewards,
        }


def _cell(u: float) -> Cell:
    cell = int(u * 100)
    return (cell // 10, cell % 10)


def _manhattan(a: Cell, b: Cell) -> int:
    return abs(a[0] - b[0]) + abs(a[1] - b[1])


def _bin(d: int) -> int:
    return 0 if d == 0 else 1 if d == 1 else 2 if d <= 3 else 3 if d <= 7 else 4


def _sample(probabilities: list[float], allowed: list[int], u: float) -> int:
    total = 0.0
    for a in allowed:
        total += probabilities[a]
    if total <= 0:
        return allowed[int(u * len(allowed))]
    threshold, cumulative = u * total, 0.0
    for a in allowed:
        cumulative += probabilities[a]
        if cumulative > threshold:
            return a
    return [a for a in allowed if probabilities[a] > 0][-1]


def _published_ranking(i: int, positions: list[Cell], previous: list[int]) -> list[int]:
    others = [j for j in range(N_ROVERS) if j != i]
    ranked = sorted(others, key=lambda j: _manhattan(positions[i], positions[j]))
    L = list(ranked)
    D = [_manhattan(positions[i], positions[j]) for j in L]
    for x in reversed(previous):
        d = _manhattan(positions[i], positions[x])
        if d <= D[1]:
            L[2], D[2] = L[1], D[1]
            L[1], D[1] = x, d
            if d <= D[0]:
                L[1], D[1] = L[0], D[0]
                L[0], D[0] = x, d
    return L


def _corrected_ranking(i: int, positions: list[Cell], previous: list[int]) -> list[int]:
    others = [j for j in range(N_ROVERS) if j != i]
    return sorted(others, key=lambda j: (_manhattan(positions[i], positions[j]),
                                         previous.index(j), j))


def _nearest_poi(my: Cell, pois: list[Cell], previous_slot: int | None) -> int:
    distances = [_manhattan(my, poi) for poi in pois]
    nearest = min(distances)
    if previous_slot is not None and distances[previous_slot] == nearest:
        return previous_slot
    return distances.index(nearest)


def step_episode(move_tables: list, target_tables: list, seed: int, sensing: str) -> Episode:
    """One episode of the team whose rover i has move_tables[i][o] (5 probabilities) and
    target_tables[i][o] (4), under ``sensing`` ("published" or "corrected")."""
    if sensing not in ("published", "corrected"):
        raise ValueError(f"unknown sensing {sensing!r}")

    def u(index: int) -> float:
        return uniform_reference(seed, index)

    episode = Episode(sensing, seed)
    pois = [_cell(u(j)) for j in range(N_POIS)]
    positions = [START] * N_ROVERS
    target_types = [0] * N_ROVERS
    if sensing == "published":
        previous = [[3 if x == i else x for x in (0, 1, 2)] for i in range(N_ROVERS)]
    else:
        previous = [[j for j in range(N_ROVERS) if j != i] for i in range(N_ROVERS)]
    previous_poi: list[int | None] = [None] * N_ROVERS
    for t in range(N_STEPS):
        episode.rovers.append(list(positions))
        episode.pois.append(list(pois))
        episode.targets.append(list(target_types))
        draw = 4 + t * 20
        step_obs, aims = [], []
        for i in range(N_ROVERS):
            if sensing == "published":
                ranking, slot = _published_ranking(i, positions, previous[i]), 3
            else:
                ranking = _corrected_ranking(i, positions, previous[i])
                slot = previous_poi[i] = _nearest_poi(positions[i], pois, previous_poi[i])
            previous[i] = ranking
            aim = pois[slot] if target_types[i] == 0 else positions[ranking[target_types[i] - 1]]
            my = positions[i]
            top = u(draw + 4 * i) < 0.5 if aim[0] == my[0] else aim[0] < my[0]
            left = u(draw + 4 * i + 1) < 0.5 if aim[1] == my[1] else aim[1] < my[1]
            quadrant = int(top) + 2 * int(left)
            step_obs.append(target_types[i] * 20 + quadrant * 5 + _bin(_manhattan(my, aim)))
            aims.append(aim)
        episode.aims.append(aims)
        episode.obs.append(step_obs)
        new_positions, moves, chosen = list(positions), [], []
        for i in range(N_ROVERS):
            row, col = positions[i]
            allowed = [m for m, (dr, dc) in enumerate(_DELTAS)
                       if 0 <= row + dr < ROWS and 0 <= col + dc < COLS]
            move = _sample(move_tables[i][step_obs[i]], allowed, u(draw + 4 * i + 2))
            target_types[i] = _sample(target_tables[i][step_obs[i]], [0, 1, 2, 3],
                                      u(draw + 4 * i + 3))
            moves.append(move)
            chosen.append(target_types[i])
            new_positions[i] = (row + _DELTAS[move][0], col + _DELTAS[move][1])
        positions = new_positions
        episode.moves.append(moves)
        episode.chosen.append(chosen)
        captured = []
        for slot in range(N_POIS):
            if sum(1 for rover in positions if rover == pois[slot]) >= 2:
                captured.append((slot, pois[slot]))
                pois[slot] = _cell(u(draw + 16 + slot))
        episode.captures.append(captured)
        episode.rewards.append(len(captured))
    episode.rovers.append(list(positions))
    episode.pois.append(list(pois))
    return episode
