"""Handing batches out and taking results back: the worker-facing part of the coordinator.

:class:`Dispatch` is composed into :class:`~bfc.coordinator.service.loop.Coordinator` and runs
on the service loop's thread only. It owns what concerns workers: the remote workers in view,
their held work queries, the failures per batch and the local rollout threads. It shares the
loop's scheduler and store, and posts events back to the loop's queue. It sees no Zenoh:
queries come as plain messages with a reply handle (events.py, zenoh_edge.py), so tests drive
it with bytes and fake handles.

- queued batches go to idle local rollout threads first (rollout_threads.py), then to remote
  workers' held work queries (long-poll; answered ``idle`` after ``hold_seconds``). A work
  request is served only for a worker whose liveliness token lives, whose rollout code is
  this process's (the ``kernel`` digest), that is not quarantined, and that holds fewer than
  MAX_ASSIGNMENTS_PER_WORKER batches; each hand-out (an assignment) carries a fresh token;
- a remote result is accepted only from the worker holding the batch's assignment, with that
  token; it is validated, acknowledged and returned for applying, marked for a check when
  WorkerTrust picks it (verification.py). Anything else is acknowledged as not accepted,
  dropped and counted; a bad message is rejected with a logged event;
- a failure counts only from the assignment's holder, once per distinct worker; the batch goes
  back to the queue (not to that worker again while others ask) until
  MAX_FAILURES_PER_BATCH workers failed it, or MAX_ATTEMPTS_PER_BATCH tries did;
- a worker's lost liveliness token re-queues its batches at once.
"""

from __future__ import annotations

import logging
import random
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future

from bfc.common import protocol
from bfc.common.errors import ProtocolError
from bfc.common.numba_cache import kernel_version
from bfc.coordinator.science.pieces import Split
from bfc.coordinator.service.event_queue import Rejections, kind_of, sender_of
from bfc.coordinator.service.events import Accepted, Asked, Dropped, Event, LocalRolled
from bfc.coordinator.service.rollout_threads import LOCAL_WORKER_ID, LocalRollouts
from bfc.coordinator.service.scheduler import Assignment, Scheduler
from bfc.coordinator.service.settings import ServiceSettings
from bfc.coordinator.service.verification import WorkerTrust

log = logging.getLogger("bfc.coordinator")

MAX_FAILURES_PER_BATCH = 3  #: distinct workers failing a batch fail its run
MAX_ATTEMPTS_PER_BATCH = 10  #: failed tries of a batch, by anyone, that fail its run
MAX_ASSIGNMENTS_PER_WORKER = 2  #: batches one remote worker may hold at once
#: an idle local thread takes over a batch held this long by a worker still on probation
TAKE_OVER_SECONDS = 0.5
#: work queries held at once; more are answered ``busy`` (the worker backs off and asks again)
MAX_HELD_QUERIES = 1024


