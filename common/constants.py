"""Fixed constants of the tightly coupled multi-rover domain and the experiment (method §1, §2, §6:
docs/method.md), and the codes of the sensing modes (method §1.3)."""

from typing import Final

from bfc.common.errors import UnknownSensingError

GRID_ROWS: Final = 10
GRID_COLS: Final = 10
N_CELLS: Final = GRID_ROWS * GRID_COLS
N_ROVERS: Final = 4
N_POIS: Final = 4
ROVERS_PER_CAPTURE: Final = 2
N_STEPS: Final = 100
START_ROW: Final = GRID_ROWS // 2
START_COL: Final = GRID_COLS // 2

# Actions (method §1.1).
LEFT: Final = 0
RIGHT: Final = 1
UP: Final = 2
DOWN: Final = 3
STAY: Final = 4
N_MOVES: Final = 5
N_TARGET_TYPES: Final = 4  # 0 = POI, 1..3 = 1st..3rd ranked rover

# Observation (method §1.2): target_type * 20 + quadrant * 5 + distance_bin.
N_QUADRANTS: Final = 4
N_DISTANCE_BINS: Final = 5
N_OBS: Final = N_TARGET_TYPES * N_QUADRANTS * N_DISTANCE_BINS  # 80

# CEM (method §2).
POPULATION_SIZE: Final = 50
N_TEAMS: Final = POPULATION_SIZE
N_ELITES: Final = 25
SMOOTHING: Final = 10.0
N_REINSERTED: Final = 3 * POPULATION_SIZE // 4  # 37
N_SURVIVORS: Final = POPULATION_SIZE - N_REINSERTED  # 13
N_POPULATIONS: Final = 2 * N_ROVERS  # moving and targeting population per rover

# Critics (method §4): process noise q per generation, shared by every critic's tables;
# Trajectory-Wise scales it per step (method §4.5).
PROCESS_NOISE: Final = 0.001

# Experiment (method §5).
DEFAULT_GENERATIONS: Final = 6000
CONVERGED_WINDOW: Final = 250

# Random draws per episode step: per rover [coin_top, coin_left, move, target], then one
# respawn draw per POI slot. See common/domain.py.
DRAWS_PER_ROVER_STEP: Final = 4
DRAWS_PER_STEP: Final = N_ROVERS * DRAWS_PER_ROVER_STEP + N_POIS  # 20

# Sensing modes by name (method §1.3); the codes are part of the wire protocol, never renumber.
SENSING_MODES: dict[str, int] = {"published": 0, "corrected": 1}
SENSING_PUBLISHED: Final = SENSING_MODES["published"]
SENSING_CORRECTED: Final = SENSING_MODES["corrected"]


def sensing_code(name: str) -> int:
    """The integer code of a sensing mode name; raises UnknownSensingError listing valid names."""
    try:
        return SENSING_MODES[name]
    except KeyError:
        valid = ", ".join(sorted(SENSING_MODES))
        raise UnknownSensingError(f"unknown sensing mode {name!r}; valid modes: {valid}") from None
