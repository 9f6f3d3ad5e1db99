"""A joined coordinator's side of scale-out: runs leased from the first coordinator, and a
store that streams what they produce back to it (DESIGN 7).

A joined process runs the same service loop as the first one (loop.py), with these two in
place of the database: :class:`MemberSource` leases runs over Zenoh and restores each from the
checkpoint that comes with it; :class:`RemoteStore` buffers rows, evaluations, checkpoints,
statuses and events, and each flush sends them as one ``run_report``. The first coordinator
writes them, or refuses the runs whose lease this process no longer holds (it was thought
lost, and the run was leased again); the loop then drops those runs.

A process joins by asking the first coordinator for a name (:func:`join`): it gets its
member id and a secret, which every lease request and report carries (DESIGN 7.1). A leased
run that cannot be restored is handed back at once, with one error line. A report answered
``quarantined`` stops the process: the first coordinator found its work wrong.

While the first coordinator cannot be reached, nothing is lost: rows stay buffered and every
flush tries again; leases are asked for again with a growing pause.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from typing import Any

import zenoh  # only for RemoteStore's annotation, until that class leaves this module

from bfc.common import run_protocol as rp
from bfc.common.errors import BfcError, ConfigurationError, ProtocolError
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.run import Run
from bfc.coordinator.run_checkpoints import restore_run
from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord
from bfc.coordinator.service.event_queue import UNKNOWN, kind_of
from bfc.coordinator.service.member_zenoh_edge import FirstCoordinatorLink, NotNamedError
from bfc.coordinator.service.member_zenoh_edge import ask_first as _ask  # RemoteStore's, until

# it takes an ask(payload) callable (FirstCoordinatorLink.asker)
from bfc.coordinator.service.member_zenoh_edge import refusals as _refusals

log = logging.getLogger("bfc.coordinator")

#: the longest pause between two lease requests (with nothing to lease, the pause doubles)
LEASE_PAUSE_MAX = 5.0


def label() -> str:
    """This process's readable part of its member id: host and pid."""
    host = "".join(c if c.isascii() and (c.isalnum() or c in "-_.") else "-"
                   for c in socket.gethostname())[:40] or "host"
    return f"{host}-{os.getpid()}"


def join(session, experiment: str, first: str | None = None, timeout: float = 3600.0,
         on_wait=None, name: str | None = None) -> tuple[str, str]:
    """(member id, secret) from the first coordinator, asking until it answers; ``session``:
    the client session (member_zenoh_edge.member_session); ``name``: the id to ask for
    (default: :func:`label`)."""
    pause, until, said = 0.2, time.monotonic() + timeout, False
    request = rp.encode_join(experiment, name or label())
    ask = FirstCoordinatorLink(session, experiment, first).asker(rp.key_run_join(experiment))
    while True:
        try:
            body = ask(request)
        except NotNamedError:
            body = None
        if body is not None:
            try:
                return rp.decode_joined(body)
            except ProtocolError as error:
                _refusals.record(kind_of(error), UNKNOWN, "run join", f"a bad reply: {error}")
        if time.monotonic() > until:
            raise ConfigurationError(f"the coordinator of experiment {experiment} did not "
                                     f"let this process join for {timeout:.0f} s")
        if not said and on_wait is not None:
            on_wait()
        said = True
        time.sleep(pause)
        pause = min(5.0, pause * 1.5)


