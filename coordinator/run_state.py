"""What a run is at a step boundary, as plain data: :class:`RunState` and its parts.

Everything random derives from (root seed, purpose, generation) (common/rng.py), so no RNG
state is kept: the state below, with the run's :class:`~bfc.coordinator.run_records.RunConfig`,
is enough to continue a run exactly (a checkpoint, store/checkpoint.py). The functions of one
generation, and :func:`~bfc.coordinator.generation.initial_state`, are coordinator/generation.py;
coordinator/run.py is a handle on the current state. This module is data only: it loads no
numba kernel, so the store can read and write states without the run engine.
"""

from __future__ import annotations

from dataclasses import dataclass

from bfc.coordinator.critics.table_layouts import CriticTables
from bfc.coordinator.run_records import EvaluationRecord
from bfc.coordinator.science.cem_state import CemState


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
    cem: CemState
    critic: CriticTables
    pending: PendingStatistics | None
    evaluation: EvaluationRecord | None
