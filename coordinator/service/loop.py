"""The coordinator's service loop over Zenoh (DESIGN 2): pull model, leases, liveliness.

Zenoh callbacks and the pool threads only post events (events.py); one thread (the caller of
:meth:`Coordinator.serve`) owns every run, the scheduler and the store, so the core needs no
locks. Applies (critics, CEM, the next batch) run on the apply pool, since the kernels release
the GIL; where each piece of work runs is decided in one place (compute.py). Handing batches
out and taking results back is :class:`~bfc.coordinator.service.dispatch.Dispatch`. Result
queries are validated and acknowledged before they are applied, so a worker can ask for its
next batch while the coordinator trains critics.
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import threading
import time
from collections.abc import Callable

import zenoh

from bfc.common import protocol
from bfc.common.trajectories import Trajectories
from bfc.coordinator.run import Run
from bfc.coordinator.science.pieces import Split
from bfc.coordinator.service.compute import ComputePolicy
from bfc.coordinator.service.dispatch import MAX_FAILURES_PER_BATCH, Dispatch, Prepared
from bfc.coordinator.service.events import (
    Applied,
    ApplyOutcome,
    Event,
    LocalRolled,
    ResultSent,
    StatusAsked,
    WorkAsked,
    WorkerTokenChanged,
)
from bfc.coordinator.service.options import Progress, ServiceOptions
from bfc.coordinator.service.rollout_threads import LOCAL_WORKER_ID, roll_out
from bfc.coordinator.service.scheduler import Scheduler
from bfc.coordinator.store import checkpoint
from bfc.coordinator.store.results_store import DatabaseLockedError, ResultsStore

log = logging.getLogger("bfc.coordinator")

__all__ = ["MAX_FAILURES_PER_BATCH", "Coordinator", "Progress", "ServiceOptions"]

#: a locked database at the end is retried this many times (each waits the busy timeout)
FINAL_FLUSH_ATTEMPTS = 60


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
        self._events: queue.Queue[Event] = queue.Queue()
        self._busy: set[int] = set()  # runs being applied on a pool thread
        self.compute = ComputePolicy(self.options.apply_threads)
        self.dispatch = Dispatch(
            experiment_id,
            self.options,
            self.scheduler,
            store,
            self._events.put,
            lambda: self.compute.split_for(len(self._busy)),
        )
        self._last_score: dict[int, float] = {}
        self._checkpointed: dict[int, float] = {}
        self._draining = False  # set on stop: applies in flight start no new ones
        self.stop_requested = threading.Event()

    # -- zenoh callbacks (other threads): post only ----------------------------------------------

    def _on_work(self, query: zenoh.Query) -> None:
        self._events.put(WorkAsked(query))

    def _on_result(self, query: zenoh.Query) -> None:
        self._events.put(ResultSent(query))

    def _on_worker_token(self, sample: zenoh.Sample) -> None:
        self._events.put(WorkerTokenChanged(str(sample.key_expr), sample.kind))

    def _on_status(self, query: zenoh.Query) -> None:
        self._events.put(StatusAsked(query))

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
            self.dispatch.drop_held()

    def _loop(self) -> bool:
        next_flush = time.monotonic() + self.options.flush_seconds
        while not self.stop_requested.is_set():
            if not self._busy and all(run.finished for run in self.runs.values()):
                return True
            now = time.monotonic()
            wake = min(next_flush, now + 0.25)
            for due in (self.dispatch.next_hold_expiry(), self.scheduler.next_deadline()):
                if due is not None:
                    wake = min(wake, due)
            self._handle_events(max(0.0, wake - now))
            now = time.monotonic()
            for batch_id in self.scheduler.expire(now):
                log.warning("batch %s passed its deadline; handing it out again", batch_id)
                self.store.add_event("requeue_deadline", batch_id)
            self.dispatch.serve(now)
            if now >= next_flush:
                self._flush()
                next_flush = now + self.options.flush_seconds
        return False

    def _handle_events(self, timeout: float) -> None:
        """Handle every queued event, in the order that keeps workers busy: liveliness first,
        then results and work queries (so freed batches go out before the applies start),
        then the applies' outcomes."""
        try:
            events = [self._events.get(timeout=timeout)]
        except queue.Empty:
            return
        while True:
            try:
                events.append(self._events.get_nowait())
            except queue.Empty:
                break
        for event in events:
            if isinstance(event, WorkerTokenChanged):
                self.dispatch.token_changed(event.key, event.kind)
        to_apply: list[tuple[Run, Trajectories]] = []
        for event in events:
            match event:
                case ResultSent(query):
                    accepted = self.dispatch.receive_result(query)
                    if accepted is not None:
                        to_apply.append(accepted)
                case LocalRolled(batch_id, done):
                    accepted = self.dispatch.receive_local(batch_id, done)
                    if accepted is not None:
                        to_apply.append(accepted)
                case WorkAsked(query):
                    self.dispatch.hold(query, time.monotonic())
                case StatusAsked(query):
                    self._answer_status(query)
        self.dispatch.serve(time.monotonic())
        for run, trajectories in to_apply:
            self._start_apply(run, trajectories)
        for event in events:
            if isinstance(event, Applied):
                self._finish_apply(event)
        self.dispatch.serve(time.monotonic())

    # -- applies -----------------------------------------------------------------------------

    def _start_apply(self, run: Run, trajectories: Trajectories) -> None:
        """Train, evolve and prepare the run's next batch on a pool thread (the kernels release
        the GIL), so this thread keeps serving workers meanwhile. A run has at most one batch
        outstanding, so it is never applied twice at once."""
        split = self.compute.split_for(len(self._busy))  # same numbers either way
        local = self.dispatch.local
        chained = self.compute.chain(
            local.idle(), self.scheduler.queued(), len(self.dispatch.workers)
        )
        if chained:
            local.reserve()
        self._busy.add(run.run_id)
        future = self.compute.applies.submit(self._apply, run, trajectories, split, chained)
        future.add_done_callback(
            lambda done, run=run, chained=chained: self._events.put(
                Applied(run, done.result(), chained)
            )
        )

    def _apply(
        self, run: Run, trajectories: Trajectories, split: Split | None, chained: bool
    ) -> ApplyOutcome:
        """On a pool thread: :meth:`_apply_step`, keeping the logging team first when its
        generation is one kept for replays (a copy of 11.5 KB; nothing is computed twice)."""
        team = None
        generation = run.step - 1
        every = self.options.replay_every
        if generation >= 0 and every > 0 and (
            generation % every == 0 or generation == run.config.generations - 1
        ):
            team = (generation, *run.logging_team())
        outcome = self._apply_step(run, trajectories, split, chained)
        return outcome if team is None else dataclasses.replace(outcome, logging_team=team)

    def _apply_step(
        self, run: Run, trajectories: Trajectories, split: Split | None, chained: bool
    ) -> ApplyOutcome:
        """On a pool thread: apply, prepare the next batch, and roll it out here when
        ``chained``; else encode it here, off the loop thread, unless local threads take it."""
        try:
            record = run.apply(trajectories, split)
            if run.finished:
                return ApplyOutcome(record=record)
            prepared = Prepared(run, run.next_batch())
        except Exception as error:  # a bug in one run must not take the other runs down
            log.exception("run %d failed at step %d", run.run_id, run.step)
            return ApplyOutcome(error=error)
        if not chained:
            if self.dispatch.local.threads == 0:
                prepared.wire(self.experiment)
            return ApplyOutcome(record=record, prepared=prepared)
        try:
            rolled = roll_out(prepared.batch, split)
        except Exception as error:  # counted as a failed try; the queue tries it again
            return ApplyOutcome(record=record, prepared=prepared, rollout_error=error)
        return ApplyOutcome(record=record, prepared=prepared, rolled=rolled)

    def _finish_apply(self, applied: Applied) -> None:
        run, outcome = applied.run, applied.outcome
        self._busy.discard(run.run_id)
        if applied.chained:
            self.dispatch.local.finished()
        if outcome.error is not None:
            run.failed = True
            self.store.set_status(run.run_id, "failed")
            self.store.add_event(
                "run_failed", f"step {run.step}: {outcome.error!r}", run_id=run.run_id
            )
            return
        if outcome.record is not None:
            self.store.add_generation(run.run_id, outcome.record, run.generations_done)
            self._last_score[run.run_id] = outcome.record.score
            if outcome.logging_team is not None:
                self.store.add_logging_team(run.run_id, *outcome.logging_team)
        if run.finished:
            if not run.failed:
                self.store.add_final_distributions(
                    run.run_id, run.cem_state.move_alpha, run.cem_state.target_alpha
                )
            if run.evaluation is not None:
                self.store.add_evaluation(run.run_id, run.evaluation)
            self.store.set_status(run.run_id, "completed")
            return
        prepared = outcome.prepared
        assert prepared is not None
        if outcome.rollout_error is not None:
            self.scheduler.submit(prepared.batch.batch_id, prepared)
            self.dispatch.worker_failed(
                LOCAL_WORKER_ID, prepared.batch.batch_id, repr(outcome.rollout_error)
            )
        elif outcome.rolled is not None and not self._draining:
            # A chained run is never idle at a flush, so its checkpoint is taken here, between
            # two applies, where its state is consistent.
            self._checkpoint_run(run, time.monotonic())
            self._start_apply(run, outcome.rolled)  # the batch never needed the queue
        else:
            self.scheduler.submit(prepared.batch.batch_id, prepared)

    def _drain_applies(self) -> None:
        """Wait for the applies in flight and record their outcomes (on stop)."""
        self._draining = True
        self.compute.shutdown()
        self.dispatch.local.shutdown()
        pending = []
        while True:
            try:
                pending.append(self._events.get_nowait())
            except queue.Empty:
                break
        for event in pending:
            if isinstance(event, Applied):
                self._finish_apply(event)
            else:
                self._events.put(event)  # still answered by _answer_stop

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
        self._checkpoint(everything=final)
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
            workers=len(self.dispatch.workers),
            batches_in_flight=self.scheduler.outstanding(),
            local_threads=self.dispatch.local.threads,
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
            self.dispatch.answer_held(stop)
            remaining = until - time.monotonic()
            if remaining <= 0:
                return
            try:
                event = self._events.get(timeout=remaining)
            except queue.Empty:
                return
            match event:
                case WorkAsked(query):
                    self.dispatch.hold(query, 0.0)
                case ResultSent(query):
                    self.dispatch.ack(query, accepted=False, reason="coordinator stopping")
                case StatusAsked(query):
                    self._answer_status(query)