class Dispatch:
    """The workers in view, their queries and failures; the local rollout threads."""

    def __init__(
        self,
        experiment: str,
        settings: ServiceSettings,
        scheduler: Scheduler,
        store,
        post: Callable[[Event], None],
        rollout_split: Callable[[], Split | None],
        fail_run: Callable[[object, str], None],
        member: str | None = None,
    ) -> None:
        """``store``: where events go (``add_event``); ``fail_run(run, detail)``: the loop's
        one way to mark a run failed; ``member``: this process's id when it joined another."""
        self.experiment = experiment
        self.settings = settings
        self.scheduler = scheduler
        self.store = store
        self._post = post
        self._rollout_split = rollout_split  # the split for a local rollout, when cores idle
        self._fail_run = fail_run
        self.local = LocalRollouts(settings.local_threads)
        self.workers: set[str] = set()  # remote workers whose liveliness token is up
        #: held work queries: (arrival, query, worker id)
        self._held: deque[tuple[float, Asked, str]] = deque()
        self._failed_by: dict[str, set[str]] = {}  # batch -> workers whose try failed
        self._attempts: dict[str, int] = {}  # batch -> failed tries
        self.trust = WorkerTrust(
            settings.probation_results, settings.spot_check_fraction,
            None if settings.spot_check_seed is None else random.Random(settings.spot_check_seed))
        self.dropped = Dropped()
        self.kernel = kernel_version()
        #: where refused messages are counted; the Coordinator gives its own (event_queue.py)
        self.rejections = Rejections()

    # -- workers ---------------------------------------------------------------------------------

    def token_changed(self, worker_id: str, present: bool) -> None:
        """A worker's liveliness token came (``present``) or went: a lost worker's batches
        are handed out again at once."""
        if present:
            if worker_id not in self.workers:
                self.workers.add(worker_id)
                log.info("worker %s joined", worker_id)
                self.store.add_event("worker_joined", worker_id=worker_id)
        else:
            self.workers.discard(worker_id)
            lost = self.scheduler.worker_lost(worker_id)
            log.info("worker %s left; re-queued %d batch(es)", worker_id, len(lost))
            self.store.add_event("worker_lost", ",".join(lost), worker_id=worker_id)

    def hold(self, asked: Asked, arrived: float) -> None:
        """Keep a work query until a batch is queued or ``hold_seconds`` pass; a bad one, or
        one from a worker that may not have work, is answered at once."""
        if len(self._held) >= MAX_HELD_QUERIES:
            asked.handle.refuse(f"busy: {len(self._held)} work requests wait")
            return
        worker_id = self._worker_of(asked)
        if worker_id is not None:
            self._held.append((arrived, asked, worker_id))

    def next_hold_expiry(self) -> float | None:
        return self._held[0][0] + self.settings.hold_seconds if self._held else None

    def answer_waiting(self, now: float) -> None:
        """Hand queued batches out: to idle local rollout threads first, then to the remote
        workers' held work queries (answered ``idle`` once held for ``hold_seconds``)."""
        self._start_local(now)
        kept: deque[tuple[float, Asked, str]] = deque()
        while self._held:
            arrived, asked, worker_id = self._held.popleft()
            expired = now - arrived >= self.settings.hold_seconds
            if self.trust.is_quarantined(worker_id):
                self._refuse(asked, f"worker {worker_id} is quarantined: its results were "
                             "wrong (see the coordinator's log)")
                continue
            assigned = None
            if worker_id in self.workers and (
                    len(self.scheduler.assignments_of(worker_id)) < MAX_ASSIGNMENTS_PER_WORKER):
                assigned = self.scheduler.assign(worker_id, now,
                                                 self._failed_by_only(worker_id))
            if assigned is not None:
                assignment, prepared = assigned
                asked.handle.reply(prepared.wire(self.experiment).under(assignment.token))
            elif not expired:
                kept.append((arrived, asked, worker_id))
            elif worker_id not in self.workers:
                self._refuse(asked, f"worker {worker_id} has no liveliness token on "
                             f"{protocol.key_worker(self.experiment, worker_id)}")
            else:
                asked.handle.reply(protocol.pack(self.experiment, "idle"))
        self._held = kept

    def _failed_by_only(self, worker_id: str) -> Callable[[str], bool] | None:
        """Batches not to give ``worker_id``: those it failed, while other workers ask."""
        if not self._failed_by or len(self.workers) < 2:
            return None
        return lambda batch_id: worker_id in self._failed_by.get(batch_id, ())

    def _refuse(self, asked: Asked, reason: str) -> None:
        asked.handle.reply(protocol.pack(self.experiment, "refused", reason=reason))

    def answer_held(self, body: bytes) -> None:
        """Answer every held work query with ``body`` (the ``stop`` message)."""
        while self._held:
            _, asked, _ = self._held.popleft()
            asked.handle.reply(body)

    def drop_held(self) -> None:
        while self._held:
            _, asked, _ = self._held.popleft()
            asked.handle.drop()

    def _start_local(self, now: float) -> None:
        while self.local.idle() > 0:
            assigned = self.scheduler.assign(LOCAL_WORKER_ID, now) or self._take_over(now)
            if assigned is None:
                return
            assignment, prepared = assigned
            batch_id = assignment.batch_id
            # Split the episodes over two threads while cores would otherwise idle.
            split = self._rollout_split() if self.scheduler.queued() == 0 else None
            self.local.start(
                prepared.batch,
                split,
                lambda done, batch_id=batch_id: self._post(LocalRolled(batch_id, done)),
            )

    def _take_over(self, now: float) -> tuple[Assignment, object] | None:
        """A batch held for TAKE_OVER_SECONDS by a remote worker still on probation, assigned
        to a local thread instead: its result would be rolled out here anyway (to check it),
        and a peer that takes batches and never answers must not stall the runs until the
        deadline. None if there is no such batch."""
        probation = self.trust.probation
        for batch_id, assignment in self.scheduler.assignments():
            if (assignment.worker_id != LOCAL_WORKER_ID
                    and self.trust.passed.get(assignment.worker_id, 0) < probation
                    and now - (assignment.deadline - self.scheduler.deadline_seconds)
                    >= TAKE_OVER_SECONDS):
                log.info("batch %s: taken over from %s (on probation, no answer after "
                         "%.1f s)", batch_id, assignment.worker_id, TAKE_OVER_SECONDS)
                return (self.scheduler.take_over(batch_id, LOCAL_WORKER_ID, now),
                        self.scheduler.payload(batch_id))
        return None

    def receive_local(self, batch_id: str, done: Future) -> Accepted | None:
        """A local rollout thread's outcome; return what to apply, if anything."""
        self.local.finished()
        error = done.exception()
        if error is not None:
            self.worker_failed(LOCAL_WORKER_ID, batch_id, repr(error))
            return None
        if not self.scheduler.is_outstanding(batch_id):
            self.scheduler.complete(batch_id)  # counts the duplicate
            return None
        prepared = self.scheduler.payload(batch_id)
        self.scheduler.complete(batch_id)
        self.forget_failures(batch_id)
        return Accepted(prepared.run, done.result())

    def _worker_of(self, asked: Asked) -> str | None:
        """The asking worker's id, or None (the query is answered: an error for a bad one, a
        refusal for a worker whose rollout code differs)."""
        try:
            request = protocol.decode_work_query(asked.read(), self.experiment)
        except ProtocolError as error:
            self._reject(asked, error)
            return None
        if request.kernel != self.kernel:
            log.warning("refused worker %s: its rollout code (kernel %s) is not this "
                        "coordinator's (%s)", request.worker_id, request.kernel, self.kernel)
            self._refuse(asked, f"this worker's rollout code (kernel {request.kernel}) "
                         f"differs from the coordinator's ({self.kernel}): install the same "
                         "bfc version")
            return None
        return request.worker_id

    def _reject(self, asked: Asked, error: Exception, worker_id: str | None = None) -> None:
        """Answer a bad message with an error; count it (per interval, not one event and one
        log line each), under ``worker_id`` or whoever its payload names."""
        sender = sender_of(None if worker_id is None else {"worker_id": worker_id},
                           asked.payload)
        self.rejections.record(kind_of(error), sender, asked.kind, str(error))
        asked.handle.refuse(str(error)[:200])

    # -- results ---------------------------------------------------------------------------------

    def receive_result(self, asked: Asked) -> Accepted | None:
        """Decode (once) and acknowledge one result query; return what to apply, if
        anything."""
        try:
            message = protocol.decode_result_query(asked.read(), self.experiment)
        except ProtocolError as error:
            self._reject(asked, error)
            return None
        if isinstance(message, protocol.Failure):
            if self._from_holder(message.worker_id, message.batch_id, message.token):
                self.worker_failed(message.worker_id, message.batch_id, message.error)
                self.ack(asked, accepted=False, reason="failure recorded")
            else:
                self.ack(asked, accepted=False, reason="not a lease you hold")
            return None
        if not self._from_holder(message.worker_id, message.batch_id, message.token):
            self.ack(asked, accepted=False, reason="not a lease you hold (late, repeated "
                     "or unknown)")
            return None
        prepared = self.scheduler.payload(message.batch_id)
        run = prepared.run
        try:
            trajectories = message.trajectories_for(run.expected_episodes(),
                                                    run.config.parameters.domain)
        except ProtocolError as error:
            self._reject(asked, error, message.worker_id)
            return None
        self.scheduler.complete(message.batch_id)
        self.forget_failures(message.batch_id)
        self.ack(asked, accepted=True, reason="accepted")
        check = prepared.batch if self.trust.should_check(message.worker_id) else None
        return Accepted(run, trajectories, message.worker_id, check)

    def _from_holder(self, worker_id: str, batch_id: str, token: str) -> bool:
        """Whether the sender holds the batch's assignment now; if not, count and drop it."""
        if self.trust.is_quarantined(worker_id):
            self.dropped.quarantined += 1
        elif self.scheduler.holds(batch_id, worker_id, token):
            return True
        else:
            self.dropped.not_assigned += 1
        now = time.monotonic()
        if now - self.dropped.logged_at >= Dropped.LOG_SECONDS:
            self.dropped.logged_at = now
            log.warning("dropped results or failures not from a lease's holder: %d not "
                        "leased, %d from quarantined workers so far (last: %s from %s)",
                        self.dropped.not_assigned, self.dropped.quarantined, batch_id,
                        worker_id)
        return False

    def ack(self, asked: Asked, accepted: bool, reason: str) -> None:
        asked.handle.reply(protocol.pack(self.experiment, "ack", accepted=accepted,
                                         reason=reason))

    def worker_failed(self, worker_id: str, batch_id: str, error: str) -> None:
        """The holder of ``batch_id``'s assignment (or a local thread) failed on it."""
        log.error("worker %s failed on batch %s: %s", worker_id, batch_id, error)
        self.store.add_event("worker_failure", f"{batch_id}: {error}", worker_id=worker_id)
        if not self.scheduler.is_outstanding(batch_id):
            return
        attempts = self._attempts[batch_id] = self._attempts.get(batch_id, 0) + 1
        failed_by = self._failed_by.setdefault(batch_id, set())
        # local threads are one process, but each try of theirs counts (a bug repeats there)
        failed_by.add(worker_id if worker_id != LOCAL_WORKER_ID else f"local#{attempts}")
        if len(failed_by) < MAX_FAILURES_PER_BATCH and attempts < MAX_ATTEMPTS_PER_BATCH:
            self.scheduler.release(batch_id)
            return
        run = self.scheduler.payload(batch_id).run
        self.scheduler.complete(batch_id)
        self.forget_failures(batch_id)
        self._fail_run(run, f"batch {batch_id} failed on {len(failed_by)} worker(s), "
                       f"{attempts} tries; last error: {error}")

    def forget_failures(self, batch_id: str) -> None:
        self._failed_by.pop(batch_id, None)
        self._attempts.pop(batch_id, None)
