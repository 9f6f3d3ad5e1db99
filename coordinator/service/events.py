"""What reaches the service loop's thread: one frozen dataclass per kind of event.

Zenoh callbacks, the apply pool and the rollout threads never touch a run, the scheduler or
the store; they put one of these on the loop's queue, and the loop handles each with ``match``
(coordinator/service/loop.py).
"""

from __future__ import annotations

from concurrent.futures import Future
from dataclasses import dataclass
from typing import TYPE_CHECKING

import zenoh

from bfc.common.trajectories import Trajectories
from bfc.coordinator.records import GenerationRecord

if TYPE_CHECKING:
    from bfc.coordinator.run import Run
    from bfc.coordinator.service.dispatch import Prepared


@dataclass(frozen=True)
class WorkAsked:
    """A remote worker's work query (long-poll: held until a batch or ``hold_seconds``)."""

    query: zenoh.Query


@dataclass(frozen=True)
class ResultSent:
    """A remote worker's result or failure query."""

    query: zenoh.Query


@dataclass(frozen=True)
class StatusAsked:
    """``bfc-coordinator status`` asking for progress."""

    query: zenoh.Query


@dataclass(frozen=True)
class WorkerTokenChanged:
    """A remote worker's liveliness token appeared (PUT) or vanished (DELETE)."""

    key: str
    kind: zenoh.SampleKind


@dataclass(frozen=True)
class LocalRolled:
    """A local rollout thread finished batch ``batch_id``; ``done`` holds the trajectories
    or the rollout's exception."""

    batch_id: str
    done: Future


@dataclass(frozen=True)
class ApplyOutcome:
    """What one apply on a pool thread produced (see Coordinator._apply)."""

    #: the generation row the apply completed, if any
    record: GenerationRecord | None = None
    #: the run's next batch, unless the run is finished or failed
    prepared: Prepared | None = None
    #: the next batch's trajectories, when the apply rolled it out itself (chained)
    rolled: Trajectories | None = None
    #: why the chained rollout of the next batch failed (counted as one failed try)
    rollout_error: Exception | None = None
    #: why the apply itself failed: the run cannot go on
    error: Exception | None = None
    #: (generation, move policies, target policies, seed) of the logging episode the apply
    #: logged, when that generation is one of those kept for replays (Run.logging_team)
    logging_team: tuple | None = None
    #: the spot-check of a remote result (verification.py): None when it was not checked,
    #: else whether the worker's trajectories equalled this process's own rollout
    checked: bool | None = None
    #: the remote worker whose result was applied (None: rolled out in this process)
    worker_id: str | None = None


@dataclass(frozen=True)
class Applied:
    """An apply finished; ``chained`` says it had reserved a local rollout thread."""

    run: Run
    outcome: ApplyOutcome
    chained: bool


@dataclass(frozen=True)
class JoinAsked:
    """A coordinator process asking to join (first coordinator only)."""

    query: zenoh.Query


@dataclass(frozen=True)
class LeaseAsked:
    """A joined coordinator asking for runs (first coordinator only)."""

    query: zenoh.Query


@dataclass(frozen=True)
class RunRowsSent:
    """A joined coordinator's run report (first coordinator only)."""

    query: zenoh.Query


@dataclass(frozen=True)
class MemberTokenChanged:
    """A joined coordinator's liveliness token appeared (PUT) or vanished (DELETE)."""

    key: str
    kind: zenoh.SampleKind


Event = (WorkAsked | ResultSent | StatusAsked | WorkerTokenChanged | LocalRolled | Applied
         | JoinAsked | LeaseAsked | RunRowsSent | MemberTokenChanged)
