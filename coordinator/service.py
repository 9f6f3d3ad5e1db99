"""The coordinator's service loop over Zenoh (DESIGN 2): pull model, leases, liveliness.

Zenoh callbacks and the pool threads only enqueue events; one thread (the caller of
:meth:`Coordinator.serve`) owns every run, the scheduler and the store, so the core needs no
locks. Applies (critics, CEM, the next batch) run on a pool of threads, since the kernels
release the GIL; local rollouts on threads of their own. Handing batches out and taking
results back is coordinator/dispatch.py. Result queries are validated and acknowledged before
they are applied, so a worker can ask for its next batch while the coordinator trains critics.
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
from coordinator import checkpoint
from coordinator.dispatch import MAX_FAILURES_PER_BATCH, Dispatch, Prepared
from coordinator.local_rollout import LOCAL_WORKER_ID, LocalRollouts, roll_out
from coordinator.parallel import Split
from coordinator.run import Run
from coordinator.scheduler import Scheduler
from coordinator.storage import DatabaseLockedError, ResultsStore

log = logging.getLogger("bfc.coordinator")

__all__ = ["MAX_FAILURES_PER_BATCH", "Coordinator", "Progress", "ServiceOptions"]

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
class Progress:
    """What the CLI shows: per run (run id -> generations done)."""

    done: dict[int, int]
    total: dict[int, int]
    last_score: dict[int, float]
    workers: int  #: remote workers (bfc-worker processes) that announced themselves
    batches_in_flight: int
    local_threads: int = 0  #: rollout threads in the coordinator's process


class Coordinator(Dispatch):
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
        self._draining = False  # set on stop: applies in flight start no new ones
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

    def _start_apply(self, run: Run, trajectories: Any) -> None:
        """Train, evolve and encode the run's next batch on a pool thread (the kernels release
        the GIL), so this thread keeps serving workers meanwhile. A run has at most one batch
        outstanding, so it is never applied twice at once."""
        split = self._idle_split()  # same numbers either way
        # This apply's thread rolls the run's next batch out itself, saving two thread
        # hand-offs per generation, when nothing else waits for a local thread, or when no
        # remote worker is there to take the batch anyway (a 20-run sweep on 2 cores: +6 %).
        no_remote = not self._workers
        roll_next = self._local.idle() > 0 and (self.scheduler.queued() == 0 or no_remote)
        if roll_next:
            self._local.reserve()
        self._busy.add(run.run_id)
        future = self._pool.submit(self._apply_and_prepare, run, trajectories, split, roll_next)
        future.add_done_callback(
            lambda done, run=run, roll_next=roll_next: self._events.put(
                ("applied", (run, done.result(), roll_next))
            )
        )

    def _apply_and_prepare(
        self, run: Run, trajectories: Any, split: Split | None, roll_next: bool
    ) -> tuple:
        """(record, the next batch Prepared or None, its trajectories (or the rollout's error)
        or None, error or None); on a pool thread. The batch is rolled out here when
        ``roll_next``, else encoded here, off the loop thread, unless local threads take it."""
        try:
            record = run.apply(trajectories, split)
            if run.finished:
                return record, None, None, None
            prepared = Prepared(run, run.next_batch())
        except Exception as error:  # a bug in one run must not take the other runs down
            log.exception("run %d failed at step %d", run.run_id, run.step)
            return None, None, None, error
        rolled = None
        if roll_next:
            try:
                rolled = roll_out(prepared.batch, split)
            except Exception as error:  # counted as a failed try; the queue tries it again
                rolled = error
        elif self._local.threads == 0:
            prepared.wire(self.experiment)
        return record, prepared, rolled, None

    def _finish_apply(self, run: Run, outcome: tuple, roll_next: bool) -> None:
        record, prepared, rolled, error = outcome
        self._busy.discard(run.run_id)
        if roll_next:
            self._local.finished()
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
        elif isinstance(rolled, Exception):
            self.scheduler.submit(prepared.batch.batch_id, prepared)
            self._worker_failed(LOCAL_WORKER_ID, prepared.batch.batch_id, repr(rolled))
        elif rolled is not None and not self._draining:
            # A chained run is never idle at a flush, so its checkpoint is taken here, between
            # two applies, where its state is consistent.
            self._checkpoint_run(run, time.monotonic())
            self._start_apply(run, rolled)  # the batch never needed the queue
        else:
            self.scheduler.submit(prepared.batch.batch_id, prepared)

    def _drain_applies(self) -> None:
        """Wait for the applies in flight and record their outcomes (on stop)."""
        self._draining = True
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
        for run in self.runs.values():
            if run.run_id not in self._busy:
                # a run being applied on a pool thread is not in a consistent state
                self._checkpoint_run(run, now, everything)

    def _checkpoint_run(self, run: Run, now: float, everything: bool = False) -> None:
        """Queue the run's checkpoint if it is due; the run must not be mid-apply."""
        if not self._checkpointed:  # the first call spreads the runs' due times
            self._checkpointed = checkpoint.staggered_clocks(
                list(self.runs), self.options.checkpoint_seconds, now
            )
        if run.finished:
            return
        if everything or now - self._checkpointed[run.run_id] >= self.options.checkpoint_seconds:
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
