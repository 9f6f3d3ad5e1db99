"""The loop's answers to queries other than results, and to everything in the stop's grace
period.

:class:`Answers` runs on the service loop's thread. A work query is held by the dispatch
(dispatch.py); a status query is answered from the latest published snapshot (status.py);
joins, run leases and run rows go to the first coordinator's lending side (run_lending.py).
When the loop ends, :meth:`Answers.until_stopped` answers whoever asks during a short grace
period: ``stop`` to workers (``idle`` from a joined process, whose workers go on with the
others), and a last lease answer saying ``finished`` to joined processes.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable

from bfc.common import protocol
from bfc.coordinator.service.dispatch import Dispatch
from bfc.coordinator.service.events import (
    RESULT,
    RUN_JOIN,
    RUN_LEASE,
    RUN_ROWS,
    STATUS,
    WORK,
    Asked,
)
from bfc.coordinator.service.member import LEASE_PAUSE_MAX
from bfc.coordinator.service.run_lending import RunLending
from bfc.coordinator.service.status import ProgressSnapshot, status_body
from bfc.coordinator.store.results_store import DatabaseUnwritableError


class Answers:
    """Where each query other than a result goes, by the role of its key."""

    def __init__(self, experiment: str, dispatch: Dispatch, lending: RunLending | None, store,
                 snapshot: Callable[[], ProgressSnapshot], grace_seconds: float,
                 joined: bool) -> None:
        self.experiment = experiment
        self.dispatch = dispatch
        self.lending = lending
        self.store = store
        self.snapshot = snapshot  # the loop's latest published snapshot
        self.grace_seconds = grace_seconds
        self.joined = joined

    def answer(self, asked: Asked, stopping: bool) -> None:
        """Answer a query other than a result; ``stopping``: in the stop's grace period."""
        lending = self.lending
        if asked.kind == WORK:
            self.dispatch.hold(asked, 0.0 if stopping else time.monotonic())
        elif asked.kind == STATUS:
            asked.handle.reply(status_body(self.experiment, self.snapshot()))
        elif lending is None:
            asked.handle.drop()  # a joined process declares no such key
        elif asked.kind == RUN_JOIN:
            lending.answer_join(asked)
        elif asked.kind == RUN_LEASE:
            lending.answer_lease(asked, finishing=stopping)
        elif asked.kind == RUN_ROWS:
            lending.receive_run_rows(asked)
            if stopping:
                try:
                    self.store.flush()
                except DatabaseUnwritableError:
                    pass  # kept: the caller's last flush waits for the database

    def until_stopped(self, events: queue.Queue) -> None:
        """Tell asking workers to stop, for the grace period, answering what comes on
        ``events`` (the loop's queue) meanwhile."""
        stop = protocol.pack(self.experiment, "idle" if self.joined else "stop")
        grace = self.grace_seconds
        if self.lending is not None and self.lending.members.alive():
            # a joined process with nothing to do asks for runs every LEASE_PAUSE_MAX s: it
            # must ask once more in the grace period, to hear that the experiment is finished
            grace = max(grace, LEASE_PAUSE_MAX + 1.0)
        until = time.monotonic() + grace
        while True:
            self.dispatch.answer_held(stop)
            remaining = until - time.monotonic()
            if remaining <= 0:
                return
            try:
                event = events.get(timeout=remaining)
            except queue.Empty:
                return
            if isinstance(event, Asked):
                if event.kind == RESULT:
                    self.dispatch.ack(event, accepted=False, reason="coordinator stopping")
                else:
                    self.answer(event, stopping=True)
