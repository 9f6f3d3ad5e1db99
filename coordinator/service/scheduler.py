"""The coordinator's batch scheduler: which batch goes to which worker, and what comes back.

Pure bookkeeping, no I/O, driven by the service loop with an explicit clock:
- ``submit`` queues a run's next batch (at most one per run is outstanding: a run's
  generation g + 1 depends on generation g);
- ``assign`` hands the oldest queued batch to an asking worker, with a deadline and a random
  token; ``holds`` says whether a worker and token are a batch's current assignment (a result or
  failure from anyone else is not the holder's, docs/design.md §7.1);
- ``complete`` accepts the first result of an assigned batch; duplicates and late results of a
  batch already completed (or never known) are reported as such and must be ignored;
- ``worker_lost`` and ``expire`` put a lost worker's or an overdue batch back at the front.
Because a batch carries seeds, a re-queued batch rolled out again gives the same trajectories:
re-queuing never changes results (docs/design.md §3.3).
"""

from __future__ import annotations

import secrets
from collections import OrderedDict
from dataclasses import dataclass
from enum import Enum


class Outcome(Enum):
    ACCEPTED = "accepted"
    DUPLICATE = "duplicate"  # completed already, or unknown batch id
    NOT_ASSIGNED = "not_leased"  # known, queued again after a loss; still accepted below


@dataclass
class Assignment:
    batch_id: str
    worker_id: str
    deadline: float
    token: str


@dataclass
class SchedulerCounters:
    assigned: int = 0
    completed: int = 0
    duplicates: int = 0
    requeued_lost: int = 0
    requeued_expired: int = 0


class Scheduler:
    """Batches keyed by id; payloads are opaque to the scheduler."""

    def __init__(self, deadline_seconds: float) -> None:
        if deadline_seconds <= 0:
            raise ValueError("deadline_seconds must be positive")
        self.deadline_seconds = deadline_seconds
        self._queued: OrderedDict[str, object] = OrderedDict()
        self._assignments: dict[str, Assignment] = {}
        self._payloads: dict[str, object] = {}
        self.counters = SchedulerCounters()

    # -- queries -------------------------------------------------------------------------------

    def queued(self) -> int:
        return len(self._queued)

    def outstanding(self) -> int:
        """Batches submitted and not yet completed."""
        return len(self._payloads)

    def assignments_of(self, worker_id: str) -> list[str]:
        return [assignment.batch_id for assignment in self._assignments.values()
                if assignment.worker_id == worker_id]

    def assignments(self) -> list[tuple[str, Assignment]]:
        """(batch id, assignment) of every assigned batch, about in the order they were assigned (a
        batch assigned again takes its old place); no sort, it is read on the service loop."""
        return list(self._assignments.items())

    def assignment_of(self, batch_id: str) -> Assignment | None:
        return self._assignments.get(batch_id)

    def holds(self, batch_id: str, worker_id: str, token: str) -> bool:
        """Whether ``worker_id`` holds ``batch_id`` now under ``token``."""
        assignment = self._assignments.get(batch_id)
        return (assignment is not None and assignment.worker_id == worker_id
                and secrets.compare_digest(assignment.token, token))

    def is_outstanding(self, batch_id: str) -> bool:
        return batch_id in self._payloads

    def payload(self, batch_id: str) -> object:
        return self._payloads[batch_id]

    # -- transitions ---------------------------------------------------------------------------

    def submit(self, batch_id: str, payload: object) -> None:
        if batch_id in self._payloads:
            raise ValueError(f"batch {batch_id} submitted twice")
        self._payloads[batch_id] = payload
        self._queued[batch_id] = payload

    def assign(self, worker_id: str, now: float, skip=None) -> tuple[Assignment, object] | None:
        """Hand the oldest queued batch to ``worker_id`` (the oldest for which ``skip(batch
        id)`` is false, if given); None if there is none."""
        if not self._queued:
            return None
        if skip is None:
            batch_id, payload = self._queued.popitem(last=False)
        else:
            batch_id = next((queued for queued in self._queued if not skip(queued)), None)
            if batch_id is None:
                return None
            payload = self._queued.pop(batch_id)
        assignment = Assignment(batch_id, worker_id, now + self.deadline_seconds,
                                secrets.token_hex(16))
        self._assignments[batch_id] = assignment
        self.counters.assigned += 1
        return assignment, payload

    def complete(self, batch_id: str) -> Outcome:
        """Record a result for ``batch_id``. Only ACCEPTED / NOT_ASSIGNED results are applied."""
        if batch_id not in self._payloads:
            self.counters.duplicates += 1
            return Outcome.DUPLICATE
        outcome = Outcome.ACCEPTED if batch_id in self._assignments else Outcome.NOT_ASSIGNED
        # A result for a batch we re-queued is as good as any: same seeds, same trajectories.
        self._assignments.pop(batch_id, None)
        self._queued.pop(batch_id, None)
        del self._payloads[batch_id]
        self.counters.completed += 1
        return outcome

    def take_over(self, batch_id: str, worker_id: str, now: float) -> Assignment:
        """Assign ``batch_id`` to ``worker_id`` in place of its current holder, whose result
        will not count (a new token)."""
        assignment = Assignment(batch_id, worker_id, now + self.deadline_seconds,
                                secrets.token_hex(16))
        self._assignments[batch_id] = assignment
        self.counters.assigned += 1
        return assignment

    def release(self, batch_id: str) -> None:
        """Put an assigned batch back at the front (e.g. its worker reported a failure)."""
        assignment = self._assignments.pop(batch_id, None)
        if assignment is not None:
            self._requeue_front(batch_id)

    def worker_lost(self, worker_id: str) -> list[str]:
        """Re-queue every batch assigned to ``worker_id``; returns their ids."""
        lost = self.assignments_of(worker_id)
        for batch_id in lost:
            del self._assignments[batch_id]
            self._requeue_front(batch_id)
        self.counters.requeued_lost += len(lost)
        return lost

    def expire(self, now: float) -> list[str]:
        """Re-queue every assigned batch past its deadline; returns their ids."""
        overdue = [assignment.batch_id for assignment in self._assignments.values()
                   if assignment.deadline <= now]
        for batch_id in overdue:
            del self._assignments[batch_id]
            self._requeue_front(batch_id)
        self.counters.requeued_expired += len(overdue)
        return overdue

    def next_deadline(self) -> float | None:
        if not self._assignments:
            return None
        return min(assignment.deadline for assignment in self._assignments.values())

    def _requeue_front(self, batch_id: str) -> None:
        self._queued[batch_id] = self._payloads[batch_id]
        self._queued.move_to_end(batch_id, last=False)
