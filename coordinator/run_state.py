"""What a run is at a step boundary, as plain data: :class:`RunState` and its parts.

Everything random derives from (root seed, purpose, generation) (common/rng.py), so no RNG
state is kept: the state below, with the run's :class:`~bfc.coordinator.run_records.RunConfig`,
is enough to continue a run exactly (a checkpoint, store/checkpoint.py). The functions of one
generation are coordinator/generation.py; coordinator/run.py is a handle on the current state.
"""

from __future__ import annotations

from dataclasses import dataclass

from bfc.common.rng import PURPOSE_INITIAL_POPULATION, stream_seeds
from bfc.coordinator.critics import variant
from bfc.coordinator.critics.critic_tables import CriticTables, initial_tables
from bfc.coordinator.run_records import EvaluationRecord, RunConfig
from bfc.coordinator.science import cem


@dataclass(frozen=True)
class PendingStatistics:
    """The statistics of the last trained generation, waiting for its logging episode."""

    trace_lambda: float
    mean_fitness: float
    best_fitness: float
    mean_return: float
    best_return: float
    train_seconds: float


@dataclass(frozen=True)
class RunState:
    """Everything a run is at a step boundary: enough to continue it exactly.

    ``critic`` holds the critic tables in the variant's working layout
    (critics/critic_tables.py); a generation trains them in place, so a state handed to
    :func:`bfc.coordinator.generation.advance` belongs to it from then on."""

    step: int
    failed: bool
    cem: cem.CemState
    critic: CriticTables
    pending: PendingStatistics | None
    evaluation: EvaluationRecord | None


def initial_state(config: RunConfig) -> RunState:
    """The state of ``config``'s run before its first step: initial populations (drawn from
    the run's seed), fresh critic tables, step 0."""
    domain = config.parameters.domain
    rovers = domain.rovers
    initial = stream_seeds(config.seed, PURPOSE_INITIAL_POPULATION, -1, 2 * rovers)
    populations = cem.initial_state(initial[:rovers], initial[rovers:], domain,
                                    config.parameters.cem)
    tables = initial_tables(variant(config.variant), config.parameters)
    return RunState(step=0, failed=False, cem=populations, critic=tables, pending=None,
                    evaluation=None)
