"""The rover domain (method §1): hand-built cases for every rule, the fast kernel against the slow
reference in tests/references/domain.py bit for bit, and whole-domain sanity checks."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import tests.references.domain as reference
from bfc.common import domain, sensing
from bfc.common.errors import UnknownSensingError
from bfc.common.rng import uniform_reference
from bfc.common.trajectories import Trajectories
from tests.support.examples import examples

QUICK = examples(200)
MODES = list(domain.SENSING_MODES)
Cell = tuple[int, int]


# --- adapters: the fast njit helpers behind the reference helpers' signatures -----------------


def _distances(me: Cell, cells: list[Cell]) -> np.ndarray:
    return np.array([reference.manhattan(me, cell) for cell in cells], dtype=np.int64)


def fast_published(i: int, positions: list[Cell], previous: list[int]) -> list[int]:
    out = np.empty(3, dtype=np.int64)
    sensing.published_ranking(
        i, _distances(positions[i], positions), np.array(previous, dtype=np.int64), out
    )
    return out.tolist()


def fast_corrected(i: int, positions: list[Cell], previous: list[int]) -> list[int]:
    out = np.empty(3, dtype=np.int64)
    sensing.corrected_ranking(
        i, _distances(positions[i], positions), np.array(previous, dtype=np.int64), out
    )
    return out.tolist()


def fast_nearest_poi(my: Cell, pois: list[Cell], previous_slot: int | None) -> int:
    previous = -1 if previous_slot is None else previous_slot
    return int(sensing.nearest_poi(_distances(my, pois), previous))


def fast_sample(probabilities: list[float], allowed: list[int], u: float) -> int:
    mask = sum(1 << action for action in allowed)
    row = np.array(probabilities, dtype=np.float32)
    return int(domain.sample_categorical(row, len(probabilities), mask, u))


def fast_valid_moves(cell: Cell) -> list[int]:
    mask = domain.valid_move_mask(cell[0], cell[1])
    return [move for move in range(5) if (mask >> move) & 1]


def fast_resolve(
    rovers: list[Cell], pois: list[Cell], seed: int, step: int
) -> tuple[int, list[Cell]]:
    rover_row = np.array([cell[0] for cell in rovers], dtype=np.int64)
    rover_col = np.array([cell[1] for cell in rovers], dtype=np.int64)
    poi_row = np.array([cell[0] for cell in pois], dtype=np.int64)
    poi_col = np.array([cell[1] for cell in pois], dtype=np.int64)
    reward = domain.resolve_captures(rover_row, rover_col, poi_row, poi_col, np.uint64(seed), step)
    return int(reward), list(zip(poi_row.tolist(), poi_col.tolist(), strict=True))


def fast_quadrant(my: Cell, target: Cell, u_top: float, u_left: float) -> int:
    return int(sensing.quadrant(my[0], my[1], target[0], target[1], u_top, u_left))


def fast_obs(target_type: int, quadrant_value: int, bin_value: int) -> int:
    return int(sensing.observation_index(target_type, quadrant_value, bin_value))


IMPLEMENTATIONS = {
    "fast": {
        "published": fast_published,
        "corrected": fast_corrected,
        "nearest_poi": fast_nearest_poi,
        "sample": fast_sample,
        "valid_moves": fast_valid_moves,
        "resolve": fast_resolve,
        "quadrant": fast_quadrant,
        "distance_bin": lambda d: int(sensing.distance_bin(d)),
        "obs": fast_obs,
    },
    "reference": {
        "published": reference.published_ranking,
        "corrected": reference.corrected_ranking,
        "nearest_poi": reference.nearest_poi,
        "sample": reference.sample_categorical,
        "valid_moves": reference.valid_moves,
        "resolve": reference.resolve_captures,
        "quadrant": reference.quadrant,
        "distance_bin": reference.distance_bin,
        "obs": reference.observation_index,
    },
}


@pytest.fixture(params=sorted(IMPLEMENTATIONS))
def impl(request: pytest.FixtureRequest) -> dict[str, Callable]:
    return IMPLEMENTATIONS[request.param]


# --- policy tables and batches ------------------------------------------------------------------


def uniform_tables(policies: int = 1) -> tuple[np.ndarray, np.ndarray]:
    moves = np.full((4, policies, 80, 5), 0.2, dtype=np.float32)
    targets = np.full((4, policies, 80, 4), 0.25, dtype=np.float32)
    return moves, targets


def awkward_tables(rng: np.random.Generator, policies: int) -> tuple[np.ndarray, np.ndarray]:
    """Dirichlet tables with exact zeros, one-hot rows, all-zero rows and edge-seeking rows."""
    tables = []
    for n_actions in (5, 4):
        table = rng.dirichlet(np.full(n_actions, 0.5), size=(4, policies, 80))
        table[rng.random(table.shape) < 0.3] = 0.0
        rows = rng.random((4, policies, 80))
        one_hot = np.eye(n_actions)[rng.integers(0, n_actions, (4, policies, 80))]
        table[rows < 0.2] = one_hot[rows < 0.2]
        table[(rows >= 0.2) & (rows < 0.3)] = 0.0
        tables.append(table.astype(np.float32))
    moves, targets = tables
    # Policy 0 of every rover pushes into the top-left corner, so off-grid mass is common.
    moves[:, 0] = 0.0
    moves[:, 0, np.arange(80), rng.choice([0, 2], 80)] = 1.0  # one-hot LEFT or UP
    return moves, targets


def random_batch(
    rng: np.random.Generator, policies: int, episodes: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    move_members = rng.integers(0, policies, (episodes, 4)).astype(np.int64)
    target_members = rng.integers(0, policies, (episodes, 4)).astype(np.int64)
    seeds = rng.integers(0, 2**64 - 1, episodes, dtype=np.uint64, endpoint=True)
    return move_members, target_members, seeds


def assert_same(fast: Trajectories, slow: Trajectories) -> None:
    for field in ("obs", "moves", "targets", "rewards"):
        a, b = getattr(fast, field), getattr(slow, field)
        assert a.dtype == b.dtype == np.uint8, field
        assert a.shape == b.shape, field
        mismatches = np.argwhere(a != b)
        assert mismatches.size == 0, f"{field} differs first at {mismatches[0].tolist()}"


# --- the API ------------------------------------------------------------------------------------


def test_sensing_registry() -> None:
    assert domain.SENSING_MODES == {"published": 0, "corrected": 1}
    for name, code in domain.SENSING_MODES.items():
        assert domain.sensing_code(name) == code
    with pytest.raises(UnknownSensingError, match="corrected, published"):
        domain.sensing_code("exact")


def test_output_shapes_and_dtypes() -> None:
    moves, targets = uniform_tables(3)
    rng = np.random.default_rng(0)
    move_members, target_members, seeds = random_batch(rng, 3, 7)
    result = domain.rollout(moves, targets, move_members, target_members, seeds, 0)
    assert result.obs.shape == result.moves.shape == result.targets.shape == (7, 4, 100)
    assert result.rewards.shape == (7, 100)
    assert {a.dtype for a in (result.obs, result.moves, result.targets, result.rewards)} == {
        np.dtype(np.uint8)
    }
    assert result.obs.max() < 80 and result.moves.max() < 5 and result.targets.max() < 4
    empty = np.zeros((0, 4), dtype=np.int64)
    none = domain.rollout(moves, targets, empty, empty, np.zeros(0, np.uint64), 1)
    assert none.obs.shape == (0, 4, 100) and none.rewards.shape == (0, 100)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda a: {**a, "move_populations": a["move_populations"].astype(np.float64)}, "float32"),
        (lambda a: {**a, "target_populations": a["target_populations"][..., :3]}, "shape"),
        (lambda a: {**a, "move_populations": a["move_populations"][:3]}, "shape"),
        (lambda a: {**a, "move_members": a["move_members"].astype(np.int32)}, "int64"),
        (lambda a: {**a, "target_members": a["target_members"][:, :3]}, "shape"),
        (lambda a: {**a, "move_members": a["move_members"] + 2}, "0..1"),
        (lambda a: {**a, "target_members": a["target_members"] - 2}, "0..1"),
        (lambda a: {**a, "seeds": a["seeds"].astype(np.int64)}, "uint64"),
        (lambda a: {**a, "seeds": a["seeds"][:2]}, "shape"),
        (lambda a: {**a, "sensing": 2}, "sensing"),
        (lambda a: {**a, "sensing": "published"}, "sensing"),
        (lambda a: {**a, "move_populations": -a["move_populations"]}, "non-negative"),
        (lambda a: {**a, "target_populations": a["target_populations"] * np.nan}, "finite"),
    ],
    ids=[
        "move-dtype",
        "target-actions",
        "rovers",
        "member-dtype",
        "member-shape",
        "member-too-big",
        "member-negative",
        "seed-dtype",
        "seed-count",
        "sensing-code",
        "sensing-name",
        "negative-probability",
        "nan-probability",
    ],
)
def test_rollout_rejects_bad_input(change: Callable[[dict], dict], message: str) -> None:
    moves, targets = uniform_tables(2)
    good = {
        "move_populations": moves,
        "target_populations": targets,
        "move_members": np.zeros((3, 4), dtype=np.int64),
        "target_members": np.ones((3, 4), dtype=np.int64),
        "seeds": np.arange(3, dtype=np.uint64),
        "sensing": 0,
    }
    domain.rollout(**good)
    with pytest.raises(ValueError, match=message):
        domain.rollout(**change(good))


# --- small rules, by hand, for both implementations ---------------------------------------------


def test_distance_bins_and_observation_index(impl: dict[str, Callable]) -> None:
    bins = {0: 0, 1: 1, 2: 2, 3: 2, 4: 3, 5: 3, 7: 3, 8: 4, 9: 4, 17: 4, 18: 4}
    for distance, expected in bins.items():
        assert impl["distance_bin"](distance) == expected, distance
    cases = {(0, 0, 0): 0, (0, 0, 4): 4, (0, 3, 0): 15, (1, 2, 3): 33, (2, 1, 0): 45, (3, 3, 4): 79}
    for (target_type, quadrant_value, bin_value), expected in cases.items():
        assert impl["obs"](target_type, quadrant_value, bin_value) == expected


def test_quadrant_and_coin_flips(impl: dict[str, Callable]) -> None:
    quadrant = impl["quadrant"]
    me = (5, 5)
    # Strict comparisons ignore the coins; 0.3 / 0.7 would flip them if they were read.
    for u_top, u_left in [(0.3, 0.3), (0.7, 0.7)]:
        assert quadrant(me, (3, 7), u_top, u_left) == 1  # above, right
        assert quadrant(me, (7, 3), u_top, u_left) == 2  # below, left
        assert quadrant(me, (3, 3), u_top, u_left) == 3  # above, left
        assert quadrant(me, (7, 7), u_top, u_left) == 0  # below, right
    # Equal row: is_top is the coin u_top < 0.5; equal column: is_left is u_left < 0.5.
    assert quadrant(me, (5, 7), 0.2, 0.9) == 1
    assert quadrant(me, (5, 7), 0.7, 0.1) == 0
    assert quadrant(me, (3, 5), 0.9, 0.1) == 3
    assert quadrant(me, (3, 5), 0.1, 0.9) == 1
    assert quadrant(me, (5, 5), 0.5, 0.5) == 0  # the coin is u < 0.5, so 0.5 is "no"
    # Same cell: all four quadrants, chosen by the two coins.
    seen = {quadrant(me, me, u_top, u_left) for u_top in (0.1, 0.9) for u_left in (0.1, 0.9)}
    assert seen == {0, 1, 2, 3}


def test_valid_moves(impl: dict[str, Callable]) -> None:
    valid_moves = impl["valid_moves"]
    assert valid_moves((5, 5)) == [0, 1, 2, 3, 4]
    assert valid_moves((0, 0)) == [1, 3, 4]  # no LEFT, no UP
    assert valid_moves((9, 9)) == [0, 2, 4]  # no RIGHT, no DOWN
    assert valid_moves((0, 9)) == [0, 3, 4]
    assert valid_moves((9, 0)) == [1, 2, 4]
    assert valid_moves((4, 0)) == [1, 2, 3, 4]
    assert valid_moves((9, 4)) == [0, 1, 2, 4]


def test_sampling_renormalises_over_valid_moves(impl: dict[str, Callable]) -> None:
    sample = impl["sample"]
    corner = [1, 3, 4]  # valid moves at (0, 0)
    # All mass on the off-grid moves: total 0, so uniform over RIGHT, DOWN, STAY by int(3u).
    off_grid = [0.5, 0.0, 0.5, 0.0, 0.0]
    assert [sample(off_grid, corner, u) for u in (0.0, 0.3, 0.34, 0.6, 0.67, 0.99)] == [
        1,
        1,
        3,
        3,
        4,
        4,
    ]
    # Off-grid mass dropped: RIGHT and DOWN share the valid total 0.5; STAY has 0.
    spread = [0.25, 0.25, 0.25, 0.25, 0.0]
    assert sample(spread, corner, 0.0) == 1
    assert sample(spread, corner, 0.49) == 1
    assert sample(spread, corner, 0.5) == 3  # cumulative must exceed the threshold
    assert sample(spread, corner, 0.999) == 3
    # Frequencies on an even grid of u: the three valid moves get 1/3 each.
    equal_valid = [0.1, 0.2, 0.3, 0.2, 0.2]
    grid = [(k + 0.5) / 3000 for k in range(3000)]
    counts = np.bincount([sample(equal_valid, corner, u) for u in grid], minlength=5)
    assert counts[0] == counts[2] == 0
    assert np.allclose(counts[[1, 3, 4]] / 3000, 1 / 3, atol=1e-3)
    # One-hot rows always give their action.
    assert {sample([0, 0, 0, 1, 0], [0, 1, 2, 3, 4], u) for u in (0.0, 0.5, 0.99)} == {3}


def test_sampling_targets_and_fallbacks(impl: dict[str, Callable]) -> None:
    sample = impl["sample"]
    every = [0, 1, 2, 3]
    assert sample([0.25, 0.25, 0.25, 0.25], every, 0.74) == 2
    assert sample([0.0, 0.0, 0.0, 0.0], every, 0.6) == 2  # int(0.6 * 4)
    assert sample([0.0, 0.0, 0.0, 0.0], every, 0.0) == 0
    # u = 1 (never drawn, but it is the rounding limit): nothing exceeds the threshold, so the
    # last allowed action with positive probability, not the trailing zero ones.
    assert sample([0.3, 0.7, 0.0, 0.0], every, 1.0) == 1


def test_capture_needs_two_rovers(impl: dict[str, Callable]) -> None:
    resolve = impl["resolve"]
    pois = [(2, 2), (7, 1), (0, 9), (4, 4)]
    alone = [(2, 2), (5, 5), (5, 5), (9, 9)]  # one rover on slot 0; two rovers on no POI
    assert resolve(alone, pois, 123, 0) == (0, pois)
    # All four on one POI is still one capture.
    crowd = [(4, 4)] * 4
    reward, after = resolve(crowd, pois, 123, 0)
    assert reward == 1 and after[:3] == pois[:3]


def test_capture_respawns_in_the_same_slot(impl: dict[str, Callable]) -> None:
    resolve = impl["resolve"]
    seed, step = 98765, 42
    pois = [(2, 2), (7, 1), (0, 9), (4, 4)]
    rovers = [(0, 9), (3, 3), (0, 9), (8, 8)]
    reward, after = resolve(rovers, pois, seed, step)
    draw = uniform_reference(seed, 4 + step * 20 + 16 + 2)  # slot 2's respawn draw at step 42
    cell = int(draw * 100)
    assert reward == 1
    assert after == [(2, 2), (7, 1), (cell // 10, cell % 10), (4, 4)]


def test_two_pois_on_one_cell_are_both_captured(impl: dict[str, Callable]) -> None:
    resolve = impl["resolve"]
    seed, step = 5, 99
    pois = [(1, 1), (6, 6), (2, 8), (6, 6)]
    rovers = [(6, 6), (6, 6), (6, 6), (0, 0)]
    reward, after = resolve(rovers, pois, seed, step)
    expected = [
        reference.cell_from_uniform(uniform_reference(seed, 4 + 99 * 20 + 16 + j)) for j in (1, 3)
    ]
    assert reward == 2
    assert after == [(1, 1), expected[0], (2, 8), expected[1]]


def test_respawned_poi_is_not_checked_again_this_step(impl: dict[str, Callable]) -> None:
    resolve = impl["resolve"]
    seed, step = 777, 3
    landing = reference.cell_from_uniform(uniform_reference(seed, 4 + step * 20 + 16 + 0))
    assert landing not in [(9, 9), (5, 5)]
    far = (9, 9)
    # Slot 0 is captured and respawns onto the very cell the two rovers stand on.
    reward, after = resolve([landing, landing, far, far], [landing, far, far, far], seed, step)
    # Slots 1..3 share the far cell with two rovers, so they are captured too (3 more).
    assert reward == 4
    assert after[0] == landing
    reward, after = resolve([landing, landing, far, (5, 5)], [landing] + [(5, 5)] * 3, seed, step)
    assert reward == 1 and after[0] == landing


# --- sensing by hand ----------------------------------------------------------------------------


def test_published_initial_lists() -> None:
    assert [reference.initial_published_previous(i) for i in range(4)] == [
        [3, 1, 2],
        [0, 3, 2],
        [0, 1, 3],
        [0, 1, 2],
    ]
    for i in range(4):
        out = np.empty(3, dtype=np.int64)
        sensing.initial_published_previous(i, out)
        assert out.tolist() == reference.initial_published_previous(i)
        sensing.initial_corrected_previous(i, out)
        assert (
            out.tolist()
            == reference.initial_corrected_previous(i)
            == [j for j in range(4) if j != i]
        )


def test_published_ranking_by_hand(impl: dict[str, Callable]) -> None:
    ranking = impl["published"]
    # Everyone on one cell, first step of rover 0 (P = [3, 1, 2]): L starts [1, 2, 3]; each x of
    # reversed P goes to the front, giving P back: [3, 1, 2].
    together = [(5, 5)] * 4
    assert ranking(0, together, [3, 1, 2]) == [3, 1, 2]
    # Rover 0 at (0, 0); rover 1 at distance 1, rover 2 at 5, rover 3 at 18. L = [1, 2, 3],
    # D = [1, 5, 18]. x = 2 (d 5 <= D[1] = 5): L = [1, 2, 2]. x = 1 (d 1 <= 5, and <= D[0] = 1):
    # [1, 1, 2] after both shifts. x = 3 (18): no change. Rover 3 drops out.
    spread = [(0, 0), (0, 1), (0, 5), (9, 9)]
    assert ranking(0, spread, [3, 1, 2]) == [1, 1, 2]
    # Next step, same positions, P = [1, 1, 2]: x = 2 -> [1, 2, 2]; x = 1 -> [1, 1, 2];
    # x = 1 again (d 1 <= D[1] = 1 and <= D[0]) -> [1, 1, 1]: a triple.
    assert ranking(0, spread, [1, 1, 2]) == [1, 1, 1]
    assert ranking(0, spread, [1, 1, 1]) == [1, 1, 1]
    # Rover 3 jumps onto rover 0's cell: L = [3, 1, 2], D = [0, 1, 5]; both x = 1 go to slot 1
    # only (1 > D[0] = 0), pushing rover 2 out.
    moved = [(0, 0), (0, 1), (0, 5), (0, 0)]
    assert ranking(0, moved, [1, 1, 1]) == [3, 1, 1]
    # Rover 2, first step (P = [0, 1, 3]); rovers 0, 3, 1 at distances 1, 2, 3. L = [0, 3, 1].
    # x = 3 (d 2 <= 2): [0, 3, 3]. x = 1 (3 > 2): no change. x = 0 (1 <= 2, 1 <= 1): [0, 0, 3].
    line = [(5, 6), (5, 8), (5, 5), (5, 7)]
    assert ranking(2, line, [0, 1, 3]) == [0, 0, 3]
    # Rover 3 at (0, 0), first step (P = [0, 1, 2]); rovers 0 and 2 tie at 2, rover 1 at 1.
    # L = [1, 0, 2] (stable), D = [1, 2, 2]. x = 2: [1, 2, 0]. x = 1: [1, 1, 2]. x = 0: 2 > 1.
    tie = [(0, 2), (0, 1), (2, 0), (0, 0)]
    assert ranking(3, tie, [0, 1, 2]) == [1, 1, 2]


def test_corrected_ranking_by_hand(impl: dict[str, Callable]) -> None:
    ranking = impl["corrected"]
    # Rover 0 at (0, 0): rover 2 at distance 1, rovers 1 and 3 tie at 2.
    positions = [(0, 0), (0, 2), (0, 1), (2, 0)]
    assert ranking(0, positions, [1, 2, 3]) == [2, 1, 3]
    assert ranking(0, positions, [3, 2, 1]) == [2, 3, 1]  # the tie keeps the previous order
    assert ranking(0, positions, [2, 1, 3]) == [2, 1, 3]
    # All tied: the previous ranking survives unchanged.
    assert ranking(1, [(4, 4)] * 4, [2, 0, 3]) == [2, 0, 3]
    # No ties: a plain sort whatever the previous order.
    assert ranking(3, [(0, 3), (0, 1), (0, 2), (0, 0)], [0, 2, 1]) == [1, 2, 0]


def test_corrected_poi_target_by_hand(impl: dict[str, Callable]) -> None:
    nearest = impl["nearest_poi"]
    me = (0, 0)
    pois = [(1, 2), (0, 2), (2, 0), (5, 0)]  # distances 3, 2, 2, 5
    assert nearest(me, pois, None) == 1  # t = 0: lowest tied slot
    assert nearest(me, pois, 2) == 2  # previous slot still tied for nearest: kept
    assert nearest(me, pois, 1) == 1
    assert nearest(me, pois, 0) == 1  # previous slot no longer nearest: lowest tied slot
    assert nearest(me, pois, 3) == 1
    assert nearest(me, [(3, 3)] * 4, 3) == 3
    assert nearest(me, [(3, 3), (3, 3), (1, 1), (0, 9)], 0) == 2


cells = st.tuples(st.integers(0, 9), st.integers(0, 9))


@QUICK
@given(
    rover=st.integers(0, 3),
    positions=st.lists(cells, min_size=4, max_size=4),
    picks=st.lists(st.integers(0, 2), min_size=3, max_size=3),
    order=st.permutations([0, 1, 2]),
)
def test_fast_rankings_equal_reference(
    rover: int, positions: list[Cell], picks: list[int], order: list[int]
) -> None:
    others = [j for j in range(4) if j != rover]
    previous = [others[k] for k in picks]  # may repeat, as published lists do
    assert fast_published(rover, positions, previous) == reference.published_ranking(
        rover, positions, previous
    )
    permutation = [others[k] for k in order]
    assert fast_corrected(rover, positions, permutation) == reference.corrected_ranking(
        rover, positions, permutation
    )


@QUICK
@given(
    me=cells,
    pois=st.lists(cells, min_size=4, max_size=4),
    previous=st.one_of(st.none(), st.integers(0, 3)),
)
def test_fast_nearest_poi_equals_reference(
    me: Cell, pois: list[Cell], previous: int | None
) -> None:
    assert fast_nearest_poi(me, pois, previous) == reference.nearest_poi(me, pois, previous)


@QUICK
@given(
    probabilities=st.lists(
        st.one_of(st.just(0.0), st.floats(0.0, 1.0, width=32)), min_size=5, max_size=5
    ),
    cell=cells,
    u=st.floats(0.0, 1.0, exclude_max=True),
)
def test_fast_sampling_equals_reference(probabilities: list[float], cell: Cell, u: float) -> None:
    allowed = reference.valid_moves(cell)
    assert fast_valid_moves(cell) == allowed
    assert fast_sample(probabilities, allowed, u) == reference.sample_categorical(
        probabilities, allowed, u
    )


def test_published_lists_hold_duplicates_about_98_percent(monkeypatch: pytest.MonkeyPatch) -> None:
    """method §1.3 says so of random play; a check that the transcription is the one that ran."""
    duplicates = []
    original = reference.published_ranking

    def recording(i: int, positions: list[Cell], previous: list[int]) -> list[int]:
        result = original(i, positions, previous)
        duplicates.append(len(set(result)) < 3)
        return result

    monkeypatch.setattr(reference, "published_ranking", recording)
    moves, targets = uniform_tables()
    members = np.zeros((20, 4), dtype=np.int64)
    reference.rollout_reference(
        moves, targets, members, members, np.arange(20, dtype=np.uint64), "published"
    )
    assert len(duplicates) == 20 * 100 * 4
    assert 0.96 <= np.mean(duplicates) <= 0.995


# --- the fast kernel against the reference ------------------------------------------------------


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("table_seed", [0, 1, 2])
def test_kernel_equals_reference(
    mode: str, table_seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = np.random.default_rng([table_seed, domain.SENSING_MODES[mode]])
    policies, episodes = 6, 40
    if table_seed == 0:
        moves = rng.dirichlet(np.ones(5), size=(4, policies, 80)).astype(np.float32)
        targets = rng.dirichlet(np.ones(4), size=(4, policies, 80)).astype(np.float32)
    else:
        moves, targets = awkward_tables(rng, policies)
    move_members, target_members, seeds = random_batch(rng, policies, episodes)

    # Count the sampler's special paths on the reference side, to show the data reaches them.
    paths = {"zero_total": 0, "dropped_mass": 0}
    original = reference.sample_categorical

    def counting(probabilities: list[float], allowed: list[int], u: float) -> int:
        if sum(probabilities[a] for a in allowed) <= 0:
            paths["zero_total"] += 1
        elif len(allowed) < len(probabilities) and sum(probabilities) > sum(
            probabilities[a] for a in allowed
        ):
            paths["dropped_mass"] += 1
        return original(probabilities, allowed, u)

    monkeypatch.setattr(reference, "sample_categorical", counting)
    slow = reference.rollout_reference(moves, targets, move_members, target_members, seeds, mode)
    fast = domain.rollout(
        moves, targets, move_members, target_members, seeds, domain.sensing_code(mode)
    )
    assert_same(fast, slow)
    if table_seed > 0:
        assert paths["zero_total"] > 100 and paths["dropped_mass"] > 100
    assert slow.targets.min() == 0 and slow.targets.max() == 3


def test_member_indirection_and_batch_independence() -> None:
    rng = np.random.default_rng(11)
    moves, targets = awkward_tables(rng, 5)
    move_members, target_members, seeds = random_batch(rng, 5, 12)
    batch = domain.rollout(moves, targets, move_members, target_members, seeds, 1)
    # The same teams gathered into populations of size E, member e of every rover in episode e.
    rovers = np.arange(4)
    gathered_moves = np.stack([moves[rovers, move_members[e]] for e in range(12)], axis=1)
    gathered_targets = np.stack([targets[rovers, target_members[e]] for e in range(12)], axis=1)
    diagonal = np.repeat(np.arange(12, dtype=np.int64)[:, None], 4, axis=1)
    assert_same(
        domain.rollout(gathered_moves, gathered_targets, diagonal, diagonal, seeds, 1), batch
    )
    # An episode does not depend on the rest of its batch.
    part = np.array([7, 2, 2])
    alone = domain.rollout(moves, targets, move_members[part], target_members[part], seeds[part], 1)
    assert_same(alone, batch.select(part))


# --- the whole domain ---------------------------------------------------------------------------


def replay_positions(moves: np.ndarray) -> np.ndarray:
    """Cells (row, col) of each rover before each step, from uint8[4, T] moves: int64[4, T+1, 2]."""
    delta = np.array([[0, -1], [0, 1], [-1, 0], [1, 0], [0, 0]])
    steps = delta[moves.astype(np.int64)]
    start = np.full((4, 1, 2), 5)
    return np.concatenate([start, start + np.cumsum(steps, axis=1)], axis=1)


@pytest.mark.parametrize("mode", MODES)
def test_off_grid_moves_are_never_taken(mode: str) -> None:
    moves, targets = uniform_tables()
    moves[:] = 0.0
    moves[0, 0, :, 0] = 1.0  # rover 0: always LEFT
    moves[1, 0, :, 2] = 1.0  # rover 1: always UP
    moves[2, 0, :, [0, 2]] = 0.5  # rover 2: LEFT or UP
    moves[3, 0, :, [1, 3]] = 0.5  # rover 3: RIGHT or DOWN
    members = np.zeros((30, 4), dtype=np.int64)
    result = domain.rollout(moves, targets, members, members, np.arange(30, dtype=np.uint64), 0)
    for episode in range(30):
        cells = replay_positions(result.moves[episode])
        assert cells.min() >= 0 and cells.max() <= 9
        rows, cols = cells[:, :-1, 0], cells[:, :-1, 1]
        taken = result.moves[episode]
        # Rover 0 reaches column 0 after 5 steps; from then on LEFT is never offered, so its
        # all-zero valid row falls back to uniform over RIGHT, UP, DOWN, STAY.
        assert not np.any((cols == 0) & (taken == 0))
        assert not np.any((rows == 0) & (taken == 2))
        assert not np.any((rows == 9) & (taken == 3))
        assert not np.any((cols == 9) & (taken == 1))
        assert np.all(taken[0, :5] == 0) and np.all(taken[1, :5] == 2)


def test_coin_decides_the_quadrant_of_a_target_on_my_cell() -> None:
    """At t = 0 every rover stands on (5, 5) and targets POI slot 3 (published sensing)."""
    seeds = [s for s in range(3000) if int(uniform_reference(s, 3) * 100) == 55][:10]
    assert len(seeds) >= 5
    moves, targets = uniform_tables()
    members = np.zeros((len(seeds), 4), dtype=np.int64)
    result = domain.rollout(moves, targets, members, members, np.array(seeds, np.uint64), 0)
    seen = set()
    for e, seed in enumerate(seeds):
        for i in range(4):
            is_top = uniform_reference(seed, 4 + 4 * i) < 0.5
            is_left = uniform_reference(seed, 4 + 4 * i + 1) < 0.5
            quadrant = int(is_top) + 2 * int(is_left)
            assert result.obs[e, i, 0] == quadrant * 5  # type 0, distance bin 0
            seen.add(quadrant)
    assert seen == {0, 1, 2, 3}


def test_random_team_scores_about_0_3() -> None:
    """A back-of-envelope value: with the rovers spread about uniformly, a given cell holds >= 2
    of 4 rovers with probability about C(4, 2) / 100**2 = 6e-4, so 4 POIs x 100 steps give about
    0.24, plus a little from the start where all four rovers stand together; docs/method.md says
    about 0.3. G has an SD of about 0.55, so the mean of 2000 episodes has an SE of about 0.012
    and the
    band [0.2, 0.4] is +-8 SE around 0.3: it only fails on a broken domain."""
    moves, targets = uniform_tables()
    members = np.zeros((2000, 4), dtype=np.int64)
    seeds = np.random.default_rng(2024).integers(0, 2**63, 2000, dtype=np.uint64)
    results = {
        mode: domain.rollout(moves, targets, members, members, seeds, code)
        for mode, code in domain.SENSING_MODES.items()
    }
    for result in results.values():
        assert 0.2 <= result.returns().mean() <= 0.4
    # Uniform tables make the actions independent of the observation, so the sensing mode
    # changes the observations and nothing else.
    published, corrected = results["published"], results["corrected"]
    assert np.array_equal(published.moves, corrected.moves)
    assert np.array_equal(published.targets, corrected.targets)
    assert np.array_equal(published.rewards, corrected.rewards)
    assert not np.array_equal(published.obs, corrected.obs)


@pytest.mark.parametrize("mode", MODES)
def test_rollouts_are_deterministic(mode: str) -> None:
    rng = np.random.default_rng(5)
    moves, targets = awkward_tables(rng, 4)
    move_members, target_members, seeds = random_batch(rng, 4, 20)
    code = domain.sensing_code(mode)
    first = domain.rollout(moves, targets, move_members, target_members, seeds, code)
    again = domain.rollout(moves, targets, move_members, target_members, seeds.copy(), code)
    assert_same(first, again)
    other = domain.rollout(moves, targets, move_members, target_members, seeds + np.uint64(1), code)
    for field in ("obs", "moves", "targets"):
        differs = [
            not np.array_equal(getattr(first, field)[e], getattr(other, field)[e])
            for e in range(20)
        ]
        assert all(differs), field


def test_read_only_and_strided_inputs_share_one_compiled_kernel() -> None:
    """Decoded batches are read-only buffers; they must not cost a second compile."""
    rng = np.random.default_rng(8)
    moves, targets = awkward_tables(rng, 6)
    move_members, target_members, seeds = random_batch(rng, 3, 5)

    def read_only(array: np.ndarray) -> np.ndarray:
        return np.frombuffer(array.tobytes(), dtype=array.dtype).reshape(array.shape)

    every_other = (moves[:, ::2], targets[:, 1::2])  # strided views of 3 policies each
    expected = domain.rollout(
        *(np.ascontiguousarray(table) for table in every_other),
        move_members,
        target_members,
        seeds,
        0,
    )
    inputs = (*every_other, move_members, target_members, seeds)
    assert_same(domain.rollout(*(read_only(array) for array in inputs), 0), expected)
    assert_same(domain.rollout(*inputs, 0), expected)
    assert len(domain._rollout_kernel.signatures) == 1
    assert moves.flags.writeable and seeds.flags.writeable  # the caller's arrays are untouched