class MemberSource:
    """Runs leased from the first coordinator, at most what the caller asks for."""

    def __init__(self, session, experiment: str, member_id: str,
                 on_variant=None, secret: str = "0" * rp.SECRET_LENGTH,
                 first: str | None = None) -> None:
        """``session``: the client session (member_zenoh_edge.member_session)."""
        self.session = session
        self._ask_lease = FirstCoordinatorLink(session, experiment, first).asker(
            rp.key_run_lease(experiment))
        self.first = first  #: the first coordinator's Zenoh id: only its replies count
        self.experiment = experiment
        self.member_id = member_id
        self.secret = secret
        self.tokens: dict[int, str] = {}  #: run id -> the lease it is held under
        #: runs leased that could not be restored: handed back by the next report
        self.unusable: dict[int, str] = {}
        self._finished = False
        self._next_ask = 0.0
        self._pause = 0.25
        self._on_variant = on_variant  # called with each new variant (kernel warm-up)
        self._variants: set[str] = set()

    def take(self, count: int) -> list[Run]:
        now = time.monotonic()
        if count <= 0 or self._finished or now < self._next_ask:
            return []
        try:
            body = self._ask_lease(rp.encode_lease_request(
                self.experiment, self.member_id, self.secret, count))
        except NotNamedError:
            self.join_again()
            body = None
        runs = []
        try:
            leased, finished = ([], False) if body is None else rp.decode_lease(body)
        except ProtocolError as error:
            _refusals.record(kind_of(error), UNKNOWN, "run lease", f"a bad reply: {error}")
            leased, finished = [], False
        for item in leased:
            try:
                run = restore_run(item.run_id, item.config, item.state)
            except BfcError as error:
                log.error("a leased run cannot be restored (%s); it is handed back", error)
                self.unusable[item.run_id] = item.lease
                continue
            if self._on_variant is not None and run.config.variant not in self._variants:
                self._variants.add(run.config.variant)
                self._on_variant(run.config.variant)
            self.tokens[item.run_id] = item.lease
            runs.append(run)
        self._finished = finished
        # Nothing to do, or no answer: ask again later, more slowly each time (up to 5 s).
        self._pause = 0.25 if runs else min(LEASE_PAUSE_MAX, self._pause * 2)
        self._next_ask = time.monotonic() + (0.0 if runs else self._pause)
        return runs

    def join_again(self) -> None:
        """The first coordinator does not know this process (it restarted): join it again,
        under the same id if it is free. The runs held are refused by its reports then."""
        member_id, self.secret = join(self.session, self.experiment, self.first,
                                      name=self.member_id)
        log.warning("joined the first coordinator again (it restarted)%s",
                    "" if member_id == self.member_id else f", now as {member_id}")
        if member_id != self.member_id:
            self.member_id = member_id  # its token keeps the old id: it is thought alive
            # only while it reports (owner.py's lease expiry)

    def finished(self) -> bool:
        return self._finished

    def done_with(self, run: Run) -> None:
        """The run's last report (completed or failed) is queued in the store."""

    def note(self, run_id: int, generations_done: int) -> None:
        """Progress is the first coordinator's to track (it reads the run reports)."""

    def reopen(self, run_id: int) -> None:
        """A run finished here goes back to the first coordinator's queue, from the start
        (RemoteStore.rewind reports it)."""


