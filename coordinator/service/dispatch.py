"""Handing batches out and taking results back: the worker-facing part of the coordinator.

:class:`Dispatch` is composed into :class:`~bfc.coordinator.service.loop.Coordinator` and runs
on the service loop's thread only. It owns what concerns workers: the remote workers in view,
their held work queries, the failures per batch and the local rollout threads. It shares the
loop's scheduler and store, and posts events back to the loop's queue.

- queued batches go to idle local rollout threads first (rollout_threads.py), then to remote
  workers' held work queries (long-poll; answered ``idle`` after ``hold_seconds``);
- a remote result is validated, acknowledged and returned for applying; a duplicate or late
  one is acknowledged as such and ignored; a bad message is rejected with a logged event;
- a worker's failure releases its batch for another try, up to MAX_FAILURES_PER_BATCH;
- a worker's lost liveliness token re-queues its batches at once.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass

import zenoh

from bfc.common import protocol
from bfc.common.errors import ProtocolError
from bfc.common.trajectories import Trajectories
from bfc.coordinator.run import Run
from bfc.coordinator.science.pieces import Split
from bfc.coordinator.service.events import Event, LocalRolled
from bfc.coordinator.service.options import ServiceOptions
from bfc.coordinator.service.rejections import Rejections, kind_of, sender_of
from bfc.coordinator.service.rollout_threads import LOCAL_WORKER_ID, LocalRollouts
from bfc.coordinator.service.scheduler import Outcome, Scheduler
from bfc.coordinator.store.results_store import ResultsStore

log = logging.getLogger("bfc.coordinator")

MAX_FAILURES_PER_BATCH = 3


@dataclass
class Prepared:
    """A run's next batch, as the scheduler holds it. It is encoded for the wire only when a
    remote worker leases it: local rollout threads take the batch object itself."""

    run: Run
    batch: protocol.Batch
    encoded: bytes | None = None

    def wire(self, experiment: str) -> bytes:
        if self.encoded is None:
            self.encoded = protocol.encode_batch(experiment, self.batch)
        return self.encoded


class Dispatch:
    """The workers in view, their queries and failures; the local rollout threads."""

    def __init__(
        self,
        experiment: str,
        options: ServiceOptions,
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
        self._held: deque[tuple[float, zenoh.Query]] = deque()  # (arrival, work query)
        self._failures: dict[str, int] = {}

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
        """Keep a work query until a batch is queued or ``hold_seconds`` pass."""
        self._held.append((arrived, query))

    def next_hold_expiry(self) -> float | None:
        return self._held[0][0] + self.options.hold_seconds if self._held else None

    def serve(self, now: float) -> None:
        """Hand queued batches out: to idle local rollout threads first, then to the remote
        workers' held work queries (answered ``idle`` once held for ``hold_seconds``)."""
        self._serve_local(now)
        while self._held:
            arrived, query = self._held[0]
            worker_id = self._worker_of(query)
            if worker_id is None:
                self._held.popleft()
                query.drop()
                continue
            leased = self.scheduler.lease(worker_id, now)
            if leased is not None:
                self._held.popleft()
                _, prepared = leased
                query.reply(self.work_key, prepared.wire(self.experiment))
                query.drop()
            elif now - arrived >= self.options.hold_seconds:
                self._held.popleft()
                query.reply(self.work_key, protocol.pack(self.experiment, "idle"))
                query.drop()
            else:
                break

    def answer_held(self, body: bytes) -> None:
        """Answer every held work query with ``body`` (the ``stop`` message)."""
        while self._held:
            _, query = self._held.popleft()
            query.reply(self.work_key, body)
            query.drop()

    def drop_held(self) -> None:
        while self._held:
            _, query = self._held.popleft()
            query.drop()

    def _serve_local(self, now: float) -> None:
        while self.local.idle() > 0:
            leased = self.scheduler.lease(LOCAL_WORKER_ID, now)
            if leased is None:
                return
            batch_id, prepared = leased
            # Split the episodes over two threads while cores would otherwise idle.
            split = self._rollout_split() if self.scheduler.queued() == 0 else None
            self.local.start(
                prepared.batch,
                split,
                lambda done, batch_id=batch_id: self._post(LocalRolled(batch_id, done)),
            )

    def receive_local(self, batch_id: str, done: Future) -> tuple[Run, Trajectories] | None:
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
        return prepared.run, done.result()

    def _worker_of(self, query: zenoh.Query) -> str | None:
        """The asking worker's id, or None (the bad query is answered with an error)."""
        body = None
        try:
            body = protocol.unpack(payload_of(query), self.experiment)
            if body["type"] != "work_request":
                raise ProtocolError(f"unexpected {body['type']!r} on the work key")
            return protocol.decode_worker_id(body)
        except ProtocolError as error:
            self._reject(query, "work", error, body)
            return None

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

    def receive_result(self, query: zenoh.Query) -> tuple[Run, Trajectories] | None:
        """Validate and acknowledge one result query; return what to apply, if anything."""
        body = None
        try:
            body = protocol.unpack(payload_of(query), self.experiment)
            if body["type"] == "failure":
                worker_id, batch_id, error = protocol.decode_failure(body)
                self.worker_failed(worker_id, batch_id, error)
                self.ack(query, accepted=False, reason="failure recorded")
                return None
            if body["type"] != "result":
                raise ProtocolError(f"unexpected {body['type']!r} on the result key")
            batch_id = body.get("batch_id")
            if not isinstance(batch_id, str) or not self.scheduler.is_outstanding(batch_id):
                self.scheduler.complete(str(batch_id))  # counts the duplicate
                self.ack(query, accepted=False, reason="duplicate or late result")
                return None
            run = self.scheduler.payload(batch_id).run
            result = protocol.decode_result(body, run.expected_episodes())
        except ProtocolError as error:
            self._reject(query, "result", error, body)
            query.drop()
            return None
        outcome = self.scheduler.complete(batch_id)
        self.ack(query, accepted=True, reason=outcome.value)
        assert outcome in (Outcome.ACCEPTED, Outcome.NOT_LEASED)
        return run, result.trajectories

    def ack(self, query: zenoh.Query, accepted: bool, reason: str) -> None:
        query.reply(
            self.result_key,
            protocol.pack(self.experiment, "ack", accepted=accepted, reason=reason),
        )
        query.drop()

    def worker_failed(self, worker_id: str, batch_id: str, error: str) -> None:
        log.error("worker %s failed on batch %s: %s", worker_id, batch_id, error)
        self.store.add_event("worker_failure", f"{batch_id}: {error}", worker_id=worker_id)
        if not self.scheduler.is_outstanding(batch_id):
            return
        self._failures[batch_id] = self._failures.get(batch_id, 0) + 1
        if self._failures[batch_id] < MAX_FAILURES_PER_BATCH:
            self.scheduler.release(batch_id)
            return
        run = self.scheduler.payload(batch_id).run
        self.scheduler.complete(batch_id)
        run.failed = True
        self.store.set_status(run.run_id, "failed")
        self.store.add_event(
            "run_failed",
            f"batch {batch_id} failed {MAX_FAILURES_PER_BATCH} times; last error: {error}",
            run_id=run.run_id,
        )


def payload_of(query: zenoh.Query) -> bytes:
    """A query's payload bytes; ProtocolError if it has none."""
    if query.payload is None:
        raise ProtocolError("query has no payload")
    return query.payload.to_bytes()
