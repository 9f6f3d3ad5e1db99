"""The coordinator's service loop over Zenoh (DESIGN 2): pull model, leases, liveliness.

Zenoh callbacks only enqueue events; one thread (the caller of :meth:`Coordinator.serve`)
owns every run, the scheduler and the store, so the core needs no locks. Work queries are held
open (long-poll) until a batch is ready or ``hold_seconds`` pass (then answered ``idle``).
Result queries are validated and acknowledged before they are applied, so the worker can ask
for its next batch while the coordinator trains critics.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import zenoh

from common import protocol
from common.errors import ProtocolError
from coordinator import checkpoint
from coordinator.local_rollout import LOCAL_WORKER_ID, LocalRollouts
from coordinator.parallel import Split
from coordinator.run import Run
from coordinator.scheduler import Outcome, Scheduler
from coordinator.storage import DatabaseLockedError, ResultsStore

log = logging.getLogger("bfc.coordinator")

MAX_FAILURES_PER_BATCH = 3
#: a locked database at the end is retried this many times (each waits the busy timeout)
FINAL_FLUSH_ATTEMPTS = 60


@dataclass
class ServiceOptions:
    hold_seconds: float = 1.0  #: longest a work query is held before the answer ``idle``
    deadline_seconds: float = 30.0  #: a leased batch not returned by then is handed out again
    flush_seconds: float = 0.5  #: how often buffered rows are committed
    #: how often each run's full state is saved for resume (see bench/README.md for the cost)
    checkpoint_seconds: float = 300.0
    #: threads that train critics and run the CEM of different runs at once
    apply_threads: int = 2
    stop_grace_seconds: float = 0.5  #: how long ``stop`` is answered after the last run ends
    #: rollout threads in this process (coordinator/local_rollout.py); 0 = remote workers only
    local_threads: int = 0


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


@dataclass
class Progress:
    """What the CLI shows: per run (run id -> generations done)."""

    done: dict[int, int]
    total: dict[int, int]
    last_score: dict[int, float]
    workers: int  #: remote workers (bfc-worker processes) that announced themselves
    batches_in_flight: int
    local_threads: int = 0  #: rollout threads in the coordinator's process


class Coordinator:
    def __init__(
        self,
        session: zenoh.Session,
        experiment_id: str,
        runs: list[Run],
        store: ResultsStore,
        options: ServiceOptions | None = None,
        on_progress: Callable[[Progress], None] | None = None,
    ) -> None:
        self.session = session
        self.experiment = experiment_id
        self.runs = {run.run_id: run for run in runs}
        self.store = store
        self.options = options or ServiceOptions()
        self.on_progress = on_progress
        self.scheduler = Scheduler(self.options.deadline_seconds)
        self._events: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._held: deque[tuple[float, str, zenoh.Query]] = deque()
        self._workers: set[str] = set()
        self._failures: dict[str, int] = {}
        self._last_score: dict[int, float] = {}
        self._checkpointed: dict[int, float] = {}
        self._busy: set[int] = set()
        self._pool = ThreadPoolExecutor(
            max_workers=self.options.apply_threads, thread_name_prefix="bfc-apply"
        )
        # A second pool for the pieces of a split apply (coordinator/parallel.py): a piece
        # queued on the apply pool could wait behind the very apply that is waiting for it.
        helpers = self.options.apply_threads - 1
        self._split = (
            Split(ThreadPoolExecutor(max_workers=helpers, thread_name_prefix="bfc-split"))
            if helpers > 0
            else None
        )
        self._local = LocalRollouts(self.options.local_threads)
        self.stop_requested = threading.Event()

    # -- zenoh callbacks (other threads): enqueue only -----------------------------------------

    def _on_work(self, query: zenoh.Query) -> None:
        self._events.put(("work", query))

    def _on_result(self, query: zenoh.Query) -> None:
        self._events.put(("result", query))

    def _on_worker_token(self, sample: zenoh.Sample) -> None:
        self._events.put(("token", (str(sample.key_expr), sample.kind)))

    def _on_status(self, query: zenoh.Query) -> None:
        self._events.put(("status", query))

    # -- the loop --------------------------------------------------------------------------------

    def serve(self) -> bool:
        """Run until every run finished (True) or a stop was requested (False)."""
        exp = self.experiment
        declared = [
            self.session.declare_queryable(protocol.key_work(exp), self._on_work),
            self.session.declare_queryable(protocol.key_result(exp), self._on_result),
            self.session.declare_queryable(protocol.key_status(exp), self._on_status),
            self.session.liveliness().declare_subscriber(
                protocol.key_workers(exp), self._on_worker_token, history=True
            ),
        ]
        token = self.session.liveliness().declare_token(protocol.key_coordinator(exp))
        try:
            for run in self.runs.values():
                if not run.finished:
                    self._submit(run)
            completed = self._loop()
            self._drain_applies()
            self._flush(final=True)
            self._answer_stop()
            return completed
        finally:
            token.undeclare()
            for entity in declared:
                entity.undeclare()
            while self._held:
                _, _, query = self._held.popleft()
                query.drop()

    def _loop(self) -> bool:
        next_flush = time.monotonic() + self.options.flush_seconds
        while not self.stop_requested.is_set():
            if not self._busy and all(run.finished for run in self.runs.values()):
                return True
            now = time.monotonic()
            wake = min(next_flush, now + 0.25)
            if self._held:
                wake = min(wake, self._held[0][0] + self.options.hold_seconds)
            deadline = self.scheduler.next_deadline()
            if deadline is not None:
                wake = min(wake, deadline)
            self._handle_events(max(0.0, wake - now))
            now = time.monotonic()
            for batch_id in self.scheduler.expire(now):
                log.warning("batch %s passed its deadline; handing it out again", batch_id)
                self.store.add_event("requeue_deadline", batch_id)
            self._serve_held(now)
            if now >= next_flush:
                self._flush()
                next_flush = now + self.options.flush_seconds
        return False

    def _handle_events(self, timeout: float) -> None:
        try:
            events = [self._events.get(timeout=timeout)]
        except queue.Empty:
            return
        while True:
            try:
                events.append(self._events.get_nowait())
            except queue.Empty:
                break
        to_apply = []
        for kind, value in events:
            if kind == "token":
                self._token_changed(*value)
        for kind, value in events:
            if kind == "result":
                accepted = self._receive_result(value)
                if accepted is not None:
                    to_apply.append(accepted)
            elif kind == "rolled":
                accepted = self._receive_local(*value)
                if accepted is not None:
                    to_apply.append(accepted)
            elif kind == "work":
                self._held.append((time.monotonic(), "", value))
            elif kind == "status":
                self._answer_status(value)
        self._serve_held(time.monotonic())
        for run, trajectories in to_apply:
            self._start_apply(run, trajectories)
        for kind, value in events:
            if kind == "applied":
                self._finish_apply(*value)
        self._serve_held(time.monotonic())

    # -- workers ---------------------------------------------------------------------------------

    def _token_changed(self, key: str, kind: zenoh.SampleKind) -> None:
        worker_id = key.rsplit("/", 1)[-1]
        if kind == zenoh.SampleKind.PUT:
            if worker_id not in self._workers:
                self._workers.add(worker_id)
                log.info("worker %s joined", worker_id)
                self.store.add_event("worker_joined", worker_id=worker_id)
        else:
            self._workers.discard(worker_id)
            lost = self.scheduler.worker_lost(worker_id)
            log.info("worker %s left; re-queued %d batch(es)", worker_id, len(lost))
            self.store.add_event("worker_lost", ",".join(lost), worker_id=worker_id)

    def _serve_held(self, now: float) -> None:
        """Hand queued batches out: to idle local rollout threads first, then to the remote
        workers' held work queries (answered ``idle`` once held for ``hold_seconds``)."""
        self._serve_local(now)
        while self._held:
            arrived, _, query = self._held[0]
            worker_id = self._worker_of(query)
            if worker_id is None:
                self._held.popleft()
                query.drop()
                continue
            leased = self.scheduler.lease(worker_id, now)
            if leased is not None:
                self._held.popleft()
                _, prepared = leased
                query.reply(protocol.key_work(self.experiment), prepared.wire(self.experiment))
                query.drop()
            elif now - arrived >= self.options.hold_seconds:
                self._held.popleft()
                query.reply(
                    protocol.key_work(self.experiment), protocol.pack(self.experiment, "idle")
                )
                query.drop()
            else:
                break

    def _serve_local(self, now: float) -> None:
        while self._local.idle() > 0:
            leased = self.scheduler.lease(LOCAL_WORKER_ID, now)
            if leased is None:
                return
            batch_id, prepared = leased
            # Split the episodes over two threads while cores would otherwise idle: nothing
            # else is queued and other applies use under half of the cores.
            queued = self.scheduler.queued()
            alone = queued == 0 and 2 * len(self._busy) < self.options.apply_threads
            split = self._split if alone else None
            self._local.start(
                prepared.batch,
                split,
                lambda done, batch_id=batch_id: self._events.put(("rolled", (batch_id, done))),
            )

    def _receive_local(self, batch_id: str, done: Any) -> tuple[Run, Any] | None:
        """A local rollout thread's outcome; return what to apply, if anything."""
        self._local.finished()
        error = done.exception()
        if error is not None:
            self._worker_failed(LOCAL_WORKER_ID, batch_id, repr(error))
            return None
        if not self.scheduler.is_outstanding(batch_id):
            self.scheduler.complete(batch_id)  # counts the duplicate
            return None
        prepared = self.scheduler.payload(batch_id)
        self.scheduler.complete(batch_id)
        return prepared.run, done.result()

    def _worker_of(self, query: zenoh.Query) -> str | None:
        """The asking worker's id, or None (the bad query is answered with an error)."""
        try:
            body = protocol.unpack(_payload(query), self.experiment)
            if body["type"] != "work_request":
                raise ProtocolError(f"unexpected {body['type']!r} on the work key")
            return protocol.decode_worker_id(body)
        except ProtocolError as error:
            self._reject(query, "work", error)
            return None

    def _reject(self, query: zenoh.Query, where: str, error: Exception) -> None:
        log.warning("rejected a %s message: %s", where, error)
        self.store.add_event("rejected_message", f"{where}: {error}")
        query.reply_err(protocol.pack(self.experiment, "error", reason=str(error)))

    # -- results ---------------------------------------------------------------------------------

    def _receive_result(self, query: zenoh.Query) -> tuple[Run, Any] | None:
        """Validate and acknowledge one result query; return what to apply, if anything."""
        try:
            body = protocol.unpack(_payload(query), self.experiment)
            if body["type"] == "failure":
                worker_id, batch_id, error = protocol.decode_failure(body)
                self._worker_failed(worker_id, batch_id, error)
                self._ack(query, accepted=False, reason="failure recorded")
                return None
            if body["type"] != "result":
                raise ProtocolError(f"unexpected {body['type']!r} on the result key")
            batch_id = body.get("batch_id")
            if not isinstance(batch_id, str) or not self.scheduler.is_outstanding(batch_id):
                self.scheduler.complete(str(batch_id))  # counts the duplicate
                self._ack(query, accepted=False, reason="duplicate or late result")
                return None
            run = self.scheduler.payload(batch_id).run
            result = protocol.decode_result(body, run.expected_episodes())
        except ProtocolError as error:
            self._reject(query, "result", error)
            query.drop()
            return None
        outcome = self.scheduler.complete(batch_id)
        self._ack(query, accepted=True, reason=outcome.value)
        assert outcome in (Outcome.ACCEPTED, Outcome.NOT_LEASED)
        return run, result.trajectories

    def _ack(self, query: zenoh.Query, accepted: bool, reason: str) -> None:
        query.reply(
            protocol.key_result(self.experiment),
            protocol.pack(self.experiment, "ack", accepted=accepted, reason=reason),
        )
        query.drop()

    def _worker_failed(self, worker_id: str, batch_id: str, error: str) -> None:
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

    def _start_apply(self, run: Run, trajectories: Any) -> None:
        """Train, evolve and encode the run's next batch on a pool thread (the kernels release
        the GIL), so this thread keeps serving workers meanwhile. A run has at most one batch
        outstanding, so it is never applied twice at once."""
        # Split a run's apply over the idle cores while other applies use under half of them:
        # a single run's chain, or a sweep's last runs. Same numbers either way.
        idle = 2 * len(self._busy) < self.options.apply_threads
        split = self._split if idle else None
        self._busy.add(run.run_id)
        future = self._pool.submit(self._apply_and_prepare, run, trajectories, split)
        future.add_done_callback(
            lambda done, run=run: self._events.put(("applied", (run, done.result())))
        )

    def _apply_and_prepare(self, run: Run, trajectories: Any, split: Split | None) -> tuple:
        """(record, the next batch Prepared or None, error or None); on a pool thread. The
        batch is encoded here, off the loop thread, unless local threads will take it."""
        try:
            record = run.apply(trajectories, split)
            if run.finished:
                return record, None, None
            prepared = Prepared(run, run.next_batch())
            if self._local.threads == 0:
                prepared.wire(self.experiment)
            return record, prepared, None
        except Exception as error:  # a bug in one run must not take the other runs down
            log.exception("run %d failed at step %d", run.run_id, run.step)
            return None, None, error

    def _finish_apply(self, run: Run, outcome: tuple) -> None:
        record, prepared, error = outcome
        self._busy.discard(run.run_id)
        if error is not None:
            run.failed = True
            self.store.set_status(run.run_id, "failed")
            self.store.add_event("run_failed", f"step {run.step}: {error!r}", run_id=run.run_id)
            return
        if record is not None:
            self.store.add_generation(run.run_id, record, run.generations_done)
            self._last_score[run.run_id] = record.score
        if run.finished:
            if run.evaluation is not None:
                self.store.add_evaluation(run.run_id, run.evaluation)
            self.store.set_status(run.run_id, "completed")
        else:
            self.scheduler.submit(prepared.batch.batch_id, prepared)

    def _drain_applies(self) -> None:
        """Wait for the applies in flight and record their outcomes (on stop)."""
        self._pool.shutdown(wait=True)
        self._local.shutdown()
        if self._split is not None:
            self._split.executor.shutdown(wait=True)
        pending = []
        while True:
            try:
                pending.append(self._events.get_nowait())
            except queue.Empty:
                break
        for kind, value in pending:
            if kind == "applied":
                self._finish_apply(*value)
            else:
                self._events.put((kind, value))  # still answered by _answer_stop

    def _submit(self, run: Run) -> None:
        batch = run.next_batch()
        self.scheduler.submit(batch.batch_id, Prepared(run, batch))

    # -- storage, status, shutdown -----------------------------------------------------------

    def _checkpoint(self, everything: bool = False) -> None:
        """Queue checkpoints of the runs whose last one is older than checkpoint_seconds
        (of every unfinished run when ``everything``); they land with the next flush."""
        now = time.monotonic()
        if not self._checkpointed:  # the first call spreads the runs' due times
            self._checkpointed = checkpoint.staggered_clocks(
                list(self.runs), self.options.checkpoint_seconds, now
            )
        for run in self.runs.values():
            if run.finished or run.run_id in self._busy:
                continue  # a run being applied on a pool thread is not in a consistent state
            last = self._checkpointed[run.run_id]
            if everything or now - last >= self.options.checkpoint_seconds:
                self.store.add_checkpoint(run.run_id, run.step, checkpoint.dump(run))
                self._checkpointed[run.run_id] = now

    def _flush(self, final: bool = False) -> None:
        if final:
            self._checkpoint(everything=True)
        else:
            self._checkpoint()
        attempts = FINAL_FLUSH_ATTEMPTS if final else 1
        for attempt in range(attempts):
            try:
                self.store.flush()
                break
            except DatabaseLockedError as error:
                if attempt == attempts - 1 and final:
                    raise
                log.warning(
                    "%s; keeping %d rows in memory and retrying", error, self.store.pending()
                )
        if self.on_progress is not None:
            self.on_progress(self.progress())

    def progress(self) -> Progress:
        return Progress(
            done={run_id: run.generations_done for run_id, run in self.runs.items()},
            total={run_id: run.config.generations for run_id, run in self.runs.items()},
            last_score=dict(self._last_score),
            workers=len(self._workers),
            batches_in_flight=self.scheduler.outstanding(),
            local_threads=self._local.threads,
        )

    def _answer_status(self, query: zenoh.Query) -> None:
        progress = self.progress()
        body = protocol.pack(
            self.experiment,
            "status",
            workers=progress.workers,
            local_threads=progress.local_threads,
            runs=[
                [run_id, progress.done[run_id], progress.total[run_id]]
                for run_id in sorted(progress.done)
            ],
        )
        query.reply(protocol.key_status(self.experiment), body)
        query.drop()

    def _answer_stop(self) -> None:
        """Tell asking workers to stop, for a short grace period."""
        stop = protocol.pack(self.experiment, "stop")
        until = time.monotonic() + self.options.stop_grace_seconds
        while True:
            while self._held:
                _, _, query = self._held.popleft()
                query.reply(protocol.key_work(self.experiment), stop)
                query.drop()
            remaining = until - time.monotonic()
            if remaining <= 0:
                return
            try:
                kind, value = self._events.get(timeout=remaining)
            except queue.Empty:
                return
            if kind == "work":
                self._held.append((0.0, "", value))
            elif kind == "result":
                self._ack(value, accepted=False, reason="coordinator stopping")
            elif kind == "status":
                self._answer_status(value)


def _payload(query: zenoh.Query) -> bytes:
    if query.payload is None:
        raise ProtocolError("query has no payload")
    return query.payload.to_bytes()