class RemoteStore:
    """The ResultsStore interface of the service loop, over run reports."""

    def __init__(self, session: zenoh.Session, experiment: str, member_id: str,
                 source: MemberSource) -> None:
        self.session = session
        self.experiment = experiment
        self.member_id = member_id
        self.source = source
        self._reports: dict[int, rp.RunRows] = {}
        self._events: list[list[Any]] = []
        self.refused: set[int] = set()  #: runs the first coordinator refused; drop them
        self._finished_runs: set[int] = set()  #: runs whose completion was reported
        self._generations = 0
        self._started = time.monotonic()
        self._last_warning = 0.0
        #: why the first coordinator refuses this process, once it does
        self.quarantined: str | None = None
        self.on_quarantined = None  #: called (no arguments) when that happens

    def _report(self, run_id: int) -> rp.RunRows:
        report = self._reports.get(run_id)
        if report is None:
            report = rp.RunRows(run_id, self.source.tokens.get(run_id, "-"))
            self._reports[run_id] = report
        return report

    def add_generation(self, run_id: int, record: GenerationRecord, done: int) -> None:
        report = self._report(run_id)
        report.rows.append(rp.row_of(record))
        report.generations_done = done
        self._generations += 1

    def set_status(self, run_id: int, status: str) -> None:
        self._report(run_id).status = status

    def add_evaluation(self, run_id: int, record: EvaluationRecord) -> None:
        self._report(run_id).evaluation = [record.episodes, record.mean_return, record.sd_return]

    def add_checkpoint(self, run_id: int, step: int, state: bytes) -> None:
        self._report(run_id).checkpoint = [step, state]

    def add_logging_team(self, run_id: int, generation: int, move: Any, target: Any,
                         seed: int) -> None:
        self._report(run_id).logging_teams.append(
            [generation, str(seed), move.tobytes(), target.tobytes()])

    def add_final_state(self, run_id: int, step: int, state: bytes) -> None:
        self._report(run_id).final_state = [step, state]

    def add_event(self, kind: str, detail: str = "", worker_id: str | None = None,
                  run_id: int | None = None) -> None:
        self._events.append([kind, detail, worker_id or self.member_id, run_id])

    def rewind(self, run_id: int, generation: int,
               checkpoint_state: tuple[int, bytes] | None) -> None:
        """ResultsStore.rewind over the report: the rows buffered from ``generation`` on are
        dropped, and the first coordinator deletes the stored ones. A finished run (its rows
        all sent) goes back as ``released`` from generation 0, to be computed again."""
        report = self._report(run_id)
        report.rows = [row for row in report.rows if row[0] < generation]
        report.logging_teams = [team for team in report.logging_teams if team[0] < generation]
        report.evaluation = report.final_state = None
        report.checkpoint = None if checkpoint_state is None else list(checkpoint_state)
        report.rewind = generation if report.rewind is None else min(report.rewind, generation)
        if report.status in ("completed", "failed") or run_id in self._finished_runs:
            report.status, report.rewind = "released", 0
        else:
            report.status = "running"

    def release(self, run: Run) -> None:
        """Hand the run back with its state now, so another process continues it."""
        report = self._report(run.run_id)
        report.checkpoint = [run.step, checkpoint.dump(run)]
        report.status = "released"

    def pending(self) -> int:
        return sum(len(report.rows) for report in self._reports.values()) + len(self._events)

    def flush(self) -> bool:
        """Send everything buffered as one report; keep it if no answer came (True: sent)."""
        for run_id, lease in self.source.unusable.items():
            self._reports[run_id] = rp.RunRows(run_id, lease, status="released")
        self.source.unusable.clear()
        if not self._reports and not self._events:
            return True
        rate = self._generations / max(1e-9, time.monotonic() - self._started)
        payload = rp.encode_run_rows(self.experiment, self.member_id, rate,
                                   list(self._reports.values()),
                                   self._events[:rp.MAX_EVENTS_PER_RUN_ROWS],
                                   secret=self.source.secret)
        try:
            body = _ask(self.session, rp.key_run_rows(self.experiment), payload,
                        self.experiment, self.source.first)
        except NotNamedError:
            self.source.join_again()
            self.member_id = self.source.member_id
            return False
        if body is None or body.get("type") != "run_report_ack":
            now = time.monotonic()
            if now - self._last_warning >= 30.0:
                self._last_warning = now
                log.warning("the first coordinator cannot be reached; keeping %d row(s) and "
                            "trying again every flush", self.pending())
            return False
        if self._last_warning:
            log.info("the first coordinator took the rows kept while it was away")
            self._last_warning = 0.0
        quarantined = body.get("quarantined")
        if isinstance(quarantined, str) and self.quarantined is None:
            self.quarantined = quarantined[:500]
            log.error("the first coordinator refuses this process from now on: %s",
                      self.quarantined)
            if self.on_quarantined is not None:
                self.on_quarantined()
        refused = body.get("refused")
        if isinstance(refused, list):
            self.refused.update(run_id for run_id in refused if isinstance(run_id, int))
        self._finished_runs.update(run_id for run_id, report in self._reports.items()
                                   if report.status == "completed")
        self._reports.clear()
        del self._events[:rp.MAX_EVENTS_PER_RUN_ROWS]
        return True
