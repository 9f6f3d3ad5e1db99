"""Handing batches out and taking results back: the worker-facing part of the coordinator.

:class:`Dispatch` is composed into :class:`~bfc.coordinator.service.loop.Coordinator` and runs
on the service loop's thread only. It owns what concerns workers: the remote workers in view,
their held work queries, the failures per batch and the local rollout threads. It shares the
loop's scheduler and store, and posts events back to the loop's queue.

- queued batches go to idle local rollout threads first (rollout_threads.py), then to remote
  workers' held work queries (long-poll; answered ``idle`` after ``hold_seconds``). A work
  request is served only for a worker whose liveliness token lives, whose rollout code is
  this process's (the ``kernel`` digest), that is not quarantined, and that holds fewer than
  MAX_LEASES_PER_WORKER batches; each hand-out carries a fresh lease token;
- a remote result is accepted only from the worker holding the batch's lease, with that
  token; it is validated, acknowledged and returned for applying, marked for a check when
  WorkerTrust picks it (verification.py). Anything else is acknowledged as not accepted,
  dropped and counted; a bad message is rejected with a logged event;
- a failure counts only from the lease's holder, once per distinct worker; the batch goes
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
from dataclasses import dataclass

import zenoh

from bfc.common import protocol
from bfc.common.errors import ProtocolError
from bfc.common.numba_cache import kernel_version
from bfc.common.trajectories import Trajectories
from bfc.coordinator.run import Run
from bfc.coordinator.science.pieces import Split
from bfc.coordinator.service.events import Event, LocalRolled
from bfc.coordinator.service.settings import ServiceSettings
from bfc.coordinator.service.event_queue import Rejections, kind_of, sender_of
from bfc.coordinator.service.rollout_threads import LOCAL_WORKER_ID, LocalRollouts
from bfc.coordinator.service.scheduler import Scheduler
from bfc.coordinator.service.verification import WorkerTrust
from bfc.coordinator.store.results_store import ResultsStore

log = logging.getLogger("bfc.coordinator")

MAX_FAILURES_PER_BATCH = 3  #: distinct workers failing a batch fail its run
MAX_ATTEMPTS_PER_BATCH = 10  #: failed tries of a batch, by anyone, that fail its run
MAX_LEASES_PER_WORKER = 2  #: batches one remote worker may hold at once
#: an idle local thread takes over a batch held this long by a worker still on probation
TAKE_OVER_SECONDS = 0.5
#: work queries held at once; more are answered ``busy`` (the worker backs off and asks again)
MAX_HELD_QUERIES = 1024


@dataclass
class Prepared:
    """A run's next batch, as the scheduler holds it. It is encoded for the wire only when a
    remote worker leases it: local rollout threads take the batch object itself."""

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

    not_leased: int = 0  #: no such lease (late, repeated, guessed or spoofed)
    quarantined: int = 0
    logged_at: float = float("-inf")

    LOG_SECONDS = 10.0


class Dispatch:
    """The workers in view, their queries and failures; the local rollout threads."""

    def __init__(
        self,
        experiment: str,
        options: ServiceSettings,
        scheduler: Scheduler,
        store: ResultsStore,
        post: Callable[[Event], None],
        rollout_split: Callable[[], Split | None],
        member: str | None = None,
    ) -> None:
        self.experiment = experiment
        #: the keys this process serves workers on (a joined process has its own)
        self.work_key = protocol.key_work(experiment, member)
        self.result_key = protocol.key_result(experiment, member)
        self.options = options
        self.scheduler = scheduler
        self.store = store
        self._post = post
        self._rollout_split = rollout_split  # the split for a local rollout, when cores idle
        self.local = LocalRollouts(options.local_threads)
        self.workers: set[str] = set()  # remote workers whose liveliness token is up
        #: held work queries: (arrival, query, worker id)
        self._held: deque[tuple[float, zenoh.Query, str]] = deque()
        self._failed_by: dict[str, set[str]] = {}  # batch -> workers whose try failed
        self._attempts: dict[str, int] = {}  # batch -> failed tries
        self.trust = WorkerTrust(
            options.probation_results, options.spot_check_fraction,
            None if options.spot_check_seed is None else random.Random(options.spot_check_seed))
        self.dropped = Dropped()
        self.kernel = kernel_version()

    # -- workers ---------------------------------------------------------------------------------

    def token_changed(self, key: str, kind: zenoh.SampleKind) -> None:
        worker_id = key.rsplit("/", 1)[-1]
        if kind == zenoh.SampleKind.PUT:
            if worker_id not in self.workers:
                self.workers.add(worker_id)
                log.info("worker %s joined", worker_id)
                self.store.add_event("worker_joined", worker_id=worker_id)
        else:
            self.workers.discard(worker_id)
            lost = self.scheduler.worker_lost(worker_id)
            log.info("worker %s left; re-queued %d batch(es)", worker_id, len(lost))
            self.store.add_event("worker_lost", ",".join(lost), worker_id=worker_id)

    def hold(self, query: zenoh.Query, arrived: float) -> None:
        """Keep a work query until a batch is queued or ``hold_seconds`` pass; a bad one, or
        one from a worker that may not have work, is answered at once."""
        if len(self._held) >= MAX_HELD_QUERIES:
            query.reply_err(protocol.pack(self.experiment, "error",
                                          reason=f"busy: {len(self._held)} work requests wait"))
            query.drop()
            return
        worker_id = self._worker_of(query)
        if worker_id is not None:
            self._held.append((arrived, query, worker_id))

    def next_hold_expiry(self) -> float | None:
        return self._held[0][0] + self.options.hold_seconds if self._held else None

    def answer_waiting(self, now: float) -> None:
        """Hand queued batches out: to idle local rollout threads first, then to the remote
        workers' held work queries (answered ``idle`` once held for ``hold_seconds``)."""
        self._start_local(now)
        kept: deque[tuple[float, zenoh.Query, str]] = deque()
        while self._held:
            arrived, query, worker_id = self._held.popleft()
            expired = now - arrived >= self.options.hold_seconds
            if self.trust.is_quarantined(worker_id):
                self._refuse(query, f"worker {worker_id} is quarantined: its results were "
                             "wrong (see the coordinator's log)")
                continue
            leased = None
            if worker_id in self.workers and (
                    len(self.scheduler.assignments_of(worker_id)) < MAX_LEASES_PER_WORKER):
                leased = self.scheduler.assign(worker_id, now, self._failed_by_only(worker_id))
            if leased is not None:
                lease, prepared = leased
                query.reply(self.work_key, prepared.wire(self.experiment).under(lease.token))
                query.drop()
            elif not expired:
                kept.append((arrived, query, worker_id))
            elif worker_id not in self.workers:
                self._refuse(query, f"worker {worker_id} has no liveliness token on "
                             f"{protocol.key_worker(self.experiment, worker_id)}")
            else:
                query.reply(self.work_key, protocol.pack(self.experiment, "idle"))
                query.drop()
        self._held = kept

    def _failed_by_only(self, worker_id: str) -> Callable[[str], bool] | None:
        """Batches not to give ``worker_id``: those it failed, while other workers ask."""
        if not self._failed_by or len(self.workers) < 2:
            return None
        return lambda batch_id: worker_id in self._failed_by.get(batch_id, ())

    def _refuse(self, query: zenoh.Query, reason: str) -> None:
        query.reply(self.work_key, protocol.pack(self.experiment, "refused", reason=reason))
        query.drop()

    def answer_held(self, body: bytes) -> None:
        """Answer every held work query with ``body`` (the ``stop`` message)."""
        while self._held:
            _, query, _ = self._held.popleft()
            query.reply(self.work_key, body)
            query.drop()

    def drop_held(self) -> None:
        while self._held:
            _, query, _ = self._held.popleft()
            query.drop()

    def _start_local(self, now: float) -> None:
        while self.local.idle() > 0:
            leased = self.scheduler.assign(LOCAL_WORKER_ID, now) or self._take_over(now)
            if leased is None:
                return
            lease, prepared = leased
            batch_id = lease.batch_id
            # Split the episodes over two threads while cores would otherwise idle.
            split = self._rollout_split() if self.scheduler.queued() == 0 else None
            self.local.start(
                prepared.batch,
                split,
                lambda done, batch_id=batch_id: self._post(LocalRolled(batch_id, done)),
            )

    def _take_over(self, now: float):
        """A batch held for TAKE_OVER_SECONDS by a remote worker still on probation, leased
        to a local thread instead: its result would be rolled out here anyway (to check it),
        and a peer that takes batches and never answers must not stall the runs until the
        deadline. None if there is no such batch."""
        probation = self.trust.probation
        for batch_id, lease in self.scheduler.assignments():
            if (lease.worker_id != LOCAL_WORKER_ID
                    and self.trust.passed.get(lease.worker_id, 0) < probation
                    and now - (lease.deadline - self.scheduler.deadline_seconds)
                    >= TAKE_OVER_SECONDS):
                log.info("batch %s: taken over from %s (on probation, no answer after "
                         "%.1f s)", batch_id, lease.worker_id, TAKE_OVER_SECONDS)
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

    def _worker_of(self, query: zenoh.Query) -> str | None:
        """The asking worker's id, or None (the query is answered: an error for a bad one, a
        refusal for a worker whose rollout code differs)."""
        body = None
        try:
            body = protocol.unpack(payload_of(query), self.experiment)
            if body["type"] != "work_request":
                raise ProtocolError(f"unexpected {body['type']!r} on the work key")
            worker_id, kernel = protocol.decode_work_request(body)
        except ProtocolError as error:
            self._reject(query, "work", error, body)
            return None
        if kernel != self.kernel:
            log.warning("refused worker %s: its rollout code (kernel %s) is not this "
                        "coordinator's (%s)", worker_id, kernel, self.kernel)
            self._refuse(query, f"this worker's rollout code (kernel {kernel}) differs from "
                         f"the coordinator's ({self.kernel}): install the same bfc version")
            return None
        return worker_id

    #: where refused messages are counted; the Coordinator gives its own (rejections.py)
    rejections: Rejections | None = None

    def _reject(self, query: zenoh.Query, where: str, error: Exception,
                body: dict | None = None) -> None:
        """Answer a bad message with an error; count it (per interval, not one event and one
        log line each). ``body``: the message as far as it was decoded, to name its sender."""
        if self.rejections is None:  # a Dispatch used on its own
            self.rejections = Rejections()
        self.rejections.record(kind_of(error), sender_of(body, query.payload), where,
                               str(error))
        query.reply_err(protocol.pack(self.experiment, "error", reason=str(error)[:200]))

    # -- results ---------------------------------------------------------------------------------

    def receive_result(self, query: zenoh.Query) -> Accepted | None:
        """Validate and acknowledge one result query; return what to apply, if anything."""
        body = None
        try:
            body = protocol.unpack(payload_of(query), self.experiment)
            if body["type"] == "failure":
                failure = protocol.decode_failure(body)
                if self._from_holder(failure.worker_id, failure.batch_id, failure.lease):
                    self.worker_failed(failure.worker_id, failure.batch_id, failure.error)
                    self.ack(query, accepted=False, reason="failure recorded")
                else:
                    self.ack(query, accepted=False, reason="not a lease you hold")
                return None
            if body["type"] != "result":
                raise ProtocolError(f"unexpected {body['type']!r} on the result key")
            worker_id = protocol.decode_worker_id(body)
            batch_id = protocol.decode_batch_id(body)
            if not self._from_holder(worker_id, batch_id, protocol.decode_lease_token(body)):
                self.ack(query, accepted=False, reason="not a lease you hold (late, repeated "
                         "or unknown)")
                return None
            prepared = self.scheduler.payload(batch_id)
            run = prepared.run
            result = protocol.decode_result(body, run.expected_episodes(),
                                            run.config.parameters.domain)
        except ProtocolError as error:
            self._reject(query, "result", error, body)
            query.drop()
            return None
        self.scheduler.complete(batch_id)
        self.forget_failures(batch_id)
        self.ack(query, accepted=True, reason="accepted")
        check = prepared.batch if self.trust.should_check(worker_id) else None
        return Accepted(run, result.trajectories, worker_id, check)

    def _from_holder(self, worker_id: str, batch_id: str, lease: str) -> bool:
        """Whether the sender holds the batch's lease now; if not, count and drop it."""
        if self.trust.is_quarantined(worker_id):
            self.dropped.quarantined += 1
        elif self.scheduler.holds(batch_id, worker_id, lease):
            return True
        else:
            self.dropped.not_leased += 1
        now = time.monotonic()
        if now - self.dropped.logged_at >= Dropped.LOG_SECONDS:
            self.dropped.logged_at = now
            log.warning("dropped results or failures not from a lease's holder: %d not "
                        "leased, %d from quarantined workers so far (last: %s from %s)",
                        self.dropped.not_leased, self.dropped.quarantined, batch_id, worker_id)
        return False

    def ack(self, query: zenoh.Query, accepted: bool, reason: str) -> None:
        query.reply(
            self.result_key,
            protocol.pack(self.experiment, "ack", accepted=accepted, reason=reason),
        )
        query.drop()

    def worker_failed(self, worker_id: str, batch_id: str, error: str) -> None:
        """The holder of ``batch_id``'s lease (or a local thread) failed on it."""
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
        run.failed = True
        self.store.set_status(run.run_id, "failed")
        self.store.add_event(
            "run_failed",
            f"batch {batch_id} failed on {len(failed_by)} worker(s), {attempts} tries; last "
            f"error: {error}",
            run_id=run.run_id,
        )

    def forget_failures(self, batch_id: str) -> None:
        self._failed_by.pop(batch_id, None)
        self._attempts.pop(batch_id, None)


def payload_of(query: zenoh.Query) -> bytes:
    """A query's payload bytes; ProtocolError if it has none."""
    if query.payload is None:
        raise ProtocolError("query has no payload")
    return query.payload.to_bytes()
