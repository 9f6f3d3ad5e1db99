"""The first coordinator's queue of runs: which process computes which run (docs/design.md §6.1).

Pure bookkeeping, driven by the service loop's thread, like the batch scheduler:
- every unfinished run of the experiment waits in the queue, in id order;
- ``lease`` hands the first waiting runs to a member (a joined coordinator, or this process
  itself as :data:`FIRST_COORDINATOR`), each under a fresh random token;
- a report or a finish is accepted only from the member holding the run with that token;
- a member that is lost (its liveliness token gone) or that releases a run puts it back at
  the front of the queue, to be computed again from its last checkpoint. Determinism makes the
  redone generations equal to the stored ones, which the store checks;
- a member holds at most ``cap`` runs at once, and a lease that makes no progress for a while
  expires (:meth:`RunLeases.stalled`); the first coordinator's own leases never expire;
- a run a member said failed is computed again by the first coordinator alone
  (:meth:`RunLeases.owner_only`): only a failure it sees itself is a run's failure.
"""

from __future__ import annotations

import secrets
import time
from collections import deque
from dataclasses import dataclass

#: The member id of the first coordinator's own computing.
FIRST_COORDINATOR = "owner"


@dataclass(frozen=True)
class RunLease:
    member: str
    token: str


class RunLeases:
    def __init__(self, unfinished: list[int], clock=time.monotonic) -> None:
        self._waiting: deque[int] = deque(sorted(unfinished))
        self._held: dict[int, RunLease] = {}
        self._finished: dict[int, RunLease] = {}  #: run -> the lease it finished under
        self._progress: dict[int, float] = {}  #: held run -> when it last made progress
        self._owner_only: set[int] = set()
        self._clock = clock
        self.releases = 0  #: runs handed back (lost members, releases), for status and tests

    def lease(self, member: str, count: int, cap: int | None = None) -> list[tuple[int, str]]:
        """Up to ``count`` waiting runs for ``member``: (run id, lease token); with ``cap``,
        only as many as keep what the member holds at ``cap`` or under."""
        if cap is not None:
            held = sum(1 for lease in self._held.values() if lease.member == member)
            count = min(count, max(0, cap - held))
        leased: list[tuple[int, str]] = []
        skipped: list[int] = []
        while self._waiting and len(leased) < count:
            run_id = self._waiting.popleft()
            if member != FIRST_COORDINATOR and run_id in self._owner_only:
                skipped.append(run_id)
                continue
            token = secrets.token_hex(16)
            self._held[run_id] = RunLease(member, token)
            self._progress[run_id] = self._clock()
            leased.append((run_id, token))
        self._waiting.extendleft(reversed(skipped))
        return leased

    def add(self, run_ids: list[int]) -> None:
        """New runs join the end of the queue (a study that adds seeds, seed_decider.py)."""
        for run_id in sorted(run_ids):
            if run_id not in self._waiting and run_id not in self._held:
                self._waiting.append(run_id)

    def lease_of(self, run_id: int) -> RunLease | None:
        return self._held.get(run_id)

    def progressed(self, run_id: int) -> None:
        """The run's holder reported new rows of it."""
        if run_id in self._held:
            self._progress[run_id] = self._clock()

    def stalled(self, seconds: float) -> list[tuple[int, str]]:
        """(run id, member) of every member's lease without progress for ``seconds``."""
        now = self._clock()
        return [(run_id, lease.member) for run_id, lease in sorted(self._held.items())
                if lease.member != FIRST_COORDINATOR
                and now - self._progress.get(run_id, now) > seconds]

    def owner_only(self, run_id: int) -> None:
        """From now on, only the first coordinator itself computes this run."""
        self._owner_only.add(run_id)

    def holds(self, member: str, run_id: int, token: str) -> bool:
        lease = self._held.get(run_id)
        return lease is not None and lease.member == member and lease.token == token

    def holds_any(self, member: str, run_id: int) -> bool:
        """Whether ``member`` holds the run, under whatever token."""
        lease = self._held.get(run_id)
        return lease is not None and lease.member == member

    def finish(self, run_id: int) -> None:
        """The run completed or failed: it leaves the queue (see :meth:`reopen`)."""
        lease = self._held.pop(run_id, None)
        self._progress.pop(run_id, None)
        if lease is not None:
            self._finished[run_id] = lease

    def finished_under(self, member: str, run_id: int, token: str) -> bool:
        """Whether the run finished under this member's lease with this token."""
        lease = self._finished.get(run_id)
        return lease is not None and lease.member == member and lease.token == token

    def reopen(self, run_id: int) -> None:
        """A finished run is to be computed again (from the start): back to the front."""
        if self._finished.pop(run_id, None) is not None or run_id not in self._held:
            if run_id not in self._waiting:
                self._waiting.appendleft(run_id)

    def state_of(self, run_id: int) -> str:
        """'held', 'waiting', 'finished' or 'unknown'."""
        if run_id in self._held:
            return "held"
        if run_id in self._waiting:
            return "waiting"
        return "finished" if run_id in self._finished else "unknown"

    def release(self, run_id: int) -> None:
        """Back to the front of the queue (its member stopped or lost it)."""
        if self._held.pop(run_id, None) is not None:
            self._progress.pop(run_id, None)
            self._waiting.appendleft(run_id)
            self.releases += 1

    def member_lost(self, member: str) -> list[int]:
        lost = sorted(run_id for run_id, lease in self._held.items() if lease.member == member)
        for run_id in reversed(lost):
            self.release(run_id)
        return lost

    def waiting(self) -> int:
        return len(self._waiting)

    def held_by(self) -> dict[str, list[int]]:
        """member -> the runs it holds, by id."""
        members: dict[str, list[int]] = {}
        for run_id, lease in sorted(self._held.items()):
            members.setdefault(lease.member, []).append(run_id)
        return members

    def all_finished(self) -> bool:
        return not self._waiting and not self._held
