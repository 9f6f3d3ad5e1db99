"""What reaches the service loop's thread, and the work records it keeps: plain data only.

Zenoh callbacks (zenoh_edge.py), the apply pool and the rollout threads never touch a run,
the scheduler or the store; they put one of these events on the loop's queue, and the loop
handles each with ``match`` (loop.py). A query from outside arrives as :class:`Asked`: its
role, its payload and a :class:`ReplyHandle`, and each handler decodes it once, with one
function (protocol.py, run_protocol.py). No Zenoh object travels past the edge, so
everything here, and everything that handles it, can be driven by tests with plain bytes
and fake handles.

The work records (:class:`Prepared`, :class:`Accepted`, :class:`Dropped`) are what the
dispatch (dispatch.py), the applies (applying.py) and the rewinds (rewinds.py) pass around.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from bfc.common import protocol
from bfc.common.trajectories import Trajectories

if TYPE_CHECKING:  # annotations only (no cycle: neither imports the service), kept out of
    # the import of what only parses messages (member_zenoh_edge.py, for ``status``)
    from bfc.coordinator.run import Run
    from bfc.coordinator.run_records import GenerationRecord

# The roles of the keys a query comes on (``Asked.kind``): they name the key in rejection
# counts, and they choose the payload cap (event_queue.QUERY_LIMITS).
WORK = "work"
RESULT = "result"
STATUS = "status"
RUN_JOIN = "run join"
RUN_LEASE = "run lease"
RUN_ROWS = "run report"  # the stored rejection rows keep the first name of the key


class ReplyHandle(Protocol):
    """How a query is answered. Each call ends the query (the asker hears no more); a query
    whose asker is gone is answered into nothing, without an error."""

    def reply(self, payload: bytes) -> None:
        """Answer with ``payload`` on the query's key."""

    def refuse(self, reason: str) -> None:
        """Answer with an ``error`` message naming ``reason``."""

    def drop(self) -> None:
        """End the query without an answer."""


@dataclass(frozen=True)
class Asked:
    """A query from outside: the role of its key (WORK, STATUS, RUN_JOIN, ...), its payload
    and the handle that answers it.

    The edge gives the payload as ``reader`` (a callable that reads its bytes) and its
    ``size``, so that it is read on the loop's thread, once, and only if the queue lets the
    query in: a copy made on Zenoh's threads stays in their memory arenas (measured: 64 MB
    more resident after the mutated-messages test). Tests give ``payload`` itself."""

    kind: str
    payload: bytes | None = None
    handle: ReplyHandle | None = None
    size: int = -1  #: the payload's bytes (-1: the length of ``payload``)
    reader: Callable[[], bytes | None] | None = None

    @property
    def nbytes(self) -> int:
        """The payload's size in bytes, read or not."""
        if self.size >= 0:
            return self.size
        return 0 if self.payload is None else len(self.payload)

    def read(self) -> bytes | None:
        """The payload's bytes (None if the query had none), read at the first call and
        kept in ``payload``."""
        if self.reader is not None:
            object.__setattr__(self, "payload", self.reader())
            object.__setattr__(self, "reader", None)
        return self.payload


@dataclass(frozen=True)
class WorkerTokenChanged:
    """A remote worker's liveliness token appeared (``present``) or vanished."""

    worker_id: str
    present: bool


@dataclass(frozen=True)
class MemberTokenChanged:
    """A joined coordinator's liveliness token appeared (``present``) or vanished."""

    member_id: str
    present: bool


@dataclass(frozen=True)
class LocalRolled:
    """A local rollout thread finished batch ``batch_id``; ``done`` holds the trajectories
    or the rollout's exception."""

    batch_id: str
    done: Future


# -- the work records ----------------------------------------------------------------------------


@dataclass
class Prepared:
    """A run's next batch, as the scheduler holds it. It is encoded for the wire only when a
    remote worker is assigned it: local rollout threads take the batch object itself."""

    run: Run
    batch: protocol.Batch
    encoded: protocol.BatchWire | None = None

    def wire(self, experiment: str) -> protocol.BatchWire:
        if self.encoded is None:
            self.encoded = protocol.BatchWire(experiment, self.batch)
        return self.encoded


@dataclass
class Accepted:
    """A result to apply: from a remote worker (``worker_id``) or a local thread (None).
    With ``check``, that batch is rolled out again here and compared before the apply."""

    run: Run
    trajectories: Trajectories
    worker_id: str | None = None
    check: protocol.Batch | None = None


@dataclass
class Dropped:
    """Results and failures not accepted, by why; logged at most every LOG_SECONDS."""

    not_assigned: int = 0  #: no such assignment (late, repeated, guessed or spoofed)
    quarantined: int = 0
    logged_at: float = float("-inf")

    LOG_SECONDS = 10.0


@dataclass(frozen=True)
class ApplyOutcome:
    """What one apply on a pool thread produced (see Coordinator._start_apply)."""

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


Event = Asked | WorkerTokenChanged | MemberTokenChanged | LocalRolled | Applied
