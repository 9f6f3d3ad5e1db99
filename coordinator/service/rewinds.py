"""Quarantine and rewinds: what the loop does when a spot-check catches a worker lying.

:class:`Rewinds` is composed into the service loop (loop.py) and runs on its thread. Before a
run applies a remote result that was not checked it records that in a
:class:`~bfc.coordinator.service.verification.RunHistory` (with a snapshot when one is due).
When a checked result differs from this process's own rollout, :meth:`Rewinds.after_apply`
quarantines the worker (WorkerTrust), hands its batches out again, and puts every run that
applied one of its unchecked results back to a snapshot before the first of them, or to
generation 0. The rows from there on are deleted from the store (buffered or stored) and
computed again; determinism makes them exact (docs/design.md §3.3). A run being applied at
that moment is rewound when its apply ends; a run that finished here goes back to the queue
from generation 0.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Protocol

from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.run import Run
from bfc.coordinator.service.events import Accepted, ApplyOutcome
from bfc.coordinator.service.scheduler import Scheduler
from bfc.coordinator.service.verification import RunHistory, WorkerTrust

log = logging.getLogger("bfc.coordinator")


class RunsHeld(Protocol):
    """What a rewind may see and change of the loop's runs (the loop implements it)."""

    def run_of(self, run_id: int) -> Run | None:
        """The run in memory under ``run_id``, if any."""

    def is_applying(self, run_id: int) -> bool:
        """Whether the run is being applied on a pool thread now."""

    def replace_run(self, run: Run) -> None:
        """Hold ``run`` in place of the run in memory with its id."""


class Rewinds:
    def __init__(self, runs: RunsHeld, scheduler: Scheduler, store, source,
                 trust: WorkerTrust, submit: Callable[[Run], None]) -> None:
        """``runs``: the loop's runs in memory, through a narrow interface."""
        self.runs = runs
        self.scheduler = scheduler
        self.store = store
        self.source = source
        self.trust = trust
        self.submit = submit
        self.history = RunHistory()
        self._after_apply: dict[int, str] = {}  # busy run -> the quarantined worker
        self.reopened = 0  #: finished runs sent back to the queue

    def before_apply(self, accepted: Accepted) -> None:
        """Called as an apply starts, while the run's state is consistent."""
        run = accepted.run
        if accepted.worker_id is not None and accepted.check is None:
            self.history.before_unchecked(run.run_id, run.step, accepted.worker_id,
                                          time.monotonic(), lambda: checkpoint.dump(run))

    def after_apply(self, run: Run, outcome: ApplyOutcome) -> None:
        """Called once the apply's outcome is recorded: the check's verdict, and a rewind
        that waited for the apply."""
        if outcome.checked is not None and outcome.worker_id is not None:
            if outcome.checked:
                self.trust.record_pass(outcome.worker_id)
            else:
                self.quarantine(outcome.worker_id, f"run {run.run_id} step {run.step - 1}")
        worker = self._after_apply.get(run.run_id)
        if worker is not None and not self.runs.is_applying(run.run_id):  # (not chained on)
            del self._after_apply[run.run_id]
            if self.runs.run_of(run.run_id) is run and not run.failed:
                self._rewind(run, worker)

    def finished(self, run_id: int) -> None:
        self.history.finish(run_id)

    def forget(self, run_id: int) -> None:
        self.history.forget(run_id)

    def quarantine(self, worker_id: str, where: str) -> None:
        """Refuse ``worker_id`` from now on, hand its batches out again, and rewind every run
        that applied an unchecked result of it."""
        if not self.trust.quarantine(worker_id, where):
            return
        requeued = self.scheduler.worker_lost(worker_id)
        affected = self.history.runs_with(worker_id)
        finished = sorted(run_id for run_id, workers in self.history.finished.items()
                          if worker_id in workers)
        log.error("worker %s returned wrong trajectories (%s); it is quarantined, its %d "
                  "batch(es) go to others, and %d run(s) that used its unchecked results are "
                  "rewound", worker_id, where, len(requeued), len(affected) + len(finished))
        self.store.add_event(
            "worker_quarantined",
            f"wrong trajectories at {where}; re-queued {len(requeued)} batch(es); rewinding "
            f"run(s) {sorted(affected) + finished}", worker_id=worker_id)
        for run_id in affected:
            if self.runs.is_applying(run_id):
                self._after_apply[run_id] = worker_id
            else:
                self._rewind(self.runs.run_of(run_id), worker_id)
        for run_id in finished:
            self.history.forget(run_id)
            self.store.rewind(run_id, 0, None)
            self.source.reopen(run_id)
            self.store.add_event("run_rewound", f"to generation 0 (quarantined {worker_id})",
                                 run_id=run_id)
            self.reopened += 1

    def _rewind(self, run: Run, worker_id: str) -> None:
        step, blob = self.history.rewind_point(run.run_id, worker_id)
        if blob is None:
            restored = Run(run.run_id, run.config)
        else:
            restored = checkpoint.load(run.run_id, run.config, blob)
        batch_id = run.batch_id()
        if self.scheduler.is_outstanding(batch_id):
            self.scheduler.complete(batch_id)  # a result still on its way is ignored
        self.runs.replace_run(restored)
        self.history.rewound(run.run_id, step)
        self.store.rewind(run.run_id, restored.generations_done, blob and (step, blob))
        self.source.note(run.run_id, restored.generations_done)
        log.warning("run %d rewound to step %d (generation %d) and computed again",
                    run.run_id, step, restored.generations_done)
        self.store.add_event("run_rewound", f"to step {step} (quarantined {worker_id})",
                             run_id=run.run_id)
        self.submit(restored)
