"""The coordinator's service loop (docs/design.md §1.5 and §6): pull model, assignments, liveliness.

The same loop serves the first coordinator of an experiment and every coordinator that joins
it. Its runs come from a *run source* and go back to a *store*: for the first coordinator the
queue of runs in the database (run_lending.py) and the ResultsStore, for a joined one leases
over Zenoh and a store that streams run rows back (member.py). Either way the loop holds at
most ``max_active_runs`` runs in memory, takes more as runs finish, and ends when its source
has nothing more to give. Only the first coordinator serves status and joined processes.

The Zenoh edge (zenoh_edge.py) and the pool threads only post events (events.py); one thread
(the caller of :meth:`Coordinator.run_until_done`) owns every run, the scheduler and the store,
so the core needs no locks. Applies (critics, CEM, the next batch) run on the apply pool,
since the kernels release the GIL; where each piece of work runs is decided in one place
(compute.py). Handing batches out and taking results back is
:class:`~bfc.coordinator.service.dispatch.Dispatch`. Result queries are validated and
acknowledged before they are applied, so a worker can ask for its next batch while the
coordinator trains critics. After each turn the loop publishes a :class:`ProgressSnapshot`,
which status answers and the display read.

The route of a remote worker's result (3 thread hops, 3 queue trips, as before this layout;
decoding on arrival, on Zenoh's threads, was tried and left ~64 MB more resident in their
memory arenas under the mutated-messages test, so the bytes are read and decoded here):

1. Zenoh's thread: the query reaches the edge (zenoh_edge.py), which makes it an ``Asked``
   (its key's role, its size, a reader of its bytes, a reply handle) and offers it to the
   event queue, which refuses it at once if it is over its key's cap or the queue is full.
   Hop 1, trip 1 (the event queue).
2. The loop's thread: ``Dispatch.receive_result`` decodes it once
   (protocol.decode_result_query), checks the holder and token, checks the trajectories
   against the batch (``Result.trajectories_for``), completes the assignment and
   acknowledges; ``_start_apply`` submits the apply. Hop 2, trip 2 (the pool's work queue).
3. A pool thread: ``applying.apply_result`` (the spot-check rollout when one is due, critic
   training, CEM, the next batch, and with a free local thread the next batch's rollout
   too); its done callback puts ``Applied`` on the event queue. Hop 3, trip 3.
4. The loop's thread: ``_finish_apply`` stores the generation row (the store's buffer,
   written at the next flush) and queues the next batch, or applies the chained rollout at
   once (back to step 3, no queue trip for the batch).

The route of one generation of a run computed here with local threads: the next batch comes
out of the apply (step 3 above), and either the same pool thread rolls it out (chained: 2 hops
and 2 trips a generation, loop -> pool -> loop) or the scheduler queues it and a local
rollout thread takes it (rollout_threads.py: loop -> rollout thread -> loop through
``LocalRolled`` -> pool -> loop, 4 hops and 4 trips). For a remote worker the batch is encoded
once (``Prepared.wire``), handed out as the reply to its held work query, and its result
comes back as above.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable

from bfc.coordinator.run import Run
from bfc.coordinator.run_checkpoints import dump, dump_final
from bfc.coordinator.service.answers import Answers
from bfc.coordinator.service.applying import ApplySettings, apply_result
from bfc.coordinator.service.compute import ComputePolicy
from bfc.coordinator.service.dispatch import MAX_FAILURES_PER_BATCH, Dispatch
from bfc.coordinator.service.event_queue import EventQueue, Rejections
from bfc.coordinator.service.events import (
    RESULT,
    Accepted,
    Applied,
    ApplyOutcome,
    Asked,
    LocalRolled,
    MemberTokenChanged,
    Prepared,
    WorkerTokenChanged,
)
from bfc.coordinator.service.held_runs import HeldRuns
from bfc.coordinator.service.rewinds import Rewinds
from bfc.coordinator.service.rollout_threads import LOCAL_WORKER_ID
from bfc.coordinator.service.run_lending import RunLending
from bfc.coordinator.service.scheduler import Scheduler
from bfc.coordinator.service.settings import ServiceSettings
from bfc.coordinator.service.status import ProgressSnapshot, RecentRate, snapshot_of
from bfc.coordinator.service.zenoh_edge import CoordinatorEdge
from bfc.coordinator.store.results_store import DatabaseUnwritableError

log = logging.getLogger("bfc.coordinator")

__all__ = ["MAX_FAILURES_PER_BATCH", "Coordinator", "ProgressSnapshot", "ServiceSettings"]


class Coordinator:
    def __init__(
        self,
        session,
        experiment_id: str,
        source,
        store,
        settings: ServiceSettings | None = None,
        on_progress: Callable[[ProgressSnapshot], None] | None = None,
        lending: RunLending | None = None,
        member_id: str | None = None,
    ) -> None:
        """``session``: the Zenoh session (zenoh_edge.open_session, or a joined process's
        client session); ``source``: where runs come from (LendingSource, MemberSource);
        ``store``: where what they produce goes (ResultsStore, RemoteStore); ``lending``: the
        first coordinator's answers to joined ones; ``member_id``: this process's id when it
        joined another."""
        self.experiment = experiment_id
        self.source = source
        self.settings = settings or ServiceSettings()
        #: the runs in memory now, which are mid-apply, their checkpoint clocks
        self.held = HeldRuns(self.settings.checkpoint_seconds)
        self.runs = self.held.runs  # (the same dict, read here often)
        self.store = store
        self.lending = lending
        self.member_id = member_id
        self._completed = 0  # runs completed here (see completed_runs)
        self.on_progress = on_progress
        self.scheduler = Scheduler(self.settings.deadline_seconds)
        # Bad messages are counted per interval (event_queue.py); the queue bounds the queries
        # that outside peers can pile up, and never refuses an internal event.
        self.rejections = Rejections()
        self._events: EventQueue = EventQueue(experiment_id, self.rejections)
        self.edge = CoordinatorEdge(session, experiment_id, self._intake)
        self._busy = self.held.applying  # runs being applied on a pool thread
        #: runs of this process to compute again from generation 0: a quarantined member
        #: computed part of them (leased_run_rows.py); dropped once no apply is running
        self._revoked: set[int] = set()
        self.compute = ComputePolicy(self.settings.apply_threads)
        self.dispatch = Dispatch(
            experiment_id,
            self.settings,
            self.scheduler,
            store,
            self._events.put,
            lambda: self.compute.split_for(len(self._busy)),
            self._fail_run,
            member_id,
        )
        self.rewinds = Rewinds(self.held, self.scheduler, store, source, self.dispatch.trust,
                               self._submit)
        self._apply_settings = ApplySettings(experiment_id, self.settings.replay_every,
                                             self.settings.local_threads == 0)
        self.dispatch.rejections = self.rejections
        if lending is not None:
            lending.rejections = self.rejections
            lending.runs.revoke_own = self._revoked.add
        self._last_score: dict[int, float] = {}
        self._rate = RecentRate()  # the experiment's generations/s, for status answers
        self._draining = False  # set on stop: applies in flight start no new ones
        self.stop_requested = threading.Event()
        #: the latest published progress (what status and the display read)
        self.snapshot: ProgressSnapshot = self._publish()
        self.answers = Answers(experiment_id, self.dispatch, lending, store,
                               lambda: self.snapshot, self.settings.stop_grace_seconds,
                               joined=member_id is not None)

    @property
    def completed_runs(self) -> int:
        """Runs completed here, less those sent back to the queue by a rewind."""
        return self._completed - self.rewinds.reopened

    # -- the edge's callbacks (Zenoh's threads): post only ------------------------------------

    def _intake(self, event, kind: str | None) -> None:
        """Take an event from the edge: a liveliness change (``kind`` None) always; a query
        within the queue's bounds (event_queue.py)."""
        if kind is None:
            self._events.put(event)
        else:
            self._events.put_query(event)

    # -- the loop --------------------------------------------------------------------------------

    def run_until_done(self) -> bool:
        """Run until every run finished (True) or a stop was requested (False)."""
        if self.member_id is None:
            self.edge.open_first(lending=self.lending is not None)
        else:
            self.edge.open_joined(self.member_id)
        try:
            completed = self._loop()
            self._drain_applies()
            if not completed and self.member_id is not None:
                for run in self.runs.values():
                    if not run.finished:
                        # another process continues it
                        self.store.release(run.run_id, run.step, dump(run))
            self.rejections.write(self.store, final=True)  # before the last run rows
            self._flush(final=True)
            self._answer_stop()
            self.rejections.write(self.store, final=True)  # those of the stop's grace period
            return completed
        finally:
            if self.lending is not None:
                self.lending.stop()
            self.edge.close()
            self.dispatch.drop_held()

    def _loop(self) -> bool:
        next_flush = time.monotonic() + self.settings.flush_seconds
        while not self.stop_requested.is_set():
            self._retire_finished()
            self._refill()
            if not self._busy and not self.runs and self.source.finished():
                if not self._grow(final=True):
                    return True
                continue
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
            self.dispatch.answer_waiting(now)
            if self.lending is not None:
                self.lending.tick()
            self.rejections.write(self.store)  # the intervals closed by now
            if now >= next_flush:
                self._flush()
                next_flush = now + self.settings.flush_seconds
            self.snapshot = self._publish()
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
            match event:
                case WorkerTokenChanged(worker_id, present):
                    self.dispatch.token_changed(worker_id, present)
                case MemberTokenChanged(member_id, present) if self.lending is not None:
                    self.lending.member_changed(member_id, present)
        to_apply: list[Accepted] = []
        for event in events:
            match event:
                case Asked(kind=kind) if kind == RESULT:
                    accepted = self.dispatch.receive_result(event)
                    if accepted is not None:
                        to_apply.append(accepted)
                case LocalRolled(batch_id, done):
                    accepted = self.dispatch.receive_local(batch_id, done)
                    if accepted is not None:
                        to_apply.append(accepted)
                case Asked():
                    self.answers.answer(event, stopping=False)
        self.dispatch.answer_waiting(time.monotonic())
        for accepted in to_apply:
            self._start_apply(accepted)
        for event in events:
            if isinstance(event, Applied):
                self._finish_apply(event)
        self.dispatch.answer_waiting(time.monotonic())

    # -- the runs in memory ------------------------------------------------------------------

    def _refill(self) -> None:
        """Take runs from the source up to ``max_active_runs`` and queue their next batch."""
        if self._draining:
            return
        room = self.settings.max_active_runs - len(self.runs)
        if room <= 0:
            return
        now = time.monotonic()
        for run in self.source.take(room):
            self.held.add(run, now)
            if not run.finished:
                self._submit(run)

    def _retire_finished(self) -> None:
        """Let go of finished runs (their last rows are in the store's buffer), and of runs
        the first coordinator refused (leased again elsewhere)."""
        refused = self.store.refused()
        for run in list(self.runs.values()):
            if run.run_id in self._busy:
                continue
            if run.run_id in self._revoked:
                self._revoked.discard(run.run_id)
                self.rewinds.forget(run.run_id)
                self._drop(run)
                self.store.rewind(run.run_id, 0, None)
                self.source.note(run.run_id, 0)
                self.source.leases.release(run.run_id)
                self.store.add_event("run_rewound", "to generation 0 (a quarantined "
                                     "coordinator process computed part of it)",
                                     run_id=run.run_id)
            elif refused and run.run_id in refused:
                refused.discard(run.run_id)
                self.rewinds.forget(run.run_id)
                self._drop(run)
                log.warning("run %d is computed by another process now; dropped here",
                            run.run_id)
            elif run.finished:
                self.rewinds.finished(run.run_id)
                if not run.failed:
                    self._completed += 1
                    # What a later command needs of it, in place of its checkpoint.
                    self.store.add_final_state(run.run_id, run.step, dump_final(run))
                self._drop(run)
                self.source.done_with(run)

    def _drop(self, run: Run) -> None:
        batch_id = run.batch_id()
        if self.scheduler.is_outstanding(batch_id):
            self.scheduler.complete(batch_id)  # a result still on its way is ignored
        self.held.remove(run)

    # -- applies -----------------------------------------------------------------------------

    def _start_apply(self, accepted: Accepted) -> None:
        """Train, evolve and prepare the run's next batch on a pool thread (the kernels release
        the GIL), so this thread keeps serving workers meanwhile. A run has at most one batch
        outstanding, so it is never applied twice at once. A remote result applied unchecked
        is recorded first, with a snapshot to rewind to when one is due (verification.py)."""
        run = accepted.run
        self.rewinds.before_apply(accepted)
        split = self.compute.split_for(len(self._busy))  # same numbers either way
        local = self.dispatch.local
        chained = self.compute.chain(
            local.idle(), self.scheduler.queued(), len(self.dispatch.workers)
        )
        if chained:
            local.reserve()
        self._busy.add(run.run_id)
        future = self.compute.applies.submit(apply_result, accepted, split, chained,
                                             self._apply_settings)
        future.add_done_callback(
            lambda done, run=run, chained=chained: self._events.put(
                Applied(run, done.result(), chained)
            )
        )

    def _finish_apply(self, applied: Applied) -> None:
        run, outcome = applied.run, applied.outcome
        self._busy.discard(run.run_id)
        if applied.chained:
            self.dispatch.local.finished()
        self._record_apply(run, outcome)
        self.rewinds.after_apply(run, outcome)

    def _record_apply(self, run: Run, outcome: ApplyOutcome) -> None:
        if outcome.error is not None:
            self._fail_run(run, f"step {run.step}: {outcome.error!r}")
            return
        if outcome.record is not None:
            self.store.add_generation(run.run_id, outcome.record, run.generations_done)
            self._last_score[run.run_id] = outcome.record.score
            self.source.note(run.run_id, run.generations_done)
            if outcome.logging_team is not None:
                self.store.add_logging_team(run.run_id, *outcome.logging_team)
        if run.finished:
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
            self._queue_checkpoint(run, self.held.checkpoint_of(run, time.monotonic()))
            self._start_apply(Accepted(run, outcome.rolled))  # the batch never needed the queue
        else:
            self.scheduler.submit(prepared.batch.batch_id, prepared)

    def _fail_run(self, run: Run, detail: str) -> None:
        """The one place a run is marked failed (an apply that raised, or a batch that failed
        on too many workers): it is let go at the next turn, its status and why stored."""
        run.fail()
        self.store.set_status(run.run_id, "failed")
        self.store.add_event("run_failed", detail, run_id=run.run_id)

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
        (of every unfinished run when ``everything``), except those mid-apply, whose state is
        not consistent; they land with the next flush."""
        for run, state in self.held.due_checkpoints(time.monotonic(), everything):
            self._queue_checkpoint(run, state)

    def _queue_checkpoint(self, run: Run, state: bytes | None) -> None:
        if state is not None:
            self.store.add_checkpoint(run.run_id, run.step, state)

    def _flush(self, final: bool = False) -> None:
        """Write what the store holds. A locked or full database pauses the writes, not the
        runs: the store keeps the rows, says so and tries again later, until they reach its
        bound; then the loop stops cleanly, as on Ctrl-C (the caller exits with code 3). The
        final flush waits for the database (the store's wait, with backoff) and raises
        DatabaseUnwritableError if it stays unwritable; the rows are still in the store."""
        self._checkpoint(everything=final)
        if final:
            self.store.flush_waiting()
        else:
            try:
                self.store.flush()
                self._grow()
            except DatabaseUnwritableError:
                if self.store.must_stop():
                    self.stop_requested.set()
        if self.on_progress is not None:
            self.on_progress(self.progress())

    def _grow(self, final: bool = False) -> bool:
        """A study that decides its seeds may add runs once finished ones are stored (the
        first coordinator's source only, run_lending.py); ``final``: flush first, as every
        run has finished. Whether it added any."""
        if self.lending is None or self.source.grower is None:
            return False
        if final:
            self.store.flush_waiting()
        return self.source.grow()

    def _publish(self) -> ProgressSnapshot:
        """The progress now, as a frozen snapshot (status.snapshot_of)."""
        dispatch = self.dispatch
        return snapshot_of(self.held.runs, self._last_score,
                           None if self.lending is None else self.source,
                           [] if self.lending is None else self.lending.status()["members"],
                           dispatch.workers, dispatch.local.threads, dispatch.dropped,
                           dispatch.trust.quarantined, self.scheduler.outstanding(),
                           self._rate)

    def progress(self) -> ProgressSnapshot:
        """The progress now (published afresh)."""
        self.snapshot = self._publish()
        return self.snapshot

    def _answer_stop(self) -> None:
        """Tell asking workers to stop, for a short grace period; answer the other queries
        that come meanwhile (answers.py)."""
        self.snapshot = self._publish()
        self.answers.until_stopped(self._events)
