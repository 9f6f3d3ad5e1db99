"""What a coordinator says of itself: the progress its display shows, and the ``status``
answer to ``bfc-coordinator status`` and to any peer that asks (DESIGN 6).

The first coordinator knows every run of the experiment (its run source tracks them, and
what the joined processes report); a joined one knows only the runs it holds. The answer
also says how many results and failures were dropped as not from a lease's holder, and
which workers are quarantined (verification.py). When the loop ends, :func:`answer_until_stopped`
answers whoever asks during a short grace period (``stop`` to workers).
"""

from __future__ import annotations

import queue
import time
from dataclasses import dataclass, field

import zenoh

from bfc.common import protocol
from bfc.coordinator.service.events import (
    JoinAsked,
    LeaseAsked,
    RunRowsSent,
    ResultSent,
    StatusAsked,
    WorkAsked,
)
from bfc.coordinator.service.member import LEASE_PAUSE_MAX
from bfc.coordinator.store.results_store import DatabaseUnwritableError


@dataclass
class ProgressSnapshot:
    """What the CLI shows: per run (run id -> generations done)."""

    done: dict[int, int]
    total: dict[int, int]
    last_score: dict[int, float]
    workers: int  #: remote workers (bfc-worker processes) that announced themselves
    batches_in_flight: int
    local_threads: int = 0  #: rollout threads in the coordinator's process
    #: the first coordinator's view of the joined processes: [{id, runs, rate}]
    members: list = field(default_factory=list)
    active_runs: int = 0  #: runs this process holds in memory now


def progress_of(loop) -> ProgressSnapshot:
    """``loop``: the service loop (loop.py's Coordinator)."""
    if loop.owner is not None:
        done, total = dict(loop.source.done), dict(loop.source.total)
        members = loop.owner.status()["members"]
    else:
        done = {run_id: run.generations_done for run_id, run in loop.runs.items()}
        total = {run_id: run.config.generations for run_id, run in loop.runs.items()}
        members = []
    return ProgressSnapshot(
        done=done,
        total=total,
        last_score=dict(loop._last_score),
        workers=len(loop.dispatch.workers),
        batches_in_flight=loop.scheduler.outstanding(),
        local_threads=loop.dispatch.local.threads,
        members=members,
        active_runs=len(loop.runs),
    )


def answer(loop, query: zenoh.Query) -> None:
    progress = progress_of(loop)
    dropped = loop.dispatch.dropped
    body = protocol.pack(
        loop.experiment,
        "status",
        workers=progress.workers,
        local_threads=progress.local_threads,
        # [id, done, total, variant, seed]: readers of the first three ignore the rest
        runs=[
            [run_id, progress.done.get(run_id, 0), progress.total[run_id],
             *_label(loop, run_id)]
            for run_id in sorted(progress.total)
        ],
        members=progress.members,
        active_runs=progress.active_runs,
        dropped={"not_leased": dropped.not_leased, "quarantined": dropped.quarantined},
        quarantined=sorted(loop.dispatch.trust.quarantined)[:100],
    )
    query.reply(protocol.key_status(loop.experiment), body)
    query.drop()


def _label(loop, run_id: int) -> tuple[str, int]:
    """(variant, seed) of a run, whichever process holds it."""
    if run_id in loop.runs:
        config = loop.runs[run_id].config
        return config.variant, config.seed
    return loop.source.labels.get(run_id, ("?", -1))  # only the first answers status


def answer_until_stopped(loop) -> None:
    """Tell asking workers to stop, for a short grace period (``loop``: the service loop)."""
    # A joined process's end is not the experiment's: its workers go on with the others.
    stop = protocol.pack(loop.experiment, "stop" if loop.member_id is None else "idle")
    grace = loop.options.stop_grace_seconds
    if loop.owner is not None and loop.owner.members.alive():
        # a joined process with nothing to do asks for runs every LEASE_PAUSE_MAX s: it must
        # ask once more in the grace period, to hear that the experiment is finished
        grace = max(grace, LEASE_PAUSE_MAX + 1.0)
    until = time.monotonic() + grace
    while True:
        loop.dispatch.answer_held(stop)
        remaining = until - time.monotonic()
        if remaining <= 0:
            return
        try:
            event = loop._events.get(timeout=remaining)
        except queue.Empty:
            return
        match event:
            case WorkAsked(query):
                loop.dispatch.hold(query, 0.0)
            case ResultSent(query):
                loop.dispatch.ack(query, accepted=False, reason="coordinator stopping")
            case StatusAsked(query):
                answer(loop, query)
            case JoinAsked(query) if loop.owner is not None:
                loop.owner.answer_join(query)
            case LeaseAsked(query) if loop.owner is not None:
                loop.owner.answer_lease(query, finishing=True)
            case RunRowsSent(query) if loop.owner is not None:
                loop.owner.receive_run_rows(query)
                try:
                    loop.store.flush()
                except DatabaseUnwritableError:
                    pass  # kept: the caller's last flush waits for the database
